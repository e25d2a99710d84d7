//! The odometry back end on the bundled ovo-synth sequences with ORACLE
//! inputs (rigid flow from ground truth, depth prior from ground truth):
//! with exact depth the trajectory is exact up to flow-PNG/depth-PNG
//! quantisation, and with `gt-noisy` depth (global scale 1.5, smooth 10%
//! field) it stays within a small fraction of the path length.
//!
//! Bounds were measured (street-kitti: ATE 0.117 m gt-noisy, 0.0024 m gt,
//! path 16.6 m; indoor-tum: 2.7e-4 m gt-noisy, 6e-8 m gt, path 0.13 m) and
//! are asserted with about 2x margin. Why they are meaningful: each is
//! below 1.5% of the path; the recovered sim3 scale must undo the prior's
//! global scale (1 / 1.5), so the metric scale really comes from the depth
//! prior; with exact depth the error drops by 50x (street) and 4000x
//! (indoor), so the remaining error is the prior's noise, not the solver.
//! A constant-velocity extrapolation of the first ground-truth motion (the
//! `Fallback` policy alone) is 7x worse on the hand-held indoor path; on the
//! almost straight, constant-speed street it is not a useful baseline
//! (0.056 m), which is why the street bound is tied to the path instead.

use ovo::cli::run::{evaluate_run, run_oracle, RunOptions};
use ovo::datasets::{self, Sequence};
use ovo::eval::report::{evaluate, EvalOptions};
use ovo::eval::se3::Pose;
use ovo::eval::trajectory::Trajectory;
use ovo::vo_inputs::DepthSource;
use ovo_core::vo::Solver;

fn open(name: &str) -> Box<dyn Sequence> {
    let dir = ovo_tests::fixtures().join("sequences").join(name);
    datasets::open(&dir).unwrap_or_else(|e| panic!("{}: {e:#}", dir.display()))
}

fn noisy() -> DepthSource {
    DepthSource::GtNoisy { amplitude: 0.1, global_scale: 1.5, seed: 0 }
}

fn opts(depth: DepthSource) -> RunOptions {
    RunOptions { frames: None, depth, range: None, seed: 0, force_pnp: false, fb_threshold: 0.1, strict: true, front_end: ovo::cli::run::FrontEnd::Oracle, filter_patch_radius: 1 }
}

/// ATE (sim3) of extrapolating the first ground-truth motion at constant velocity.
fn constant_velocity_ate(seq: &dyn Sequence) -> f64 {
    let gt = seq.gt_trajectory().unwrap();
    let delta = gt[0].inverse().compose(&gt[1]);
    let mut est = vec![gt[0]];
    for i in 1..gt.len() {
        let next = est[i - 1].compose(&delta);
        est.push(next);
    }
    let stamps: Vec<f64> = (0..gt.len()).map(|i| seq.timestamp(i).unwrap()).collect();
    let g = Trajectory { stamps: Some(stamps.clone()), poses: gt };
    let e = Trajectory { stamps: Some(stamps), poses: est };
    evaluate(&g, &e, &EvalOptions::default()).unwrap().ate.rmse
}

fn path_length(poses: &[Pose]) -> f64 {
    poses.windows(2).map(|w| ovo::eval::trajectory::dist(&w[0].t, &w[1].t)).sum()
}

fn check(name: &str, ate_noisy_bound: f64, ate_gt_bound: f64) {
    let seq = open(name);
    let path = path_length(&seq.gt_trajectory().unwrap());
    let out = run_oracle(seq.as_ref(), &opts(noisy())).unwrap();
    assert_eq!(out.tracks.len(), seq.len());
    assert!(out.poses.iter().all(|p| p.is_finite()));
    assert!(out.tracks.iter().all(|t| t.solver != Solver::Fallback), "{name}: a frame fell back: {:?}", out.tracks.iter().map(|t| t.solver).collect::<Vec<_>>());
    let r = evaluate_run(seq.as_ref(), &out).unwrap();
    let cv = constant_velocity_ate(seq.as_ref());
    println!("{name}: gt-noisy ATE {:.6} m, scale {:.4}, path {path:.3} m, constant-velocity ATE {cv:.6} m", r.ate.rmse, r.scale);
    assert!(r.ate.rmse < ate_noisy_bound, "{name}: ATE {} >= {ate_noisy_bound}", r.ate.rmse);
    assert!(r.ate.rmse < 0.015 * path, "{name}: ATE {} not below 1.5% of the path {path}", r.ate.rmse);
    // The sim3 scale undoes the prior's global scale 1.5 (within the field's 10%).
    assert!((r.scale * 1.5 - 1.0).abs() < 0.1, "{name}: alignment scale {}", r.scale);
    let exact = evaluate_run(seq.as_ref(), &run_oracle(seq.as_ref(), &opts(DepthSource::Gt)).unwrap()).unwrap();
    println!("{name}: gt ATE {:.3e} m, scale {:.6}", exact.ate.rmse, exact.scale);
    assert!(exact.ate.rmse < ate_gt_bound, "{name}: exact-input ATE {}", exact.ate.rmse);
    assert!((exact.scale - 1.0).abs() < 0.01, "{name}: metric depth gives scale {}", exact.scale);
}

#[test]
fn street_kitti_oracle_trajectory_is_accurate() {
    check("street-kitti", 0.25, 0.006);
}

#[test]
fn indoor_tum_oracle_trajectory_is_accurate_and_beats_constant_velocity() {
    check("indoor-tum", 6e-4, 1e-5);
    let seq = open("indoor-tum");
    let r = evaluate_run(seq.as_ref(), &run_oracle(seq.as_ref(), &opts(noisy())).unwrap()).unwrap();
    let cv = constant_velocity_ate(seq.as_ref());
    assert!(r.ate.rmse < 0.2 * cv, "ATE {} not well below constant velocity {cv}", r.ate.rmse);
}

/// Indoor's first frames have sub-centimetre baselines: GRIC prefers the
/// rotation homography (low parallax) and those frames are flagged and
/// solved by PnP, while the well-translated frames use the essential matrix.
#[test]
fn indoor_low_parallax_start_is_flagged_rotation_only_and_solved_by_pnp() {
    let seq = open("indoor-tum");
    let out = run_oracle(seq.as_ref(), &opts(noisy())).unwrap();
    let flagged: Vec<_> = out.tracks.iter().filter(|t| t.rotation_only).collect();
    assert!(!flagged.is_empty(), "no frame flagged rotation-only");
    assert!(flagged.iter().all(|t| t.solver == Solver::Pnp && t.scale < 0.1), "{flagged:?}");
    assert!(out.tracks.iter().any(|t| t.solver == Solver::Essential && !t.rotation_only));
    // Once the baseline has grown, essential wins over the homography.
    let essential = out.tracks.iter().filter(|t| t.solver == Solver::Essential).count();
    assert!(essential >= 8, "only {essential} essential frames");
}

/// Forcing every frame through PnP still tracks (PnP is a real solver,
/// not a placeholder): ATE within the same bound as the 2D-2D path.
#[test]
fn street_kitti_pnp_only_tracks() {
    let seq = open("street-kitti");
    let mut o = opts(noisy());
    o.force_pnp = true;
    let out = run_oracle(seq.as_ref(), &o).unwrap();
    assert!(out.tracks.iter().skip(1).all(|t| t.solver == Solver::Pnp));
    let r = evaluate_run(seq.as_ref(), &out).unwrap();
    assert!(r.ate.rmse < 0.1, "PnP-only ATE {}", r.ate.rmse);
}
