//! The whole trajectory evaluation of `ovo eval`: association, alignment,
//! ATE, RPE per frame and per second, and the KITTI devkit metric, in one
//! serialisable report.

use anyhow::{bail, Result};
use serde::Serialize;

use super::ate::ate;
use super::kitti_metric::{kitti_metric, KittiMetric};
use super::rpe::{rpe_frames, rpe_seconds, Rpe};
use super::se3::Pose;
use super::stats::Stats;
use super::trajectory::{associate, Trajectory};
use super::umeyama::{align, Alignment};

#[derive(Clone, Copy, Debug)]
pub struct EvalOptions {
    pub align: Alignment,
    /// evo's association window for timestamped trajectories, seconds.
    pub max_diff: f64,
    /// Delta of the per-second RPE, seconds.
    pub rpe_delta_s: f64,
}

impl Default for EvalOptions {
    fn default() -> Self {
        EvalOptions {
            align: Alignment::Sim3,
            max_diff: 0.01,
            rpe_delta_s: 1.0,
        }
    }
}

#[derive(Clone, Debug, Serialize)]
pub struct EvalReport {
    pub align: &'static str,
    /// Poses compared after association.
    pub poses: usize,
    pub scale: f64,
    pub ate: Stats,
    pub rpe_frame: Rpe,
    /// Absent without timestamps or with too short a sequence.
    pub rpe_second: Option<Rpe>,
    pub rpe_second_delta_s: f64,
    pub rpe_second_note: Option<String>,
    pub kitti: Option<KittiMetric>,
    pub kitti_note: Option<String>,
    /// The aligned estimate (associated poses), for plots.
    #[serde(skip)]
    pub gt_poses: Vec<Pose>,
    #[serde(skip)]
    pub est_aligned: Vec<Pose>,
}

/// Evaluates `est` against `gt`. Timestamped pairs are associated as evo
/// does; untimed ones must have equal lengths.
pub fn evaluate(gt: &Trajectory, est: &Trajectory, opts: &EvalOptions) -> Result<EvalReport> {
    let (g, e) = if gt.stamps.is_some() && est.stamps.is_some() {
        associate(gt, est, opts.max_diff)?
    } else {
        if gt.len() != est.len() {
            bail!("ground truth has {} poses, the estimate {}: untimed trajectories must match frame by frame", gt.len(), est.len());
        }
        (gt.clone(), est.clone())
    };
    let (est_aligned, sim) = align(&g.poses, &e.poses, opts.align)?;
    let ate = ate(&g.poses, &est_aligned)?;
    let rpe_frame = rpe_frames(&g.poses, &est_aligned, 1)?;
    let (rpe_second, rpe_second_note) = if gt.stamps.is_some() && est.stamps.is_some() {
        // The full estimate, aligned by the same transform (relative
        // motions only see its scale).
        let mut full = est.clone();
        full.poses = est
            .poses
            .iter()
            .map(|p| {
                let scaled = Pose {
                    r: p.r,
                    t: p.t.map(|v| v * sim.s),
                };
                Pose { r: sim.r, t: sim.t }.compose(&scaled)
            })
            .collect();
        match rpe_seconds(gt, &full, opts.rpe_delta_s) {
            Ok(r) => (Some(r), None),
            Err(err) => (None, Some(format!("{err:#}"))),
        }
    } else {
        (
            None,
            Some("no timestamps (give --times for KITTI files)".into()),
        )
    };
    let (kitti, kitti_note) = match kitti_metric(&g.poses, &e.poses) {
        Ok(k) => (Some(k), None),
        Err(err) => (None, Some(format!("{err:#}"))),
    };
    Ok(EvalReport {
        align: opts.align.name(),
        poses: g.len(),
        scale: sim.s,
        ate,
        rpe_frame,
        rpe_second,
        rpe_second_delta_s: opts.rpe_delta_s,
        rpe_second_note,
        kitti,
        kitti_note,
        gt_poses: g.poses,
        est_aligned,
    })
}
