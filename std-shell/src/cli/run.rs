//! `ovo run`: the odometry over a sequence, with network inputs and online
//! adaptation (`--flow net --depth net`, [`run_net`]) or ORACLE inputs
//! (flow and depth derived from the sequence's ground truth, see
//! `vo_inputs`, [`run_oracle`]), the trajectory written in KITTI or TUM
//! format and, with `--eval`, the metrics of `ovo eval` against ground truth.

// `!(x > y)` is deliberate: it also rejects NaN, which `x <= y` would let through.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use clap::{Parser, ValueEnum};
use ovo_core::geometry::camera::Pinhole;
use ovo_core::vo::{DepthPrior, FrameInputs, KeyframeStart, Odometry, OdometryConfig, Solver, Track};
use serde_json::json;

use super::progress::Progress;
use super::run_log::{FrameRow, FrameStatus, RunLog, TrajectoryFormat};
use crate::datasets::{self, DepthMap, Sequence};
use crate::eval::report::{evaluate, EvalOptions, EvalReport};
use crate::eval::se3::Pose;
use crate::eval::trajectory::Trajectory;
use crate::plot::plot_top_view;
use crate::pool::ThreadSchedule;
use crate::vo_inputs::{depth_prior, from_core, rigid_flow, DepthRange, DepthSource};

#[derive(Clone, Copy, Debug, ValueEnum, PartialEq, Eq)]
pub enum FlowArg {
    /// ORACLE: rigid flow from ground-truth depth and poses (static scenes)
    Gt,
    /// FlowNet (RAFT-small + Gamma), F(k,t) warm started and F(t,k)
    Net,
    /// The classical sparse tracker (pyramidal Lucas-Kanade with a
    /// forward-backward check, `ovo_core::sparse`)
    Klt,
    /// Per frame: FlowNet where its correspondences pass the
    /// forward-backward check, else the sparse tracker (how learning starts
    /// where the networks are weak)
    Auto,
}

/// Which front end gave a frame's correspondences.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FrontEnd {
    /// Rigid flow from ground truth (ORACLE).
    Oracle,
    Net,
    Klt,
    /// Per frame: `Net` if its correspondences pass, else `Klt`.
    Auto,
}

impl FrontEnd {
    pub fn name(self) -> &'static str {
        match self {
            FrontEnd::Oracle => "oracle",
            FrontEnd::Net => "net",
            FrontEnd::Klt => "klt",
            FrontEnd::Auto => "auto",
        }
    }
}

#[derive(Clone, Copy, Debug, ValueEnum, PartialEq, Eq)]
pub enum DepthArg {
    /// ORACLE: ground-truth depth
    Gt,
    /// ORACLE: ground truth x global scale x smooth seeded random field
    GtNoisy,
    /// DepthNet (Monodepth2 + Sigma) on each new keyframe
    Net,
}

/// Where a frame's metric scale comes from in network mode.
#[derive(Clone, Copy, Debug, ValueEnum, PartialEq, Eq)]
pub enum ScaleArg {
    /// The last measured frame's triangulations, carried from keyframe to
    /// keyframe; DepthNet's depth sets the first keyframe's scale and is the
    /// reference only where the chain breaks (median of the depth ratios)
    Chain,
    /// Every frame against its keyframe's DepthNet depth (RANSAC mode of the
    /// depth ratios, DF-VO's rule)
    Keyframe,
}

impl ScaleArg {
    /// The odometry's settings for this rule.
    pub fn apply(self, cfg: &mut OdometryConfig) {
        let chain = self == ScaleArg::Chain;
        cfg.chain_scale = chain;
        cfg.chain_across_keyframes = chain;
        cfg.scale_median = chain;
    }

    pub fn name(self) -> &'static str {
        match self {
            ScaleArg::Chain => "chain",
            ScaleArg::Keyframe => "keyframe",
        }
    }
}

#[derive(Clone, Copy, Debug, ValueEnum, PartialEq, Eq)]
pub enum OnOff {
    On,
    Off,
}

#[derive(Clone, Copy, Debug, ValueEnum, PartialEq, Eq)]
pub enum SceneArg {
    /// Outdoor if frame 0's ground-truth depth reaches beyond 20 m, else indoor; outdoor without ground truth
    Auto,
    /// disp_to_depth range 0.1 .. 100 m
    Outdoor,
    /// disp_to_depth range 0.1 .. 10 m
    Indoor,
}

#[derive(Clone, Copy, Debug, ValueEnum, PartialEq, Eq)]
pub enum FormatArg {
    Kitti,
    Tum,
}

/// Runs the odometry (correspondences, essential/PnP, scale, depth filter,
/// keyframes) over a sequence.
///
/// DEFAULT (`--flow auto --depth net`): the shipped FlowNet and DepthNet
/// (`--flow-weights`/`--depth-weights` to use others, `--untrained` for
/// seeded ones) produce the inputs and, with `--adapt on` (the default),
/// learn online after every tracked frame. Per frame the correspondences
/// come from FlowNet where enough of them pass its forward-backward check,
/// else from the sparse tracker (pyramidal Lucas-Kanade); the per-frame
/// report says which served each frame and which solver measured it.
/// `--flow net` uses FlowNet alone, `--flow klt` the tracker alone.
///
/// ORACLE FLOW, NETWORK DEPTH (`--flow gt --depth net`): the odometry
/// tracks on ground-truth rigid flow while both networks run and adapt on
/// its poses (FlowNet's error against the oracle flow is reported); this
/// exercises the online-learning loop on exact correspondences.
///
/// ORACLE MODE (`--flow gt --depth gt` or `gt-noisy`, only by asking):
/// flow and depth from the sequence's ground truth (ovo-synth output or any
/// sequence with depth and poses); they test the back end, not the method.
/// Flow `gt` is the rigid flow from ground-truth depth and poses; depth
/// `gt-noisy` multiplies ground truth by a global scale and a smooth random
/// field.
#[derive(Parser, Debug)]
#[command(name = "run", bin_name = "ovo run")]
struct RunArgs {
    /// Sequence folder (KITTI, TUM, 7-Scenes or ovo-synth layout)
    #[arg(long)]
    sequence: PathBuf,
    /// Correspondences: auto (FlowNet where its own pass, else the sparse
    /// tracker, per frame), net, klt, or gt = ORACLE rigid flow
    #[arg(long, value_enum, default_value = "auto")]
    flow: FlowArg,
    /// Depth-prior source: DepthNet, or ORACLE gt / gt-noisy
    #[arg(long, value_enum, default_value = "net")]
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
    /// Forward-backward consistency a correspondence must meet, in pixels
    /// of the network input (the paper's delta_1 = 0.1). The best 2000 by
    /// consistency are taken either way; the threshold decides which
    /// pixels may be taken and when tracking fails (under 200). A small
    /// FlowNet at 128x416 (1-1.5 px median error each way) leaves only
    /// about 0.5% of the pixels under 0.1 px.
    #[arg(long, default_value_t = 0.1)]
    fb_threshold: f32,
    /// Print JSON instead of text
    #[arg(long)]
    json: bool,
    /// FlowNet weights (safetensors, strict); default: the shipped
    /// flownet-street.safetensors (looked up in $OVO_WEIGHTS,
    /// ./fixtures/weights, then beside the executable's repository)
    #[arg(long)]
    flow_weights: Option<PathBuf>,
    /// DepthNet weights (safetensors, strict); default: the shipped
    /// depthnet-street.safetensors, looked up the same way
    #[arg(long)]
    depth_weights: Option<PathBuf>,
    /// Networks without a weights file given start from the seeded
    /// (UNTRAINED) init instead of the shipped weights
    #[arg(long)]
    untrained: bool,
    /// Online adaptation of both networks after each tracked frame
    #[arg(long, value_enum, default_value = "on")]
    adapt: OnOff,
    /// Adam steps per frame
    #[arg(long, default_value_t = 2)]
    adapt_steps: usize,
    /// Adam learning rate
    #[arg(long, default_value_t = 1e-4)]
    lr: f32,
    /// Network input size HxW (multiples of 32); auto: about 128x416's
    /// pixel count at the sequence's aspect ratio (KITTI 128x416, 4:3
    /// 192x256, the sizes the paper's 256x832 and 192x256 scale to)
    #[arg(long, default_value = "auto")]
    size: String,
    /// FlowNet GRU iterations
    #[arg(long, default_value_t = 8)]
    iters: usize,
    /// DepthNet channel multiplier
    #[arg(long, default_value_t = 0.5)]
    depth_width: f32,
    /// DepthNet depth range (Monodepth2 disp_to_depth)
    #[arg(long, value_enum, default_value = "auto")]
    scene: SceneArg,
    /// Ablation w/o RDS: no refined-depth supervision
    #[arg(long)]
    no_refined_depth_supervision: bool,
    /// Ablation w/o PU: Gamma fixed to 1 in the photometric loss
    #[arg(long)]
    no_photometric_uncertainty: bool,
    /// No RAFT warm start of F(k,t) from F(k,t-1)
    #[arg(long)]
    no_warm_start: bool,
    /// Warm start F(t,k) from F(k,t) negated and splatted to frame t (default: from zero flow). Measured to make the forward-backward check pass wrong flows (docs/pretrain.md)
    #[arg(long)]
    backward_warm_start: bool,
    /// Gauss-Newton iterations refining the filter depth and pose before they supervise (0 = filter and solver as they are)
    #[arg(long, default_value_t = 0)]
    gn_iters: usize,
    /// Stop at the first frame that cannot be read or computed (default:
    /// skip it with the constant-velocity pose, say why in the report and
    /// in the status column of OUT.frames.tsv, and go on)
    #[arg(long)]
    strict: bool,
    /// Continue the run whose --out is given (after a kill or a crash) from
    /// the last keyframe in OUT.frames.tsv; the frames up to it are kept
    /// as they are. Same bits as an uninterrupted run, except in net mode
    /// with adaptation on (the adapted weights are not saved: the resumed
    /// frames start again from the weights files)
    #[arg(long, requires = "out")]
    resume: bool,
    /// Network mode: write DepthNet's depth of every keyframe (and, for
    /// the first keyframe, Sigma, Gamma, the filter's MAP depth and the
    /// depth with the final weights) as .npy files into this folder
    #[arg(long)]
    keyframe_depths: Option<PathBuf>,
    /// Network mode: multiply DepthNet's Sigma by this before it becomes the
    /// depth filter's prior spread (1 = as the network says; larger lets
    /// the triangulations move the filter's depth, the adaptation targets)
    #[arg(long, default_value_t = 1.0)]
    prior_sigma_scale: f32,
    /// Half-size of the patch each triangulated point updates in the depth
    /// filter (1 = METHOD.md's 3x3; at most 8; 0 = the measured pixel only,
    /// which keeps ORACLE's exact inputs exact: docs/robustness.md)
    #[arg(long, default_value_t = 1)]
    filter_patch_radius: usize,
    /// Network mode: where each frame's metric scale comes from (docs/odometry.md,
    /// "The scale chain"). `chain` resumes (`--resume`) from the last keyframe
    /// at that keyframe's DepthNet scale, so its bits differ from the
    /// uninterrupted run's after it; `keyframe` resumes bit for bit [default: chain]
    #[arg(long, value_enum)]
    scale: Option<ScaleArg>,
    /// Network mode, `--flow auto`: FlowNet serves a frame only where its
    /// F(k,t) agrees with the sparse tracker's matches within this many
    /// pixels (median) and passes the forward-backward check
    #[arg(long, default_value_t = HANDOVER_PX)]
    handover_px: f32,
    /// Network mode: threads the networks' kernels split their work over
    /// (default: `OVO_THREADS` or the machine's cores). Never changes a bit of the result.
    #[arg(long)]
    threads: Option<usize>,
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
    /// Forward-backward consistency threshold of the correspondences (px).
    pub fb_threshold: f32,
    /// Stop at the first frame whose inputs cannot be read (instead of
    /// skipping it with the constant-velocity pose).
    pub strict: bool,
    /// `Oracle` (rigid flow from ground truth) or `Klt` (the sparse tracker
    /// on the images, native size): where correspondences come from.
    pub front_end: FrontEnd,
    /// [`ovo_core::refine::filter::FilterParams::patch_radius`]: 1 is
    /// METHOD.md's 3x3 densification. Each neighbour gets the centre's depth,
    /// which is exact only on a fronto-parallel plane, so with exact inputs
    /// the densified seeds are what is left of the error; 0 updates only the
    /// measured pixels (`docs/robustness.md`).
    pub filter_patch_radius: usize,
}

/// What [`run_oracle`] returns: one track per frame and timings.
pub struct RunOutput {
    pub tracks: Vec<Track>,
    pub poses: Vec<Pose>,
    pub stamps: Vec<f64>,
    /// Seconds spent in `Odometry::track` per frame (0 for the first).
    pub track_seconds: Vec<f64>,
    /// Per frame: why it was skipped or what else went wrong ("" if nothing).
    pub notes: Vec<String>,
    pub statuses: Vec<FrameStatus>,
    /// Per frame: the front end that gave its correspondences (`-` when none did).
    pub front_ends: Vec<String>,
    /// Seconds spent building the oracle inputs in total.
    pub input_seconds: f64,
    pub range: DepthRange,
}

impl RunOutput {
    fn push(&mut self, row: FrameRow, track: Track, seconds: f64) {
        self.poses.push(row.pose);
        self.stamps.push(row.stamp);
        self.statuses.push(row.status);
        self.front_ends.push(row.front_end);
        self.notes.push(row.note);
        self.tracks.push(track);
        self.track_seconds.push(seconds);
    }

    /// Frames skipped for unreadable inputs.
    pub fn skipped(&self) -> usize {
        self.statuses.iter().filter(|s| **s == FrameStatus::Skipped).count()
    }
}

/// An earlier run's frames up to and including the keyframe a resumed run
/// continues from (see `ovo run --resume`).
#[derive(Clone, Debug)]
pub struct ResumeFrom {
    pub rows: Vec<FrameRow>,
}

impl ResumeFrom {
    /// The rows of an earlier run cut after its last keyframe that was
    /// tracked (not skipped): the state right after a keyframe is the
    /// keyframe's pose, its fresh filter and the previous pose, all of which
    /// the rows hold (in net mode with adaptation on, the adapted weights
    /// are not kept: the resumed run continues from the weights given).
    pub fn from_rows(mut rows: Vec<FrameRow>, path: &Path) -> Result<ResumeFrom> {
        let Some(k) = rows.iter().rposition(|r| r.keyframe && r.status != FrameStatus::Skipped) else {
            bail!("{}: no keyframe to resume from", path.display());
        };
        rows.truncate(k + 1);
        Ok(ResumeFrom { rows })
    }

    fn keyframe(&self) -> &FrameRow {
        &self.rows[self.rows.len() - 1]
    }

    fn previous_pose(&self) -> Option<Pose> {
        let n = self.rows.len();
        (n >= 2).then(|| self.rows[n - 2].pose)
    }
}

/// The corner quality of the sparse path (relative to the strongest corner;
/// `KltConfig`'s default is OpenCV's 0.01). Measured with an ORACLE depth
/// prior (`--flow klt --depth gt-noisy`, 60 frames): at 0.01 the smooth
/// indoor renders give 60-130 corners at 192x256 and 0 to 31% of the
/// frames are tracked (seeds 951, 954, 955); at 0.001 every frame of every
/// sequence is tracked (indoor ATE 0.011-0.029 m, street 0.14-0.20 m),
/// while on the richer street texture 0.01 was better (0.074 m on seed 901
/// against 0.140 m). One setting for all: 0.001, as the OpenCV peer uses.
pub const SPARSE_QUALITY: f32 = 0.001;

/// The sparse tracker's configuration and caller memory at `width` x
/// `height` (`KltConfig`'s defaults but [`SPARSE_QUALITY`]).
fn klt_memory(width: usize, height: usize) -> Result<(ovo_core::sparse::KltConfig, Vec<f32>)> {
    let mut kcfg = ovo_core::sparse::KltConfig::new(width, height);
    kcfg.quality = SPARSE_QUALITY;
    let len = ovo_core::sparse::KltTracker::memory_len(&kcfg).map_err(klt_err)?;
    Ok((kcfg, vec![0.0f32; len]))
}

/// `--flow auto`'s hand-over bound (px, median distance between FlowNet's
/// F(k,t) and the sparse tracker's matches). Measured with the shipped
/// FlowNet (adaptation off): where only its forward-backward check decided,
/// FlowNet served 8 of 29 frames of the bundled held-out street sequence
/// at 0.76-1.11 px from the tracker, and 4 of 50 frames of KITTI 06 at
/// 1.36-2.14 px with translation directions 8-46 degrees off (the tracker's
/// frames: 0.2-3 degrees). Half a pixel is where FlowNet would be about as
/// precise as the tracker, whose forward-backward bound is 1 px and whose
/// matches the 0.2 px essential threshold keeps.
pub const HANDOVER_PX: f32 = 0.5;

/// The input width the paper's pixel thresholds are stated for (KITTI at 256x832).
pub const PAPER_WIDTH: f32 = 832.0;

/// Where the sparse path re-keys: 1.5 times the fewest correspondences the
/// solvers accept (300 of 200). Measured on the bundled held-out street
/// sequence with an ORACLE depth prior: without it the tracker's points
/// thin out by about 15% a frame and 9 of 29 frames fall back (ATE
/// 0.269 m); at 1.25x (250) none falls back (0.113 m), at 1.5x (300)
/// 0.074 m, at 1.75x (350) 0.078 m with more keyframes (corner quality
/// 0.01; see [`SPARSE_QUALITY`]).
fn sparse_rekey(cfg: &OdometryConfig) -> usize {
    cfg.selection.min_points * 3 / 2
}

fn klt_err(e: ovo_core::sparse::KltError) -> anyhow::Error {
    anyhow::anyhow!("sparse tracker: {e:?}")
}

fn status_of(track: &Track) -> FrameStatus {
    match track.solver {
        Solver::Initial | Solver::Essential | Solver::Pnp => FrameStatus::Tracked,
        Solver::RotationOnly => FrameStatus::RotationOnly,
        Solver::Fallback if track.two_view_failure == Some(ovo_core::vo::Failure::NoInput) => FrameStatus::Skipped,
        Solver::Fallback => FrameStatus::Fallback,
    }
}

fn row_of(frame: usize, stamp: f64, track: &Track, note: String, front_end: FrontEnd) -> FrameRow {
    let status = status_of(track);
    FrameRow {
        frame,
        stamp,
        status,
        solver: track.solver.name().to_string(),
        front_end: if status == FrameStatus::Skipped || track.solver == Solver::Initial { "-".to_string() } else { front_end.name().to_string() },
        keyframe: track.keyframe,
        reference_keyframe: track.reference_keyframe,
        correspondences: track.correspondences,
        inliers: track.inliers,
        pose: from_core(&track.pose),
        note,
    }
}

/// A frame before the odometry could start (no readable frame yet).
fn skipped_row(frame: usize, stamp: f64, pose: &Pose, note: String) -> FrameRow {
    FrameRow {
        frame,
        stamp,
        status: FrameStatus::Skipped,
        solver: Solver::Fallback.name().to_string(),
        front_end: "-".to_string(),
        keyframe: false,
        reference_keyframe: 0,
        correspondences: 0,
        inliers: 0,
        pose: *pose,
        note,
    }
}

/// The track a row stands for (frames taken from an earlier run, or
/// skipped before the start): what the row holds, nothing measured.
fn track_from_row(row: &FrameRow) -> Track {
    let solver = [Solver::Initial, Solver::Essential, Solver::Pnp, Solver::RotationOnly, Solver::Fallback]
        .into_iter()
        .find(|s| s.name() == row.solver)
        .unwrap_or(Solver::Fallback);
    let no_input = (row.status == FrameStatus::Skipped).then_some(ovo_core::vo::Failure::NoInput);
    Track {
        frame: row.frame as u64,
        pose: to_core(&row.pose),
        keyframe: row.keyframe,
        reference_keyframe: row.reference_keyframe,
        solver,
        rotation_only: row.status == FrameStatus::RotationOnly,
        two_view_failure: no_input,
        pnp_failure: no_input,
        correspondences: row.correspondences,
        inliers: row.inliers,
        mean_flow_px: 0.0,
        scale: 0.0,
        scale_inliers: 0,
        scale_chained: false,
        gric_essential: f64::INFINITY,
        gric_homography: f64::INFINITY,
        filter: Default::default(),
    }
}

fn to_core(p: &Pose) -> ovo_core::geometry::se3::Se3 {
    ovo_core::geometry::se3::Se3 { r: p.r, t: p.t }
}

/// Adds "timestamp does not increase" to `note` when `stamp` is not after
/// the last finite one (a sensor fault: the frame is processed all the same).
fn stamp_note(stamps: &[f64], stamp: f64, note: &mut String) {
    let last = stamps.iter().copied().filter(|s| s.is_finite()).fold(f64::NEG_INFINITY, f64::max);
    if !(stamp > last) && !stamps.is_empty() {
        let msg = format!("timestamp {stamp} does not increase (latest {last}); left out of the evaluation");
        *note = if note.is_empty() { msg } else { format!("{note}; {msg}") };
    }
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
    run_oracle_logged(seq, opts, None, None, None)
}

/// The oracle depth range: `opts.range`, or Monodepth2's outdoor setting
/// when the first frame whose ground-truth depth reads reaches beyond 20 m.
fn oracle_range(seq: &dyn Sequence, opts: &RunOptions, n: usize) -> DepthRange {
    opts.range.unwrap_or_else(|| {
        let far = (0..n).find_map(|i| gt_depth(seq, i).ok()).map(|d| d.data.iter().copied().filter(|d| d.is_finite()).fold(0.0f32, f32::max));
        if far.is_none_or(|f| f > 20.0) {
            DepthRange { min_depth: 0.1, max_depth: 100.0 }
        } else {
            DepthRange { min_depth: 0.1, max_depth: 10.0 }
        }
    })
}

/// [`run_oracle`], each frame also appended to `log` as soon as it is
/// done, and, with `resume`, continuing an earlier run from its last
/// keyframe (the frames up to it are taken from the earlier run's rows).
///
/// A frame whose inputs cannot be read (missing or corrupt ground truth)
/// is skipped: it gets the constant-velocity pose ([`Odometry::skip`]),
/// its row says why, and the run goes on; with `opts.strict` the first such
/// frame ends the run with its error instead. Frames before the first
/// readable one get the identity pose.
pub fn run_oracle_logged(seq: &dyn Sequence, opts: &RunOptions, mut log: Option<&mut RunLog>, resume: Option<&ResumeFrom>, mut progress: Option<&mut Progress>) -> Result<RunOutput> {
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
    cfg.selection.max_inconsistency = opts.fb_threshold;
    if opts.filter_patch_radius > ovo_core::refine::filter::MAX_PATCH_RADIUS {
        bail!("filter patch radius {}: at most {}", opts.filter_patch_radius, ovo_core::refine::filter::MAX_PATCH_RADIUS);
    }
    cfg.filter.patch_radius = opts.filter_patch_radius;
    if opts.front_end == FrontEnd::Klt {
        cfg.keyframe_min_correspondences = sparse_rekey(&cfg);
    }
    let len = Odometry::memory_len(&cfg).map_err(|e| anyhow::anyhow!("{}: {e}", seq.name()))?;
    let mut memory = vec![0.0f32; len];
    let mut odo = Box::new(Odometry::new(&cfg, &mut memory).map_err(|e| anyhow::anyhow!("{e}"))?);
    let range = oracle_range(seq, opts, n);
    crate::vo_inputs::check_depth_source(opts.depth, range)?;
    let front = opts.front_end;
    if !matches!(front, FrontEnd::Oracle | FrontEnd::Klt) {
        bail!("ORACLE depth runs with --flow gt or klt (the networks need --depth net)");
    }

    let (kcfg, mut klt_mem) = if front == FrontEnd::Klt { klt_memory(w, h)? } else { (ovo_core::sparse::KltConfig::new(w, h), Vec::new()) };
    let mut klt = if front == FrontEnd::Klt { Some(Box::new(ovo_core::sparse::KltTracker::new(&kcfg, &mut klt_mem).map_err(klt_err)?)) } else { None };
    let gray = |i: usize| -> Result<Vec<f32>> { Ok(seq.frame(i, crate::datasets::ColorMode::Gray, None)?.image.data) };
    let mut out = RunOutput { tracks: Vec::new(), poses: Vec::new(), stamps: Vec::new(), track_seconds: Vec::new(), notes: Vec::new(), statuses: Vec::new(), front_ends: Vec::new(), input_seconds: 0.0, range };
    let mut emit = |out: &mut RunOutput, row: FrameRow, track: Track, seconds: f64| -> Result<()> {
        if let Some(l) = log.as_deref_mut() {
            l.write(&row)?;
        }
        if let Some(p) = progress.as_deref_mut() {
            p.frame(row.frame, &format!("{} ({})", row.solver, row.status.name()));
        }
        out.push(row, track, seconds);
        Ok(())
    };

    // The first keyframe: the resumed one, or the first readable frame.
    let t_in = Instant::now();
    type KeyframeInputs = (DepthMap, Pose, (Vec<f32>, Vec<f32>));
    let keyframe_inputs = |i: usize| -> Result<KeyframeInputs> {
        if front == FrontEnd::Klt {
            gray(i)?;
        }
        let d = gt_depth(seq, i)?;
        let p = gt_pose(seq, i)?;
        let prior = depth_prior(&d, opts.depth, range, i)?;
        Ok((d, p, prior))
    };
    let (start, mut depth_k, mut pose_k, mut prior_k, start_at) = match resume {
        Some(r) => {
            let kf = r.keyframe();
            let (d, p, prior) = keyframe_inputs(kf.frame).with_context(|| format!("resuming from keyframe {}", kf.frame))?;
            for row in &r.rows {
                emit(&mut out, row.clone(), track_from_row(row), 0.0)?;
            }
            let at = KeyframeStart { frame: kf.frame as u64, pose: to_core(&kf.pose), previous_pose: r.previous_pose().map(|p| to_core(&p)) };
            (kf.frame, d, p, prior, at)
        }
        None => {
            let mut first = None;
            for i in 0..n {
                match keyframe_inputs(i) {
                    Ok(v) => {
                        first = Some((i, v));
                        break;
                    }
                    Err(e) if opts.strict => return Err(e),
                    Err(e) => {
                        let row = skipped_row(i, seq.timestamp(i)?, &Pose::IDENTITY, format!("{e:#}"));
                        emit(&mut out, row.clone(), track_from_row(&row), 0.0)?;
                    }
                }
            }
            let Some((i, (d, p, prior))) = first else { bail!("{}: no frame has readable ground truth (the oracle sources need depth and pose)", seq.name()) };
            (i, d, p, prior, KeyframeStart { frame: i as u64, pose: ovo_core::geometry::se3::Se3::IDENTITY, previous_pose: None })
        }
    };
    let mut input_seconds = t_in.elapsed().as_secs_f64();
    let first = odo
        .start_at(DepthPrior { depth: &prior_k.0, sigma: &prior_k.1 }, &start_at)
        .map_err(|e| anyhow::anyhow!("{}: frame {start}: {e}", seq.name()))?;
    if let Some(kl) = klt.as_mut() {
        kl.set_keyframe(&gray(start)?).map_err(klt_err)?;
    }
    if resume.is_none() {
        let row = row_of(start, seq.timestamp(start)?, &first, String::new(), front);
        emit(&mut out, row, first, 0.0)?;
    }
    for t in start + 1..n {
        let stamp = seq.timestamp(t)?;
        let t_in = Instant::now();
        let mut gray_t = Vec::new();
        let inputs = (|| -> Result<_> {
            let depth_t = gt_depth(seq, t)?;
            let pose_t = gt_pose(seq, t)?;
            if let Some(kl) = klt.as_mut() {
                gray_t = gray(t)?;
                kl.track(&gray_t).map_err(klt_err)?;
                return Ok((depth_t, pose_t, Vec::new(), Vec::new()));
            }
            let t_t_k = pose_t.inverse().compose(&pose_k);
            let fwd = rigid_flow(&depth_k, &k, &t_t_k)?;
            let bwd = rigid_flow(&depth_t, &k, &t_t_k.inverse())?;
            Ok((depth_t, pose_t, fwd, bwd))
        })();
        input_seconds += t_in.elapsed().as_secs_f64();
        let t_track = Instant::now();
        let tracked = inputs.and_then(|(depth_t, pose_t, fwd, bwd)| {
            let track = match klt.as_ref() {
                Some(kl) => odo.track_matches(kl.matches(), None),
                None => odo.track(&FrameInputs { flow_fwd: &fwd, flow_bwd: &bwd, depth_prior: None }),
            }
            .map_err(|e| anyhow::anyhow!("{}: frame {t}: {e}", seq.name()))?;
            Ok((track, depth_t, pose_t))
        });
        let (track, mut note) = match tracked {
            Err(e) if opts.strict => return Err(e),
            Err(e) => (odo.skip().map_err(|e| anyhow::anyhow!("{}: frame {t}: {e}", seq.name()))?, format!("{e:#}")),
            Ok((track, depth_t, pose_t)) => {
                let mut note = String::new();
                if track.keyframe {
                    let t_in = Instant::now();
                    match depth_prior(&depth_t, opts.depth, range, t) {
                        Ok(p) => prior_k = p,
                        Err(e) if opts.strict => return Err(e.context(format!("{}: frame {t}", seq.name()))),
                        Err(e) => note = format!("depth prior: {e:#}; the previous keyframe's prior is used"),
                    }
                    input_seconds += t_in.elapsed().as_secs_f64();
                    odo.set_keyframe_prior(DepthPrior { depth: &prior_k.0, sigma: &prior_k.1 })
                        .map_err(|e| anyhow::anyhow!("{}: frame {t}: {e}", seq.name()))?;
                    if let Some(kl) = klt.as_mut() {
                        kl.set_keyframe(&gray_t).map_err(klt_err)?;
                    }
                    depth_k = depth_t;
                    pose_k = pose_t;
                }
                (track, note)
            }
        };
        let seconds = t_track.elapsed().as_secs_f64();
        if !from_core(&track.pose).is_finite() {
            bail!("{}: frame {t}: the odometry returned a non-finite pose (a bug)", seq.name());
        }
        stamp_note(&out.stamps, stamp, &mut note);
        let row = row_of(t, stamp, &track, note, front);
        emit(&mut out, row, track, seconds)?;
    }
    out.input_seconds = input_seconds;
    Ok(out)
}

/// The estimate and the ground truth of the run as timestamped
/// trajectories, over the frames that have a finite ground-truth pose.
pub fn trajectories(seq: &dyn Sequence, out: &RunOutput) -> Result<(Trajectory, Trajectory)> {
    let mut gt = Trajectory { stamps: Some(Vec::new()), poses: Vec::new() };
    let mut est = Trajectory { stamps: Some(Vec::new()), poses: Vec::new() };
    let mut last = f64::NEG_INFINITY;
    for (i, (p, s)) in out.poses.iter().zip(&out.stamps).enumerate() {
        // Association needs increasing stamps: frames whose stamp does not
        // increase are left out of the evaluation (the sidecar has them).
        let Ok(g) = gt_pose(seq, i) else { continue };
        if !(*s > last) {
            continue;
        }
        last = *s;
        gt.poses.push(g);
        est.poses.push(*p);
        for t in [&mut gt, &mut est] {
            if let Some(v) = t.stamps.as_mut() {
                v.push(*s);
            }
        }
    }
    if gt.poses.is_empty() {
        bail!("{}: no frame of the run has a ground-truth pose", seq.name());
    }
    Ok((gt, est))
}

/// ATE, RPE and KITTI metrics of the run (sim3 alignment), as `ovo eval`.
pub fn evaluate_run(seq: &dyn Sequence, out: &RunOutput) -> Result<EvalReport> {
    let (gt, est) = trajectories(seq, out)?;
    evaluate(&gt, &est, &EvalOptions::default())
}

/// How many frames each front end served (frames with a `-` left out).
fn front_end_counts(out: &RunOutput) -> Vec<(String, usize)> {
    let mut v: Vec<(String, usize)> = Vec::new();
    for f in out.front_ends.iter().filter(|f| f.as_str() != "-") {
        match v.iter_mut().find(|(k, _)| k == f) {
            Some((_, n)) => *n += 1,
            None => v.push((f.clone(), 1)),
        }
    }
    v
}

fn solver_counts(tracks: &[Track]) -> Vec<(&'static str, usize)> {
    [Solver::Initial, Solver::Essential, Solver::Pnp, Solver::RotationOnly, Solver::Fallback]
        .iter()
        .map(|s| (s.name(), tracks.iter().filter(|t| t.solver == *s).count()))
        .collect()
}

/// The sidecar's metadata line: what `--resume` checks before continuing
/// (the same sequence, mode and frame sources).
fn run_meta(seq: &dyn Sequence, a: &RunArgs) -> String {
    let mut meta = format!(
        "ovo run: sequence={} flow={:?} depth={:?} size={} seed={} format={:?}",
        seq.name(),
        a.flow,
        a.depth,
        if a.depth == DepthArg::Net {
            let (h, w) = if a.size == "auto" { auto_size(seq.native_size()) } else { parse_size(&a.size).unwrap_or((0, 0)) };
            format!("{h}x{w}")
        } else {
            "native".to_string()
        },
        a.seed,
        a.format
    );
    // Network mode: every option that changes the trajectory, so that
    // `--resume` refuses to continue a run made with other ones (the
    // thread count changes no bit and is left out).
    if a.depth == DepthArg::Net {
        meta.push_str(&format!(
            " iters={} adapt={:?} adapt_steps={} lr={:e} gn_iters={} fb_threshold={} depth_width={} scene={:?} rds={} pu={} warm_start={} prior_sigma_scale={} filter_patch_radius={} force_pnp={} untrained={} flow_weights={:?} depth_weights={:?}",
            a.iters,
            a.adapt,
            a.adapt_steps,
            a.lr,
            a.gn_iters,
            a.fb_threshold,
            a.depth_width,
            a.scene,
            !a.no_refined_depth_supervision,
            !a.no_photometric_uncertainty,
            !a.no_warm_start,
            a.prior_sigma_scale,
            a.filter_patch_radius,
            a.force_pnp,
            a.untrained,
            a.flow_weights,
            a.depth_weights,
        ));
        // Written only when on, so runs made before the option resume.
        if a.backward_warm_start {
            meta.push_str(" warm_start_backward=true");
        }
        // Runs made before the chain (keyframe scale) have no field.
        if a.scale.unwrap_or(ScaleArg::Chain) == ScaleArg::Chain {
            meta.push_str(" scale=chain");
        }
        // Runs made before the hand-over compared FlowNet with the tracker have none.
        if a.flow == FlowArg::Auto {
            meta.push_str(&format!(" handover_px={}", a.handover_px));
        }
    }
    meta
}

/// The streaming outputs of `--out` (none without it) and, with
/// `--resume`, the earlier run's frames up to its last keyframe.
fn open_log(a: &RunArgs, meta: &str) -> Result<(Option<RunLog>, Option<ResumeFrom>)> {
    let Some(out) = &a.out else { return Ok((None, None)) };
    let format = match a.format {
        FormatArg::Kitti => TrajectoryFormat::Kitti,
        FormatArg::Tum => TrajectoryFormat::Tum,
    };
    let resume = if a.resume {
        let path = super::run_log::sidecar_path(out);
        let (old_meta, rows) = super::run_log::read_sidecar(&path)?;
        if old_meta != meta {
            bail!("{}: written by a different run ({old_meta:?}); this one is {meta:?}. --resume continues only the same command", path.display());
        }
        Some(ResumeFrom::from_rows(rows, &path)?)
    } else {
        None
    };
    Ok((Some(RunLog::create(out, format, meta, &[])?), resume))
}

/// `ovo eval`'s metrics of the run, or why there are none (a degenerate
/// estimate, too few frames with ground truth): a run's report never fails
/// for its evaluation.
fn eval_or_note(seq: &dyn Sequence, out: &RunOutput) -> (Option<EvalReport>, Option<String>) {
    match trajectories(seq, out).and_then(|(gt, est)| evaluate(&gt, &est, &EvalOptions::default())) {
        Ok(r) => (Some(r), None),
        Err(e) => (None, Some(format!("not computed: {e:#}"))),
    }
}

/// A solver failure as `{"stage": ..., "error": ...}` (the error in words).
fn failure_json(f: ovo_core::vo::Failure) -> serde_json::Value {
    use ovo_core::vo::Failure as F;
    let (stage, error) = match f {
        F::Selection(e) => ("selection", e.to_string()),
        F::Essential(e) => ("essential", e.to_string()),
        F::RotationOnly => ("essential", "rotation-only motion (GRIC prefers the homography)".to_string()),
        F::Scale(e) => ("scale", e.to_string()),
        F::Pnp(e) => ("pnp", e.to_string()),
        F::Disabled => ("essential", "disabled (--force-pnp)".to_string()),
        F::NonFinitePose => ("pose", "the solved pose was not finite".to_string()),
        F::NoInput => ("input", "no inputs for this frame (skipped)".to_string()),
    };
    json!({"stage": stage, "error": error})
}

fn skip_name(s: ovo_core::vo::adapt::Skip) -> &'static str {
    use ovo_core::vo::adapt::Skip;
    match s {
        Skip::NonFiniteLoss => "non-finite loss",
        Skip::NonFiniteGradient => "non-finite gradient",
        Skip::NoValidPixels => "no valid pixels",
    }
}

fn filter_json(f: &ovo_core::refine::filter::UpdateStats) -> serde_json::Value {
    json!({"points_outside": f.points_outside, "measured": f.measured, "updated": f.updated, "settled": f.settled, "numerical": f.numerical})
}

/// The frames that were skipped or had a problem, one line each.
fn print_problems(out: &RunOutput, resume: Option<&ResumeFrom>, chain_resumed: bool) {
    if let Some(r) = resume {
        println!("resumed    from keyframe {} (frames 0..={} from the earlier run)", r.keyframe().frame, r.keyframe().frame);
        if chain_resumed {
            println!("           --scale chain: the scale restarts at that keyframe's DepthNet depth (the chain is not saved); --scale keyframe resumes bit for bit");
        }
    }
    let skipped = out.skipped();
    if skipped > 0 {
        println!("SKIPPED    {skipped} frames (constant-velocity pose, keyframe kept):");
    }
    for (i, (st, note)) in out.statuses.iter().zip(&out.notes).enumerate() {
        if !note.is_empty() {
            println!("  frame {i:>5} {:<13} {note}", st.name());
        }
    }
}

pub fn run(args: &[String]) -> Result<()> {
    let Some(a) = super::parse_args::<RunArgs>(args)? else { return Ok(()) };
    if a.plot.is_some() && !a.eval {
        bail!("--plot needs --eval (it draws the aligned estimate)");
    }
    if a.filter_patch_radius > ovo_core::refine::filter::MAX_PATCH_RADIUS {
        bail!("--filter-patch-radius {}: at most {}", a.filter_patch_radius, ovo_core::refine::filter::MAX_PATCH_RADIUS);
    }
    if a.threads == Some(0) {
        bail!("--threads must be at least 1");
    }
    if !(a.prior_sigma_scale.is_finite() && a.prior_sigma_scale > 0.0) {
        bail!("--prior-sigma-scale must be a positive number, got {}", a.prior_sigma_scale);
    }
    if !(a.handover_px >= 0.0) {
        bail!("--handover-px must be a number of pixels >= 0 (inf: the forward-backward check alone decides), got {}", a.handover_px);
    }
    if !(a.fb_threshold.is_finite() && a.fb_threshold > 0.0) {
        bail!("--fb-threshold must be a positive number of pixels, got {}", a.fb_threshold);
    }
    match (a.flow, a.depth) {
        (_, DepthArg::Net) => return run_net_cli(&a),
        (FlowArg::Net | FlowArg::Auto, _) => bail!("--flow net or auto needs --depth net (network flow with an ORACLE depth prior is not supported; --flow gt or klt run with it)"),
        _ => {}
    }
    if a.keyframe_depths.is_some() {
        bail!("--keyframe-depths needs network depth (--depth net): ORACLE depth has no DepthNet keyframes to write");
    }
    if a.prior_sigma_scale != 1.0 {
        bail!("--prior-sigma-scale needs network depth (--depth net): it scales DepthNet's Sigma");
    }
    if a.scale.is_some() {
        bail!("--scale is a network-mode option (--depth net): the ORACLE depth is the reference of every frame");
    }
    let seq = datasets::open(&a.sequence)?;
    let depth = match a.depth {
        DepthArg::Net => bail!("--depth net needs --flow net"),
        DepthArg::Gt => DepthSource::Gt,
        DepthArg::GtNoisy => DepthSource::GtNoisy { amplitude: a.noise, global_scale: a.depth_scale, seed: a.seed },
    };
    let front_end = if a.flow == FlowArg::Klt { FrontEnd::Klt } else { FrontEnd::Oracle };
    let opts = RunOptions { frames: a.frames, depth, range: None, seed: a.seed, force_pnp: a.force_pnp, fb_threshold: a.fb_threshold, strict: a.strict, front_end, filter_patch_radius: a.filter_patch_radius };
    let meta = run_meta(seq.as_ref(), &a);
    let (mut log, resume) = open_log(&a, &meta)?;
    let mut progress = if a.json { None } else { Progress::on_terminal(opts.frames.unwrap_or(seq.len()).min(seq.len())) };
    let out = run_oracle_logged(seq.as_ref(), &opts, log.as_mut(), resume.as_ref(), progress.as_mut())?;
    let skipped = out.skipped();
    let (report, eval_note) = if a.eval { eval_or_note(seq.as_ref(), &out) } else { (None, None) };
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
        DepthArg::Net => String::new(),
        DepthArg::Gt => "gt (ORACLE: ground-truth depth)".to_string(),
        DepthArg::GtNoisy => format!("gt-noisy (ORACLE: ground truth x {} x (1 + {} field), seed {})", a.depth_scale, a.noise, a.seed),
    };
    if a.json {
        let frames: Vec<_> = out
            .tracks
            .iter()
            .zip(&out.track_seconds)
            .zip(out.statuses.iter().zip(&out.notes))
            .map(|((t, s), (st, note))| {
                json!({
                    "frame": t.frame, "keyframe": t.keyframe, "reference_keyframe": t.reference_keyframe,
                    "solver": t.solver.name(), "rotation_only": t.rotation_only,
                    "two_view_failure": t.two_view_failure.map(failure_json),
                    "pnp_failure": t.pnp_failure.map(failure_json),
                    "correspondences": t.correspondences, "inliers": t.inliers,
                    "mean_flow_px": t.mean_flow_px, "scale": t.scale, "scale_inliers": t.scale_inliers, "scale_chained": t.scale_chained,
                    "filter_updated": t.filter.updated, "filter": filter_json(&t.filter), "track_ms": 1e3 * s,
                    "status": st.name(), "note": if note.is_empty() { json!(null) } else { json!(note) },
                    "front_end": out.front_ends.get(t.frame as usize),
                })
            })
            .collect();
        let v = json!({
            "oracle": true, "sequence": seq.name(), "flow": flow_name, "depth": depth_name,
            "frames": out.tracks.len(), "keyframes": keyframes, "rotation_only_frames": rotation_only,
            "solvers": solver_counts(&out.tracks).into_iter().map(|(k, v)| (k.to_string(), json!(v))).collect::<serde_json::Map<_, _>>(),
            "track_ms_mean": mean_ms, "track_ms_max": max_ms, "input_seconds": out.input_seconds,
            "skipped_frames": skipped, "resumed_from_keyframe": resume.as_ref().map(|r| r.keyframe().frame),
            "front_ends": front_end_counts(&out).into_iter().map(|(k, v)| (k, json!(v))).collect::<serde_json::Map<_, _>>(),
            "eval": report.as_ref().map(serde_json::to_value).transpose()?,
            "eval_note": eval_note,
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
    let fe: Vec<String> = front_end_counts(&out).iter().map(|(k, v)| format!("{k} {v}")).collect();
    println!("front end  {}", fe.join(", "));
    print_problems(&out, resume.as_ref(), false);
    println!("timing     track {mean_ms:.2} ms/frame mean, {max_ms:.2} max; oracle inputs {:.2} s total", out.input_seconds);
    if let Some(p) = &a.out {
        println!("trajectory {} (per frame: {})", p.display(), super::run_log::sidecar_path(p).display());
    }
    if let Some(n) = &eval_note {
        println!("ATE        {n}");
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


// ---------------------------------------------------------------------------
// NET MODE: FlowNet + DepthNet with online adaptation.
// ---------------------------------------------------------------------------

/// Tape nodes of the network front end (FlowNet at up to 32 iterations,
/// DepthNet and the online loss fit; `NetFrontEnd::new` checks).
pub const NET_NODES: usize = 8192;

/// Options of [`run_net`].
#[derive(Clone, Debug)]
pub struct NetOptions {
    pub frames: Option<usize>,
    /// Network size (height, width): multiples of 32.
    pub size: (usize, usize),
    pub iters: usize,
    pub depth_width: f32,
    pub scene: SceneArg,
    pub flow_weights: Option<PathBuf>,
    pub depth_weights: Option<PathBuf>,
    /// 0 = adaptation off.
    pub adapt_steps: usize,
    pub lr: f32,
    pub refined_depth_supervision: bool,
    pub photometric_uncertainty: bool,
    pub warm_start: bool,
    /// Warm start of F(t,k) from F(k,t), splatted.
    pub warm_start_backward: bool,
    /// Gauss-Newton refinement of the targets (0 = off).
    pub gn_iterations: usize,
    /// ORACLE flow for tracking (rigid flow from ground truth, `--flow gt
    /// --depth net`): the odometry gets measured poses even with untrained
    /// networks, so the adaptation loop runs; FlowNet still runs and adapts.
    pub oracle_flow: bool,
    /// Where tracking's correspondences come from when `oracle_flow` is off.
    pub front_end: FrontEnd,
    pub seed: u64,
    pub force_pnp: bool,
    /// Forward-backward consistency threshold of the correspondences (px).
    pub fb_threshold: f32,
    /// Stop at the first frame that cannot be read or computed.
    pub strict: bool,
    /// Folder for the keyframe depths (`cli/keyframe_dump.rs`).
    pub keyframe_depths: Option<PathBuf>,
    /// Keep every measured frame's targets (the filter's MAP inverse depth
    /// of its keyframe and the tracked pose) in [`NetRunOutput::targets`]:
    /// the self-supervised pretraining's samples.
    pub harvest: bool,
    /// Multiplies DepthNet's Sigma before it becomes the depth filter's
    /// prior spread (1: as the network says).
    pub prior_sigma_scale: f32,
    /// [`ovo_core::refine::filter::FilterParams::patch_radius`].
    pub filter_patch_radius: usize,
    /// Where each frame's metric scale comes from.
    pub scale: ScaleArg,
    /// `--flow auto`: FlowNet serves a frame only if its F(k,t) is within
    /// this (median, px) of the sparse tracker's matches.
    pub handover_px: f32,
    /// Threads the networks' kernels split their work over (`ovo::pool`);
    /// never changes a bit of the trajectory.
    pub threads: usize,
    /// Which frames run on all `threads` and which on the calling thread
    /// alone (`ovo bench frames`; `ovo run` always uses them all). A frame
    /// alone does the work of a 1-thread run: FlowNet's copy is left out on
    /// one worker.
    pub thread_schedule: ThreadSchedule,
}

/// A measured frame's self-supervision: what online adaptation would
/// train on at that frame.
#[derive(Clone, Debug)]
pub struct FrameTarget {
    pub keyframe: usize,
    pub frame: usize,
    /// The depth filter's MAP inverse depth of the keyframe after this
    /// frame (network size, row-major).
    pub inv_depth: Vec<f32>,
    /// `T_t_k` row-major 3x4 (`X_t = R X_k + t`).
    pub pose: [f32; 12],
}

impl NetOptions {
    /// The paper's settings at `size` with untrained networks.
    pub fn new(size: (usize, usize), iters: usize) -> NetOptions {
        NetOptions {
            frames: None,
            size,
            iters,
            depth_width: 0.5,
            scene: SceneArg::Auto,
            flow_weights: None,
            depth_weights: None,
            adapt_steps: 2,
            lr: 1e-4,
            refined_depth_supervision: true,
            photometric_uncertainty: true,
            warm_start: true,
            warm_start_backward: false,
            gn_iterations: 0,
            oracle_flow: false,
            front_end: FrontEnd::Net,
            seed: 0,
            force_pnp: false,
            fb_threshold: 0.1,
            strict: false,
            keyframe_depths: None,
            harvest: false,
            prior_sigma_scale: 1.0,
            filter_patch_radius: 1,
            scale: ScaleArg::Keyframe,
            handover_px: HANDOVER_PX,
            threads: 1,
            thread_schedule: ThreadSchedule::All,
        }
    }
}

/// Seconds per stage of one frame.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct StageTimes {
    /// FlowNet F(k,t) and F(t,k).
    pub flow: f64,
    /// DepthNet on a new keyframe (0 on other frames).
    pub depth: f64,
    /// `Odometry::track`.
    pub track: f64,
    /// The sparse tracker (0 when it does not run).
    pub klt: f64,
    /// Refinement targets (filter MAP depth, rigid flow).
    pub refine: f64,
    /// Adaptation steps (forward, loss, backward, Adam) x steps.
    pub adapt: f64,
}

/// What adaptation did on one frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum AdaptOutcome {
    /// Adaptation is off (or the first frame).
    Off,
    /// No measured pose (fallback or rotation-only): no targets, no step.
    NoPose,
    Ran(ovo_core::vo::adapt::AdaptReport, ovo_core::vo::adapt::TargetReport),
}

/// What [`run_net`] returns.
pub struct NetRunOutput {
    pub run: RunOutput,
    pub times: Vec<StageTimes>,
    pub adapt: Vec<AdaptOutcome>,
    /// Non-finite flow values per frame (the odometry never selects them).
    pub flow_non_finite: Vec<usize>,
    /// With ORACLE flow: FlowNet's F(k,t) end-point error against the
    /// oracle rigid flow (mean over pixels where the oracle is defined),
    /// per frame (NaN on frame 0), measured before that frame's adaptation.
    pub flow_epe: Vec<f64>,
    /// `--flow auto`: the median distance (px) between FlowNet's F(k,t) and
    /// the sparse tracker's matches, per frame (NaN where not measured).
    pub handover_disagreement: Vec<f32>,
    /// Keyframe depth/sigma pixels that were replaced for not being finite.
    pub depth_replaced: usize,
    pub weights_hash_start: u64,
    pub weights_hash_end: u64,
    pub memory: ovo_core::vo::adapt::MemoryPlan,
    /// (scratch budget, nodes needed, scratch high-water) in f32 / nodes.
    pub budget: (usize, usize, usize),
    pub flow_trained: bool,
    pub depth_trained: bool,
    pub size: (usize, usize),
    pub setup_seconds: f64,
    /// The odometry's thresholds in use: keyframe mean flow, minimum flow
    /// and forward-backward consistency (px), sparse re-keying (points).
    pub thresholds: (f32, f32, f32, usize),
    /// With [`NetOptions::harvest`]: every measured frame's targets.
    pub targets: Vec<FrameTarget>,
}

/// Median distance, px, between where FlowNet's F(k,t) takes each of the
/// sparse tracker's keyframe corners and where the tracker found it (NaN
/// without a usable match); `buf` is the caller's scratch.
fn tracker_disagreement(flow_fwd: &[f32], w: usize, matches: &[ovo_core::geometry::correspondences::Correspondence], buf: &mut Vec<f32>) -> f32 {
    buf.clear();
    for m in matches {
        let (x, y) = (m.p0[0] as usize, m.p0[1] as usize);
        let Some(f) = flow_fwd.get(2 * (y * w + x)..2 * (y * w + x) + 2) else { continue };
        let (dx, dy) = (m.p0[0] + f[0] - m.p1[0], m.p0[1] + f[1] - m.p1[1]);
        let d = (dx * dx + dy * dy).sqrt();
        if d.is_finite() && buf.len() < buf.capacity() {
            buf.push(d);
        }
    }
    if buf.is_empty() {
        return f32::NAN;
    }
    buf.sort_unstable_by(f32::total_cmp);
    buf[(buf.len() - 1) / 2]
}

/// Mean end-point error of interleaved `flow` against `reference` over
/// the pixels where both are finite (NaN when there is none).
fn flow_epe(flow: &[f32], reference: &[f32]) -> f64 {
    let (mut sum, mut n) = (0.0f64, 0usize);
    for (a, b) in flow.chunks_exact(2).zip(reference.chunks_exact(2)) {
        let (du, dv) = ((a[0] - b[0]) as f64, (a[1] - b[1]) as f64);
        if du.is_finite() && dv.is_finite() {
            sum += (du * du + dv * dv).sqrt();
            n += 1;
        }
    }
    if n == 0 {
        f64::NAN
    } else {
        sum / n as f64
    }
}

/// `HxW` into (height, width).
pub fn parse_size(s: &str) -> Result<(usize, usize)> {
    let (h, w) = s.split_once(['x', 'X']).with_context(|| format!("--size {s}: expected HxW, e.g. 128x416"))?;
    let h: usize = h.trim().parse().with_context(|| format!("--size {s}: bad height"))?;
    let w: usize = w.trim().parse().with_context(|| format!("--size {s}: bad width"))?;
    if h == 0 || w == 0 || !h.is_multiple_of(32) || !w.is_multiple_of(32) {
        bail!("--size {s}: height and width must be positive multiples of 32 (DepthNet's encoder)");
    }
    Ok((h, w))
}

fn range_for(seq: &dyn Sequence, scene: SceneArg) -> Result<DepthRange> {
    let outdoor = DepthRange { min_depth: 0.1, max_depth: 100.0 };
    let indoor = DepthRange { min_depth: 0.1, max_depth: 10.0 };
    Ok(match scene {
        SceneArg::Outdoor => outdoor,
        SceneArg::Indoor => indoor,
        // A corrupt or missing frame-0 depth decides nothing: outdoor.
        SceneArg::Auto => match seq.gt_depth(0).ok().flatten() {
            Some(d) if d.data.iter().copied().filter(|v| v.is_finite()).fold(0.0f32, f32::max) <= 20.0 => indoor,
            _ => outdoor,
        },
    })
}

/// The odometry over `seq` with FlowNet and DepthNet inputs and online
/// adaptation (`ovo_core::vo::adapt`). One allocation at setup holds the
/// networks, their tape, Adam and every frame buffer; per frame only the
/// image decoding allocates. Runs on a thread of its own with a large
/// stack: the front end keeps its [`NET_NODES`] tape nodes inline (a few
/// MB) and is built on the stack before it is boxed.
pub fn run_net(sequence: &Path, opts: &NetOptions) -> Result<NetRunOutput> {
    run_net_logged(sequence, opts, None, None, None)
}

/// [`run_net`], each frame appended to `log` when it is done and, with
/// `resume`, continuing an earlier run from its last keyframe; unreadable
/// frames are skipped unless `opts.strict` (as [`run_oracle_logged`]).
pub fn run_net_logged(sequence: &Path, opts: &NetOptions, log: Option<&mut RunLog>, resume: Option<&ResumeFrom>, progress: Option<&mut Progress>) -> Result<NetRunOutput> {
    std::thread::scope(|s| {
        std::thread::Builder::new()
            .name("ovo-net".into())
            .stack_size(NET_STACK_BYTES)
            .spawn_scoped(s, || {
                let seq = datasets::open(sequence)?;
                run_net_here(seq.as_ref(), opts, log, resume, progress)
            })
            .context("cannot start the network thread")?
            .join()
            .map_err(|_| anyhow::anyhow!("the network thread panicked (a bug)"))?
    })
}

/// Stack of the network thread (virtual memory; only the touched part is resident).
const NET_STACK_BYTES: usize = 256 << 20;

/// [`run_net_logged`] on an open sequence, on the calling thread, which
/// must have a large stack (the front end's tape nodes are built inline
/// before they are boxed: [`run_net`] uses 256 MB).
pub fn run_net_on(seq: &dyn Sequence, opts: &NetOptions, log: Option<&mut RunLog>, resume: Option<&ResumeFrom>) -> Result<NetRunOutput> {
    run_net_here(seq, opts, log, resume, None)
}

fn run_net_here(seq: &dyn Sequence, opts: &NetOptions, mut log: Option<&mut RunLog>, resume: Option<&ResumeFrom>, mut progress: Option<&mut Progress>) -> Result<NetRunOutput> {
    use crate::datasets::ColorMode;
    use crate::vo_inputs::{planar_rgb, relative_pose_f32};
    use ovo_core::nn::depthnet::DepthNetConfig;
    use ovo_core::nn::flownet::FlowNetConfig;
    use ovo_core::refine::photometric::Camera;
    use ovo_core::vo::adapt::{AdaptConfig, NetFrontEnd};

    let t_setup = Instant::now();
    let n = opts.frames.unwrap_or(seq.len()).min(seq.len());
    if n < 2 {
        bail!("{}: need at least 2 frames, have {n}", seq.name());
    }
    let (h, w) = opts.size;
    if h == 0 || w == 0 || !h.is_multiple_of(32) || !w.is_multiple_of(32) {
        bail!("network size {h}x{w}: height and width must be positive multiples of 32");
    }
    let range = range_for(seq, opts.scene)?;
    let k = seq.intrinsics().resized(seq.native_size(), (w, h));
    let camera = Pinhole::new(k.fx, k.fy, k.cx, k.cy).map_err(|e| anyhow::anyhow!("{}: {e}", seq.name()))?;
    let mut depth_cfg = DepthNetConfig::new(h, w, opts.depth_width);
    depth_cfg.min_depth = range.min_depth;
    depth_cfg.max_depth = range.max_depth;
    let cam32 = Camera { fx: k.fx as f32, fy: k.fy as f32, cx: k.cx as f32, cy: k.cy as f32 };
    let mut acfg = AdaptConfig::new(FlowNetConfig::small(h, w, opts.iters), depth_cfg, cam32);
    acfg.steps = opts.adapt_steps;
    acfg.lr = opts.lr;
    acfg.refined_depth_supervision = opts.refined_depth_supervision;
    acfg.photometric_uncertainty = opts.photometric_uncertainty;
    acfg.warm_start = opts.warm_start;
    acfg.warm_start_backward = opts.warm_start_backward;
    acfg.gn_iterations = opts.gn_iterations;
    // A second core computes F(t,k) beside F(k,t) on a copy of FlowNet
    // (same bits, about 17 MB more at 128x416).
    acfg.parallel_flows = opts.threads > 1;
    let ferr = |e: ovo_core::vo::adapt::AdaptError| anyhow::anyhow!("{}: {e}", seq.name());
    let mut plans = vec![ovo_core::tape::liveness::PlanBuf::default(); NetFrontEnd::<NET_NODES>::plan_len(&acfg).map_err(ferr)?];
    let plan = NetFrontEnd::<NET_NODES>::plan(&acfg, &mut plans).map_err(ferr)?;
    // Declared before the front end's memory: the tape borrows it.
    let pool = crate::pool::ThreadPool::for_kernels(opts.threads)?;
    let mut net_mem = vec![0.0f32; plan.total()];
    let mut fe = Box::new(NetFrontEnd::<NET_NODES>::new(&acfg, &mut net_mem, &mut plans, opts.seed).map_err(ferr)?);
    fe.set_executor(&pool);
    if let Some(p) = &opts.flow_weights {
        let (tape, reg) = fe.flow_tape_and_registry();
        crate::weights::load(p, reg, tape).with_context(|| format!("loading FlowNet weights {}", p.display()))?;
    }
    if let Some(p) = &opts.depth_weights {
        let (tape, reg) = fe.depth_tape_and_registry();
        crate::weights::load(p, reg, tape).with_context(|| format!("loading DepthNet weights {}", p.display()))?;
    }
    let weights_hash_start = fe.weights_hash();

    let mut cfg = OdometryConfig::new(w, h, camera);
    cfg.seed = opts.seed;
    cfg.force_pnp = opts.force_pnp;
    cfg.selection.max_inconsistency = opts.fb_threshold;
    cfg.filter.patch_radius = opts.filter_patch_radius;
    opts.scale.apply(&mut cfg);
    // The paper's pixel thresholds are for its 256x832 input: motion in
    // pixels scales with the width, so at 128x416 they are halved (the
    // forward-backward threshold is a precision, kept as given).
    let geometry = w as f32 / PAPER_WIDTH;
    cfg.keyframe_mean_flow_px *= geometry;
    cfg.selection.min_flow *= geometry;
    if matches!(opts.front_end, FrontEnd::Klt | FrontEnd::Auto) && !opts.oracle_flow {
        cfg.keyframe_min_correspondences = sparse_rekey(&cfg);
    }
    let len = Odometry::memory_len(&cfg).map_err(|e| anyhow::anyhow!("{}: {e}", seq.name()))?;
    let mut memory = vec![0.0f32; len];
    let mut odo = Box::new(Odometry::new(&cfg, &mut memory).map_err(|e| anyhow::anyhow!("{e}"))?);
    // The 2D-2D solver's RANSAC runs side by side too (same bits).
    odo.set_executor(&pool);
    let mut image = vec![0.0f32; 3 * w * h];
    let use_klt = matches!(opts.front_end, FrontEnd::Klt | FrontEnd::Auto) && !opts.oracle_flow;
    let (kcfg, mut klt_mem) = if use_klt { klt_memory(w, h)? } else { (ovo_core::sparse::KltConfig::new(w, h), Vec::new()) };
    let mut klt = if use_klt { Some(Box::new(ovo_core::sparse::KltTracker::new(&kcfg, &mut klt_mem).map_err(klt_err)?)) } else { None };
    let mut gray = vec![0.0f32; w * h];
    // The network's correspondences, selected as the odometry would, to
    // decide per frame whether they pass (`--flow auto`).
    let mut net_check: Box<heapless::Vec<ovo_core::geometry::correspondences::Correspondence, { ovo_core::vo::MAX_POINTS }>> = Box::new(heapless::Vec::new());
    let mut agreement_buf: Vec<f32> = Vec::with_capacity(ovo_core::vo::MAX_POINTS);
    if resume.is_some() && opts.keyframe_depths.is_some() {
        bail!("--keyframe-depths cannot be combined with --resume (the first keyframe's depth before adaptation belongs to the interrupted run)");
    }
    let mut dump = match &opts.keyframe_depths {
        Some(dir) => Some(super::keyframe_dump::KeyframeDump::create(dir, h, w)?),
        None => None,
    };
    // The filter's prior spread: DepthNet's Sigma, optionally widened
    // (`--prior-sigma-scale`) so that triangulations can move the seeds.
    let scale = opts.prior_sigma_scale;
    let mut sigma_buf = vec![0.0f32; if scale == 1.0 { 0 } else { w * h }];
    fn prior_sigma<'a>(sigma: &'a [f32], buf: &'a mut [f32], scale: f32) -> &'a [f32] {
        if buf.is_empty() {
            return sigma;
        }
        for (o, s) in buf.iter_mut().zip(sigma) {
            *o = s * scale;
        }
        buf
    }
    let setup_seconds = t_setup.elapsed().as_secs_f64();

    let load = |i: usize, buf: &mut [f32]| -> Result<()> {
        let f = seq.frame(i, ColorMode::Rgb, Some((w, h)))?;
        planar_rgb(&f.image, buf).with_context(|| format!("{}: frame {i}", seq.name()))
    };
    // ORACLE flow: the keyframe's ground-truth depth (network size) and pose.
    let oracle_at = |i: usize| -> Result<(DepthMap, Pose)> {
        let d = crate::vo_inputs::resize_depth_nearest(&gt_depth(seq, i)?, w, h)?;
        Ok((d, gt_pose(seq, i)?))
    };
    let mut out = NetRunOutput {
        run: RunOutput { tracks: Vec::new(), poses: Vec::new(), stamps: Vec::new(), track_seconds: Vec::new(), notes: Vec::new(), statuses: Vec::new(), front_ends: Vec::new(), input_seconds: 0.0, range },
        times: Vec::new(),
        adapt: Vec::new(),
        flow_non_finite: Vec::new(),
        flow_epe: Vec::new(),
        handover_disagreement: Vec::new(),
        depth_replaced: 0,
        weights_hash_start,
        weights_hash_end: weights_hash_start,
        memory: plan,
        budget: (0, 0, 0),
        flow_trained: opts.flow_weights.is_some(),
        depth_trained: opts.depth_weights.is_some(),
        size: (h, w),
        setup_seconds,
        thresholds: (cfg.keyframe_mean_flow_px, cfg.selection.min_flow, cfg.selection.max_inconsistency, cfg.keyframe_min_correspondences),
        targets: Vec::new(),
    };
    // The sparse tracker alone, without adaptation or a Gamma to write,
    // reads nothing FlowNet computes: it is not run.
    let flownet_needed = opts.oracle_flow || opts.front_end != FrontEnd::Klt || opts.adapt_steps > 0 || dump.is_some();
    let mut emit = |out: &mut NetRunOutput, row: FrameRow, track: Track, times: StageTimes, adapt: AdaptOutcome, non_finite: usize, (epe, disagreement): (f64, f32)| -> Result<()> {
        if let Some(l) = log.as_deref_mut() {
            l.write(&row)?;
        }
        if let Some(p) = progress.as_deref_mut() {
            p.frame(row.frame, &format!("{} ({})", row.solver, row.status.name()));
        }
        out.run.push(row, track, times.track);
        out.times.push(times);
        out.adapt.push(adapt);
        out.flow_non_finite.push(non_finite);
        out.flow_epe.push(epe);
        out.handover_disagreement.push(disagreement);
        Ok(())
    };

    // The first keyframe: the resumed one, or the first frame whose image
    // (and, with ORACLE flow, ground truth) reads.
    let keyframe_inputs = |i: usize, image: &mut [f32]| -> Result<Option<(DepthMap, Pose)>> {
        load(i, image)?;
        if opts.oracle_flow {
            Ok(Some(oracle_at(i)?))
        } else {
            Ok(None)
        }
    };
    let (start, at, mut oracle_k) = match resume {
        Some(r) => {
            let kf = r.keyframe();
            let o = keyframe_inputs(kf.frame, &mut image).with_context(|| format!("resuming from keyframe {}", kf.frame))?;
            for row in &r.rows {
                emit(&mut out, row.clone(), track_from_row(row), StageTimes::default(), AdaptOutcome::Off, 0, (f64::NAN, f32::NAN))?;
            }
            (kf.frame, KeyframeStart { frame: kf.frame as u64, pose: to_core(&kf.pose), previous_pose: r.previous_pose().map(|p| to_core(&p)) }, o)
        }
        None => {
            let mut first = None;
            for i in 0..n {
                match keyframe_inputs(i, &mut image) {
                    Ok(o) => {
                        first = Some((i, o));
                        break;
                    }
                    Err(e) if opts.strict => return Err(e),
                    Err(e) => {
                        let row = skipped_row(i, seq.timestamp(i)?, &Pose::IDENTITY, format!("{e:#}"));
                        emit(&mut out, row.clone(), track_from_row(&row), StageTimes::default(), AdaptOutcome::Off, 0, (f64::NAN, f32::NAN))?;
                    }
                }
            }
            let Some((i, o)) = first else { bail!("{}: no frame could be read", seq.name()) };
            (i, KeyframeStart { frame: i as u64, pose: ovo_core::geometry::se3::Se3::IDENTITY, previous_pose: None }, o)
        }
    };
    pool.set_alone(opts.thread_schedule.alone_at(start));
    let t0 = Instant::now();
    let kd = fe.set_keyframe(&image).map_err(ferr)?;
    if let Some(kl) = klt.as_mut() {
        ovo_core::sparse::rgb_planar_to_gray(&image, w, h, &mut gray).map_err(klt_err)?;
        kl.set_keyframe(&gray).map_err(klt_err)?;
    }
    let mut depth_replaced = kd.replaced;
    if let Some(d) = dump.as_mut() {
        d.keyframe(start, &image, fe.depth(), fe.sigma())?;
    }
    let first_depth = t0.elapsed().as_secs_f64();
    let first = odo
        .start_at(DepthPrior { depth: fe.depth(), sigma: prior_sigma(fe.sigma(), &mut sigma_buf, scale) }, &at)
        .map_err(|e| anyhow::anyhow!("{}: frame {start}: {e}", seq.name()))?;
    let mut keyframe_pose = first.pose;
    let mut keyframe_frame = start;
    if resume.is_none() {
        let row = row_of(start, seq.timestamp(start)?, &first, String::new(), FrontEnd::Oracle);
        emit(&mut out, row, first, StageTimes { depth: first_depth, ..StageTimes::default() }, AdaptOutcome::Off, 0, (f64::NAN, f32::NAN))?;
    }
    let mut oracle_flows: (Vec<f32>, Vec<f32>) = (Vec::new(), Vec::new());
    for t in start + 1..n {
        pool.set_alone(opts.thread_schedule.alone_at(t));
        let stamp = seq.timestamp(t)?;
        let mut times = StageTimes::default();
        let fail = |e: anyhow::Error| e.context(format!("{}: frame {t}", seq.name()));
        // Inputs: the image, both flows (and the oracle's); an error here
        // skips the frame (its pose is constant velocity, the keyframe stays).
        let mut oracle_t = None;
        let mut non_finite = 0;
        let inputs = (|| -> Result<()> {
            load(t, &mut image)?;
            if flownet_needed {
                let c = Instant::now();
                let fr = fe.flow(&image).map_err(|e| anyhow::anyhow!("FlowNet: {e}"))?;
                non_finite = fr.non_finite;
                if let Some(d) = dump.as_mut() {
                    d.gamma(t, fe.gamma());
                }
                times.flow = c.elapsed().as_secs_f64();
            }
            if let Some(kl) = klt.as_mut() {
                let c = Instant::now();
                ovo_core::sparse::rgb_planar_to_gray(&image, w, h, &mut gray).map_err(klt_err)?;
                kl.track_on(&pool, &gray).map_err(klt_err)?;
                times.klt = c.elapsed().as_secs_f64();
            }
            if let Some((depth_k, pose_k)) = &oracle_k {
                let c = Instant::now();
                let (depth_t, pose_t) = oracle_at(t)?;
                let t_t_k = pose_t.inverse().compose(pose_k);
                oracle_flows = (rigid_flow(depth_k, &k, &t_t_k)?, rigid_flow(&depth_t, &k, &t_t_k.inverse())?);
                out.run.input_seconds += c.elapsed().as_secs_f64();
                oracle_t = Some((depth_t, pose_t));
            }
            Ok(())
        })();
        let mut note = String::new();
        let mut epe = f64::NAN;
        let mut disagreement = f32::NAN;
        let mut outcome = AdaptOutcome::Off;
        let mut served = if opts.oracle_flow { FrontEnd::Oracle } else { opts.front_end };
        let tracked = inputs.and_then(|()| {
            epe = if opts.oracle_flow { flow_epe(fe.flow_fwd(), &oracle_flows.0) } else { f64::NAN };
            let (flow_fwd, flow_bwd) = if opts.oracle_flow { (&oracle_flows.0[..], &oracle_flows.1[..]) } else { (fe.flow_fwd(), fe.flow_bwd()) };
            let c = Instant::now();
            if served == FrontEnd::Auto {
                // The hand-over: the network serves the frame when its own
                // correspondences pass the odometry's selection (enough
                // forward-backward-consistent points over enough cells) and
                // its F(k,t) agrees with the sparse tracker's matches within
                // `handover_px` (median), or the tracker has too few matches
                // to serve the frame itself.
                let passes = ovo_core::geometry::correspondences::select(flow_fwd, flow_bwd, w, h, &odo.config().selection, &mut net_check).is_ok();
                let matches = klt.as_ref().map_or(&[][..], |kl| kl.matches());
                disagreement = tracker_disagreement(flow_fwd, w, matches, &mut agreement_buf);
                let tracker_can = matches.len() >= odo.config().selection.min_points;
                served = if passes && (!tracker_can || disagreement <= opts.handover_px) { FrontEnd::Net } else { FrontEnd::Klt };
            }
            let track = match (served, klt.as_ref()) {
                (FrontEnd::Klt, Some(kl)) => odo.track_matches(kl.matches(), None),
                _ => odo.track(&FrameInputs { flow_fwd, flow_bwd, depth_prior: None }),
            }
            .map_err(|e| anyhow::anyhow!("{e}"))?;
            times.track = c.elapsed().as_secs_f64();
            Ok(track)
        });
        let track = match tracked {
            Err(e) if opts.strict => return Err(fail(e)),
            Err(e) => {
                note = format!("{e:#}");
                odo.skip().map_err(|e| anyhow::anyhow!("{}: frame {t}: {e}", seq.name()))?
            }
            Ok(track) => {
                let measured = matches!(track.solver, Solver::Essential | Solver::Pnp);
                if measured && opts.harvest {
                    let p = relative_pose_f32(&track.pose, &keyframe_pose);
                    let inv = odo.keyframe_inv_depth().map_err(|e| anyhow::anyhow!("{e}"))?;
                    out.targets.push(FrameTarget { keyframe: keyframe_frame, frame: t, inv_depth: inv.to_vec(), pose: p });
                }
                outcome = if opts.adapt_steps == 0 {
                    AdaptOutcome::Off
                } else if !measured {
                    AdaptOutcome::NoPose
                } else {
                    // A failed adaptation step leaves the weights as they
                    // were (Adam never sees a non-finite step): the frame's
                    // pose stands, the row says what failed.
                    let adapted = (|| -> Result<AdaptOutcome> {
                        let c = Instant::now();
                        let pose = relative_pose_f32(&track.pose, &keyframe_pose);
                        let inv = odo.keyframe_inv_depth().map_err(|e| anyhow::anyhow!("{e}"))?;
                        let tr = fe.set_targets(inv, &pose).map_err(|e| anyhow::anyhow!("adaptation targets: {e}"))?;
                        times.refine = c.elapsed().as_secs_f64();
                        let c = Instant::now();
                        let rep = fe.adapt(opts.adapt_steps).map_err(|e| anyhow::anyhow!("adaptation: {e}"))?;
                        times.adapt = c.elapsed().as_secs_f64();
                        Ok(AdaptOutcome::Ran(rep, tr))
                    })();
                    match adapted {
                        Ok(o) => o,
                        Err(e) if opts.strict => return Err(fail(e)),
                        Err(e) => {
                            note = format!("{e:#}");
                            AdaptOutcome::NoPose
                        }
                    }
                };
                if track.keyframe {
                    let c = Instant::now();
                    if let Some(d) = dump.as_mut() {
                        d.closing(t, odo.keyframe_inv_depth().map_err(|e| anyhow::anyhow!("{e}"))?)?;
                    }
                    match fe.set_keyframe(&image) {
                        Ok(kd) => {
                            depth_replaced += kd.replaced;
                            if let Some(d) = dump.as_mut() {
                                d.keyframe(t, &image, fe.depth(), fe.sigma())?;
                            }
                        }
                        Err(e) if opts.strict => return Err(fail(anyhow::anyhow!("DepthNet: {e}"))),
                        Err(e) => note = format!("DepthNet: {e}; the previous keyframe's depth is used"),
                    }
                    odo.set_keyframe_prior(DepthPrior { depth: fe.depth(), sigma: prior_sigma(fe.sigma(), &mut sigma_buf, scale) })
                        .map_err(|e| anyhow::anyhow!("{}: frame {t}: {e}", seq.name()))?;
                    if let Some(kl) = klt.as_mut() {
                        kl.set_keyframe(&gray).map_err(klt_err)?;
                    }
                    times.depth = c.elapsed().as_secs_f64();
                    keyframe_pose = track.pose;
                    keyframe_frame = t;
                    if oracle_t.is_some() {
                        oracle_k = oracle_t;
                    }
                }
                track
            }
        };
        if !from_core(&track.pose).is_finite() {
            bail!("{}: frame {t}: the odometry returned a non-finite pose (a bug)", seq.name());
        }
        stamp_note(&out.run.stamps, stamp, &mut note);
        let row = row_of(t, stamp, &track, note, served);
        emit(&mut out, row, track, times, outcome, non_finite, (epe, disagreement))?;
    }
    out.depth_replaced = depth_replaced;
    out.weights_hash_end = fe.weights_hash();
    out.budget = fe.budget();
    if let Some(mut d) = dump {
        // The first keyframe again, with the weights the run ended with
        // (after the last frame: nothing tracks against this keyframe).
        d.closing(n - 1, odo.keyframe_inv_depth().map_err(|e| anyhow::anyhow!("{e}"))?)?;
        let first = d.first_image().map(<[f32]>::to_vec);
        let after = match first {
            Some(im) => fe.set_keyframe(&im).ok().map(|_| fe.depth().to_vec()),
            None => None,
        };
        d.finish(after.as_deref())?;
    }
    Ok(out)
}

/// The network size for a `(width, height)` image: multiples of 32 with
/// about the pixel count of 128x416 (the shipped weights' size) and the
/// image's aspect ratio, so 4:3 sequences are not squeezed to 416 px wide.
pub fn auto_size(native: (usize, usize)) -> (usize, usize) {
    let (w, h) = (native.0.max(1) as f64, native.1.max(1) as f64);
    let aspect = w / h;
    let round32 = |v: f64| ((v / 32.0).round() as usize).max(1) * 32;
    let height = round32((128.0 * 416.0 / aspect).sqrt());
    (height, round32(height as f64 * aspect))
}

/// Where the shipped weights are looked for: `$OVO_WEIGHTS`, then
/// `fixtures/weights` under the working directory, then the repository the
/// executable sits in (`target/<profile>/ovo` -> `fixtures/weights`), then
/// the source tree it was compiled from.
pub fn shipped_weights(file: &str) -> Result<PathBuf> {
    let mut tried = Vec::new();
    if let Some(d) = std::env::var_os("OVO_WEIGHTS") {
        tried.push(PathBuf::from(d).join(file));
    }
    tried.push(PathBuf::from("fixtures/weights").join(file));
    if let Ok(exe) = std::env::current_exe() {
        if let Some(repo) = exe.parent().and_then(Path::parent).and_then(Path::parent) {
            tried.push(repo.join("fixtures/weights").join(file));
        }
    }
    // The source tree this binary was compiled from (a build whose target
    // folder is outside the checkout, CARGO_TARGET_DIR).
    tried.push(Path::new(env!("CARGO_MANIFEST_DIR")).join("../fixtures/weights").join(file));
    match tried.iter().find(|p| p.is_file()) {
        Some(p) => Ok(p.clone()),
        None => bail!(
            "the shipped weights {file} were not found (looked in: {}); give --flow-weights/--depth-weights, set OVO_WEIGHTS to their folder, or pass --untrained for seeded networks",
            tried.iter().map(|p| p.display().to_string()).collect::<Vec<_>>().join(", ")
        ),
    }
}

/// The [`NetOptions`] that `ovo run` would use given `args` (what follows
/// `ovo run` on its command line, `--depth net` implied), for benches that
/// time the command's own work.
pub fn net_options_of(args: &[&str]) -> Result<NetOptions> {
    let argv: Vec<String> = std::iter::once("run").chain(args.iter().copied()).map(String::from).collect();
    let a = RunArgs::try_parse_from(&argv).map_err(|e| anyhow::anyhow!("{}", e.render().to_string().trim_start_matches("error: ").trim_end()))?;
    if a.depth != DepthArg::Net {
        bail!("network options need --depth net");
    }
    let seq = datasets::open(&a.sequence)?;
    net_options(&a, seq.as_ref())
}

fn net_options(a: &RunArgs, seq: &dyn Sequence) -> Result<NetOptions> {
    let size = if a.size == "auto" { auto_size(seq.native_size()) } else { parse_size(&a.size)? };
    if a.gn_iters > ovo_core::refine::gauss_newton::MAX_ITERATIONS {
        bail!("--gn-iters {}: at most {}", a.gn_iters, ovo_core::refine::gauss_newton::MAX_ITERATIONS);
    }
    if a.adapt_steps > ovo_core::vo::adapt::MAX_STEPS {
        bail!("--adapt-steps {}: at most {}", a.adapt_steps, ovo_core::vo::adapt::MAX_STEPS);
    }
    let weights = |given: &Option<PathBuf>, file: &str| -> Result<Option<PathBuf>> {
        match (given, a.untrained) {
            (Some(p), _) => Ok(Some(p.clone())),
            (None, true) => Ok(None),
            (None, false) => shipped_weights(file).map(Some),
        }
    };
    let flow_weights = weights(&a.flow_weights, "flownet-street.safetensors")?;
    let depth_weights = weights(&a.depth_weights, "depthnet-street.safetensors")?;
    let opts = NetOptions {
        frames: a.frames,
        size,
        iters: a.iters,
        depth_width: a.depth_width,
        scene: a.scene,
        flow_weights,
        depth_weights,
        adapt_steps: if a.adapt == OnOff::On { a.adapt_steps } else { 0 },
        lr: a.lr,
        refined_depth_supervision: !a.no_refined_depth_supervision,
        photometric_uncertainty: !a.no_photometric_uncertainty,
        warm_start: !a.no_warm_start,
        warm_start_backward: a.backward_warm_start,
        gn_iterations: a.gn_iters,
        oracle_flow: a.flow == FlowArg::Gt,
        front_end: match a.flow {
            FlowArg::Gt => FrontEnd::Oracle,
            FlowArg::Net => FrontEnd::Net,
            FlowArg::Klt => FrontEnd::Klt,
            FlowArg::Auto => FrontEnd::Auto,
        },
        seed: a.seed,
        force_pnp: a.force_pnp,
        fb_threshold: a.fb_threshold,
        strict: a.strict,
        keyframe_depths: a.keyframe_depths.clone(),
        harvest: false,
        prior_sigma_scale: a.prior_sigma_scale,
        filter_patch_radius: a.filter_patch_radius,
        scale: a.scale.unwrap_or(ScaleArg::Chain),
        handover_px: a.handover_px,
        threads: a.threads.unwrap_or_else(crate::pool::default_threads),
        thread_schedule: ThreadSchedule::All,
    };
    Ok(opts)
}

fn run_net_cli(a: &RunArgs) -> Result<()> {
    let seq = datasets::open(&a.sequence)?;
    let opts = net_options(a, seq.as_ref())?;
    let meta = run_meta(seq.as_ref(), a);
    let (mut log, resume) = open_log(a, &meta)?;
    let mut progress = if a.json { None } else { Progress::on_terminal(opts.frames.unwrap_or(seq.len()).min(seq.len())) };
    let out = run_net_logged(&a.sequence, &opts, log.as_mut(), resume.as_ref(), progress.as_mut())?;
    // Untrained networks often leave every frame on the fallback pose, a
    // trajectory that no sim3 alignment fits: say so instead of failing.
    let (report, eval_note) = if a.eval { eval_or_note(seq.as_ref(), &out.run) } else { (None, None) };
    if let (Some(p), Some(r)) = (&a.plot, &report) {
        let plane = if a.format == FormatArg::Kitti { Some((0, 2)) } else { None };
        plot_top_view(p, &r.gt_poses, &r.est_aligned, 800, plane)?;
    }
    let untrained: Vec<&str> = [("FlowNet", out.flow_trained), ("DepthNet", out.depth_trained)].iter().filter(|(_, t)| !t).map(|(n, _)| *n).collect();
    let skipped = out.adapt.iter().filter(|o| matches!(o, AdaptOutcome::Ran(r, _) if r.skipped.is_some())).count();
    let no_pose = out.adapt.iter().filter(|o| matches!(o, AdaptOutcome::NoPose)).count();
    let adapted = out.adapt.iter().filter(|o| matches!(o, AdaptOutcome::Ran(..))).count();
    let mb = |f: usize| f as f64 * 4.0 / 1e6;
    let frames = out.times.len().saturating_sub(1).max(1) as f64;
    let tm = |f: fn(&StageTimes) -> f64| 1e3 * out.times.iter().skip(1).map(f).sum::<f64>() / frames;
    let keyframes = out.run.tracks.iter().filter(|t| t.keyframe).count();
    if a.json {
        let per_frame: Vec<_> = out
            .run
            .tracks
            .iter()
            .zip(&out.times)
            .zip(&out.adapt)
            .zip(&out.flow_non_finite)
            .zip(&out.flow_epe)
            .zip(&out.handover_disagreement)
            .map(|(((((t, s), ad), nf), epe), dis)| {
                let adapt = match ad {
                    AdaptOutcome::Off => json!("off"),
                    AdaptOutcome::NoPose => json!("skipped: no measured pose"),
                    AdaptOutcome::Ran(r, tr) => json!({
                        "steps": r.steps, "attempted": r.attempted,
                        "flow_target_pixels": tr.flow_valid, "gauss_newton": tr.gauss_newton, "gauss_newton_rejected": tr.gauss_newton_rejected,
                        "loss": r.loss[..r.attempted].iter().map(|v| if v.is_finite() { json!(v) } else { json!(null) }).collect::<Vec<_>>(),
                        "skipped": r.skipped.map(skip_name),
                    }),
                };
                let i = t.frame as usize;
                let note = out.run.notes.get(i).filter(|n| !n.is_empty());
                json!({
                    "frame": t.frame, "keyframe": t.keyframe, "solver": t.solver.name(),
                    "status": out.run.statuses.get(i).map(|s| s.name()), "note": note, "front_end": out.run.front_ends.get(i),
                    "correspondences": t.correspondences, "inliers": t.inliers, "mean_flow_px": t.mean_flow_px,
                    "flow_non_finite": nf, "flow_epe_vs_oracle": if epe.is_finite() { json!(epe) } else { json!(null) },
                    "flownet_vs_tracker_px": if dis.is_finite() { json!(dis) } else { json!(null) }, "scale_chained": t.scale_chained, "adapt": adapt,
                    "ms": {"flow": 1e3 * s.flow, "klt": 1e3 * s.klt, "depth": 1e3 * s.depth, "track": 1e3 * s.track, "refine": 1e3 * s.refine, "adapt": 1e3 * s.adapt},
                })
            })
            .collect();
        let v = json!({
            "oracle": opts.oracle_flow, "oracle_flow_for_tracking": opts.oracle_flow, "sequence": seq.name(), "size": [out.size.0, out.size.1], "iters": a.iters,
            "untrained": untrained, "adapt_steps": opts.adapt_steps, "lr": a.lr,
            "refined_depth_supervision": opts.refined_depth_supervision, "photometric_uncertainty": opts.photometric_uncertainty,
            "gauss_newton_iterations": opts.gn_iterations, "warm_start": opts.warm_start, "warm_start_backward": opts.warm_start_backward,
            "frames": out.run.tracks.len(), "keyframes": keyframes,
            "solvers": solver_counts(&out.run.tracks).into_iter().map(|(k, v)| (k.to_string(), json!(v))).collect::<serde_json::Map<_, _>>(),
            "adapted_frames": adapted, "adapt_skipped_frames": skipped, "no_pose_frames": no_pose,
            "depth_replaced": out.depth_replaced,
            "skipped_frames": out.run.skipped(), "resumed_from_keyframe": resume.as_ref().map(|r| r.keyframe().frame),
            "thresholds": {"keyframe_mean_flow_px": out.thresholds.0, "min_flow_px": out.thresholds.1, "forward_backward_px": out.thresholds.2, "sparse_rekey_below": out.thresholds.3},
            "front_end": opts.front_end.name(), "front_ends": front_end_counts(&out.run).into_iter().map(|(k, v)| (k, json!(v))).collect::<serde_json::Map<_, _>>(),
            "weights_changed": out.weights_hash_start != out.weights_hash_end,
            "memory_f32": {"total": out.memory.total(), "tape_persistent": out.memory.tapes().persistent_len, "tape_scratch": out.memory.tapes().scratch_len,
                           "scratch_high_water": out.budget.2, "adam": out.memory.adam, "losses": out.memory.losses, "gauss_newton": out.memory.gauss_newton, "buffers": out.memory.buffers, "nodes": out.budget.1},
            "ms_mean": {"flow": tm(|s| s.flow), "klt": tm(|s| s.klt), "depth": tm(|s| s.depth), "track": tm(|s| s.track), "refine": tm(|s| s.refine), "adapt": tm(|s| s.adapt)},
            "setup_seconds": out.setup_seconds,
            "eval": report.as_ref().map(serde_json::to_value).transpose()?,
            "eval_note": eval_note,
            "per_frame": per_frame,
        });
        println!("{}", serde_json::to_string_pretty(&v)?);
        return Ok(());
    }
    if !untrained.is_empty() {
        println!("WARNING: UNTRAINED NETWORKS ({}: seeded init, no weights file given): expect poor poses", untrained.join(", "));
    }
    println!("NET MODE: FlowNet + DepthNet at {}x{}, {} GRU iterations", out.size.0, out.size.1, a.iters);
    if opts.oracle_flow {
        println!("ORACLE FLOW FOR TRACKING: the odometry gets rigid flow from ground truth; FlowNet still runs and adapts");
    }
    println!("sequence   {} ({} frames, native {}x{})", seq.name(), out.run.tracks.len(), seq.native_size().0, seq.native_size().1);
    println!("depth      DepthNet x{}, range ({}, {}) m", a.depth_width, out.run.range.min_depth, out.run.range.max_depth);
    if opts.adapt_steps > 0 {
        println!(
            "adaptation {} Adam steps/frame, lr {}{}{}{}: {adapted} frames adapted, {skipped} with a skipped step (non-finite), {no_pose} without a measured pose",
            opts.adapt_steps,
            a.lr,
            if opts.refined_depth_supervision { "" } else { ", w/o RDS" },
            if opts.photometric_uncertainty { "" } else { ", w/o PU" },
            if opts.gn_iterations > 0 { format!(", targets refined by {} Gauss-Newton iterations", opts.gn_iterations) } else { ", targets = filter depth + solver pose".to_string() }
        );
    } else {
        println!("adaptation off (weights unchanged: {})", out.weights_hash_start == out.weights_hash_end);
    }
    let counts: Vec<String> = solver_counts(&out.run.tracks).iter().map(|(k, v)| format!("{k} {v}")).collect();
    println!("solvers    {}", counts.join(", "));
    println!("keyframes  {keyframes}");
    let fe: Vec<String> = front_end_counts(&out.run).iter().map(|(k, v)| format!("{k} {v}")).collect();
    if opts.front_end == FrontEnd::Auto {
        let mut d: Vec<f32> = out.handover_disagreement.iter().copied().filter(|v| v.is_finite()).collect();
        d.sort_unstable_by(f32::total_cmp);
        let median = d.get(d.len().saturating_sub(1) / 2).map_or("-".to_string(), |v| format!("{v:.2}"));
        println!("front end  {} (--flow auto: FlowNet serves where its F(k,t) is within {} px of the tracker's matches; median {median} px)", fe.join(", "), opts.handover_px);
    } else {
        println!("front end  {} (--flow {})", fe.join(", "), opts.front_end.name());
    }
    let chained = out.run.tracks.iter().filter(|t| t.scale_chained).count();
    println!("scale      --scale {}: {chained} frames scaled by the chain", opts.scale.name());
    let (kf, mf, fb, rk) = out.thresholds;
    println!(
        "thresholds keyframe mean flow {kf:.1} px, flow magnitude {mf:.2} px (the paper's 30 and 3 at {PAPER_WIDTH} px wide, x{}/{PAPER_WIDTH}), forward-backward {fb} px{}",
        out.size.1,
        if rk > 0 { format!(", sparse re-key below {rk} correspondences") } else { String::new() }
    );
    print_problems(&out.run, resume.as_ref(), opts.scale == ScaleArg::Chain);
    println!(
        "memory     {:.1} MB in one setup allocation (tapes {:.1} MB: weights+grads {:.1}, scratch {:.1}, high-water {:.1}; Adam {:.1}; buffers {:.1}); nothing per frame",
        mb(out.memory.total()),
        mb(out.memory.tapes().persistent_len + out.memory.tapes().scratch_len),
        mb(out.memory.tapes().persistent_len),
        mb(out.memory.tapes().scratch_len),
        mb(out.budget.2),
        mb(out.memory.adam),
        mb(out.memory.buffers + out.memory.losses + out.memory.gauss_newton)
    );
    println!(
        "timing     ms/frame: flow nets {:.1}, sparse tracker {:.1}, depth net {:.1}, tracking {:.1}, refinement {:.2}, adaptation {:.1} (setup {:.2} s; networks on {} thread(s))",
        tm(|s| s.flow),
        tm(|s| s.klt),
        tm(|s| s.depth),
        tm(|s| s.track),
        tm(|s| s.refine),
        tm(|s| s.adapt),
        out.setup_seconds,
        opts.threads
    );
    if opts.oracle_flow {
        let e: Vec<f64> = out.flow_epe.iter().copied().filter(|v| v.is_finite()).collect();
        if let (Some(first), Some(last)) = (e.first(), e.last()) {
            let q = (e.len() / 4).max(1);
            let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len().max(1) as f64;
            println!(
                "FlowNet    EPE vs oracle flow: frame 1 {first:.3} px, last {last:.3} px; mean of first {q} frames {:.3}, of last {q} {:.3}",
                mean(&e[..q]),
                mean(&e[e.len() - q..])
            );
        }
    }
    if let Some(p) = &a.out {
        println!("trajectory {} (per frame: {})", p.display(), super::run_log::sidecar_path(p).display());
    }
    if let Some(r) = &report {
        println!("ATE        rmse {:.6} m (sim3, scale {:.4}), mean {:.6}, max {:.6}", r.ate.rmse, r.scale, r.ate.mean, r.ate.max);
        println!("RPE/frame  trans rmse {:.6} m, rot rmse {:.6} deg", r.rpe_frame.trans.rmse, r.rpe_frame.rot_deg.rmse);
    }
    if let Some(n) = &eval_note {
        println!("ATE        {n}");
    }
    Ok(())
}
