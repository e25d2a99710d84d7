//! Timing and tape size of the total online loss at 192x256 RGB (the TUM
//! resolution), forward and backward, with the rigid flow of a depth and a
//! pose on the tape (ignored by default; speed is measured, never asserted):
//!
//!     cargo test -p ovo-core --release --test losses_bench -- --ignored --nocapture

use ovo_core::learn::losses::*;
use ovo_core::refine::photometric::Camera;
use ovo_core::rng::Pcg32;
use ovo_core::tape::{Shape, Tape, TapeConfig};
use std::time::Instant;

const H: usize = 192;
const W: usize = 256;
const MAX_NODES: usize = 512;

#[test]
#[ignore]
fn online_loss_at_192x256_rgb() {
    let config = TapeConfig { persistent_len: 0, scratch_len: 40 << 20 };
    let mut mem = vec![0.0f32; Tape::<MAX_NODES>::memory_len(&config)];
    let cfg = LossConfig { batch: 1, channels: 3, height: H, width: W };
    let mut work = vec![0.0f32; Losses::memory_len(&cfg).unwrap()];
    let mut rng = Pcg32::new(21, 1);
    let hw = H * W;
    let mut draw = |n: usize, lo: f32, hi: f32| -> Vec<f32> { (0..n).map(|_| rng.uniform(lo, hi)).collect() };
    let (ik, it) = (draw(3 * hw, 0.0, 1.0), draw(3 * hw, 0.0, 1.0));
    let (rho, sigma, flow, gamma, tgt, tflow) = (draw(hw, 0.2, 0.5), draw(hw, 0.1, 1.0), draw(2 * hw, -3.0, 3.0), draw(hw, 0.2, 1.0), draw(hw, 0.2, 0.5), draw(2 * hw, -3.0, 3.0));
    let cam = Camera { fx: 200.0, fy: 200.0, cx: 127.5, cy: 95.5 };
    let pose = [0.9998f32, -0.0175, 0.0, 0.05, 0.0175, 0.9998, 0.0, -0.02, 0.0, 0.0, 1.0, 0.03];
    let mut tape = Tape::<MAX_NODES>::new(&config, &mut mem).unwrap();
    let mut losses = Losses::new(&cfg, &mut work).unwrap();
    let mut ms = Vec::new();
    for _ in 0..7 {
        tape.reset();
        let t0 = Instant::now();
        let s1 = Shape::nchw(1, 1, H, W);
        let s2 = Shape::nchw(1, 2, H, W);
        let image_k = tape.input(Shape::nchw(1, 3, H, W), &ik).unwrap();
        let image_t = tape.input(Shape::nchw(1, 3, H, W), &it).unwrap();
        let inv_depth = tape.input_with_grad(s1, &rho).unwrap();
        let sigma_t = tape.input_with_grad(s1, &sigma).unwrap();
        let flow_t = tape.input_with_grad(s2, &flow).unwrap();
        let gamma_t = tape.input_with_grad(s1, &gamma).unwrap();
        let target_inv_depth = tape.input(s1, &tgt).unwrap();
        let target_flow = tape.input(s2, &tflow).unwrap();
        let mask = tape.input(s1, &vec![1.0; hw]).unwrap();
        let pose_t = tape.input_with_grad(Shape::matrix(1, 12), &pose).unwrap();
        let rigid = losses.rigid_flow(&mut tape, &cam, inv_depth, pose_t, 1e-3).unwrap();
        let inp = OnlineInputs {
            image_k,
            image_t,
            inv_depth,
            sigma: sigma_t,
            flow: flow_t,
            gamma: gamma_t,
            target_inv_depth,
            depth_mask: mask,
            target_flow,
            flow_mask: mask,
            warp_flow: rigid.flow,
            warp_mask: Some(rigid.mask),
        };
        let terms = losses.online(&mut tape, &inp, &OnlineWeights::default()).unwrap();
        let t1 = Instant::now();
        tape.backward(terms.total).unwrap();
        let t2 = Instant::now();
        ms.push(((t1 - t0).as_secs_f64() * 1e3, (t2 - t1).as_secs_f64() * 1e3));
    }
    ms.sort_by(|a, b| (a.0 + a.1).total_cmp(&(b.0 + b.1)));
    let (f, b) = ms[0];
    eprintln!(
        "online loss 192x256 RGB: best forward {f:.2} ms + backward {b:.2} ms (median total {:.2} ms); {} nodes, scratch high water {:.1}M f32",
        ms[ms.len() / 2].0 + ms[ms.len() / 2].1,
        tape.len(),
        tape.scratch_high_water() as f64 / 1e6
    );
}
