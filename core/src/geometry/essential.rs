//! Relative pose from normalised correspondences: five-point RANSAC with an
//! adaptive iteration count and Sampson error, cheirality to choose among
//! the four decompositions (OpenCV's `recoverPose`), and a Levenberg-
//! Marquardt refinement of (R, t) on the Sampson error of the inliers.
//!
//! Convention: `X1 = R X0 + t`, `|t| = 1`, `E = [t]x R`, `x1^T E x0 = 0`.
//! No allocation: the caller owns the inlier mask.

use super::five_point;
use super::linalg::{self, Mat3, Vec3};
use super::se3::{so3_exp, Se3};
use super::triangulation::triangulate_pair;
use super::{check_spread, GeometryError};
use crate::rng::Pcg32;

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EssentialConfig {
    /// Inlier threshold on the Sampson distance, in normalised units
    /// (pixels / focal). OpenCV's default is 1 px.
    pub threshold: f64,
    /// RANSAC confidence that drives the adaptive iteration count.
    pub confidence: f64,
    pub max_iterations: u32,
    /// Levenberg-Marquardt rounds on the inliers after RANSAC (0: off).
    pub refine_rounds: u32,
    /// Points farther than this (in units of the baseline) count as behind
    /// in the cheirality test, like OpenCV's `distanceThresh` of 50.
    pub max_depth: f64,
    /// Cheirality: fewer final inliers in front of both cameras than this
    /// fraction of the Sampson inliers is a failure. DF-VO's tracker uses
    /// 0.1 to trigger its PnP fallback; the default 0 keeps OpenCV's
    /// `recoverPose` behaviour (on the synthetic set 0.1 turns 4 small-
    /// baseline problems into failures, since far points count as behind).
    pub min_front_fraction: f64,
    pub seed: u64,
}

impl EssentialConfig {
    /// OpenCV-like defaults for a threshold given in pixels.
    pub fn with_pixel_threshold(threshold_px: f64, mean_focal: f64) -> Self {
        EssentialConfig {
            threshold: threshold_px / mean_focal,
            confidence: 0.999,
            max_iterations: 1000,
            refine_rounds: 2,
            max_depth: 50.0,
            min_front_fraction: 0.0,
            seed: 0,
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EssentialEstimate {
    pub e: Mat3,
    /// `X1 = R X0 + t`, unit `t`.
    pub pose: Se3,
    /// Inliers of the final model that are also in front of both cameras.
    pub inliers: usize,
    /// RANSAC hypotheses drawn.
    pub iterations: u32,
}

/// Squared Sampson distance of one correspondence to `E`.
pub fn sampson_sq(e: &Mat3, p0: [f64; 2], p1: [f64; 2]) -> f64 {
    let x0 = [p0[0], p0[1], 1.0];
    let x1 = [p1[0], p1[1], 1.0];
    let ex0 = linalg::mat_vec(e, &x0);
    let etx1 = linalg::mat_t_vec(e, &x1);
    let num = linalg::dot(&x1, &ex0);
    let den = ex0[0] * ex0[0] + ex0[1] * ex0[1] + etx1[0] * etx1[0] + etx1[1] * etx1[1];
    if den > 0.0 {
        num * num / den
    } else {
        f64::INFINITY
    }
}

/// `E = [t]x R`.
pub fn essential_from_pose(pose: &Se3) -> Mat3 {
    linalg::mat_mul(&linalg::skew(&pose.t), &pose.r)
}

/// Validates inputs shared by the two-view estimators.
pub fn check_pairs(x0: &[[f64; 2]], x1: &[[f64; 2]], mask: &[bool], minimal: usize) -> Result<(), GeometryError> {
    if x0.len() != x1.len() || mask.len() != x0.len() {
        return Err(GeometryError::LengthMismatch);
    }
    if x0.len() < minimal {
        return Err(GeometryError::TooFewPoints);
    }
    check_spread(x0)?;
    check_spread(x1)?;
    Ok(())
}

/// RANSAC iterations needed for `confidence` at inlier ratio `w`, sample size `s`.
pub fn adaptive_iterations(confidence: f64, inliers: usize, n: usize, s: i32, max: u32) -> u32 {
    if n == 0 || inliers == 0 {
        return max;
    }
    let w = inliers as f64 / n as f64;
    let ws = libm::pow(w, s as f64);
    if ws >= 1.0 - 1e-15 {
        return 1;
    }
    let num = libm::log(1.0 - confidence);
    let den = libm::log(1.0 - ws);
    if !(den < 0.0) {
        return max;
    }
    let k = libm::ceil(num / den);
    if k.is_finite() && k < max as f64 {
        (k as u32).max(1)
    } else {
        max
    }
}

/// Draws `K` distinct indices below `n`; `None` when `n < K` (or `n` does
/// not fit the generator), so a caller's mistake cannot loop forever.
pub fn sample_distinct<const K: usize>(rng: &mut Pcg32, n: usize) -> Option<[usize; K]> {
    if n < K || n > u32::MAX as usize {
        return None;
    }
    let mut s = [0usize; K];
    let mut k = 0;
    while k < K {
        let c = rng.below(n as u32) as usize;
        if !s[..k].contains(&c) {
            s[k] = c;
            k += 1;
        }
    }
    Some(s)
}

/// Inlier count and truncated Sampson cost (MSAC) of `e` over all points.
fn score(e: &Mat3, x0: &[[f64; 2]], x1: &[[f64; 2]], thr2: f64) -> (usize, f64) {
    score_bounded(e, x0, x1, thr2, f64::INFINITY).unwrap_or((0, f64::INFINITY))
}

/// `score`, abandoned (`None`) once the cost exceeds `bound`: a hypothesis
/// that cannot beat the best one is not scored to the end.
fn score_bounded(e: &Mat3, x0: &[[f64; 2]], x1: &[[f64; 2]], thr2: f64, bound: f64) -> Option<(usize, f64)> {
    let mut count = 0;
    let mut cost = 0.0;
    for (p0, p1) in x0.iter().zip(x1.iter()) {
        let d = sampson_sq(e, *p0, *p1);
        if d <= thr2 {
            count += 1;
            cost += d;
        } else {
            cost += thr2;
        }
        if cost > bound {
            return None;
        }
    }
    Some((count, cost))
}

/// Full pipeline: RANSAC, recoverPose, refinement; the mask marks the final
/// inliers in front of both cameras.
pub fn estimate(
    x0: &[[f64; 2]],
    x1: &[[f64; 2]],
    cfg: &EssentialConfig,
    mask: &mut [bool],
) -> Result<EssentialEstimate, GeometryError> {
    if !(cfg.threshold > 0.0 && cfg.threshold.is_finite()) || !(cfg.confidence > 0.0 && cfg.confidence < 1.0) {
        return Err(GeometryError::BadConfig);
    }
    check_pairs(x0, x1, mask, 5)?;
    let n = x0.len();
    let thr2 = cfg.threshold * cfg.threshold;
    let mut rng = Pcg32::new(cfg.seed, 0x5e55_e17a);
    let mut best_e = [[0.0; 3]; 3];
    let mut best_count = 0usize;
    let mut best_cost = f64::INFINITY;
    let mut needed = cfg.max_iterations;
    let mut iter = 0u32;
    let mut sols = [[[0.0; 3]; 3]; 10];
    while iter < needed && iter < cfg.max_iterations {
        iter += 1;
        let Some(idx) = sample_distinct::<5>(&mut rng, n) else { break };
        let s0 = idx.map(|i| x0[i]);
        let s1 = idx.map(|i| x1[i]);
        let ns = five_point::solve(&s0, &s1, &mut sols);
        for e in &sols[..ns] {
            let Some((count, cost)) = score_bounded(e, x0, x1, thr2, best_cost) else { continue };
            if cost < best_cost {
                best_cost = cost;
                best_count = count;
                best_e = *e;
                needed = adaptive_iterations(cfg.confidence, count, n, 5, cfg.max_iterations);
            }
        }
    }
    if best_count < 5 {
        return Err(GeometryError::NoModel);
    }
    for (m, (p0, p1)) in mask.iter_mut().zip(x0.iter().zip(x1.iter())) {
        *m = sampson_sq(&best_e, *p0, *p1) <= thr2;
    }
    let mut pose = recover_pose(&best_e, x0, x1, mask, cfg.max_depth)?;
    let mut e = essential_from_pose(&pose);
    for _ in 0..cfg.refine_rounds {
        // Refine on the points within 3 sigma of the inlier residuals (sigma
        // from their median, 1.4826 * MAD): chance outliers inside the RANSAC
        // threshold would otherwise bias a noise-free or low-noise fit.
        let med = median_residual(&e, x0, x1, thr2);
        // With noise comparable to the threshold, points are instead taken
        // from a window of WIDE thresholds under a Huber loss, so the fit is
        // not truncated to the points that already agree with the model.
        let (window, huber) = if 4.4478 * med < 0.5 * cfg.threshold {
            let tight = (4.4478 * med).max(cfg.threshold * 1e-6);
            (tight, tight)
        } else {
            (WIDE * cfg.threshold, cfg.threshold)
        };
        for (m, (p0, p1)) in mask.iter_mut().zip(x0.iter().zip(x1.iter())) {
            *m = sampson_sq(&e, *p0, *p1) <= window * window;
        }
        pose = refine(&pose, x0, x1, mask, huber);
        e = essential_from_pose(&pose);
    }
    let mut inliers = 0;
    let mut sampson_inliers = 0;
    for (m, (p0, p1)) in mask.iter_mut().zip(x0.iter().zip(x1.iter())) {
        let fits = sampson_sq(&e, *p0, *p1) <= thr2;
        sampson_inliers += fits as usize;
        *m = fits && in_front(*p0, *p1, &pose, cfg.max_depth);
        inliers += *m as usize;
    }
    if inliers == 0 || (inliers as f64) <= cfg.min_front_fraction * sampson_inliers as f64 {
        return Err(GeometryError::Cheirality);
    }
    Ok(EssentialEstimate { e, pose, inliers, iterations: iter })
}

/// Refinement window in thresholds when the noise is not small.
const WIDE: f64 = 3.0;

/// Median Sampson distance of the points within `thr2`, by bisection on
/// the count (no buffer needed; 30 halvings give it to 1e-9 of the threshold).
fn median_residual(e: &Mat3, x0: &[[f64; 2]], x1: &[[f64; 2]], thr2: f64) -> f64 {
    let total = score(e, x0, x1, thr2).0;
    let (mut lo, mut hi) = (0.0f64, thr2);
    for _ in 0..30 {
        let mid = 0.5 * (lo + hi);
        let below = x0.iter().zip(x1.iter()).filter(|(a, b)| sampson_sq(e, **a, **b) <= mid).count();
        if 2 * below >= total {
            hi = mid;
        } else {
            lo = mid;
        }
    }
    libm::sqrt(hi)
}

/// True when the mid-point of the correspondence lies in front of both
/// cameras and closer than `max_depth` baselines.
pub fn in_front(p0: [f64; 2], p1: [f64; 2], pose: &Se3, max_depth: f64) -> bool {
    match triangulate_pair(p0, p1, pose) {
        Ok(x) => {
            let x1 = pose.transform(&x);
            x[2] > 0.0 && x1[2] > 0.0 && x[2] < max_depth && x1[2] < max_depth
        }
        Err(_) => false,
    }
}

/// The decomposition of `e` that puts the most masked points in front of
/// both cameras (OpenCV's `recoverPose`): `E = U diag(1,1,0) V^T`,
/// `R = U W V^T` or `U W^T V^T`, `t = +-u3`.
pub fn recover_pose(e: &Mat3, x0: &[[f64; 2]], x1: &[[f64; 2]], mask: &[bool], max_depth: f64) -> Result<Se3, GeometryError> {
    if !linalg::is_finite_mat(e) {
        return Err(GeometryError::NonFinite);
    }
    let (mut u, _s, mut v) = linalg::svd3(e);
    if linalg::det(&u) < 0.0 {
        for row in u.iter_mut() {
            for x in row.iter_mut() {
                *x = -*x;
            }
        }
    }
    if linalg::det(&v) < 0.0 {
        for row in v.iter_mut() {
            for x in row.iter_mut() {
                *x = -*x;
            }
        }
    }
    let w: Mat3 = [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]];
    let vt = linalg::transpose(&v);
    let r1 = linalg::mat_mul(&linalg::mat_mul(&u, &w), &vt);
    let r2 = linalg::mat_mul(&linalg::mat_mul(&u, &linalg::transpose(&w)), &vt);
    let t: Vec3 = [u[0][2], u[1][2], u[2][2]];
    let cands = [
        Se3 { r: r1, t },
        Se3 { r: r1, t: linalg::scale(&t, -1.0) },
        Se3 { r: r2, t },
        Se3 { r: r2, t: linalg::scale(&t, -1.0) },
    ];
    let mut best = 0;
    let mut best_good = 0usize;
    for (k, c) in cands.iter().enumerate() {
        let mut good = 0;
        for ((p0, p1), m) in x0.iter().zip(x1.iter()).zip(mask.iter()) {
            if *m && in_front(*p0, *p1, c, max_depth) {
                good += 1;
            }
        }
        if good > best_good {
            best_good = good;
            best = k;
        }
    }
    if best_good == 0 {
        return Err(GeometryError::Cheirality);
    }
    Ok(cands[best])
}

/// Signed Sampson distance (the residual whose square is `sampson_sq`).
fn sampson_signed(e: &Mat3, p0: [f64; 2], p1: [f64; 2]) -> f64 {
    let x0 = [p0[0], p0[1], 1.0];
    let x1 = [p1[0], p1[1], 1.0];
    let ex0 = linalg::mat_vec(e, &x0);
    let etx1 = linalg::mat_t_vec(e, &x1);
    let num = linalg::dot(&x1, &ex0);
    let den = ex0[0] * ex0[0] + ex0[1] * ex0[1] + etx1[0] * etx1[0] + etx1[1] * etx1[1];
    if den > 0.0 {
        num / libm::sqrt(den)
    } else {
        0.0
    }
}

/// Levenberg-Marquardt on the Huber-weighted Sampson distances of the masked
/// points over the 5-dof manifold: `R <- exp(w) R`, `t <- normalise(t + a b1 + b b2)`.
/// Returns the input pose when no step lowers the cost.
pub fn refine(pose: &Se3, x0: &[[f64; 2]], x1: &[[f64; 2]], mask: &[bool], huber: f64) -> Se3 {
    let cost_of = |p: &Se3| -> f64 {
        let e = essential_from_pose(p);
        let mut c = 0.0;
        for ((a, b), m) in x0.iter().zip(x1.iter()).zip(mask.iter()) {
            if *m {
                c += huber_cost(sampson_signed(&e, *a, *b), huber);
            }
        }
        c
    };
    let mut cur = *pose;
    let mut cur_cost = cost_of(&cur);
    let mut lambda = 1e-3;
    for _ in 0..10 {
        let e = essential_from_pose(&cur);
        let b1 = linalg::any_orthogonal(&cur.t);
        let b2 = linalg::cross(&cur.t, &b1);
        // dE along each of the five directions (first-order).
        let mut de = [[[0.0; 3]; 3]; 5];
        for k in 0..3 {
            let mut g = [0.0; 3];
            g[k] = 1.0;
            de[k] = linalg::mat_mul(&linalg::mat_mul(&linalg::skew(&cur.t), &linalg::skew(&g)), &cur.r);
        }
        de[3] = linalg::mat_mul(&linalg::skew(&b1), &cur.r);
        de[4] = linalg::mat_mul(&linalg::skew(&b2), &cur.r);
        let h = 1e-7;
        let mut eh = [[[0.0; 3]; 3]; 5];
        for k in 0..5 {
            for i in 0..3 {
                for j in 0..3 {
                    eh[k][i][j] = e[i][j] + h * de[k][i][j];
                }
            }
        }
        let mut jtj = [[0.0f64; 5]; 5];
        let mut jtr = [0.0f64; 5];
        for ((a, b), m) in x0.iter().zip(x1.iter()).zip(mask.iter()) {
            if !*m {
                continue;
            }
            let r = sampson_signed(&e, *a, *b);
            let w = huber_weight(r, huber);
            let mut jrow = [0.0; 5];
            for k in 0..5 {
                jrow[k] = (sampson_signed(&eh[k], *a, *b) - r) / h;
            }
            for p in 0..5 {
                jtr[p] += w * jrow[p] * r;
                for q in 0..5 {
                    jtj[p][q] += w * jrow[p] * jrow[q];
                }
            }
        }
        let mut improved = false;
        for _ in 0..6 {
            let mut a = jtj;
            for p in 0..5 {
                a[p][p] += lambda * (jtj[p][p] + 1e-12);
            }
            let rhs = jtr.map(|v| -v);
            let Some(d) = linalg::solve(&a, &rhs) else {
                lambda *= 10.0;
                continue;
            };
            let r = linalg::mat_mul(&so3_exp(&[d[0], d[1], d[2]]), &cur.r);
            let t = linalg::add(&cur.t, &linalg::add(&linalg::scale(&b1, d[3]), &linalg::scale(&b2, d[4])));
            let Some(t) = linalg::normalized(&t) else { break };
            let cand = Se3 { r: linalg::nearest_rotation(&r), t };
            let c = cost_of(&cand);
            if c < cur_cost {
                let rel = (cur_cost - c) / cur_cost.max(1e-300);
                cur = cand;
                cur_cost = c;
                lambda = (lambda * 0.3).max(1e-9);
                improved = rel > 1e-10;
                break;
            }
            lambda *= 10.0;
        }
        if !improved {
            break;
        }
    }
    cur
}

fn huber_cost(r: f64, k: f64) -> f64 {
    let a = libm::fabs(r);
    if a <= k {
        0.5 * r * r
    } else {
        k * (a - 0.5 * k)
    }
}

fn huber_weight(r: f64, k: f64) -> f64 {
    let a = libm::fabs(r);
    if a <= k {
        1.0
    } else {
        k / a
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::se3::{direction_angle_deg, rotation_angle_deg};

    fn synth_pub(n: usize, outliers: usize, seed: u64, x0: &mut [[f64; 2]], x1: &mut [[f64; 2]]) -> Se3 {
        let mut rng = Pcg32::new(seed, 9);
        let pose = Se3 {
            r: so3_exp(&[0.05, -0.1, 0.02]),
            t: linalg::normalized(&[0.3, -0.1, 1.0]).unwrap(),
        };
        for k in 0..n {
            let p = [rng.uniform(-3.0, 3.0) as f64, rng.uniform(-2.0, 2.0) as f64, rng.uniform(4.0, 20.0) as f64];
            let q = pose.transform(&p);
            x0[k] = [p[0] / p[2], p[1] / p[2]];
            x1[k] = [q[0] / q[2], q[1] / q[2]];
            if k < outliers {
                x1[k] = [rng.uniform(-0.5, 0.5) as f64, rng.uniform(-0.3, 0.3) as f64];
            }
        }
        pose
    }

    #[test]
    fn recovers_pose_with_thirty_percent_outliers() {
        let mut x0 = [[0.0; 2]; 200];
        let mut x1 = [[0.0; 2]; 200];
        let truth = synth_pub(200, 60, 1, &mut x0, &mut x1);
        let mut mask = [false; 200];
        let cfg = EssentialConfig::with_pixel_threshold(1.0, 500.0);
        let est = estimate(&x0, &x1, &cfg, &mut mask).unwrap();
        let (re, te) = (rotation_angle_deg(&est.pose.r, &truth.r), direction_angle_deg(&est.pose.t, &truth.t));
        assert!(re < 1e-4, "rot {re} dir {te} inl {}", est.inliers);
        assert!(direction_angle_deg(&est.pose.t, &truth.t) < 1e-3);
        assert!(est.inliers >= 135 && est.inliers <= 145, "{}", est.inliers);
    }

    #[test]
    fn same_input_same_bits() {
        let mut x0 = [[0.0; 2]; 100];
        let mut x1 = [[0.0; 2]; 100];
        synth_pub(100, 20, 5, &mut x0, &mut x1);
        let cfg = EssentialConfig::with_pixel_threshold(1.0, 500.0);
        let mut m = [false; 100];
        let a = estimate(&x0, &x1, &cfg, &mut m).unwrap();
        let b = estimate(&x0, &x1, &cfg, &mut m).unwrap();
        assert_eq!(a, b);
    }

    #[test]
    fn degenerate_inputs_are_errors() {
        let cfg = EssentialConfig::with_pixel_threshold(1.0, 500.0);
        let same = [[0.1, 0.1]; 20];
        let mut m = [false; 20];
        assert_eq!(estimate(&same, &same, &cfg, &mut m).err(), Some(GeometryError::Degenerate));
        let mut line = [[0.0; 2]; 20];
        for (k, p) in line.iter_mut().enumerate() {
            *p = [k as f64 * 0.01, k as f64 * 0.02];
        }
        assert_eq!(estimate(&line, &line, &cfg, &mut m).err(), Some(GeometryError::Degenerate));
        let mut nan = line;
        nan[3][1] = f64::NAN;
        assert_eq!(estimate(&nan, &line, &cfg, &mut m).err(), Some(GeometryError::NonFinite));
        let mut m4 = [false; 4];
        assert_eq!(estimate(&line[..4], &line[..4], &cfg, &mut m4).err(), Some(GeometryError::TooFewPoints));
    }
}
