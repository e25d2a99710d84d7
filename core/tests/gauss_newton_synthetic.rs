//! The Gauss-Newton layer on a textured plane with known truth (4 frames,
//! 48x64): from poses ~2.5 degrees and ~10% of the translation off and an
//! inverse depth off by up to 5% per pixel, each iteration must lower the
//! photometric loss (the photometric module's Laplacian NLL, an independent
//! evaluation) and the last state must be closer to the true poses; with
//! Gamma large on a corrupted region, the corrupted pixels must stop
//! pulling the solution.

mod gauss_newton_support;

use gauss_newton_support::*;
use ovo_core::refine::gauss_newton::*;
use ovo_core::refine::photometric::{laplacian_nll, GammaLayout, PhotometricInputs, PhotometricParams};
use ovo_core::rng::Pcg32;

const H: usize = 48;
const W: usize = 64;
const F: usize = 4;
const SCRATCH: usize = 16_000_000;
/// Prior standard deviation of the inverse depth, relative to it.
const PRIOR_SIGMA: f64 = 0.3;

/// Perturbed start: per frame a left increment of ~2.5 degrees and 10% of
/// the frame's translation; inverse depth times (1 +- 5%) per pixel.
fn start(sc: &Scene) -> (Vec<f32>, Vec<f32>) {
    let mut pose0 = Vec::new();
    for (i, p) in sc.poses.iter().enumerate() {
        let tn = (p[3] * p[3] + p[7] * p[7] + p[11] * p[11]).sqrt();
        let s = if i % 2 == 0 { 1.0 } else { -1.0 };
        let dir = [0.6 * s, -0.5, 0.62];
        let xi = [0.1 * tn * dir[0], 0.1 * tn * dir[1], 0.1 * tn * dir[2], 0.025 * s, -0.03, 0.02 * s];
        pose0.extend(compose(&exp_se3(&xi), p).iter().map(|&v| v as f32));
    }
    let mut rng = Pcg32::new(7, 1);
    let rho0 = sc.inv_depth.iter().map(|&r| (r * (1.0 + 0.05 * rng.uniform(-1.0, 1.0) as f64)) as f32).collect();
    (pose0, rho0)
}

fn prior_weights(rho0: &[f32]) -> Vec<f32> {
    rho0.iter().map(|&r| (1.0 / (PRIOR_SIGMA * r as f64).powi(2)) as f32).collect()
}

/// Mean over frames of the photometric module's Laplacian NLL.
fn photometric_loss(sc: &Scene, pose: &[f32], rho: &[f32], gamma: &[f32]) -> f64 {
    let hw = sc.h * sc.w;
    let p = PhotometricParams { channels: 1, height: sc.h, width: sc.w, gamma: GammaLayout::Shared, min_depth: 1e-3 };
    let mut total = 0.0;
    for f in 0..sc.frames {
        let inp = PhotometricInputs { image_k: &sc.image_k, image_t: &sc.images[f * hw..(f + 1) * hw], inv_depth: rho, gamma: &gamma[f * hw..(f + 1) * hw] };
        let pose: [f32; 12] = pose[12 * f..12 * f + 12].try_into().unwrap();
        total += laplacian_nll(&p, &sc.camera(), &pose, &inp).unwrap().mean as f64;
    }
    total / sc.frames as f64
}

/// Summed over frames: (rotation error in degrees, translation error / |t|).
fn pose_errors(sc: &Scene, pose: &[f32]) -> (f64, f64) {
    let mut out = (0.0, 0.0);
    for (f, truth) in sc.poses.iter().enumerate() {
        let est: Vec<f64> = pose[12 * f..12 * f + 12].iter().map(|&v| v as f64).collect();
        let (a, dt) = pose_error(&est, truth);
        let tn = (truth[3] * truth[3] + truth[7] * truth[7] + truth[11] * truth[11]).sqrt();
        out.0 += a;
        out.1 += dt / tn;
    }
    out
}

fn depth_error(sc: &Scene, rho: &[f32]) -> f64 {
    rho.iter().zip(&sc.inv_depth).map(|(&a, &b)| ((a as f64 - b) / b).abs()).sum::<f64>() / rho.len() as f64
}

#[test]
fn each_iteration_lowers_the_photometric_loss_and_the_poses_end_closer_to_the_truth() {
    let sc = scene(H, W, F);
    let (pose0, rho0) = start(&sc);
    let gamma = vec![0.1f32; F * H * W];
    let cfg = GaussNewtonConfig::new(F, H, W);
    let run = run(&sc, &cfg, &pose0, &rho0, &gamma, Some(&prior_weights(&rho0)), SCRATCH);
    eprintln!("scratch high water {} f32, {} nodes", run.scratch, run.nodes);
    let truth_pose: Vec<f32> = sc.poses.iter().flat_map(|p| p.iter().map(|&v| v as f32)).collect();
    let truth_rho: Vec<f32> = sc.inv_depth.iter().map(|&v| v as f32).collect();
    eprintln!("loss at the truth {:.5}", photometric_loss(&sc, &truth_pose, &truth_rho, &gamma));
    let mut losses = Vec::new();
    for (i, (p, r)) in run.poses.iter().zip(&run.inv_depths).enumerate() {
        let loss = photometric_loss(&sc, p, r, &gamma);
        let (rot, tr) = pose_errors(&sc, p);
        eprintln!(
            "state {i}: loss {loss:.5}, rotation error {rot:.4} deg, translation error {tr:.4} (relative, summed), depth error {:.4}",
            depth_error(&sc, r)
        );
        losses.push(loss);
    }
    for i in 1..losses.len() {
        assert!(losses[i] < losses[i - 1], "iteration {i} did not lower the loss: {losses:?}");
    }
    let (r0, t0) = pose_errors(&sc, &run.poses[0]);
    let (r3, t3) = pose_errors(&sc, run.poses.last().unwrap());
    assert!(r3 < 0.25 * r0 && t3 < 0.5 * t0, "poses did not get closer: rotation {r0} -> {r3} deg, translation {t0} -> {t3}");
    let (d0, d3) = (depth_error(&sc, &run.inv_depths[0]), depth_error(&sc, run.inv_depths.last().unwrap()));
    assert!(d3 < d0, "inverse depth did not get closer: {d0} -> {d3}");
}

/// The keyframe with a quarter of it replaced by the texture shifted 4
/// pixels (an object that moved): those pixels want a different motion.
fn corrupt(sc: &mut Scene) -> Vec<bool> {
    let clean = sc.image_k.clone();
    let mut region = vec![false; H * W];
    for y in 4..4 + H / 2 {
        for x in 6..6 + W / 2 {
            sc.image_k[y * W + x] = clean[y * W + x + 4];
            region[y * W + x] = true;
        }
    }
    region
}

#[test]
fn large_gamma_on_a_corrupted_region_stops_it_pulling_the_poses() {
    let mut sc = scene(H, W, F);
    let (pose0, rho0) = start(&sc);
    let prior = prior_weights(&rho0);
    let cfg = GaussNewtonConfig::new(F, H, W);
    let uniform = vec![0.1f32; F * H * W];
    let clean = run(&sc, &cfg, &pose0, &rho0, &uniform, Some(&prior), SCRATCH);
    let region = corrupt(&mut sc);
    let pulled = run(&sc, &cfg, &pose0, &rho0, &uniform, Some(&prior), SCRATCH);
    let mut gamma = uniform.clone();
    for (k, g) in gamma.iter_mut().enumerate() {
        if region[k % (H * W)] {
            *g = 100.0;
        }
    }
    let ignored = run(&sc, &cfg, &pose0, &rho0, &gamma, Some(&prior), SCRATCH);
    let err = |r: &Run| pose_errors(&sc, r.poses.last().unwrap());
    let (ec, ep, ei) = (err(&clean), err(&pulled), err(&ignored));
    eprintln!("final (rotation deg, relative translation) errors: clean {ec:?}, corrupted with Gamma 0.1 {ep:?}, corrupted with Gamma 100 there {ei:?}");
    assert!(ep.0 > 2.0 * ec.0 && ep.1 > 2.0 * ec.1, "the corruption should pull the poses off: clean {ec:?}, corrupted {ep:?}");
    assert!(ei.0 < 0.5 * ep.0 && ei.1 < 0.5 * ep.1, "large Gamma should stop the pull: {ei:?} vs {ep:?}");
}

#[test]
fn one_to_three_frames_also_end_closer_to_the_truth() {
    for frames in 1..F {
        let sc = scene(H, W, frames);
        let (pose0, rho0) = start(&sc);
        let gamma = vec![0.1f32; frames * H * W];
        let cfg = GaussNewtonConfig::new(frames, H, W);
        let run = run(&sc, &cfg, &pose0, &rho0, &gamma, Some(&prior_weights(&rho0)), SCRATCH);
        let (r0, t0) = pose_errors(&sc, &run.poses[0]);
        let (r3, t3) = pose_errors(&sc, run.poses.last().unwrap());
        let (l0, l3) = (
            photometric_loss(&sc, &run.poses[0], &run.inv_depths[0], &gamma),
            photometric_loss(&sc, run.poses.last().unwrap(), run.inv_depths.last().unwrap(), &gamma),
        );
        eprintln!("{frames} frame(s): rotation {r0:.3} -> {r3:.3} deg, translation {t0:.3} -> {t3:.3}, loss {l0:.4} -> {l3:.4}");
        assert!(r3 < 0.5 * r0 && t3 < 0.5 * t0 && l3 < l0, "{frames} frame(s): rotation {r0} -> {r3}, translation {t0} -> {t3}, loss {l0} -> {l3}");
    }
}
