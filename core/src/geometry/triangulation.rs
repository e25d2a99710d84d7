//! Mid-point triangulation (METHOD.md step 8, REMODE's `triangulatenNonLin`)
//! with its analytic backward, so the autodiff engine can use it as one op.
//!
//! Rays: `f_ref` in the reference frame from its centre, `f2 = R f_cur` the
//! other camera's ray rotated into the reference frame, starting at `t`
//! (the other centre in the reference frame). Least squares on
//! `lambda0 f_ref - (t + lambda1 f2)` gives the 2x2 system
//! `A lambda = b`, `A = [[f.f, -f.f2], [f.f2, -f2.f2]]`, `b = [t.f, t.f2]`,
//! and the point is the midpoint `(lambda0 f + t + lambda1 f2) / 2`.

use super::linalg::{self, Vec3};
use super::se3::Se3;
use super::GeometryError;

/// What backward needs from forward.
#[derive(Clone, Copy, Debug)]
pub struct Midpoint {
    pub point: Vec3,
    pub lambda: [f64; 2],
    a: [[f64; 2]; 2],
}

/// Forward: the mid-point. `Degenerate` when the rays are parallel (no
/// parallax: `det A` vanishes relative to the ray lengths) or not finite.
pub fn midpoint(f_ref: &Vec3, f2: &Vec3, t: &Vec3) -> Result<Midpoint, GeometryError> {
    let ff = linalg::dot(f_ref, f_ref);
    let fg = linalg::dot(f_ref, f2);
    let gg = linalg::dot(f2, f2);
    let a = [[ff, -fg], [fg, -gg]];
    let b = [linalg::dot(t, f_ref), linalg::dot(t, f2)];
    let det = a[0][0] * a[1][1] - a[0][1] * a[1][0];
    if !det.is_finite() || !(libm::fabs(det) > 1e-12 * ff * gg) {
        return Err(GeometryError::Degenerate);
    }
    let l0 = (b[0] * a[1][1] - a[0][1] * b[1]) / det;
    let l1 = (a[0][0] * b[1] - a[1][0] * b[0]) / det;
    let mut point = [0.0; 3];
    for k in 0..3 {
        point[k] = 0.5 * (l0 * f_ref[k] + t[k] + l1 * f2[k]);
    }
    if !point.iter().all(|x| x.is_finite()) {
        return Err(GeometryError::NonFinite);
    }
    Ok(Midpoint { point, lambda: [l0, l1], a })
}

/// Gradients of a loss with respect to the three inputs of `midpoint`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MidpointGrad {
    pub f_ref: Vec3,
    pub f2: Vec3,
    pub t: Vec3,
}

/// Backward: given `dL/dX`, the gradients for `f_ref`, `f2`, `t`
/// (implicit differentiation of `lambda = A^-1 b`).
pub fn midpoint_backward(f_ref: &Vec3, f2: &Vec3, t: &Vec3, fwd: &Midpoint, g_point: &Vec3) -> MidpointGrad {
    let [l0, l1] = fwd.lambda;
    let a = fwd.a;
    let mut gf = linalg::scale(g_point, 0.5 * l0);
    let mut gg = linalg::scale(g_point, 0.5 * l1);
    let mut gt = linalg::scale(g_point, 0.5);
    let gl = [0.5 * linalg::dot(g_point, f_ref), 0.5 * linalg::dot(g_point, f2)];
    // mu = A^-T gl
    let det = a[0][0] * a[1][1] - a[0][1] * a[1][0];
    let mu0 = (a[1][1] * gl[0] - a[1][0] * gl[1]) / det;
    let mu1 = (-a[0][1] * gl[0] + a[0][0] * gl[1]) / det;
    // b = [t.f, t.f2]
    for k in 0..3 {
        gt[k] += mu0 * f_ref[k] + mu1 * f2[k];
        gf[k] += mu0 * t[k];
        gg[k] += mu1 * t[k];
    }
    // gA = -mu lambda^T
    let ga = [[-mu0 * l0, -mu0 * l1], [-mu1 * l0, -mu1 * l1]];
    for k in 0..3 {
        gf[k] += 2.0 * ga[0][0] * f_ref[k] - ga[0][1] * f2[k] + ga[1][0] * f2[k];
        gg[k] += -ga[0][1] * f_ref[k] + ga[1][0] * f_ref[k] - 2.0 * ga[1][1] * f2[k];
    }
    MidpointGrad { f_ref: gf, f2: gg, t: gt }
}

/// Triangulates the normalised correspondence (`n0` in frame 0, `n1` in
/// frame 1) for the pose `X1 = R X0 + t`; the point is in frame 0.
pub fn triangulate_pair(n0: [f64; 2], n1: [f64; 2], pose: &Se3) -> Result<Vec3, GeometryError> {
    let inv = pose.inverse(); // frame 1 -> frame 0
    let f_ref = [n0[0], n0[1], 1.0];
    let f2 = linalg::mat_vec(&inv.r, &[n1[0], n1[1], 1.0]);
    Ok(midpoint(&f_ref, &f2, &inv.t)?.point)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exact_rays_meet_at_the_point() {
        let pose = Se3::exp(&[0.5, -0.1, 0.05, 0.02, -0.1, 0.03]);
        let x0 = [0.3, -0.2, 4.0];
        let x1 = pose.transform(&x0);
        let p = triangulate_pair([x0[0] / x0[2], x0[1] / x0[2]], [x1[0] / x1[2], x1[1] / x1[2]], &pose).unwrap();
        for k in 0..3 {
            assert!(libm::fabs(p[k] - x0[k]) < 1e-9);
        }
    }

    #[test]
    fn parallel_rays_are_degenerate() {
        let f = [0.1, 0.2, 1.0];
        assert_eq!(midpoint(&f, &f, &[1.0, 0.0, 0.0]).err(), Some(GeometryError::Degenerate));
    }

    #[test]
    fn backward_matches_central_differences() {
        let f = [0.1, -0.2, 1.0];
        let g = [-0.15, -0.18, 0.97];
        let t = [0.8, 0.05, -0.1];
        let w = [0.3, -1.2, 0.7]; // L = w . X
        let fwd = midpoint(&f, &g, &t).unwrap();
        let grad = midpoint_backward(&f, &g, &t, &fwd, &w);
        let loss = |f: &Vec3, g: &Vec3, t: &Vec3| linalg::dot(&w, &midpoint(f, g, t).unwrap().point);
        let h = 1e-6;
        for k in 0..3 {
            let mut fp = f;
            let mut fm = f;
            fp[k] += h;
            fm[k] -= h;
            let num = (loss(&fp, &g, &t) - loss(&fm, &g, &t)) / (2.0 * h);
            assert!(libm::fabs(num - grad.f_ref[k]) < 1e-6, "f_ref[{k}] {num} vs {}", grad.f_ref[k]);
            let mut gp = g;
            let mut gm = g;
            gp[k] += h;
            gm[k] -= h;
            let num = (loss(&f, &gp, &t) - loss(&f, &gm, &t)) / (2.0 * h);
            assert!(libm::fabs(num - grad.f2[k]) < 1e-6, "f2[{k}] {num} vs {}", grad.f2[k]);
            let mut tp = t;
            let mut tm = t;
            tp[k] += h;
            tm[k] -= h;
            let num = (loss(&f, &g, &tp) - loss(&f, &g, &tm)) / (2.0 * h);
            assert!(libm::fabs(num - grad.t[k]) < 1e-6, "t[{k}] {num} vs {}", grad.t[k]);
        }
    }
}
