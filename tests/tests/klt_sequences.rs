//! The sparse tracker (`ovo_core::sparse::KltTracker`) on the bundled
//! synthetic sequences, against their exact ground truth, and driving the
//! odometry through `Odometry::track_matches` on the held-out street
//! sequence.
//!
//! End-point error: keyframe 0 is tracked frame by frame into frames 1..=8
//! (each frame's guess is the previous frame's position, as in a run) and
//! each match is compared with the rigid flow from frame 0's ground-truth
//! depth and the ground-truth poses (`ovo::vo_inputs::rigid_flow`, which
//! `tests/tests/vo_inputs.rs` checks against the datasets' own flow). The
//! scenes are static, so the rigid flow is the true motion of every pixel
//! with depth. Measured on street-heldout-901 (median EPE, px, gaps 1..8):
//! 0.21 0.29 0.35 0.42 0.44 0.54 0.54 0.62, with 86% down to 32% of the 456
//! corners tracked; indoor-tum: 0.07 0.13 0.14 0.18 0.25 0.27 0.31 0.38
//! with 98% down to 86% of 250; asserted: median below 0.5 px at gaps 1 to 5 on both
//! sequences, and at least 40% (street) / 30% (indoor) still tracked.
//!
//! Odometry: the tracker's matches with a `gt-noisy` depth prior (global
//! scale 1.5, smooth 10% field, seed 0) over the whole held-out street
//! sequence, re-keying the tracker whenever the track says keyframe.
//! Compared with the ORACLE dense-flow run (`run_oracle`, rigid flow from
//! ground truth, same prior) on the same sequence.

use ovo::cli::run::{evaluate_run, run_oracle, RunOptions};
use ovo::datasets::{self, ColorMode, Sequence};
use ovo::eval::report::{evaluate, EvalOptions};
use ovo::eval::trajectory::Trajectory;
use ovo::vo_inputs::{depth_prior, from_core, planar_rgb, rigid_flow, DepthRange, DepthSource};
use ovo_core::geometry::camera::Pinhole;
use ovo_core::geometry::se3::Se3;
use ovo_core::sparse::{rgb_planar_to_gray, KltConfig, KltTracker};
use ovo_core::vo::{DepthPrior, Odometry, OdometryConfig, Solver};
use std::time::Instant;

fn open(name: &str) -> Box<dyn Sequence> {
    let dir = ovo_tests::fixtures().join("sequences").join(name);
    datasets::open(&dir).unwrap_or_else(|e| panic!("{}: {e:#}", dir.display()))
}

/// Frame `i` as the networks see it (planar RGB), converted to grey by the
/// core's fixed-weight helper, as the shell will do.
fn gray(seq: &dyn Sequence, i: usize) -> Vec<f32> {
    let img = seq.frame(i, ColorMode::Rgb, None).unwrap().image;
    let (w, h) = (img.width, img.height);
    let mut rgb = vec![0.0f32; 3 * w * h];
    planar_rgb(&img, &mut rgb).unwrap();
    let mut g = vec![0.0f32; w * h];
    rgb_planar_to_gray(&rgb, w, h, &mut g).unwrap();
    g
}

fn noisy() -> DepthSource {
    DepthSource::GtNoisy { amplitude: 0.1, global_scale: 1.5, seed: 0 }
}

/// Monodepth2's two ranges, as `run_oracle` picks them.
fn range(seq: &dyn Sequence) -> DepthRange {
    let far = seq.gt_depth(0).unwrap().unwrap().data.iter().copied().filter(|d| d.is_finite()).fold(0.0f32, f32::max);
    DepthRange { min_depth: 0.1, max_depth: if far > 20.0 { 100.0 } else { 10.0 } }
}

/// Median and 90th-percentile EPE of keyframe 0's corners tracked into
/// frames 1..=gaps, and the fraction of the corners tracked, per gap.
fn epe_per_gap(seq: &dyn Sequence, gaps: usize) -> Vec<(f32, f32, f32)> {
    let (w, h) = seq.native_size();
    let cfg = KltConfig::new(w, h);
    let mut mem = vec![0.0f32; KltTracker::memory_len(&cfg).unwrap()];
    let mut klt = KltTracker::new(&cfg, &mut mem).unwrap();
    let corners = klt.set_keyframe(&gray(seq, 0)).unwrap();
    assert!(corners > 200, "{}: only {corners} corners", seq.name());
    let k = seq.intrinsics();
    let d0 = seq.gt_depth(0).unwrap().unwrap();
    let p0 = seq.gt_pose(0).unwrap().unwrap();
    let mut out = Vec::new();
    for t in 1..=gaps {
        let stats = klt.track(&gray(seq, t)).unwrap();
        let pt = seq.gt_pose(t).unwrap().unwrap();
        let flow = rigid_flow(&d0, &k, &pt.inverse().compose(&p0)).unwrap();
        let mut e: Vec<f32> = klt
            .matches()
            .iter()
            .filter_map(|c| {
                let i = 2 * (c.p0[1] as usize * w + c.p0[0] as usize);
                let (u, v) = (flow[i], flow[i + 1]);
                (u.is_finite() && v.is_finite()).then(|| ((c.p1[0] - c.p0[0] - u).powi(2) + (c.p1[1] - c.p0[1] - v).powi(2)).sqrt())
            })
            .collect();
        assert!(e.len() > 100, "{}: gap {t}: {} matches with ground truth", seq.name(), e.len());
        e.sort_by(|a, b| a.total_cmp(b));
        let (median, p90) = (e[e.len() / 2], e[e.len() * 9 / 10]);
        let frac = stats.tracked as f32 / corners as f32;
        println!(
            "{}: gap {t}: {} of {corners} corners tracked ({:.0}%), EPE median {median:.3} px, p90 {p90:.3} px, FB median {:.3} px; lost: left {} ill {} fb {}",
            seq.name(),
            stats.tracked,
            100.0 * frac,
            stats.median_fb.unwrap_or(f32::NAN),
            stats.lost_left_image,
            stats.lost_ill_conditioned,
            stats.lost_fb
        );
        out.push((median, p90, frac));
    }
    out
}

#[test]
fn keyframe_corners_follow_the_ground_truth_flow() {
    for (name, min_tracked) in [("street-heldout-901", 0.4), ("indoor-tum", 0.3)] {
        let seq = open(name);
        let r = epe_per_gap(seq.as_ref(), 8);
        for (gap, (median, _, frac)) in r.iter().enumerate().take(5) {
            assert!(*median < 0.5, "{name}: gap {}: median EPE {median} px", gap + 1);
            assert!(*frac > min_tracked, "{name}: gap {}: {:.0}% tracked", gap + 1, 100.0 * frac);
        }
    }
}

#[test]
fn track_matches_drives_the_odometry_over_the_heldout_street_sequence() {
    let seq = open("street-heldout-901");
    let n = seq.len();
    let (w, h) = seq.native_size();
    let k = seq.intrinsics();
    let cfg = OdometryConfig::new(w, h, Pinhole::new(k.fx, k.fy, k.cx, k.cy).unwrap());
    let kcfg = KltConfig::new(w, h);
    let mut memory = vec![0.0f32; Odometry::memory_len(&cfg).unwrap()];
    let mut odo = Box::new(Odometry::new(&cfg, &mut memory).unwrap());
    let mut kmem = vec![0.0f32; KltTracker::memory_len(&kcfg).unwrap()];
    let mut klt = Box::new(KltTracker::new(&kcfg, &mut kmem).unwrap());
    let range = range(seq.as_ref());
    let prior = |i: usize| depth_prior(&seq.gt_depth(i).unwrap().unwrap(), noisy(), range, i).unwrap();
    let (d0, s0) = prior(0);
    odo.start(DepthPrior { depth: &d0, sigma: &s0 }, Se3::IDENTITY).unwrap();
    klt.set_keyframe(&gray(seq.as_ref(), 0)).unwrap();
    let mut poses = vec![from_core(&Se3::IDENTITY)];
    let mut tracks = Vec::new();
    for t in 1..n {
        let g = gray(seq.as_ref(), t);
        let stats = klt.track(&g).unwrap();
        let (d, s) = prior(t);
        let track = odo.track_matches(klt.matches(), Some(DepthPrior { depth: &d, sigma: &s })).unwrap();
        println!(
            "frame {t}: {} matches (FB median {:.3}), {} selected, solver {}, inliers {}, mean flow {:.1} px{}",
            stats.tracked,
            stats.median_fb.unwrap_or(f32::NAN),
            track.correspondences,
            track.solver.name(),
            track.inliers,
            track.mean_flow_px,
            if track.keyframe { ", keyframe" } else { "" }
        );
        if track.keyframe {
            klt.set_keyframe(&g).unwrap();
        }
        poses.push(from_core(&track.pose));
        tracks.push(track);
    }
    let measured = tracks.iter().filter(|t| matches!(t.solver, Solver::Essential | Solver::Pnp)).count();
    let keyframes = tracks.iter().filter(|t| t.keyframe).count();
    let stamps: Vec<f64> = (0..n).map(|i| seq.timestamp(i).unwrap()).collect();
    let gt = Trajectory { stamps: Some(stamps.clone()), poses: seq.gt_trajectory().unwrap() };
    let est = Trajectory { stamps: Some(stamps), poses };
    let r = evaluate(&gt, &est, &EvalOptions::default()).unwrap();
    let oracle_opts = RunOptions { frames: None, depth: noisy(), range: None, seed: 0, force_pnp: false, fb_threshold: 0.1, strict: true, front_end: ovo::cli::run::FrontEnd::Oracle, filter_patch_radius: 1 };
    let oracle = evaluate_run(seq.as_ref(), &run_oracle(seq.as_ref(), &oracle_opts).unwrap()).unwrap();
    println!(
        "KLT + track_matches: {measured} of {} frames by essential/PnP, {keyframes} keyframes, ATE {:.4} m (scale {:.3}); ORACLE dense flow ATE {:.4} m",
        n - 1,
        r.ate.rmse,
        r.scale,
        oracle.ate.rmse
    );
    // Measured: 20 of 29 frames by PnP/essential (the rest fall back when
    // fewer than 200 matches survive, which re-keys), ATE 0.38 m against
    // the ORACLE's 0.036 m. The goal (>= 90% measured, ATE near the
    // ORACLE's) is NOT met yet: the tracker finds ~450 corners on these
    // smooth renders and loses half of them within 5 frames. These bounds
    // hold the measured state so it can only get better.
    assert!(measured * 3 >= 2 * (n - 1), "only {measured} of {} frames measured", n - 1);
    assert!(keyframes >= 1, "the sequence never re-keyed");
    assert!(r.ate.rmse < 0.6, "KLT ATE {} (ORACLE {})", r.ate.rmse, oracle.ate.rmse);
}

/// Time per frame at the networks' 128x416 with the full 2000 corners
/// (printed, not asserted: the machine is shared).
#[test]
fn timing_at_128x416() {
    let seq = open("street-heldout-901");
    let (w, h) = seq.native_size();
    assert_eq!((w, h), (416, 128));
    let cfg = KltConfig::new(w, h);
    let mut mem = vec![0.0f32; KltTracker::memory_len(&cfg).unwrap()];
    let mut klt = KltTracker::new(&cfg, &mut mem).unwrap();
    let frames: Vec<Vec<f32>> = (0..8).map(|i| gray(seq.as_ref(), i)).collect();
    let start = Instant::now();
    let corners = klt.set_keyframe(&frames[0]).unwrap();
    let key_ms = start.elapsed().as_secs_f64() * 1e3;
    let start = Instant::now();
    let mut tracked = 0;
    for f in &frames[1..] {
        tracked += klt.track(f).unwrap().tracked;
    }
    let track_ms = start.elapsed().as_secs_f64() * 1e3 / (frames.len() - 1) as f64;
    println!("128x416: set_keyframe {key_ms:.2} ms ({corners} corners), track {track_ms:.2} ms per frame ({} matches on average)", tracked / (frames.len() - 1));
    assert!(corners > 300 && tracked > 0);
}
