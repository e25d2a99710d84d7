//! Relative pose error.
//!
//! Two definitions, each matching its reference tool:
//! - per frame: evo `rpe` with delta 1 frame (consecutive pairs),
//!   `E = (Q_i^-1 Q_j)^-1 (P_i^-1 P_j)`, translation norm and rotation
//!   angle (rotation-vector norm) in degrees;
//! - per second: TUM `evaluate_rpe.py --fixed_delta --delta 1
//!   --delta_unit s`, with its own closest-stamp matching against the full
//!   ground truth, its quirk of dropping pairs whose second index is the
//!   last estimate, its error `A B^-1` (A, B the estimated and true
//!   motions), and `arccos` angles. Errors are per `delta` seconds
//!   (m/s and deg/s for delta 1).

use anyhow::{bail, Result};
use serde::Serialize;

use super::se3::{rotation_angle, rotation_angle_acos, Pose};
use super::stats::Stats;
use super::trajectory::Trajectory;

#[derive(Clone, Debug, Serialize)]
pub struct Rpe {
    pub trans: Stats,
    /// Degrees.
    pub rot_deg: Stats,
}

/// evo-style RPE over index pairs `(i, i + delta)` taken every `delta`
/// frames (evo's default `all_pairs = false`).
pub fn rpe_frames(gt: &[Pose], est: &[Pose], delta: usize) -> Result<Rpe> {
    if gt.len() != est.len() {
        bail!(
            "RPE: {} ground-truth poses against {} estimated",
            gt.len(),
            est.len()
        );
    }
    if delta == 0 || gt.len() <= delta {
        bail!(
            "RPE: {} poses are too few for a delta of {} frames",
            gt.len(),
            delta
        );
    }
    let mut te = Vec::new();
    let mut re = Vec::new();
    let mut i = 0;
    while i + delta < gt.len() {
        let j = i + delta;
        let e = gt[i].relative(&gt[j]).relative(&est[i].relative(&est[j]));
        te.push(e.translation_norm());
        re.push(rotation_angle(&e.r).to_degrees());
        i += delta;
    }
    Ok(Rpe {
        trans: Stats::of(&te),
        rot_deg: Stats::of(&re),
    })
}

/// TUM's `find_closest_index` (a binary search that keeps the best seen;
/// reproduced exactly because its choice decides the pairs).
fn find_closest_index(list: &[f64], t: f64) -> usize {
    let mut beginning = 0usize;
    let mut difference = (list[0] - t).abs();
    let mut best = 0usize;
    let mut end = list.len();
    while beginning < end {
        let middle = (end + beginning) / 2;
        if (list[middle] - t).abs() < difference {
            difference = (list[middle] - t).abs();
            best = middle;
        }
        if t == list[middle] {
            return middle;
        } else if list[middle] > t {
            end = middle;
        } else {
            beginning = middle + 1;
        }
    }
    best
}

/// TUM `evaluate_rpe` with `--fixed_delta --delta_unit s` (no pair
/// sub-sampling: every pair is used, as with fewer than 10000 pairs).
pub fn rpe_seconds(gt: &Trajectory, est: &Trajectory, delta_s: f64) -> Result<Rpe> {
    let (Some(sg), Some(se)) = (&gt.stamps, &est.stamps) else {
        bail!("RPE per second needs timestamps on both trajectories")
    };
    if sg.len() < 2 || se.len() < 2 {
        bail!("RPE per second needs at least 2 poses in each trajectory");
    }
    let mut intervals: Vec<f64> = sg.windows(2).map(|w| w[1] - w[0]).collect();
    intervals.sort_by(f64::total_cmp);
    let m = intervals.len();
    let gt_interval = if m % 2 == 1 {
        intervals[m / 2]
    } else {
        0.5 * (intervals[m / 2 - 1] + intervals[m / 2])
    };
    let max_dt = 2.0 * gt_interval;
    let mut te = Vec::new();
    let mut re = Vec::new();
    for i in 0..se.len() {
        let j = find_closest_index(se, se[i] + delta_s);
        if j == se.len() - 1 {
            continue;
        }
        let g0 = find_closest_index(sg, se[i]);
        let g1 = find_closest_index(sg, se[j]);
        if (sg[g0] - se[i]).abs() > max_dt || (sg[g1] - se[j]).abs() > max_dt {
            continue;
        }
        // TUM's ominus(a, b) = a^-1 b, so its error44 is
        // (est_1^-1 est_0)^-1 (gt_1^-1 gt_0) = A B^-1 with A, B the
        // estimated and true motions from 0 to 1.
        // numpy.linalg.inv, as the script (matters for non-orthonormal input).
        let singular = || anyhow::anyhow!("RPE per second: singular pose matrix");
        let a = est.poses[i]
            .relative_general(&est.poses[j])
            .ok_or_else(singular)?;
        let b = gt.poses[g0]
            .relative_general(&gt.poses[g1])
            .ok_or_else(singular)?;
        let e = a.compose(&b.inverse_general().ok_or_else(singular)?);
        te.push(e.translation_norm());
        re.push(rotation_angle_acos(&e.r).to_degrees());
    }
    if te.len() < 2 {
        bail!("RPE per second: fewer than 2 pose pairs {delta_s} s apart (sequence too short or stamps do not match)");
    }
    Ok(Rpe {
        trans: Stats::of(&te),
        rot_deg: Stats::of(&re),
    })
}
