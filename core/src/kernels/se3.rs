//! The SE(3) exponential as a left-multiplied pose update, and its
//! gradients: `T' = exp(xi^) T` for a batch of poses.
//!
//! Conventions (those of `refine::photometric`): a pose is row-major
//! `[R | t]` (12 f32, `X_t = R X_k + t`); the twist is `xi = (v, w)`,
//! TRANSLATION FIRST, `xi^ = [[w]x, v; 0, 0]`. With `theta = |w|`,
//! `W = [w]x`:
//!
//! `exp(xi^) = [Re | te]`, `Re = I + a W + b W^2`, `te = V v`,
//! `V = I + b W + c W^2`, `a = sin(theta)/theta`,
//! `b = (1 - cos(theta))/theta^2`, `c = (theta - sin(theta))/theta^3`.
//!
//! Below `theta = 0.5` the coefficients (and their derivatives) come from
//! their Taylor series to `theta^8` (truncation below 1e-8 relative), above
//! it from the closed forms through `libm` (the closed forms lose digits to
//! cancellation near 0 in f32). Both branches are the same function, so the
//! gradient is continuous across the switch to f32 rounding.
//!
//! Gradients: with `G = dL/dT'` (3x4), `dL/dT = Re^T G`; for the twist,
//! `dL/dv = V^T G_t` and, with `M = G T^T` (= dL/dRe), `N = G_t v^T`,
//! `dL/dw_k = w_k s + <a M + b N, E_k> + <C, E_k>` where `E_k = [e_k]x`,
//! `s = alpha <M, W> + beta <M, W^2> + beta <N, W> + gamma <N, W^2>`,
//! `C = B W^T + W^T B`, `B = b M + c N`, and `alpha, beta, gamma` are
//! `a'/theta, b'/theta, c'/theta`. Every multiply-add is `a * b + c`
//! (never fused); sums run in index order.

use super::KernelError;

type M3 = [[f32; 3]; 3];

/// `(a, b, c, alpha, beta, gamma)` of the module docs at `theta^2 = t2`.
fn coefficients(t2: f32) -> [f32; 6] {
    let theta = libm::sqrtf(t2);
    if theta < 0.5 {
        // Horner in t2.
        let series = |c: [f32; 5]| (((c[4] * t2 + c[3]) * t2 + c[2]) * t2 + c[1]) * t2 + c[0];
        [
            series([1.0, -1.0 / 6.0, 1.0 / 120.0, -1.0 / 5040.0, 1.0 / 362880.0]),
            series([0.5, -1.0 / 24.0, 1.0 / 720.0, -1.0 / 40320.0, 1.0 / 3628800.0]),
            series([1.0 / 6.0, -1.0 / 120.0, 1.0 / 5040.0, -1.0 / 362880.0, 1.0 / 39916800.0]),
            series([-1.0 / 3.0, 1.0 / 30.0, -1.0 / 840.0, 1.0 / 45360.0, -1.0 / 3991680.0]),
            series([-1.0 / 12.0, 1.0 / 180.0, -1.0 / 6720.0, 1.0 / 453600.0, -1.0 / 47900160.0]),
            series([-1.0 / 60.0, 1.0 / 1260.0, -1.0 / 60480.0, 1.0 / 4989600.0, -1.0 / 622702080.0]),
        ]
    } else {
        let (s, co) = (libm::sinf(theta), libm::cosf(theta));
        let t3 = t2 * theta;
        let (t4, t5) = (t2 * t2, t2 * t3);
        let a = s / theta;
        let b = (1.0 - co) / t2;
        let c = (theta - s) / t3;
        let alpha = (theta * co - s) / t3;
        let beta = (theta * s - 2.0 * (1.0 - co)) / t4;
        let gamma = ((1.0 - co) * theta - 3.0 * (theta - s)) / t5;
        [a, b, c, alpha, beta, gamma]
    }
}

fn skew(w: &[f32; 3]) -> M3 {
    [[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]]
}

fn mul(x: &M3, y: &M3) -> M3 {
    let mut o = [[0.0; 3]; 3];
    for (i, row) in o.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            *v = x[i][0] * y[0][j] + x[i][1] * y[1][j] + x[i][2] * y[2][j];
        }
    }
    o
}

fn transpose(x: &M3) -> M3 {
    let mut o = [[0.0; 3]; 3];
    for (i, row) in o.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            *v = x[j][i];
        }
    }
    o
}

fn inner(x: &M3, y: &M3) -> f32 {
    let mut s = 0.0;
    for i in 0..3 {
        for j in 0..3 {
            s += x[i][j] * y[i][j];
        }
    }
    s
}

/// `<A, [e_k]x>` for k = 0, 1, 2.
fn vee_inner(a: &M3) -> [f32; 3] {
    [a[2][1] - a[1][2], a[0][2] - a[2][0], a[1][0] - a[0][1]]
}

/// `I + p X + q Y`.
fn combo(p: f32, x: &M3, q: f32, y: &M3) -> M3 {
    let mut o = [[0.0; 3]; 3];
    for (i, row) in o.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            let id = if i == j { 1.0 } else { 0.0 };
            *v = id + p * x[i][j] + q * y[i][j];
        }
    }
    o
}

/// Everything one twist needs: `Re`, `V`, `W`, `W^2` and the coefficients.
struct Twist {
    v: [f32; 3],
    w: [f32; 3],
    wm: M3,
    w2: M3,
    re: M3,
    vm: M3,
    k: [f32; 6],
}

impl Twist {
    fn new(xi: &[f32]) -> Twist {
        let g = |i: usize| xi.get(i).copied().unwrap_or(f32::NAN);
        let (v, w) = ([g(0), g(1), g(2)], [g(3), g(4), g(5)]);
        let t2 = w[0] * w[0] + w[1] * w[1] + w[2] * w[2];
        let k = coefficients(t2);
        let wm = skew(&w);
        let w2 = mul(&wm, &wm);
        let re = combo(k[0], &wm, k[1], &w2);
        let vm = combo(k[1], &wm, k[2], &w2);
        Twist { v, w, wm, w2, re, vm, k }
    }
}

fn pose_at(pose: &[f32], i: usize, j: usize) -> f32 {
    pose.get(4 * i + j).copied().unwrap_or(f32::NAN)
}

fn check(frames: usize, xi: &[f32], pose: &[f32], other: usize) -> Result<(), KernelError> {
    if xi.len() != frames * 6 || pose.len() != frames * 12 || other != frames * 12 {
        return Err(KernelError::LengthMismatch);
    }
    Ok(())
}

/// `out[f] = exp(xi[f]^) pose[f]` for `frames` poses (`xi` `[frames, 6]`,
/// `pose` and `out` `[frames, 12]`).
#[allow(clippy::needless_range_loop)] // 3x4 index loops read clearer with indices
pub fn se3_left_update(frames: usize, xi: &[f32], pose: &[f32], out: &mut [f32]) -> Result<(), KernelError> {
    check(frames, xi, pose, out.len())?;
    for ((x, p), o) in xi.chunks_exact(6).zip(pose.chunks_exact(12)).zip(out.chunks_exact_mut(12)) {
        let tw = Twist::new(x);
        let te = [0, 1, 2].map(|i| tw.vm[i][0] * tw.v[0] + tw.vm[i][1] * tw.v[1] + tw.vm[i][2] * tw.v[2]);
        for i in 0..3 {
            for j in 0..4 {
                let mut s = tw.re[i][0] * pose_at(p, 0, j) + tw.re[i][1] * pose_at(p, 1, j) + tw.re[i][2] * pose_at(p, 2, j);
                if j == 3 {
                    s += te[i];
                }
                if let Some(d) = o.get_mut(4 * i + j) {
                    *d = s;
                }
            }
        }
    }
    Ok(())
}

/// Adds `dL/dpose = Re^T G` (per frame) to `dpose`.
pub fn se3_left_update_grad_pose(frames: usize, xi: &[f32], pose: &[f32], g: &[f32], dpose: &mut [f32]) -> Result<(), KernelError> {
    check(frames, xi, pose, g.len())?;
    if dpose.len() != g.len() {
        return Err(KernelError::LengthMismatch);
    }
    for ((x, gf), d) in xi.chunks_exact(6).zip(g.chunks_exact(12)).zip(dpose.chunks_exact_mut(12)) {
        let tw = Twist::new(x);
        for i in 0..3 {
            for j in 0..4 {
                let s = tw.re[0][i] * pose_at(gf, 0, j) + tw.re[1][i] * pose_at(gf, 1, j) + tw.re[2][i] * pose_at(gf, 2, j);
                if let Some(o) = d.get_mut(4 * i + j) {
                    *o += s;
                }
            }
        }
    }
    Ok(())
}

/// Adds `dL/dxi` (module docs) to `dxi`.
pub fn se3_left_update_grad_xi(frames: usize, xi: &[f32], pose: &[f32], g: &[f32], dxi: &mut [f32]) -> Result<(), KernelError> {
    check(frames, xi, pose, g.len())?;
    if dxi.len() != xi.len() {
        return Err(KernelError::LengthMismatch);
    }
    for (((x, p), gf), d) in xi.chunks_exact(6).zip(pose.chunks_exact(12)).zip(g.chunks_exact(12)).zip(dxi.chunks_exact_mut(6)) {
        let tw = Twist::new(x);
        let [a, b, c, alpha, beta, gamma] = tw.k;
        let gt = [pose_at(gf, 0, 3), pose_at(gf, 1, 3), pose_at(gf, 2, 3)];
        // M = G P^T (3x4 times 4x3), N = G_t v^T.
        let mut m = [[0.0f32; 3]; 3];
        let mut n = [[0.0f32; 3]; 3];
        for i in 0..3 {
            for j in 0..3 {
                m[i][j] = pose_at(gf, i, 0) * pose_at(p, j, 0)
                    + pose_at(gf, i, 1) * pose_at(p, j, 1)
                    + pose_at(gf, i, 2) * pose_at(p, j, 2)
                    + pose_at(gf, i, 3) * pose_at(p, j, 3);
                n[i][j] = gt[i] * tw.v[j];
            }
        }
        let s = alpha * inner(&m, &tw.wm) + beta * inner(&m, &tw.w2) + beta * inner(&n, &tw.wm) + gamma * inner(&n, &tw.w2);
        let mut am = [[0.0f32; 3]; 3];
        let mut bm = [[0.0f32; 3]; 3];
        for i in 0..3 {
            for j in 0..3 {
                am[i][j] = a * m[i][j] + b * n[i][j];
                bm[i][j] = b * m[i][j] + c * n[i][j];
            }
        }
        let wt = transpose(&tw.wm);
        let (bw, wb) = (mul(&bm, &wt), mul(&wt, &bm));
        let mut cm = [[0.0f32; 3]; 3];
        for i in 0..3 {
            for j in 0..3 {
                cm[i][j] = bw[i][j] + wb[i][j];
            }
        }
        let (ea, ec) = (vee_inner(&am), vee_inner(&cm));
        for i in 0..3 {
            let dv = tw.vm[0][i] * gt[0] + tw.vm[1][i] * gt[1] + tw.vm[2][i] * gt[2];
            if let Some(o) = d.get_mut(i) {
                *o += dv;
            }
            if let Some(o) = d.get_mut(3 + i) {
                *o += tw.w[i] * s + ea[i] + ec[i];
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    const POSE: [f32; 12] = [0.96, -0.2, 0.1, 0.3, 0.21, 0.97, -0.05, -0.2, -0.09, 0.07, 0.99, 1.1];

    fn loss(xi: &[f32; 6], pose: &[f32; 12], w: &[f32; 12]) -> f64 {
        let mut out = [0.0f32; 12];
        se3_left_update(1, xi, pose, &mut out).unwrap();
        out.iter().zip(w).map(|(o, w)| *o as f64 * *w as f64).sum()
    }

    #[test]
    fn zero_twist_is_the_identity_and_pure_translation_adds() {
        let mut out = [0.0f32; 12];
        se3_left_update(1, &[0.0; 6], &POSE, &mut out).unwrap();
        assert_eq!(out, POSE);
        se3_left_update(1, &[0.5, -1.0, 2.0, 0.0, 0.0, 0.0], &POSE, &mut out).unwrap();
        assert_eq!([out[3], out[7], out[11]], [POSE[3] + 0.5, POSE[7] - 1.0, POSE[11] + 2.0]);
    }

    #[test]
    fn gradients_match_central_differences_on_both_branches() {
        let w = [0.3, -0.7, 0.2, 1.1, 0.4, -0.5, 0.9, -0.3, 0.6, 0.2, -0.8, 0.5];
        for xi in [[0.1f32, -0.2, 0.05, 0.02, -0.03, 0.04], [0.3, 0.1, -0.2, 0.6, -0.4, 0.5]] {
            let mut dxi = [0.0f32; 6];
            let mut dp = [0.0f32; 12];
            se3_left_update_grad_xi(1, &xi, &POSE, &w, &mut dxi).unwrap();
            se3_left_update_grad_pose(1, &xi, &POSE, &w, &mut dp).unwrap();
            let h = 1e-2f32;
            for k in 0..6 {
                let (mut p, mut m) = (xi, xi);
                p[k] += h;
                m[k] -= h;
                let fd = (loss(&p, &POSE, &w) - loss(&m, &POSE, &w)) / (2.0 * h as f64);
                assert!((fd - dxi[k] as f64).abs() < 2e-3 * (1.0 + fd.abs()), "xi {xi:?} k {k}: {fd} vs {}", dxi[k]);
            }
            for k in 0..12 {
                let (mut p, mut m) = (POSE, POSE);
                p[k] += h;
                m[k] -= h;
                let fd = (loss(&xi, &p, &w) - loss(&xi, &m, &w)) / (2.0 * h as f64);
                assert!((fd - dp[k] as f64).abs() < 1e-4 * (1.0 + fd.abs()), "pose k {k}: {fd} vs {}", dp[k]);
            }
        }
    }

    #[test]
    fn the_two_coefficient_branches_meet() {
        let lo = coefficients(0.5f32 * 0.5 * (1.0 - 1e-6));
        let hi = coefficients(0.5f32 * 0.5 * (1.0 + 1e-6));
        for (l, h) in lo.iter().zip(&hi) {
            assert!((l - h).abs() < 2e-6 * (1.0 + l.abs()), "{lo:?} vs {hi:?}");
        }
    }

    #[test]
    fn wrong_lengths_are_errors() {
        let mut out = [0.0f32; 12];
        assert_eq!(se3_left_update(2, &[0.0; 6], &POSE, &mut out), Err(KernelError::LengthMismatch));
    }
}
