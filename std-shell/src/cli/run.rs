//! `ovo run`: the odometry over a sequence, with ORACLE inputs for now
//! (flow and depth derived from the sequence's ground truth, see
//! `vo_inputs`), the trajectory written in KITTI or TUM format and, with
//! `--eval`, the metrics of `ovo eval` against ground truth.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use clap::{Parser, ValueEnum};
use ovo_core::geometry::camera::Pinhole;
use ovo_core::vo::{DepthPrior, FrameInputs, Odometry, OdometryConfig, Solver, Track};
use serde_json::json;

use crate::datasets::{self, DepthMap, Sequence};
use crate::eval::report::{evaluate, EvalOptions, EvalReport};
use crate::eval::se3::Pose;
use crate::eval::trajectory::{write_kitti, write_tum, Trajectory};
use crate::plot::plot_top_view;
use crate::vo_inputs::{depth_prior, from_core, rigid_flow, DepthRange, DepthSource};

#[derive(Clone, Copy, Debug, ValueEnum, PartialEq, Eq)]
pub enum FlowArg {
    /// ORACLE: rigid flow from ground-truth depth and poses (static scenes)
    Gt,
}

#[derive(Clone, Copy, Debug, ValueEnum, PartialEq, Eq)]
pub enum DepthArg {
    /// ORACLE: ground-truth depth
    Gt,
    /// ORACLE: ground truth x global scale x smooth seeded random field
    GtNoisy,
}

#[derive(Clone, Copy, Debug, ValueEnum, PartialEq, Eq)]
pub enum FormatArg {
    Kitti,
    Tum,
}

/// Runs the geometric odometry (correspondences, essential/PnP, scale,
/// depth filter, keyframes) over a sequence.
///
/// ORACLE MODE: the only flow and depth sources so far come from the
/// sequence's ground truth (ovo-synth output or any sequence with depth and
/// poses). They test the back end, not the method: the networks (FlowNet,
/// DepthNet) are not used yet. Flow `gt` is the rigid flow from
/// ground-truth depth and poses; depth `gt-noisy` multiplies ground truth by
/// a global scale and a smooth random field.
#[derive(Parser, Debug)]
#[command(name = "run", bin_name = "ovo run")]
struct RunArgs {
    /// Sequence folder (KITTI, TUM, 7-Scenes or ovo-synth layout)
    #[arg(long)]
    sequence: PathBuf,
    /// Flow source (gt = ORACLE rigid flow from ground truth)
    #[arg(long, value_enum, default_value = "gt")]
    flow: FlowArg,
    /// Depth-prior source (ORACLE: gt or gt-noisy)
    #[arg(long, value_enum, default_value = "gt-noisy")]
    depth: DepthArg,
    /// Relative amplitude of the gt-noisy field
    #[arg(long, default_value_t = 0.1)]
    noise: f32,
    /// Global scale of the gt-noisy depth (a network's unknown scale)
    #[arg(long, default_value_t = 1.5)]
    depth_scale: f32,
    /// Seed of the gt-noisy field and of the RANSACs
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Process only the first N frames
    #[arg(long)]
    frames: Option<usize>,
    /// Write the estimated trajectory (T_w_c) here
    #[arg(long)]
    out: Option<PathBuf>,
    /// Format of --out
    #[arg(long, value_enum, default_value = "kitti")]
    format: FormatArg,
    /// Evaluate against ground truth (ATE sim3, RPE, KITTI t_err/r_err)
    #[arg(long)]
    eval: bool,
    /// Top-view PNG of ground truth and aligned estimate (needs --eval)
    #[arg(long)]
    plot: Option<PathBuf>,
    /// Skip the 2D-2D solver (every frame through PnP)
    #[arg(long)]
    force_pnp: bool,
    /// Print JSON instead of text
    #[arg(long)]
    json: bool,
}

/// Options of [`run_oracle`].
#[derive(Clone, Copy, Debug)]
pub struct RunOptions {
    pub frames: Option<usize>,
    pub depth: DepthSource,
    /// `None`: (0.1, 100) m when frame 0's ground truth reaches beyond 20 m
    /// (outdoor), else (0.1, 10) m, as Monodepth2's two settings.
    pub range: Option<DepthRange>,
    pub seed: u64,
    pub force_pnp: bool,
}

/// What [`run_oracle`] returns: one track per frame and timings.
pub struct RunOutput {
    pub tracks: Vec<Track>,
    pub poses: Vec<Pose>,
    pub stamps: Vec<f64>,
    /// Seconds spent in `Odometry::track` per frame (0 for the first).
    pub track_seconds: Vec<f64>,
    /// Seconds spent building the oracle inputs in total.
    pub input_seconds: f64,
    pub range: DepthRange,
}

fn gt_depth(seq: &dyn Sequence, i: usize) -> Result<DepthMap> {
    seq.gt_depth(i)?
        .with_context(|| format!("{}: frame {i} has no ground-truth depth (the oracle sources need it)", seq.name()))
}

fn gt_pose(seq: &dyn Sequence, i: usize) -> Result<Pose> {
    let p = seq
        .gt_pose(i)?
        .with_context(|| format!("{}: frame {i} has no ground-truth pose (the oracle flow needs it)", seq.name()))?;
    if !p.is_finite() {
        bail!("{}: ground-truth pose of frame {i} is not finite", seq.name());
    }
    Ok(p)
}

/// The odometry over `seq` with oracle inputs. The first frame is the
/// first keyframe at the identity; depth priors are handed over lazily
/// (`set_keyframe_prior`) when a track says `keyframe`.
pub fn run_oracle(seq: &dyn Sequence, opts: &RunOptions) -> Result<RunOutput> {
    let n = opts.frames.unwrap_or(seq.len()).min(seq.len());
    if n < 2 {
        bail!("{}: need at least 2 frames, have {n}", seq.name());
    }
    let (w, h) = seq.native_size();
    let k = seq.intrinsics();
    let camera = Pinhole::new(k.fx, k.fy, k.cx, k.cy).map_err(|e| anyhow::anyhow!("{}: {e}", seq.name()))?;
    let mut cfg = OdometryConfig::new(w, h, camera);
    cfg.seed = opts.seed;
    cfg.force_pnp = opts.force_pnp;
    let len = Odometry::memory_len(&cfg).map_err(|e| anyhow::anyhow!("{}: {e}", seq.name()))?;
    let mut memory = vec![0.0f32; len];
    let mut odo = Box::new(Odometry::new(&cfg, &mut memory).map_err(|e| anyhow::anyhow!("{e}"))?);

    let t_in = Instant::now();
    let mut depth_k = gt_depth(seq, 0)?;
    let range = opts.range.unwrap_or_else(|| {
        let far = depth_k.data.iter().copied().filter(|d| d.is_finite()).fold(0.0f32, f32::max);
        if far > 20.0 {
            DepthRange { min_depth: 0.1, max_depth: 100.0 }
        } else {
            DepthRange { min_depth: 0.1, max_depth: 10.0 }
        }
    });
    let (d0, s0) = depth_prior(&depth_k, opts.depth, range, 0)?;
    let mut input_seconds = t_in.elapsed().as_secs_f64();
    let mut pose_k = gt_pose(seq, 0)?;
    let first = odo
        .start(DepthPrior { depth: &d0, sigma: &s0 }, ovo_core::geometry::se3::Se3::IDENTITY)
        .map_err(|e| anyhow::anyhow!("{}: frame 0: {e}", seq.name()))?;
    let mut out = RunOutput {
        poses: vec![from_core(&first.pose)],
        tracks: vec![first],
        stamps: vec![seq.timestamp(0)?],
        track_seconds: vec![0.0],
        input_seconds: 0.0,
        range,
    };
    for t in 1..n {
        let t_in = Instant::now();
        let depth_t = gt_depth(seq, t)?;
        let pose_t = gt_pose(seq, t)?;
        let t_t_k = pose_t.inverse().compose(&pose_k);
        let fwd = rigid_flow(&depth_k, &k, &t_t_k)?;
        let bwd = rigid_flow(&depth_t, &k, &t_t_k.inverse())?;
        input_seconds += t_in.elapsed().as_secs_f64();
        let t_track = Instant::now();
        let track = odo
            .track(&FrameInputs { flow_fwd: &fwd, flow_bwd: &bwd, depth_prior: None })
            .map_err(|e| anyhow::anyhow!("{}: frame {t}: {e}", seq.name()))?;
        out.track_seconds.push(t_track.elapsed().as_secs_f64());
        if track.keyframe {
            let t_in = Instant::now();
            let (d, s) = depth_prior(&depth_t, opts.depth, range, t)?;
            input_seconds += t_in.elapsed().as_secs_f64();
            odo.set_keyframe_prior(DepthPrior { depth: &d, sigma: &s })
                .map_err(|e| anyhow::anyhow!("{}: frame {t}: {e}", seq.name()))?;
            depth_k = depth_t;
            pose_k = pose_t;
        }
        let pose = from_core(&track.pose);
        if !pose.is_finite() {
            bail!("{}: frame {t}: the odometry returned a non-finite pose (a bug)", seq.name());
        }
        out.poses.push(pose);
        out.tracks.push(track);
        out.stamps.push(seq.timestamp(t)?);
    }
    out.input_seconds = input_seconds;
    Ok(out)
}

/// The estimate and the ground truth of the run as timestamped trajectories.
pub fn trajectories(seq: &dyn Sequence, out: &RunOutput) -> Result<(Trajectory, Trajectory)> {
    let gt = (0..out.poses.len()).map(|i| gt_pose(seq, i)).collect::<Result<Vec<_>>>()?;
    let est = Trajectory { stamps: Some(out.stamps.clone()), poses: out.poses.clone() };
    let gt = Trajectory { stamps: Some(out.stamps.clone()), poses: gt };
    Ok((gt, est))
}

/// ATE, RPE and KITTI metrics of the run (sim3 alignment), as `ovo eval`.
pub fn evaluate_run(seq: &dyn Sequence, out: &RunOutput) -> Result<EvalReport> {
    let (gt, est) = trajectories(seq, out)?;
    evaluate(&gt, &est, &EvalOptions::default())
}

fn solver_counts(tracks: &[Track]) -> Vec<(&'static str, usize)> {
    [Solver::Initial, Solver::Essential, Solver::Pnp, Solver::RotationOnly, Solver::Fallback]
        .iter()
        .map(|s| (s.name(), tracks.iter().filter(|t| t.solver == *s).count()))
        .collect()
}

fn write_out(path: &Path, format: FormatArg, est: &Trajectory) -> Result<()> {
    match format {
        FormatArg::Kitti => write_kitti(path, &Trajectory { stamps: None, poses: est.poses.clone() }),
        FormatArg::Tum => write_tum(path, est),
    }
}

pub fn run(args: &[String]) -> Result<()> {
    let a = match RunArgs::try_parse_from(args) {
        Ok(a) => a,
        Err(e) if matches!(e.kind(), clap::error::ErrorKind::DisplayHelp | clap::error::ErrorKind::DisplayVersion) => {
            e.print()?;
            return Ok(());
        }
        Err(e) => bail!("{}", e.render().to_string().trim_start_matches("error: ").trim_end()),
    };
    if a.plot.is_some() && !a.eval {
        bail!("--plot needs --eval (it draws the aligned estimate)");
    }
    let seq = datasets::open(&a.sequence)?;
    let depth = match a.depth {
        DepthArg::Gt => DepthSource::Gt,
        DepthArg::GtNoisy => DepthSource::GtNoisy { amplitude: a.noise, global_scale: a.depth_scale, seed: a.seed },
    };
    let opts = RunOptions { frames: a.frames, depth, range: None, seed: a.seed, force_pnp: a.force_pnp };
    let out = run_oracle(seq.as_ref(), &opts)?;
    let (gt, est) = trajectories(seq.as_ref(), &out)?;
    if let Some(p) = &a.out {
        write_out(p, a.format, &est)?;
    }
    let report = if a.eval { Some(evaluate(&gt, &est, &EvalOptions::default())?) } else { None };
    if let (Some(p), Some(r)) = (&a.plot, &report) {
        let plane = if a.format == FormatArg::Kitti { Some((0, 2)) } else { None };
        plot_top_view(p, &r.gt_poses, &r.est_aligned, 800, plane)?;
    }
    let tracked: Vec<f64> = out.track_seconds.iter().skip(1).copied().collect();
    let mean_ms = 1e3 * tracked.iter().sum::<f64>() / tracked.len().max(1) as f64;
    let max_ms = 1e3 * tracked.iter().copied().fold(0.0, f64::max);
    let keyframes = out.tracks.iter().filter(|t| t.keyframe).count();
    let rotation_only = out.tracks.iter().filter(|t| t.rotation_only).count();
    let flow_name = "gt (ORACLE: rigid flow from ground-truth depth and poses)";
    let depth_name = match a.depth {
        DepthArg::Gt => "gt (ORACLE: ground-truth depth)".to_string(),
        DepthArg::GtNoisy => format!("gt-noisy (ORACLE: ground truth x {} x (1 + {} field), seed {})", a.depth_scale, a.noise, a.seed),
    };
    if a.json {
        let frames: Vec<_> = out
            .tracks
            .iter()
            .zip(&out.track_seconds)
            .map(|(t, s)| {
                json!({
                    "frame": t.frame, "keyframe": t.keyframe, "reference_keyframe": t.reference_keyframe,
                    "solver": t.solver.name(), "rotation_only": t.rotation_only,
                    "two_view_failure": t.two_view_failure.map(|f| format!("{f:?}")),
                    "pnp_failure": t.pnp_failure.map(|f| format!("{f:?}")),
                    "correspondences": t.correspondences, "inliers": t.inliers,
                    "mean_flow_px": t.mean_flow_px, "scale": t.scale, "scale_inliers": t.scale_inliers,
                    "filter_updated": t.filter.updated, "filter": format!("{:?}", t.filter), "track_ms": 1e3 * s,
                })
            })
            .collect();
        let v = json!({
            "oracle": true, "sequence": seq.name(), "flow": flow_name, "depth": depth_name,
            "frames": out.tracks.len(), "keyframes": keyframes, "rotation_only_frames": rotation_only,
            "solvers": solver_counts(&out.tracks).into_iter().map(|(k, v)| (k.to_string(), json!(v))).collect::<serde_json::Map<_, _>>(),
            "track_ms_mean": mean_ms, "track_ms_max": max_ms, "input_seconds": out.input_seconds,
            "eval": report.as_ref().map(serde_json::to_value).transpose()?,
            "per_frame": frames,
        });
        println!("{}", serde_json::to_string_pretty(&v)?);
        return Ok(());
    }
    println!("ORACLE MODE: inputs from ground truth, networks not used (tests the geometric back end)");
    println!("sequence   {} ({} frames, {}x{})", seq.name(), out.tracks.len(), seq.native_size().0, seq.native_size().1);
    println!("flow       {flow_name}");
    println!("depth      {depth_name}, range ({}, {}) m", out.range.min_depth, out.range.max_depth);
    let counts: Vec<String> = solver_counts(&out.tracks).iter().map(|(k, v)| format!("{k} {v}")).collect();
    println!("solvers    {}", counts.join(", "));
    println!("keyframes  {keyframes}; rotation-only flagged on {rotation_only} frames");
    println!("timing     track {mean_ms:.2} ms/frame mean, {max_ms:.2} max; oracle inputs {:.2} s total", out.input_seconds);
    if let Some(p) = &a.out {
        println!("trajectory {}", p.display());
    }
    if let Some(r) = &report {
        println!("ATE        rmse {:.6} m (sim3, scale {:.4}), mean {:.6}, max {:.6}", r.ate.rmse, r.scale, r.ate.mean, r.ate.max);
        println!("RPE/frame  trans rmse {:.6} m, rot rmse {:.6} deg", r.rpe_frame.trans.rmse, r.rpe_frame.rot_deg.rmse);
        if let Some(s) = &r.rpe_second {
            println!("RPE/s      trans rmse {:.6} m/s, rot rmse {:.6} deg/s", s.trans.rmse, s.rot_deg.rmse);
        }
        match (&r.kitti, &r.kitti_note) {
            (Some(k), _) => println!(
                "KITTI      t_err {:.4} %  r_err {:.4} deg/100m  ({} segments{}, path {:.1} m)",
                k.t_err_percent, k.r_err_deg_per_100m, k.segments, if k.shortened { ", shortened" } else { "" }, k.path_length_m
            ),
            (None, Some(n)) => println!("KITTI      not computed: {n}"),
            _ => {}
        }
    }
    Ok(())
}

