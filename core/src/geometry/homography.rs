//! Homography between two views (normalised coordinates): four-point DLT
//! in RANSAC, least-squares DLT on the inliers, and the Sampson error used
//! both for scoring and for GRIC model selection. A homography explains
//! the matches of a rotation-only (or very low parallax) motion, where the
//! essential matrix is undefined; for a rotation `H = R` up to scale.
//! No buffers: inliers are recomputed on the fly.

use super::essential::{adaptive_iterations, sample_distinct};
use super::linalg::{self, Mat3};
use super::GeometryError;
use crate::rng::Pcg32;

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HomographyConfig {
    /// Sampson threshold in normalised units.
    pub threshold: f64,
    pub confidence: f64,
    pub max_iterations: u32,
    pub seed: u64,
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HomographyEstimate {
    /// `x1 ~ H x0`, unit Frobenius norm.
    pub h: Mat3,
    pub inliers: usize,
}

/// Squared Sampson distance of a correspondence to `H` (first-order
/// geometric error of the two algebraic equations `x1 x (H x0) = 0`).
pub fn sampson_sq(h: &Mat3, p0: [f64; 2], p1: [f64; 2]) -> f64 {
    let x0 = [p0[0], p0[1], 1.0];
    let hx = linalg::mat_vec(h, &x0);
    let (u1, v1) = (p1[0], p1[1]);
    let e = [hx[0] - u1 * hx[2], hx[1] - v1 * hx[2]];
    let j0 = [h[0][0] - u1 * h[2][0], h[0][1] - u1 * h[2][1], -hx[2], 0.0];
    let j1 = [h[1][0] - v1 * h[2][0], h[1][1] - v1 * h[2][1], 0.0, -hx[2]];
    let a = j0[0] * j0[0] + j0[1] * j0[1] + j0[2] * j0[2];
    let b = j0[0] * j1[0] + j0[1] * j1[1];
    let c = j1[0] * j1[0] + j1[1] * j1[1] + j1[3] * j1[3];
    let det = a * c - b * b;
    if !(det > 0.0) {
        return f64::INFINITY;
    }
    (c * e[0] * e[0] - 2.0 * b * e[0] * e[1] + a * e[1] * e[1]) / det
}

/// Accumulates one correspondence's two DLT rows into the 9x9 normal matrix.
fn accumulate(ata: &mut [[f64; 9]; 9], p0: [f64; 2], p1: [f64; 2]) {
    let x = [p0[0], p0[1], 1.0];
    let (u, v) = (p1[0], p1[1]);
    let r1 = [x[0], x[1], x[2], 0.0, 0.0, 0.0, -u * x[0], -u * x[1], -u * x[2]];
    let r2 = [0.0, 0.0, 0.0, x[0], x[1], x[2], -v * x[0], -v * x[1], -v * x[2]];
    for p in 0..9 {
        for q in 0..9 {
            ata[p][q] += r1[p] * r1[q] + r2[p] * r2[q];
        }
    }
}

/// Homography from a normal matrix: its smallest eigenvector. `None` when
/// the points do not determine it (second-smallest eigenvalue vanishing).
fn solve_normal(ata: &[[f64; 9]; 9]) -> Option<Mat3> {
    let mut a = *ata;
    let mut v = [[0.0f64; 9]; 9];
    let mut s = [0.0f64; 9];
    linalg::svd_jacobi(&mut a, &mut v, &mut s);
    if !(s[0] > 0.0) || s[7] <= 1e-14 * s[0] {
        return None;
    }
    let h = [[v[0][8], v[1][8], v[2][8]], [v[3][8], v[4][8], v[5][8]], [v[6][8], v[7][8], v[8][8]]];
    let n = linalg::frobenius(&h);
    if !(n > 0.0) || !linalg::is_finite_mat(&h) {
        return None;
    }
    Some(linalg::mat_scale(&h, 1.0 / n))
}

/// Four-point homography: the 8x8 linear system with `h33 = 1` (fast;
/// a homography with `h33 = 0` maps the origin to infinity, which cannot
/// occur between two images of the same points in front of both cameras).
pub fn from_four(x0: &[[f64; 2]; 4], x1: &[[f64; 2]; 4]) -> Option<Mat3> {
    let mut a = [[0.0f64; 8]; 8];
    let mut b = [0.0f64; 8];
    for k in 0..4 {
        let (x, y) = (x0[k][0], x0[k][1]);
        let (u, v) = (x1[k][0], x1[k][1]);
        a[2 * k] = [x, y, 1.0, 0.0, 0.0, 0.0, -u * x, -u * y];
        b[2 * k] = u;
        a[2 * k + 1] = [0.0, 0.0, 0.0, x, y, 1.0, -v * x, -v * y];
        b[2 * k + 1] = v;
    }
    let h = linalg::solve(&a, &b)?;
    let m = [[h[0], h[1], h[2]], [h[3], h[4], h[5]], [h[6], h[7], 1.0]];
    let n = linalg::frobenius(&m);
    if !(n > 0.0 && n.is_finite()) {
        return None;
    }
    Some(linalg::mat_scale(&m, 1.0 / n))
}

/// RANSAC (MSAC scoring) then a least-squares DLT on the inliers.
pub fn estimate(x0: &[[f64; 2]], x1: &[[f64; 2]], cfg: &HomographyConfig) -> Result<HomographyEstimate, GeometryError> {
    if x0.len() != x1.len() {
        return Err(GeometryError::LengthMismatch);
    }
    if x0.len() < 4 {
        return Err(GeometryError::TooFewPoints);
    }
    if !(cfg.threshold > 0.0) || !(cfg.confidence > 0.0 && cfg.confidence < 1.0) {
        return Err(GeometryError::BadConfig);
    }
    super::check_spread(x0)?;
    super::check_spread(x1)?;
    let n = x0.len();
    let thr2 = cfg.threshold * cfg.threshold;
    // MSAC cost, abandoned as soon as it exceeds `bound` (a hypothesis that
    // cannot win is not scored to the end).
    let score_bounded = |h: &Mat3, bound: f64| {
        let mut count = 0;
        let mut cost = 0.0;
        for (a, b) in x0.iter().zip(x1) {
            let d = sampson_sq(h, *a, *b);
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
    };
    let score = |h: &Mat3| score_bounded(h, f64::INFINITY).unwrap_or((0, f64::INFINITY));
    let mut rng = Pcg32::new(cfg.seed, 0x4040_4040);
    let mut best: Option<Mat3> = None;
    let mut best_cost = f64::INFINITY;
    let mut needed = cfg.max_iterations;
    let mut iter = 0;
    while iter < needed && iter < cfg.max_iterations {
        iter += 1;
        let Some(idx) = sample_distinct::<4>(&mut rng, n) else { break };
        let Some(h) = from_four(&idx.map(|i| x0[i]), &idx.map(|i| x1[i])) else { continue };
        let Some((count, cost)) = score_bounded(&h, best_cost) else { continue };
        if cost < best_cost {
            best_cost = cost;
            best = Some(h);
            needed = adaptive_iterations(cfg.confidence, count, n, 4, cfg.max_iterations);
        }
    }
    let Some(mut h) = best else { return Err(GeometryError::NoModel) };
    // Two rounds of least squares on the current inliers.
    for _ in 0..2 {
        let mut ata = [[0.0f64; 9]; 9];
        let mut k = 0;
        for (a, b) in x0.iter().zip(x1) {
            if sampson_sq(&h, *a, *b) <= thr2 {
                accumulate(&mut ata, *a, *b);
                k += 1;
            }
        }
        if k < 4 {
            break;
        }
        match solve_normal(&ata) {
            Some(h2) if score(&h2).1 <= score(&h).1 => h = h2,
            _ => break,
        }
    }
    let (inliers, _) = score(&h);
    if inliers < 4 {
        return Err(GeometryError::NoModel);
    }
    Ok(HomographyEstimate { h, inliers })
}

/// The rotation a homography stands for when it is one (`H ~ R`): scaled
/// so its singular values are ~1, `None` unless all three agree within
/// `tolerance` (relative) and the determinant is positive after sign fix.
pub fn as_rotation(h: &Mat3, tolerance: f64) -> Option<Mat3> {
    let (_, s, _) = linalg::svd3(h);
    if !(s[0] > 0.0) || s[2] < (1.0 - tolerance) * s[0] {
        return None;
    }
    let sign = if linalg::det(h) < 0.0 { -1.0 } else { 1.0 };
    Some(linalg::nearest_rotation(&linalg::mat_scale(h, sign)))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::se3::{rotation_angle_deg, so3_exp};

    #[test]
    fn rotation_only_motion_gives_a_rotation_homography() {
        let r = so3_exp(&[0.02, -0.05, 0.01]);
        let mut rng = Pcg32::new(4, 4);
        let mut x0 = [[0.0; 2]; 60];
        let mut x1 = [[0.0; 2]; 60];
        for k in 0..60 {
            let p = [rng.uniform(-1.0, 1.0) as f64, rng.uniform(-0.7, 0.7) as f64, 1.0];
            let q = linalg::mat_vec(&r, &p);
            x0[k] = [p[0], p[1]];
            x1[k] = [q[0] / q[2], q[1] / q[2]];
            if k < 10 {
                x1[k] = [rng.uniform(-1.0, 1.0) as f64, rng.uniform(-0.7, 0.7) as f64];
            }
        }
        let cfg = HomographyConfig { threshold: 0.002, confidence: 0.999, max_iterations: 1000, seed: 1 };
        let est = estimate(&x0, &x1, &cfg).unwrap();
        assert!(est.inliers >= 50);
        let rr = as_rotation(&est.h, 0.01).unwrap();
        assert!(rotation_angle_deg(&rr, &r) < 1e-6);
    }
}
