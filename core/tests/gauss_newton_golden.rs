//! The unrolled Gauss-Newton layer against PyTorch float64 autograd of the
//! same computation (`tools/reference/gauss_newton.py`, fixture
//! `fixtures/golden/gauss_newton/cases.json`): every state of the three
//! iterations and the gradients of `L = sum(a * pose_3) + sum(b * rho_3)`
//! with respect to Gamma, the initial inverse depth, the initial poses and
//! the prior weights.
//!
//! Tolerance (f32 through three Gauss-Newton solves against float64): an
//! element passes when `|got - want| <= ATOL_REL * max|want| + RTOL * |want|`
//! per tensor, with the bounds below. They reflect how much f32 rounding
//! (about 1e-7 relative per op) grows through three linearisations and
//! 6F x 6F solves (measured on x86_64: states within 0.013 of the bound, i.e.
//! ~7e-6 of the largest entry; gradients within 0.36, i.e. ~2e-4 of each tensor's
//! largest entry; the test prints them).

use ovo_core::refine::gauss_newton::*;
use ovo_core::refine::photometric::Camera;
use ovo_core::tape::{Shape, Tape, TapeConfig, TensorId};
use serde_json::Value;

const ATOL_REL: f64 = 5e-4;
const RTOL: f64 = 5e-4;

fn tensor(v: &Value) -> (Vec<usize>, Vec<f32>) {
    let shape = v["shape"].as_array().unwrap().iter().map(|d| d.as_u64().unwrap() as usize).collect();
    let data = v["data"].as_array().unwrap().iter().map(|x| x.as_f64().unwrap() as f32).collect();
    (shape, data)
}

fn want(v: &Value) -> Vec<f64> {
    v["data"].as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect()
}

/// Worst `|got - want| / bound` of one tensor.
fn compare(name: &str, got: &[f32], want: &[f64]) -> f64 {
    assert_eq!(got.len(), want.len(), "{name}: length");
    let scale = want.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    let mut worst = 0.0f64;
    for (i, (&g, &w)) in got.iter().zip(want).enumerate() {
        let bound = ATOL_REL * scale + RTOL * w.abs();
        let ratio = (g as f64 - w).abs() / bound;
        assert!(ratio <= 1.0, "{name}[{i}]: got {g} want {w} (|err| {:.3e}, bound {bound:.3e})", (g as f64 - w).abs());
        worst = worst.max(ratio);
    }
    worst
}

#[test]
fn unrolled_layer_matches_pytorch_float64_states_and_gradients() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../fixtures/golden/gauss_newton/cases.json");
    let doc: Value = serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    let c = &doc["config"];
    let u = |k: &str| c[k].as_u64().unwrap() as usize;
    let fl = |k: &str| c[k].as_f64().unwrap() as f32;
    let cfg = GaussNewtonConfig {
        frames: u("frames"),
        height: u("height"),
        width: u("width"),
        iterations: u("iterations"),
        lambda: fl("lambda"),
        epsilon: fl("epsilon"),
        min_depth: fl("min_depth"),
    };
    let cam: Vec<f32> = doc["camera"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap() as f32).collect();
    let cam = Camera { fx: cam[0], fy: cam[1], cx: cam[2], cy: cam[3] };

    let tc = TapeConfig { persistent_len: 0, scratch_len: 4_000_000 };
    let mut mem = vec![0.0f32; Tape::<1024>::memory_len(&tc)];
    let mut tape = Tape::<1024>::new(&tc, &mut mem).unwrap();
    let mut work = vec![0.0f32; GaussNewton::memory_len(&cfg).unwrap()];
    let mut gn = GaussNewton::new(&cfg, &mut work).unwrap();
    tape.reset();
    let inp = &doc["inputs"];
    let mut leaf = |name: &str, grad: bool| -> TensorId {
        let (shape, data) = tensor(&inp[name]);
        let s = Shape::new(&shape).unwrap();
        if grad {
            tape.input_with_grad(s, &data).unwrap()
        } else {
            tape.input(s, &data).unwrap()
        }
    };
    let inputs = GaussNewtonInputs {
        image_k: leaf("image_k", false),
        frames: leaf("frames", false),
        gamma: leaf("gamma", true),
        inv_depth: leaf("inv_depth", true),
        pose: leaf("pose", true),
        prior_weight: Some(leaf("prior_weight", true)),
    };
    let out = gn.run(&mut tape, &cam, &inputs).unwrap();
    let last = out.last().unwrap();
    let (wshape, wp) = tensor(&doc["loss_weights"]["pose"]);
    let (rshape, wr) = tensor(&doc["loss_weights"]["inv_depth"]);
    let wp = tape.input(Shape::new(&wshape).unwrap(), &wp).unwrap();
    let wr = tape.input(Shape::new(&rshape).unwrap(), &wr).unwrap();
    let lp = tape.weighted_sum(last.pose, wp).unwrap();
    let lr = tape.weighted_sum(last.inv_depth, wr).unwrap();
    let loss = tape.add(lp, lr).unwrap();
    tape.backward(loss).unwrap();

    let mut report = Vec::new();
    for (i, (s, w)) in out.states.iter().zip(doc["states"].as_array().unwrap()).enumerate() {
        report.push((format!("state {i} pose"), compare(&format!("state {i} pose"), tape.value(s.pose).unwrap(), &want(&w["pose"]))));
        report.push((format!("state {i} inv_depth"), compare(&format!("state {i} inv_depth"), tape.value(s.inv_depth).unwrap(), &want(&w["inv_depth"]))));
    }
    let l = tape.value(loss).unwrap()[0] as f64;
    let lw = doc["loss"].as_f64().unwrap();
    assert!((l - lw).abs() <= 1e-3 * lw.abs().max(1.0), "loss {l} vs {lw}");
    for (name, id) in [("gamma", inputs.gamma), ("inv_depth", inputs.inv_depth), ("pose", inputs.pose), ("prior_weight", inputs.prior_weight.unwrap())] {
        let r = compare(&format!("d loss / d {name}"), tape.grad(id).unwrap(), &want(&doc["grads"][name]));
        report.push((format!("d loss / d {name}"), r));
    }
    for (name, r) in &report {
        eprintln!("{name}: worst {r:.3} of the bound");
    }
    // Bits of the results, to compare across platforms by eye (x86_64 vs aarch64 under qemu).
    let h = |id: TensorId| ovo_core::audit::hash_f32(tape.value(id).unwrap());
    let hg = |id: TensorId| ovo_core::audit::hash_f32(tape.grad(id).unwrap());
    eprintln!(
        "bits: pose {:016x} inv_depth {:016x} d gamma {:016x} d inv_depth {:016x} d pose {:016x}",
        h(last.pose),
        h(last.inv_depth),
        hg(inputs.gamma),
        hg(inputs.inv_depth),
        hg(inputs.pose)
    );
}
