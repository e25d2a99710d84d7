//! Absolute trajectory error: per-pose translation error after alignment
//! (evo `ape` with `translation_part`).

use anyhow::{bail, Result};

use super::se3::Pose;
use super::stats::Stats;
use super::trajectory::dist;

/// Per-pose position errors between associated, already aligned poses.
pub fn ate_errors(gt: &[Pose], est_aligned: &[Pose]) -> Result<Vec<f64>> {
    if gt.len() != est_aligned.len() {
        bail!(
            "ATE: {} ground-truth poses against {} estimated",
            gt.len(),
            est_aligned.len()
        );
    }
    Ok(gt
        .iter()
        .zip(est_aligned)
        .map(|(g, e)| dist(&g.t, &e.t))
        .collect())
}

pub fn ate(gt: &[Pose], est_aligned: &[Pose]) -> Result<Stats> {
    Ok(Stats::of(&ate_errors(gt, est_aligned)?))
}
