//! The KITTI odometry devkit metric (t_err in %, r_err in deg/100 m), as
//! ported in DF-VO's `kitti_odometry.py`: both trajectories are expressed
//! relative to their first pose, the estimate gets the paper's single
//! whole-trajectory least-squares scale (`sum(x.y) / sum(x.x)` over
//! positions), then for every first frame in steps of 10 and every segment
//! length L, the first frame whose ground-truth path distance exceeds L
//! closes the segment, and the error `(P_a^-1 P_b)^-1 (Q_a^-1 Q_b)` is
//! divided by L.
//!
//! Sequences shorter than 100 m have no standard segment. Then the lengths
//! are shortened proportionally: L_k = k * (path length) / 10 for k = 1..8,
//! i.e. 10 %..80 % of the path, the same fractions that 100..800 m are of a
//! 1 km drive; the result says so (`shortened`).

// `!(x > 0.0)` is deliberate throughout: NaN must fail these checks.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use anyhow::{bail, Result};
use serde::Serialize;

use super::se3::{rotation_angle_acos, Pose};
use super::trajectory::dist;

pub const STANDARD_LENGTHS: [f64; 8] = [100.0, 200.0, 300.0, 400.0, 500.0, 600.0, 700.0, 800.0];
pub const STEP_FRAMES: usize = 10;

#[derive(Clone, Debug, Serialize)]
pub struct KittiMetric {
    /// Mean translational error over all segments, percent.
    pub t_err_percent: f64,
    /// Mean rotational error over all segments, degrees per 100 m.
    pub r_err_deg_per_100m: f64,
    pub segments: usize,
    /// Segment lengths used, metres.
    pub lengths_m: Vec<f64>,
    /// True when the sequence is shorter than 100 m and the lengths were
    /// shortened proportionally.
    pub shortened: bool,
    /// Ground-truth path length, metres.
    pub path_length_m: f64,
    /// The single scale applied to the estimate.
    pub scale: f64,
}

/// Segment lengths for a sequence whose ground-truth path is `path_len`.
pub fn segment_lengths(path_len: f64) -> (Vec<f64>, bool) {
    if path_len >= STANDARD_LENGTHS[0] {
        (STANDARD_LENGTHS.to_vec(), false)
    } else {
        ((1..=8).map(|k| k as f64 * path_len / 10.0).collect(), true)
    }
}

/// Computes the metric. `gt` and `est` are associated frame by frame.
pub fn kitti_metric(gt: &[Pose], est: &[Pose]) -> Result<KittiMetric> {
    if gt.len() != est.len() {
        bail!(
            "KITTI metric: {} ground-truth poses against {} estimated",
            gt.len(),
            est.len()
        );
    }
    if gt.len() < 2 {
        bail!("KITTI metric needs at least 2 poses");
    }
    // The devkit inverts with numpy.linalg.inv; KITTI's 7-digit rotations
    // are not orthonormal enough for a transpose to give the same r_err.
    let singular = || anyhow::anyhow!("KITTI metric: singular pose matrix");
    let g0 = gt[0].inverse_general().ok_or_else(singular)?;
    let e0 = est[0].inverse_general().ok_or_else(singular)?;
    let gt: Vec<Pose> = gt.iter().map(|p| g0.compose(p)).collect();
    let mut est: Vec<Pose> = est.iter().map(|p| e0.compose(p)).collect();
    let (mut xy, mut xx) = (0.0, 0.0);
    for (g, e) in gt.iter().zip(&est) {
        for k in 0..3 {
            xy += e.t[k] * g.t[k];
            xx += e.t[k] * e.t[k];
        }
    }
    if !(xx > 0.0) {
        bail!("KITTI metric: the estimate does not move, no scale can be fitted");
    }
    let scale = xy / xx;
    for e in &mut est {
        e.t = e.t.map(|v| v * scale);
    }
    let mut cum = vec![0.0];
    for w in gt.windows(2) {
        let last = cum[cum.len() - 1];
        cum.push(last + dist(&w[0].t, &w[1].t));
    }
    let path_length_m = cum[cum.len() - 1];
    if !(path_length_m > 0.0) {
        bail!("KITTI metric: the ground truth does not move");
    }
    let (lengths, shortened) = segment_lengths(path_length_m);
    let (mut t_sum, mut r_sum, mut segments) = (0.0, 0.0, 0usize);
    for first in (0..gt.len()).step_by(STEP_FRAMES) {
        for &len in &lengths {
            let Some(last) = (first..gt.len()).find(|&i| cum[i] > cum[first] + len) else {
                continue;
            };
            let dg = gt[first].relative_general(&gt[last]).ok_or_else(singular)?;
            let de = est[first]
                .relative_general(&est[last])
                .ok_or_else(singular)?;
            let err = de.inverse_general().ok_or_else(singular)?.compose(&dg);
            r_sum += rotation_angle_acos(&err.r) / len;
            t_sum += err.translation_norm() / len;
            segments += 1;
        }
    }
    if segments == 0 {
        bail!("KITTI metric: no segment fits in the sequence");
    }
    let n = segments as f64;
    Ok(KittiMetric {
        t_err_percent: t_sum / n * 100.0,
        r_err_deg_per_100m: (r_sum / n).to_degrees() * 100.0,
        segments,
        lengths_m: lengths,
        shortened,
        path_length_m,
        scale,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn short_sequences_get_proportional_segments() {
        let (l, short) = segment_lengths(60.0);
        assert!(short);
        assert_eq!(l.len(), 8);
        assert!((l[0] - 6.0).abs() < 1e-12 && (l[7] - 48.0).abs() < 1e-12);
        assert_eq!(segment_lengths(100.0), (STANDARD_LENGTHS.to_vec(), false));
    }

    #[test]
    fn a_perfect_estimate_at_another_scale_scores_zero() {
        let gt: Vec<Pose> = (0..60)
            .map(|i| {
                let yaw = i as f64 * 0.01;
                Pose {
                    r: [
                        [yaw.cos(), 0.0, yaw.sin()],
                        [0.0, 1.0, 0.0],
                        [-yaw.sin(), 0.0, yaw.cos()],
                    ],
                    t: [i as f64 * 0.1, 0.0, i as f64 * 2.0],
                }
            })
            .collect();
        let est: Vec<Pose> = gt
            .iter()
            .map(|p| Pose {
                r: p.r,
                t: p.t.map(|v| v * 0.25),
            })
            .collect();
        let m = kitti_metric(&gt, &est).unwrap();
        assert!((m.scale - 4.0).abs() < 1e-12);
        assert!(
            m.t_err_percent < 1e-9 && m.r_err_deg_per_100m < 1e-4,
            "{m:?}"
        );
        assert!(m.segments > 0 && !m.shortened);
    }
}
