//! FlowNet's GRU convolves its context input once per forward pass
//! (`ConvGru::context_terms`) and continues each gate's sum from there in
//! every iteration, instead of convolving `[h, context, rest]` anew. That
//! sums the same terms in another order, so it is checked against the
//! concatenating formulation within float rounding, not bit for bit: over
//! three steps sharing one context, the final hidden state and the
//! gradients of the initial state, the context, every step's other input
//! and every gate parameter. And the context is convolved once, not once
//! per step.

use ovo_core::nn::layers::ConvGru;
use ovo_core::nn::registry::Registry;
use ovo_core::rng::Pcg32;
use ovo_core::tape::{Shape, Tape, TapeConfig, TensorId};
use ovo_tests::forward_kinds::ForwardKinds;

const NODES: usize = 512;
const HIDDEN: usize = 8;
const CONTEXT: usize = 6;
const REST: usize = 5;
const H: usize = 9;
const W: usize = 13;
const STEPS: usize = 3;

fn random(rng: &mut Pcg32, n: usize) -> Vec<f32> {
    (0..n).map(|_| rng.uniform(-1.0, 1.0)).collect()
}

struct Outcome {
    h: Vec<f32>,
    /// Gradients of h0, the context, each step's rest, then each parameter.
    grads: Vec<Vec<f32>>,
    /// Forward records of `conv2d` and of `conv2d_onto`.
    convolutions: (usize, usize),
}

/// The old formulation: every gate convolves the whole concatenation.
fn step_concatenated(t: &mut Tape<'_, NODES>, gru: &ConvGru<TensorId>, h: TensorId, ctx: TensorId, rest: TensorId) -> TensorId {
    let hx = t.concat(&[h, ctx, rest]).unwrap();
    let z = t.conv2d(hx, gru.convz.w, gru.convz.b, gru.convz.opt).unwrap();
    let z = t.sigmoid(z).unwrap();
    let r = t.conv2d(hx, gru.convr.w, gru.convr.b, gru.convr.opt).unwrap();
    let r = t.sigmoid(r).unwrap();
    let rh = t.mul(r, h).unwrap();
    let rhx = t.concat(&[rh, ctx, rest]).unwrap();
    let q = t.conv2d(rhx, gru.convq.w, gru.convq.b, gru.convq.opt).unwrap();
    let q = t.tanh(q).unwrap();
    let nz = t.mul_scalar(z, -1.0).unwrap();
    let keep = t.add_scalar(nz, 1.0).unwrap();
    let keep = t.mul(keep, h).unwrap();
    let upd = t.mul(z, q).unwrap();
    t.add(keep, upd).unwrap()
}

fn run(with_context_terms: bool) -> Outcome {
    let mut rng = Pcg32::new(11, 3);
    let plane = H * W;
    let h0 = random(&mut rng, HIDDEN * plane);
    let ctx = random(&mut rng, CONTEXT * plane);
    let rests: Vec<Vec<f32>> = (0..STEPS).map(|_| random(&mut rng, REST * plane)).collect();
    let lw = random(&mut rng, HIDDEN * plane);
    let cfg = TapeConfig { persistent_len: 20_000, scratch_len: 4_000_000 };
    let mut mem = vec![0.0f32; Tape::<NODES>::memory_len(&cfg)];
    let mut kinds = ForwardKinds::default();
    let mut t = Tape::<NODES>::new(&cfg, &mut mem).unwrap();
    let mut reg = Registry::default();
    let gru = ConvGru::build(&mut t, &mut reg, "gru", HIDDEN, CONTEXT + REST).unwrap();
    reg.initialise(&mut t, 5).unwrap();
    t.reset();
    t.set_audit(Some(&mut kinds));
    let xh = t.input_with_grad(Shape::nchw(1, HIDDEN, H, W), &h0).unwrap();
    let xc = t.input_with_grad(Shape::nchw(1, CONTEXT, H, W), &ctx).unwrap();
    let xr: Vec<TensorId> = rests.iter().map(|r| t.input_with_grad(Shape::nchw(1, REST, H, W), r).unwrap()).collect();
    let mut h = xh;
    if with_context_terms {
        let gates = gru.fuse_gates(&mut t).unwrap();
        let terms = gru.context_terms(&mut t, &gates, xc).unwrap();
        for &r in &xr {
            h = gru.apply(&mut t, &gates, &terms, h, r).unwrap();
        }
    } else {
        for &r in &xr {
            h = step_concatenated(&mut t, &gru, h, xc, r);
        }
    }
    let lw = t.input(Shape::nchw(1, HIDDEN, H, W), &lw).unwrap();
    let loss = t.weighted_sum(h, lw).unwrap();
    t.backward(loss).unwrap();
    let mut ids = vec![xh, xc];
    ids.extend(&xr);
    ids.extend((0..t.param_count()).map(|k| t.param_id(k).unwrap()));
    let grads = ids.iter().map(|&id| t.grad(id).unwrap().to_vec()).collect();
    let h = t.value(h).unwrap().to_vec();
    drop(t);
    let convolutions = (kinds.count("conv2d"), kinds.count("conv2d_onto"));
    Outcome { h, grads, convolutions }
}

/// max |a - b| / max |b|.
fn rel(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    let scale = b.iter().fold(0.0f32, |m, v| m.max(v.abs())).max(f32::MIN_POSITIVE);
    a.iter().zip(b).fold(0.0f32, |m, (x, y)| m.max((x - y).abs())) / scale
}

#[test]
fn gru_context_terms_match_the_concatenated_gates_within_rounding() {
    let want = run(false);
    let got = run(true);
    let e = rel(&got.h, &want.h);
    assert!(e < 1e-5, "hidden state after {STEPS} steps: rel err {e:.3e}");
    assert_eq!(got.grads.len(), want.grads.len());
    // h0, context, STEPS rests, then convz w/b, convr w/b, convq w/b.
    assert_eq!(got.grads.len(), 2 + STEPS + 6);
    for (k, (g, w)) in got.grads.iter().zip(&want.grads).enumerate() {
        assert!(w.iter().any(|v| *v != 0.0), "gradient {k} of the reference is all zero: the check would be empty");
        let e = rel(g, w);
        assert!(e < 1e-5, "gradient {k}: rel err {e:.3e}");
    }
}

#[test]
fn gru_convolves_its_context_once_per_forward_pass() {
    // Two context convolutions (the fused z/r gates and q), then four
    // continued sums per step; the concatenating form has three per step.
    assert_eq!(run(true).convolutions, (2, 4 * STEPS));
    assert_eq!(run(false).convolutions, (3 * STEPS, 0));
}
