//! The `odometry` target: `ovo_core::vo::Odometry` driven by a sequence of
//! calls read from the fuzz input (`start`, `track`, `skip`,
//! `set_keyframe_prior`, `start_at`), on the bundled street sequence's
//! exact inputs (ground-truth rigid flow both ways between any two of its
//! first frames, ground-truth depth priors), each buffer possibly corrupted:
//! NaN, inf, huge, subnormal or random-bit values over a region, the whole
//! buffer or a stride, scaled, shifted, zeroed, noisy, of the wrong length;
//! priors likewise, poses arbitrary.
//!
//! Invariant checked: every `Ok(Track)` has a finite pose (errors are
//! values and allowed). A zero byte always means "clean", so an exhausted
//! input is a plain run and every seed is a valid scenario.

use std::collections::HashMap;

use anyhow::{Context, Result};
use ovo::datasets;
use ovo::eval::se3::Pose;
use ovo::vo_inputs::{self, DepthRange, DepthSource};
use ovo_core::geometry::camera::Pinhole;
use ovo_core::geometry::se3::Se3;
use ovo_core::rng::Pcg32;
use ovo_core::vo::{DepthPrior, FrameInputs, KeyframeStart, Odometry, OdometryConfig, Track, VoError};

use super::mutate::Bytes;
use super::{Harness, Kind, Target};

/// Frames of the bundled sequence the scenarios use.
const FRAMES: usize = 8;

const SPECIAL: [f32; 16] = [
    f32::NAN,
    f32::INFINITY,
    f32::NEG_INFINITY,
    0.0,
    -0.0,
    1e30,
    -1e30,
    f32::MAX,
    f32::MIN,
    1e-45,
    f32::MIN_POSITIVE,
    1e5,
    -1e5,
    0.5,
    300.0,
    -300.0,
];

fn special(u: &mut Bytes) -> f32 {
    SPECIAL[u.below(SPECIAL.len())]
}

fn region(u: &mut Bytes, len: usize) -> (usize, usize) {
    if len == 0 {
        return (0, 0);
    }
    let a = u.below(len);
    let n = 1 + u.below(len - a);
    (a, a + n)
}

/// Corrupts a flow buffer as the mode byte says (0..=5 of 16: unchanged).
fn corrupt_flow(u: &mut Bytes, f: &mut [f32]) {
    let mode = u.u8() % 16;
    let len = f.len();
    match mode {
        6 => {
            let (a, b) = region(u, len);
            let v = special(u);
            f[a..b].fill(v);
        }
        7 => f.fill(special(u)),
        8 => {
            let s = [0.0f32, -1.0, 1e6, 1e-6, 1e30, -3.7, 2.0, f32::INFINITY][u.below(8)];
            f.iter_mut().for_each(|x| *x *= s);
        }
        9 => {
            let (a, b) = region(u, len);
            let d = [1.0f32, -40.0, 1e4, 0.05, 1e20][u.below(5)];
            f[a..b].iter_mut().for_each(|x| *x += d);
        }
        10 => {
            for _ in 0..1 + u.below(64) {
                let i = u.below(len);
                f[i] = f32::from_bits(u.u32());
            }
        }
        11 => {
            let stride = 1 + u.below(16);
            let v = special(u);
            f.iter_mut().step_by(stride).for_each(|x| *x = v);
        }
        12 => {
            let shift = u.below(len);
            f.rotate_left(shift);
        }
        13 => f.fill(0.0),
        14 => {
            let amp = [0.01f32, 0.5, 5.0, 100.0][u.below(4)];
            let mut rng = Pcg32::new(u64::from(u.u32()), 7);
            f.iter_mut().for_each(|x| *x += amp * rng.normal());
        }
        15 => {
            let c = u.below(2);
            let v = special(u);
            f.iter_mut().skip(c).step_by(2).for_each(|x| *x = v);
        }
        _ => {}
    }
}

/// Corrupts a depth prior (0..=3 of 8: unchanged).
fn corrupt_prior(u: &mut Bytes, depth: &mut Vec<f32>, sigma: &mut Vec<f32>) {
    let mode = u.u8() % 8;
    match mode {
        4 => {
            let (a, b) = region(u, depth.len());
            let v = special(u);
            depth[a..b].fill(v);
        }
        5 => {
            let (a, b) = region(u, sigma.len());
            let v = special(u);
            sigma[a..b].fill(v);
        }
        6 => {
            let cut = 1 + u.below(4);
            if u.below(2) == 0 {
                depth.truncate(depth.len().saturating_sub(cut));
            } else {
                sigma.extend(std::iter::repeat_n(1.0, cut));
            }
        }
        7 => {
            let (d, s) = (special(u), special(u));
            depth.fill(d);
            sigma.fill(s);
        }
        _ => {}
    }
}

/// A pose: the clean one, or (1 in 8) values from the input.
fn pose(u: &mut Bytes, clean: Se3) -> Se3 {
    if u.u8() % 8 != 7 {
        return clean;
    }
    let mut p = clean;
    for v in p.r.iter_mut().flatten().chain(p.t.iter_mut()) {
        if u.below(3) == 0 {
            *v = f64::from(special(u));
        }
    }
    p
}

fn check(what: &str, r: &Result<Track, VoError>, log: &mut String) -> Result<(), String> {
    match r {
        Ok(t) => {
            let finite = t.pose.t.iter().chain(t.pose.r.iter().flatten()).all(|v| v.is_finite());
            if !finite {
                return Err(format!("{what} returned a non-finite pose {:?} (solver {})", t.pose, t.solver.name()));
            }
            log.push_str(&format!("{what}:{}{} ", t.solver.name(), if t.keyframe { "*" } else { "" }));
        }
        Err(e) => log.push_str(&format!("{what}:{e:?} ")),
    }
    Ok(())
}

struct Scenes {
    cfg: OdometryConfig,
    depth: Vec<datasets::DepthMap>,
    poses: Vec<Pose>,
    k: datasets::Intrinsics,
    priors: Vec<(Vec<f32>, Vec<f32>)>,
    flows: HashMap<(usize, usize), Vec<f32>>,
}

impl Scenes {
    /// F(a, b), exact, from a's ground-truth depth and the poses.
    fn flow(&mut self, a: usize, b: usize) -> Result<Vec<f32>, String> {
        if let Some(f) = self.flows.get(&(a, b)) {
            return Ok(f.clone());
        }
        let t_b_a = self.poses[b].inverse().compose(&self.poses[a]);
        let f = vo_inputs::rigid_flow(&self.depth[a], &self.k, &t_b_a).map_err(|e| format!("{e:#}"))?;
        self.flows.insert((a, b), f.clone());
        Ok(f)
    }
}

fn setup(_: &std::path::Path) -> Result<Harness> {
    let seq = datasets::open(&crate::fixtures().join("sequences/street-kitti"))?;
    let (w, h) = seq.native_size();
    let k = seq.intrinsics();
    let camera = Pinhole::new(k.fx, k.fy, k.cx, k.cy).map_err(|e| anyhow::anyhow!("{e:?}"))?;
    let mut cfg = OdometryConfig::new(w, h, camera);
    // Fewer RANSAC rounds than METHOD.md's (same code paths, ~5x faster).
    cfg.essential_runs = 2;
    cfg.essential_max_iterations = 200;
    let range = DepthRange { min_depth: 0.1, max_depth: 100.0 };
    let mut depth = Vec::new();
    let mut priors = Vec::new();
    for i in 0..FRAMES {
        let d = seq.gt_depth(i)?.context("street fixture without depth")?;
        priors.push(vo_inputs::depth_prior(&d, DepthSource::Gt, range, i)?);
        depth.push(d);
    }
    let poses = seq.gt_trajectory()?;
    let mut scenes = Scenes { cfg, depth, poses, k, priors, flows: HashMap::new() };
    let mut memory = vec![0.0f32; Odometry::memory_len(&cfg).map_err(|e| anyhow::anyhow!("{e}"))?];
    // A plain run (all zeros), a long clean one, and a few corruptions.
    let seeds = vec![
        vec![],
        vec![0, 0, 9, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0],
        vec![0, 0, 4, 0x20, 7, 0, 0, 0, 6, 0, 0, 10, 0, 16],
        vec![0, 0, 5, 0, 0, 0, 1, 0, 12, 0, 0, 0, 0, 0, 0, 13, 0],
        vec![0, 0, 3, 14, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0],
    ];
    Ok(Harness {
        kind: Kind::Binary,
        seeds,
        max_len: 512,
        exec: Box::new(move |input| {
            let s = &mut scenes;
            let cfg = s.cfg;
            let mut u = Bytes::new(input);
            let mut odo = Box::new(Odometry::new(&cfg, &mut memory).map_err(|e| format!("Odometry::new: {e}"))?);
            let mut log = String::new();
            let (mut d0, mut s0) = s.priors[0].clone();
            corrupt_prior(&mut u, &mut d0, &mut s0);
            let start_pose = pose(&mut u, Se3::IDENTITY);
            let r = odo.start(DepthPrior { depth: &d0, sigma: &s0 }, start_pose);
            check("start", &r, &mut log)?;
            let (mut key, mut at) = (0usize, 0usize);
            let steps = 1 + u.below(12);
            for _ in 0..steps {
                let op = u.u8();
                let frame = (at + 1 + (op as usize >> 4) % 3).min(FRAMES - 1);
                match op % 16 {
                    0..=9 | 15 => {
                        let mut fwd = if key == frame { vec![0.0; 2 * cfg.width * cfg.height] } else { s.flow(key, frame)? };
                        let mut bwd = if key == frame { fwd.clone() } else { s.flow(frame, key)? };
                        if op % 16 == 15 {
                            std::mem::swap(&mut fwd, &mut bwd);
                        }
                        corrupt_flow(&mut u, &mut fwd);
                        corrupt_flow(&mut u, &mut bwd);
                        let (mut dp, mut sp) = s.priors[frame].clone();
                        let with_prior = u.u8() % 4;
                        if with_prior == 2 {
                            corrupt_prior(&mut u, &mut dp, &mut sp);
                        }
                        let prior = (with_prior != 1).then_some(DepthPrior { depth: &dp, sigma: &sp });
                        let r = odo.track(&FrameInputs { flow_fwd: &fwd, flow_bwd: &bwd, depth_prior: prior });
                        check("track", &r, &mut log)?;
                        if let Ok(t) = &r {
                            at = frame;
                            if t.keyframe {
                                key = frame;
                            }
                        }
                    }
                    10 | 11 => {
                        let r = odo.skip();
                        check("skip", &r, &mut log)?;
                    }
                    12 => {
                        let (mut dp, mut sp) = s.priors[at].clone();
                        corrupt_prior(&mut u, &mut dp, &mut sp);
                        let r = odo.set_keyframe_prior(DepthPrior { depth: &dp, sigma: &sp });
                        log.push_str(&format!("prior:{:?} ", r.err()));
                        if r.is_ok() {
                            key = at;
                        }
                    }
                    13 => {
                        let n = 2 * cfg.width * cfg.height;
                        let len = [0, 1, n - 1, n + 1, n / 2, 2 * n][u.below(6)];
                        let bad = vec![0.5f32; len];
                        let good = vec![0.5f32; n];
                        let (fwd, bwd) = if u.below(2) == 0 { (&bad, &good) } else { (&good, &bad) };
                        let r = odo.track(&FrameInputs { flow_fwd: fwd, flow_bwd: bwd, depth_prior: None });
                        check("track-len", &r, &mut log)?;
                    }
                    _ => {
                        let (mut dp, mut sp) = s.priors[frame].clone();
                        corrupt_prior(&mut u, &mut dp, &mut sp);
                        let p = vo_inputs::to_core(&s.poses[frame]);
                        let at_frame = u64::from(u.u32()) << (u.below(4) * 16);
                        let start = KeyframeStart { frame: at_frame, pose: pose(&mut u, p), previous_pose: Some(pose(&mut u, p)) };
                        let r = odo.start_at(DepthPrior { depth: &dp, sigma: &sp }, &start);
                        check("start_at", &r, &mut log)?;
                        if r.is_ok() {
                            key = frame;
                            at = frame;
                        }
                    }
                }
            }
            Ok(log)
        }),
    })
}

pub fn target() -> Target {
    Target {
        name: "odometry",
        about: "ovo_core::vo::Odometry start/track/skip/set_keyframe_prior/start_at with corrupted flow, priors and poses (every Ok track finite)",
        setup,
    }
}
