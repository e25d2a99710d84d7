//! Perspective-n-point (METHOD.md step 7): camera pose from 3-D points of
//! the reference frame and their pixels in the current frame.
//!
//! Hypotheses come from the minimal P3P solver inside RANSAC with an
//! adaptive iteration count and local optimisation of each new best; the
//! six-point DLT is kept as a linear initialiser for callers; the best one is refined by
//! Levenberg-Marquardt on the Huber-weighted reprojection error over SE(3).
//! Convention: `X_cam = R X + t` (OpenCV's `solvePnP`). Normalised image
//! coordinates in, so thresholds are `pixels / focal`.

use super::essential::{adaptive_iterations, sample_distinct};
use super::linalg::{self, Vec3};
use super::se3::Se3;
use super::{check_spread, GeometryError};
use crate::rng::Pcg32;

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PnpConfig {
    /// Reprojection threshold in normalised units (pixels / focal).
    pub threshold: f64,
    pub confidence: f64,
    pub max_iterations: u32,
    pub refine_rounds: u32,
    pub seed: u64,
}

impl PnpConfig {
    pub fn with_pixel_threshold(threshold_px: f64, mean_focal: f64) -> Self {
        PnpConfig { threshold: threshold_px / mean_focal, confidence: 0.99, max_iterations: 1000, refine_rounds: 2, seed: 0 }
    }
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PnpEstimate {
    pub pose: Se3,
    pub inliers: usize,
    pub iterations: u32,
}

/// Squared reprojection error (normalised units) of one point, infinite
/// when it is behind the camera.
pub fn reprojection_sq(pose: &Se3, x: &Vec3, obs: [f64; 2]) -> f64 {
    let c = pose.transform(x);
    if !(c[2] > 1e-12) {
        return f64::INFINITY;
    }
    let du = c[0] / c[2] - obs[0];
    let dv = c[1] / c[2] - obs[1];
    du * du + dv * dv
}

/// Linear pose from `K >= 6` correspondences (any subset given by `idx`).
pub fn dlt(world: &[Vec3], obs: &[[f64; 2]], idx: &[usize]) -> Option<Se3> {
    let n = idx.len();
    if n < 6 {
        return None;
    }
    let mut c = [0.0; 3];
    for &i in idx {
        c = linalg::add(&c, world.get(i)?);
    }
    c = linalg::scale(&c, 1.0 / n as f64);
    let mut spread = 0.0;
    for &i in idx {
        spread += linalg::norm(&linalg::sub(&world[i], &c));
    }
    let s = spread / n as f64;
    if !(s > 0.0 && s.is_finite()) {
        return None;
    }
    // Normal matrix A^T A of the 2n x 12 system, accumulated row by row.
    let mut ata = [[0.0f64; 12]; 12];
    for &i in idx {
        let xw = linalg::scale(&linalg::sub(&world[i], &c), 1.0 / s);
        let [u, v] = *obs.get(i)?;
        let h = [xw[0], xw[1], xw[2], 1.0];
        let mut r1 = [0.0f64; 12];
        let mut r2 = [0.0f64; 12];
        for k in 0..4 {
            r1[k] = h[k];
            r1[8 + k] = -u * h[k];
            r2[4 + k] = h[k];
            r2[8 + k] = -v * h[k];
        }
        for p in 0..12 {
            for q in 0..12 {
                ata[p][q] += r1[p] * r1[q] + r2[p] * r2[q];
            }
        }
    }
    let mut vmat = [[0.0f64; 12]; 12];
    let mut sig = [0.0f64; 12];
    linalg::svd_jacobi(&mut ata, &mut vmat, &mut sig);
    if !(sig[0] > 0.0) || sig[10] <= 1e-14 * sig[0] {
        return None;
    }
    let p: [f64; 12] = core::array::from_fn(|k| vmat[k][11]);
    // P' = [M | q] acts on normalised points; undo: P = P' [I/s, -c/s].
    let mut m = [[p[0], p[1], p[2]], [p[4], p[5], p[6]], [p[8], p[9], p[10]]];
    let mut q = [p[3], p[7], p[11]];
    m = linalg::mat_scale(&m, 1.0 / s);
    q = linalg::sub(&q, &linalg::mat_vec(&m, &c));
    if linalg::det(&m) < 0.0 {
        m = linalg::mat_scale(&m, -1.0);
        q = linalg::scale(&q, -1.0);
    }
    let (_, sv, _) = linalg::svd3(&m);
    let scale = (sv[0] + sv[1] + sv[2]) / 3.0;
    if !(scale > 0.0 && scale.is_finite()) {
        return None;
    }
    let r = linalg::nearest_rotation(&m);
    let t = linalg::scale(&q, 1.0 / scale);
    if !(linalg::is_finite_mat(&r) && t.iter().all(|x| x.is_finite())) {
        return None;
    }
    Some(Se3 { r, t })
}

/// Minimal P3P (Grunert's law-of-cosines formulation): up to four poses from
/// three correspondences. With depths `s2 = u s1`, `s3 = v s1`, the three
/// distance constraints reduce to a quadratic in `u` for each `v`; `u` is
/// eliminated by polynomial arithmetic (no tabulated coefficients), leaving
/// a quartic in `v`. Each positive solution gives camera-frame points, and
/// the pose follows by absolute orientation. Returns the count.
pub fn p3p(world: &[Vec3; 3], obs: &[[f64; 2]; 3], out: &mut [Se3; 4]) -> usize {
    let mut f = [[0.0f64; 3]; 3];
    for k in 0..3 {
        let Some(b) = linalg::normalized(&[obs[k][0], obs[k][1], 1.0]) else { return 0 };
        f[k] = b;
    }
    let d2 = |i: usize, j: usize| {
        let d = linalg::sub(&world[i], &world[j]);
        linalg::dot(&d, &d)
    };
    let (a2, b2, c2) = (d2(1, 2), d2(0, 2), d2(0, 1));
    if !(a2 > 0.0 && b2 > 0.0 && c2 > 0.0) {
        return 0;
    }
    let (ca, cb, cg) = (linalg::dot(&f[1], &f[2]), linalg::dot(&f[0], &f[2]), linalg::dot(&f[0], &f[1]));
    // q(v) = 1 + v^2 - 2 v cb;  K1 = 1 - (c2/b2) q;  K2 = v^2 - (a2/b2) q.
    let q = [1.0, -2.0 * cb, 1.0];
    let k1 = [1.0 - c2 / b2 * q[0], -c2 / b2 * q[1], -c2 / b2 * q[2]];
    let k2 = [-a2 / b2 * q[0], -a2 / b2 * q[1], 1.0 - a2 / b2 * q[2]];
    let nn = [k1[0] - k2[0], k1[1] - k2[1], k1[2] - k2[2]]; // u = N / D
    let dd = [2.0 * cg, -2.0 * ca];
    // N^2 - 2 cg N D + K1 D^2 = 0
    let mut n2 = [0.0; 5];
    super::poly::mul_1d(&nn, &nn, &mut n2);
    let mut nd = [0.0; 4];
    super::poly::mul_1d(&nn, &dd, &mut nd);
    let mut dsq = [0.0; 3];
    super::poly::mul_1d(&dd, &dd, &mut dsq);
    let mut k1d = [0.0; 5];
    super::poly::mul_1d(&k1, &dsq, &mut k1d);
    let mut quartic = [0.0; 5];
    for k in 0..5 {
        quartic[k] = n2[k] + k1d[k] - if k < 4 { 2.0 * cg * nd[k] } else { 0.0 };
    }
    let mut vs = [0.0; 10];
    let nv = super::poly::real_roots(&quartic, &mut vs);
    let mut count = 0;
    for &v in &vs[..nv] {
        let den = super::poly::eval_1d(&dd, v);
        if !(v > 0.0) || libm::fabs(den) < 1e-12 {
            continue;
        }
        let u = super::poly::eval_1d(&nn, v) / den;
        let g = 1.0 + u * u - 2.0 * u * cg;
        if !(u > 0.0) || !(g > 0.0) {
            continue;
        }
        let s1 = libm::sqrt(c2 / g);
        let cam = [linalg::scale(&f[0], s1), linalg::scale(&f[1], u * s1), linalg::scale(&f[2], v * s1)];
        if let Some(pose) = absolute_orientation(world, &cam) {
            if count < out.len() {
                out[count] = pose;
                count += 1;
            }
        }
    }
    count
}

/// The rigid motion with `cam_i = R world_i + t` best in least squares
/// (Kabsch / Horn by SVD of the cross-covariance).
pub fn absolute_orientation(world: &[Vec3; 3], cam: &[Vec3; 3]) -> Option<Se3> {
    let cw = linalg::scale(&linalg::add(&linalg::add(&world[0], &world[1]), &world[2]), 1.0 / 3.0);
    let cc = linalg::scale(&linalg::add(&linalg::add(&cam[0], &cam[1]), &cam[2]), 1.0 / 3.0);
    let mut h = [[0.0f64; 3]; 3]; // sum (cam - cc)(world - cw)^T
    for k in 0..3 {
        let a = linalg::sub(&cam[k], &cc);
        let b = linalg::sub(&world[k], &cw);
        for i in 0..3 {
            for j in 0..3 {
                h[i][j] += a[i] * b[j];
            }
        }
    }
    let r = linalg::nearest_rotation(&h);
    if !linalg::is_finite_mat(&r) {
        return None;
    }
    let t = linalg::sub(&cc, &linalg::mat_vec(&r, &cw));
    Some(Se3 { r, t })
}

fn check_inputs(world: &[Vec3], obs: &[[f64; 2]], mask: &[bool]) -> Result<(), GeometryError> {
    if world.len() != obs.len() || mask.len() != obs.len() {
        return Err(GeometryError::LengthMismatch);
    }
    if obs.len() < 6 {
        return Err(GeometryError::TooFewPoints);
    }
    if world.iter().any(|x| !x.iter().all(|v| v.is_finite())) {
        return Err(GeometryError::NonFinite);
    }
    check_spread(obs)?;
    // 3-D points must not all lie on one line (planar is fine for PnP, but
    // the DLT needs them non-coplanar: checked per sample by its rank test).
    let mut far = 0.0f64;
    for x in world {
        far = far.max(linalg::norm(&linalg::sub(x, &world[0])));
    }
    if !(far > 0.0) {
        return Err(GeometryError::Degenerate);
    }
    Ok(())
}

/// RANSAC + refinement; the mask marks the final inliers.
pub fn estimate(world: &[Vec3], obs: &[[f64; 2]], cfg: &PnpConfig, mask: &mut [bool]) -> Result<PnpEstimate, GeometryError> {
    if !(cfg.threshold > 0.0 && cfg.threshold.is_finite()) || !(cfg.confidence > 0.0 && cfg.confidence < 1.0) {
        return Err(GeometryError::BadConfig);
    }
    check_inputs(world, obs, mask)?;
    let n = obs.len();
    let thr2 = cfg.threshold * cfg.threshold;
    let mut rng = Pcg32::new(cfg.seed, 0x9e9_0001);
    let score = |pose: &Se3| -> (usize, f64) {
        let mut count = 0;
        let mut cost = 0.0;
        for (x, o) in world.iter().zip(obs) {
            let d = reprojection_sq(pose, x, *o);
            if d <= thr2 {
                count += 1;
                cost += d;
            } else {
                cost += thr2;
            }
        }
        (count, cost)
    };
    let mut best: Option<Se3> = None;
    let mut best_cost = f64::INFINITY;
    let mut needed = cfg.max_iterations;
    let mut iter = 0;
    let mut sols = [Se3::IDENTITY; 4];
    while iter < needed && iter < cfg.max_iterations {
        iter += 1;
        let Some(idx) = sample_distinct::<3>(&mut rng, n) else { break };
        let nsol = p3p(&idx.map(|i| world[i]), &idx.map(|i| obs[i]), &mut sols);
        for pose in &sols[..nsol] {
        let pose = *pose;
        let (mut count, mut cost) = score(&pose);
        if cost < best_cost {
            // Local optimisation (LO-RANSAC): a new best hypothesis is
            // refined on its inliers (the caller's mask is the scratch), which
            // rescues noisy DLT samples far better than more iterations.
            let mut pose = pose;
            let mut k = 0;
            for (m, (x, o)) in mask.iter_mut().zip(world.iter().zip(obs)) {
                *m = reprojection_sq(&pose, x, *o) <= thr2;
                k += *m as usize;
            }
            if k >= 3 {
                let refined = refine(&pose, world, obs, mask, cfg.threshold);
                let (c2, cost2) = score(&refined);
                if cost2 < cost {
                    pose = refined;
                    count = c2;
                    cost = cost2;
                }
            }
            best_cost = cost;
            best = Some(pose);
            needed = adaptive_iterations(cfg.confidence, count, n, 3, cfg.max_iterations);
        }
        }
    }
    let Some(mut pose) = best else { return Err(GeometryError::NoModel) };
    for _ in 0..cfg.refine_rounds {
        let mut count = 0;
        for (m, (x, o)) in mask.iter_mut().zip(world.iter().zip(obs)) {
            *m = reprojection_sq(&pose, x, *o) <= 9.0 * thr2;
            count += *m as usize;
        }
        if count < 6 {
            break;
        }
        pose = refine(&pose, world, obs, mask, cfg.threshold);
    }
    let mut inliers = 0;
    for (m, (x, o)) in mask.iter_mut().zip(world.iter().zip(obs)) {
        *m = reprojection_sq(&pose, x, *o) <= thr2;
        inliers += *m as usize;
    }
    if inliers < 6 {
        return Err(GeometryError::NoModel);
    }
    Ok(PnpEstimate { pose, inliers, iterations: iter })
}

/// Levenberg-Marquardt over SE(3) (left perturbation) on the Huber-weighted
/// reprojection errors of the masked points; analytic Jacobian.
pub fn refine(pose: &Se3, world: &[Vec3], obs: &[[f64; 2]], mask: &[bool], huber: f64) -> Se3 {
    let cost_of = |p: &Se3| -> f64 {
        let mut c = 0.0;
        for ((x, o), m) in world.iter().zip(obs).zip(mask) {
            if *m {
                let d = libm::sqrt(reprojection_sq(p, x, *o));
                c += if d <= huber { 0.5 * d * d } else { huber * (d - 0.5 * huber) };
            }
        }
        c
    };
    let mut cur = *pose;
    let mut cur_cost = cost_of(&cur);
    let mut lambda = 1e-4;
    for _ in 0..10 {
        let mut jtj = [[0.0f64; 6]; 6];
        let mut jtr = [0.0f64; 6];
        for ((x, o), m) in world.iter().zip(obs).zip(mask) {
            if !*m {
                continue;
            }
            let c = cur.transform(x);
            if !(c[2] > 1e-12) {
                continue;
            }
            let iz = 1.0 / c[2];
            let (u, v) = (c[0] * iz, c[1] * iz);
            let r = [u - o[0], v - o[1]];
            let d = libm::sqrt(r[0] * r[0] + r[1] * r[1]);
            let w = if d <= huber { 1.0 } else { huber / d };
            // d(u, v)/d(rho, omega) with dXc = rho + omega x Xc.
            let ju = [iz, 0.0, -u * iz, -u * v, 1.0 + u * u, -v];
            let jv = [0.0, iz, -v * iz, -(1.0 + v * v), u * v, u];
            for p in 0..6 {
                jtr[p] += w * (ju[p] * r[0] + jv[p] * r[1]);
                for q in 0..6 {
                    jtj[p][q] += w * (ju[p] * ju[q] + jv[p] * jv[q]);
                }
            }
        }
        let mut improved = false;
        for _ in 0..6 {
            let mut a = jtj;
            for p in 0..6 {
                a[p][p] += lambda * (jtj[p][p] + 1e-12);
            }
            let Some(dx) = linalg::solve(&a, &jtr.map(|g| -g)) else {
                lambda *= 10.0;
                continue;
            };
            let cand = Se3::exp(&dx).compose(&cur);
            let cand = Se3 { r: linalg::nearest_rotation(&cand.r), t: cand.t };
            let c = cost_of(&cand);
            if c < cur_cost {
                let rel = (cur_cost - c) / cur_cost.max(1e-300);
                cur = cand;
                cur_cost = c;
                lambda = (lambda * 0.3).max(1e-10);
                improved = rel > 1e-12;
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::se3::rotation_angle_deg;

    fn problem(n: usize, outliers: usize, world: &mut [Vec3], obs: &mut [[f64; 2]]) -> Se3 {
        let mut rng = Pcg32::new(11, 2);
        let truth = Se3::exp(&[0.2, -0.1, 0.9, 0.05, -0.08, 0.02]);
        for k in 0..n {
            world[k] = [rng.uniform(-3.0, 3.0) as f64, rng.uniform(-2.0, 2.0) as f64, rng.uniform(4.0, 15.0) as f64];
            let c = truth.transform(&world[k]);
            obs[k] = [c[0] / c[2], c[1] / c[2]];
            if k < outliers {
                obs[k] = [rng.uniform(-0.5, 0.5) as f64, rng.uniform(-0.4, 0.4) as f64];
            }
        }
        truth
    }

    #[test]
    fn recovers_pose_with_outliers() {
        let mut w = [[0.0; 3]; 100];
        let mut o = [[0.0; 2]; 100];
        let truth = problem(100, 30, &mut w, &mut o);
        let mut mask = [false; 100];
        let est = estimate(&w, &o, &PnpConfig::with_pixel_threshold(1.0, 500.0), &mut mask).unwrap();
        assert!(rotation_angle_deg(&est.pose.r, &truth.r) < 1e-6);
        assert!(linalg::norm(&linalg::sub(&est.pose.t, &truth.t)) < 1e-6);
        assert!(est.inliers >= 70);
    }

    #[test]
    fn p3p_contains_the_true_pose() {
        let mut w = [[0.0; 3]; 100];
        let mut o = [[0.0; 2]; 100];
        let truth = problem(100, 0, &mut w, &mut o);
        let mut sols = [Se3::IDENTITY; 4];
        let n = p3p(&[w[0], w[1], w[2]], &[o[0], o[1], o[2]], &mut sols);
        assert!(n >= 1);
        let best = sols[..n].iter().map(|s| rotation_angle_deg(&s.r, &truth.r)).fold(f64::INFINITY, f64::min);
        assert!(best < 1e-7, "{best}");
    }

    #[test]
    fn degenerate_inputs_are_errors() {
        let cfg = PnpConfig::with_pixel_threshold(1.0, 500.0);
        let w = [[1.0, 2.0, 5.0]; 10];
        let o = [[0.1, 0.2]; 10];
        let mut m = [false; 10];
        assert_eq!(estimate(&w, &o, &cfg, &mut m).err(), Some(GeometryError::Degenerate));
        let mut m5 = [false; 5];
        assert_eq!(estimate(&w[..5], &o[..5], &cfg, &mut m5).err(), Some(GeometryError::TooFewPoints));
        let mut wn = [[0.0; 3]; 10];
        let mut on = [[0.0; 2]; 10];
        for k in 0..10 {
            wn[k] = [k as f64, (k * k) as f64 * 0.1, 5.0 + k as f64];
            on[k] = [0.01 * k as f64, 0.003 * (k * k) as f64];
        }
        wn[4][0] = f64::NAN;
        assert_eq!(estimate(&wn, &on, &cfg, &mut m).err(), Some(GeometryError::NonFinite));
    }
}
