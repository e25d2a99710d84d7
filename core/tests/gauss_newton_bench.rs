//! Benchmark (ignored by default): one Gauss-Newton iteration on a 192x256
//! keyframe with 4 frames, forward (recording) and backward, and the tape
//! scratch it needs; the full 3-iteration layer for comparison.
//!
//!     cargo test --release -p ovo-core --test gauss_newton_bench -- --ignored --nocapture

mod gauss_newton_support;

use gauss_newton_support::*;
use ovo_core::refine::gauss_newton::*;
use ovo_core::tape::{Shape, Tape, TapeConfig};
use std::time::Instant;

const H: usize = 192;
const W: usize = 256;
const F: usize = 4;

fn bench(sc: &Scene, iterations: usize, reps: usize) {
    let mut cfg = GaussNewtonConfig::new(F, H, W);
    cfg.iterations = iterations;
    let pose0: Vec<f32> = sc.poses.iter().flat_map(|p| compose(&exp_se3(&[0.01, -0.01, 0.01, 0.01, -0.01, 0.005]), p).map(|v| v as f32)).collect();
    let rho0: Vec<f32> = sc.inv_depth.iter().enumerate().map(|(k, &r)| (r * (1.0 + 0.03 * ((k * 7919 % 101) as f64 / 50.0 - 1.0))) as f32).collect();
    let gamma = vec![0.1f32; F * H * W];
    let prior: Vec<f32> = rho0.iter().map(|&r| 1.0 / (0.3 * r) / (0.3 * r)).collect();
    let tc = TapeConfig { persistent_len: 0, scratch_len: 80_000_000 * iterations + 20_000_000 };
    let mut mem = vec![0.0f32; Tape::<MAX_NODES>::memory_len(&tc)];
    let mut tape = Tape::<MAX_NODES>::new(&tc, &mut mem).unwrap();
    let mut work = vec![0.0f32; GaussNewton::memory_len(&cfg).unwrap()];
    let mut gn = GaussNewton::new(&cfg, &mut work).unwrap();
    let (mut fwd, mut bwd) = (Vec::new(), Vec::new());
    let mut forward_only = 0;
    for _ in 0..reps {
        tape.reset();
        let t0 = Instant::now();
        let inputs = GaussNewtonInputs {
            image_k: tape.input(Shape::nchw(1, 1, H, W), &sc.image_k).unwrap(),
            frames: tape.input(Shape::nchw(F, 1, H, W), &sc.images).unwrap(),
            gamma: tape.input_with_grad(Shape::nchw(1, F, H, W), &gamma).unwrap(),
            inv_depth: tape.input_with_grad(Shape::nchw(1, 1, H, W), &rho0).unwrap(),
            pose: tape.input_with_grad(Shape::matrix(F, 12), &pose0).unwrap(),
            prior_weight: Some(tape.input(Shape::nchw(1, 1, H, W), &prior).unwrap()),
        };
        let out = gn.run(&mut tape, &sc.camera(), &inputs).unwrap();
        let last = out.last().unwrap();
        let a = tape.sum(last.pose).unwrap();
        let b = tape.sum(last.inv_depth).unwrap();
        let loss = tape.add(a, b).unwrap();
        let t1 = Instant::now();
        forward_only = tape.scratch_used();
        tape.backward(loss).unwrap();
        let t2 = Instant::now();
        assert!(tape.grad(inputs.gamma).unwrap().iter().all(|g| g.is_finite()));
        fwd.push((t1 - t0).as_secs_f64() * 1e3);
        bwd.push((t2 - t1).as_secs_f64() * 1e3);
    }
    let med = |v: &mut Vec<f64>| {
        v.sort_by(|a, b| a.total_cmp(b));
        (v[0], v[v.len() / 2])
    };
    let ((fb, fm), (bb, bm)) = (med(&mut fwd), med(&mut bwd));
    println!(
        "gauss_newton {H}x{W}, {F} frames, {iterations} iteration(s): forward {fb:.1} ms best / {fm:.1} median, backward {bb:.1} / {bm:.1} ms; \
         {} nodes; tape scratch: forward {forward_only} f32 ({:.1} MB), high water with backward {} f32 ({:.1} MB); layer workspace {} f32",
        tape.len(),
        forward_only as f64 * 4e-6,
        tape.scratch_high_water(),
        tape.scratch_high_water() as f64 * 4e-6,
        GaussNewton::memory_len(&cfg).unwrap(),
    );
}

#[test]
#[ignore = "benchmark: run in release with --ignored --nocapture"]
fn bench_one_iteration_192x256_four_frames() {
    let sc = scene(H, W, F);
    bench(&sc, 1, 5);
    bench(&sc, 3, 3);
}
