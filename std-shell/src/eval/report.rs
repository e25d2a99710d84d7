//! The whole trajectory evaluation of `ovo eval`: association, alignment,
//! ATE, RPE per frame and per second, and the KITTI devkit metric, in one
//! serialisable report.

// `!(x > y)` is deliberate: it also rejects NaN, which `x <= y` would let through.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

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
/// Ratio of the estimate's extent to the ground truth's beyond which the
/// estimate is degenerate: a run that collapsed to a point (all fallbacks
/// from a lost start) or diverged (a scale that ran away). Between the
/// two, any error is a measurement; beyond, an alignment would "fit" the
/// estimate with a scale such as 1e-104 and print numbers that mean nothing.
pub const DEGENERATE_EXTENT_RATIO: f64 = 1e6;

/// RMS distance of the positions from their mean.
fn extent(poses: &[Pose]) -> f64 {
    let n = poses.len().max(1) as f64;
    let mut m = [0.0; 3];
    for p in poses {
        for (mk, tk) in m.iter_mut().zip(&p.t) {
            *mk += tk / n;
        }
    }
    let ss: f64 = poses.iter().map(|p| (0..3).map(|k| (p.t[k] - m[k]) * (p.t[k] - m[k])).sum::<f64>()).sum();
    (ss / n).sqrt()
}

/// Refuses an estimate that no error measure can describe: a non-finite
/// pose, an estimate that does not move while the ground truth does, or
/// one whose extent is more than [`DEGENERATE_EXTENT_RATIO`] times smaller
/// or larger than the ground truth's.
pub fn check_not_degenerate(gt: &[Pose], est: &[Pose]) -> Result<()> {
    if let Some(i) = est.iter().position(|p| !p.is_finite()) {
        bail!("degenerate estimate: pose {i} is not finite");
    }
    let (g, e) = (extent(gt), extent(est));
    if !(g > 0.0) {
        return Ok(()); // a static ground truth: alignment says what it can
    }
    if !(e > 0.0) {
        bail!("degenerate estimate: it does not move (all {} positions equal) while the ground truth spans {g:.3} m (rms about its mean); no error is meaningful", est.len());
    }
    let ratio = e / g;
    if ratio < 1.0 / DEGENERATE_EXTENT_RATIO {
        bail!("degenerate estimate: it collapsed to a point ({e:.3e} m rms extent against the ground truth's {g:.3} m, ratio {ratio:.1e}); no error is meaningful");
    }
    if ratio > DEGENERATE_EXTENT_RATIO {
        bail!("degenerate estimate: it diverged ({e:.3e} m rms extent against the ground truth's {g:.3} m, ratio {ratio:.1e}); no error is meaningful");
    }
    Ok(())
}

pub fn evaluate(gt: &Trajectory, est: &Trajectory, opts: &EvalOptions) -> Result<EvalReport> {
    let (g, e) = if gt.stamps.is_some() && est.stamps.is_some() {
        associate(gt, est, opts.max_diff)?
    } else {
        if gt.len() != est.len() {
            bail!("ground truth has {} poses, the estimate {}: untimed trajectories must match frame by frame", gt.len(), est.len());
        }
        (gt.clone(), est.clone())
    };
    check_not_degenerate(&g.poses, &e.poses)?;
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
