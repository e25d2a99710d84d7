//! The Schur-complement reduction of block-arrow normal equations and the
//! back-substitution, fused (one pass over the pixels, no `[6F, HW]`
//! intermediates), with their gradients.
//!
//! Layout of the Jacobian stack `jac` (`[8, F, HW]`, plane `q * F + f`):
//! planes `q = 0..6` hold `J_q`, the residual's derivative in pose
//! parameter `q` of frame `f` at each pixel; `q = 6` holds `c`, the
//! derivative in the pixel's own depth; `q = 7` the residual `r`. Pose
//! unknowns are ordered `a = q * F + f` (`n = 6F` of them). Per pixel `p`:
//! `v_a = J_a c_{f(a)}` (the pose-depth block), `h` the (damped) depth
//! diagonal and `gd` the depth gradient (inputs: the caller adds priors and
//! damping). Then
//!
//! `S_ab = (1 + lambda [a = b]) B_ab + epsilon [a = b] - C_ab`,
//! `B_ab = sum_p [f(a) = f(b)] J_a J_b`, `C_ab = sum_p (v_a / h) v_b`,
//! `g_a = sum_p J_a r_{f(a)} - (v_a / h) gd`,
//!
//! written as `[n, n + 1]` (`S`, then `g` as the last column), and the
//! back-substitution `drho_p = -(gd + sum_a v_a dx_a) / h`.
//!
//! Sums over pixels run in pixel order with one f32 accumulator per entry
//! (`acc = acc + x`, never fused); `C` is accumulated for `a <= b` and
//! mirrored, so `S` is exactly symmetric. Gradients are those of the
//! formulas above (the module's tests check them against central
//! differences).

// Index loops over the pose unknowns `a, b` mirror the formulas above.
#![allow(clippy::needless_range_loop)]

use super::linalg::MAX_SOLVE;
use super::KernelError;

/// Shape of one reduction: `frames` (`6 frames <= MAX_SOLVE`) and pixels.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SchurShape {
    pub frames: usize,
    pub pixels: usize,
}

impl SchurShape {
    /// Pose unknowns `6F`.
    pub fn n(&self) -> usize {
        6 * self.frames
    }

    /// `8 F HW`, the Jacobian stack's length.
    pub fn jac_len(&self) -> usize {
        8usize.saturating_mul(self.frames).saturating_mul(self.pixels)
    }

    pub fn check(&self, jac: usize, hdd: usize, gd: usize) -> Result<(), KernelError> {
        if self.frames == 0 || self.n() > MAX_SOLVE {
            return Err(KernelError::TooLarge);
        }
        if jac != self.jac_len() || hdd != self.pixels || gd != self.pixels {
            return Err(KernelError::LengthMismatch);
        }
        Ok(())
    }
}

/// One pixel's pose Jacobians, pose-depth block, depth values and residuals.
struct Pixel {
    j: [f32; MAX_SOLVE],
    v: [f32; MAX_SOLVE],
    c: [f32; MAX_SOLVE / 6],
    r: [f32; MAX_SOLVE / 6],
    h: f32,
    gd: f32,
}

fn pixel(s: &SchurShape, jac: &[f32], hdd: &[f32], gd: &[f32], p: usize) -> Pixel {
    let (f, hw) = (s.frames, s.pixels);
    let at = |q: usize, fr: usize| jac.get((q * f + fr) * hw + p).copied().unwrap_or(0.0);
    let mut px = Pixel { j: [0.0; MAX_SOLVE], v: [0.0; MAX_SOLVE], c: [0.0; MAX_SOLVE / 6], r: [0.0; MAX_SOLVE / 6], h: 1.0, gd: 0.0 };
    for fr in 0..f {
        px.c[fr] = at(6, fr);
        px.r[fr] = at(7, fr);
    }
    for a in 0..s.n() {
        let (q, fr) = (a / f, a % f);
        px.j[a] = at(q, fr);
        px.v[a] = px.j[a] * px.c[fr];
    }
    px.h = hdd.get(p).copied().unwrap_or(1.0);
    px.gd = gd.get(p).copied().unwrap_or(0.0);
    px
}

/// `out = [S | g]` (`[n, n + 1]`, module docs).
pub fn schur_reduce(s: &SchurShape, lambda: f32, epsilon: f32, jac: &[f32], hdd: &[f32], gd: &[f32], out: &mut [f32]) -> Result<(), KernelError> {
    s.check(jac.len(), hdd.len(), gd.len())?;
    let (n, f) = (s.n(), s.frames);
    if out.len() != n * (n + 1) {
        return Err(KernelError::LengthMismatch);
    }
    let mut b = [0.0f32; MAX_SOLVE * MAX_SOLVE];
    let mut c = [0.0f32; MAX_SOLVE * MAX_SOLVE];
    let mut g = [0.0f32; MAX_SOLVE];
    for p in 0..s.pixels {
        let px = pixel(s, jac, hdd, gd, p);
        let mut w = [0.0f32; MAX_SOLVE];
        for a in 0..n {
            w[a] = px.v[a] / px.h;
        }
        for a in 0..n {
            for bb in a..n {
                let i = a * MAX_SOLVE + bb;
                if a % f == bb % f {
                    b[i] += px.j[a] * px.j[bb];
                }
                c[i] += w[a] * px.v[bb];
            }
            g[a] += px.j[a] * px.r[a % f] - w[a] * px.gd;
        }
    }
    for a in 0..n {
        for bb in 0..n {
            let (lo, hi) = if a <= bb { (a, bb) } else { (bb, a) };
            let i = lo * MAX_SOLVE + hi;
            let diag = a == bb;
            let blk = if diag { (1.0 + lambda) * b[i] + epsilon } else { b[i] };
            if let Some(o) = out.get_mut(a * (n + 1) + bb) {
                *o = blk - c[i];
            }
        }
        if let Some(o) = out.get_mut(a * (n + 1) + n) {
            *o = g[a];
        }
    }
    Ok(())
}

/// Where [`schur_reduce_backward`] adds gradients (`None` skips one).
pub struct SchurGrads<'a> {
    pub jac: Option<&'a mut [f32]>,
    pub hdd: Option<&'a mut [f32]>,
    pub gd: Option<&'a mut [f32]>,
}

/// Adds `dL/d(jac, hdd, gd)` of [`schur_reduce`] given `gout = dL/d[S | g]`.
pub fn schur_reduce_backward(s: &SchurShape, lambda: f32, jac: &[f32], hdd: &[f32], gd: &[f32], gout: &[f32], grads: SchurGrads) -> Result<(), KernelError> {
    s.check(jac.len(), hdd.len(), gd.len())?;
    let (n, f, hw) = (s.n(), s.frames, s.pixels);
    if gout.len() != n * (n + 1) {
        return Err(KernelError::LengthMismatch);
    }
    let SchurGrads { jac: mut djac, hdd: mut dhdd, gd: mut dgd } = grads;
    if djac.as_ref().is_some_and(|d| d.len() != jac.len()) || dhdd.as_ref().is_some_and(|d| d.len() != hw) || dgd.as_ref().is_some_and(|d| d.len() != hw) {
        return Err(KernelError::LengthMismatch);
    }
    // Symmetrised dL/dS (G_ab + G_ba) and its block-part weights.
    let mut gs = [0.0f32; MAX_SOLVE * MAX_SOLVE];
    let mut gb = [0.0f32; MAX_SOLVE * MAX_SOLVE];
    let mut gg = [0.0f32; MAX_SOLVE];
    for a in 0..n {
        for bb in 0..n {
            let gab = gout.get(a * (n + 1) + bb).copied().unwrap_or(0.0);
            let gba = gout.get(bb * (n + 1) + a).copied().unwrap_or(0.0);
            let i = a * MAX_SOLVE + bb;
            gs[i] = gab + gba;
            let m = if a == bb {
                1.0 + lambda
            } else if a % f == bb % f {
                1.0
            } else {
                0.0
            };
            gb[i] = m * (gab + gba);
        }
        gg[a] = gout.get(a * (n + 1) + n).copied().unwrap_or(0.0);
    }
    for p in 0..hw {
        let px = pixel(s, jac, hdd, gd, p);
        let wants_q = djac.is_some() || dhdd.is_some();
        // q_a = sum_b (G_ab + G_ba) v_b.
        let mut q = [0.0f32; MAX_SOLVE];
        if wants_q {
            for a in 0..n {
                let mut acc = 0.0f32;
                for bb in 0..n {
                    acc += gs[a * MAX_SOLVE + bb] * px.v[bb];
                }
                q[a] = acc;
            }
        }
        if let Some(d) = dhdd.as_deref_mut() {
            let (mut vq, mut gv) = (0.0f32, 0.0f32);
            for a in 0..n {
                vq += px.v[a] * q[a];
                gv += gg[a] * px.v[a];
            }
            if let Some(o) = d.get_mut(p) {
                *o += (0.5 * vq + px.gd * gv) / (px.h * px.h);
            }
        }
        if let Some(d) = dgd.as_deref_mut() {
            let mut gv = 0.0f32;
            for a in 0..n {
                gv += gg[a] * px.v[a];
            }
            if let Some(o) = d.get_mut(p) {
                *o -= gv / px.h;
            }
        }
        if let Some(d) = djac.as_deref_mut() {
            let mut dc = [0.0f32; MAX_SOLVE / 6];
            let mut dr = [0.0f32; MAX_SOLVE / 6];
            for a in 0..n {
                let fa = a % f;
                let e = q[a] / px.h + gg[a] * px.gd / px.h;
                let mut blk = 0.0f32;
                for bb in (fa..n).step_by(f) {
                    blk += gb[a * MAX_SOLVE + bb] * px.j[bb];
                }
                let dj = blk - px.c[fa] * e + gg[a] * px.r[fa];
                if let Some(o) = d.get_mut(a * hw + p) {
                    *o += dj;
                }
                dc[fa] -= px.j[a] * e;
                dr[fa] += gg[a] * px.j[a];
            }
            for fr in 0..f {
                if let Some(o) = d.get_mut((6 * f + fr) * hw + p) {
                    *o += dc[fr];
                }
                if let Some(o) = d.get_mut((7 * f + fr) * hw + p) {
                    *o += dr[fr];
                }
            }
        }
    }
    Ok(())
}

/// `drho_p = -(gd_p + sum_a v_a dx_a) / h_p` (`dx` `[n]`).
pub fn back_substitute(s: &SchurShape, jac: &[f32], hdd: &[f32], gd: &[f32], dx: &[f32], out: &mut [f32]) -> Result<(), KernelError> {
    s.check(jac.len(), hdd.len(), gd.len())?;
    if dx.len() != s.n() || out.len() != s.pixels {
        return Err(KernelError::LengthMismatch);
    }
    for (p, o) in out.iter_mut().enumerate() {
        let px = pixel(s, jac, hdd, gd, p);
        let mut acc = px.gd;
        for (a, &x) in dx.iter().enumerate() {
            acc += px.v[a] * x;
        }
        *o = -(acc / px.h);
    }
    Ok(())
}

/// Where [`back_substitute_backward`] adds gradients (`None` skips one).
pub struct BackGrads<'a> {
    pub jac: Option<&'a mut [f32]>,
    pub hdd: Option<&'a mut [f32]>,
    pub gd: Option<&'a mut [f32]>,
    pub dx: Option<&'a mut [f32]>,
}

/// Adds the gradients of [`back_substitute`] given `g = dL/d drho` and the
/// forward output `drho`.
#[allow(clippy::too_many_arguments)]
pub fn back_substitute_backward(
    s: &SchurShape,
    jac: &[f32],
    hdd: &[f32],
    gd: &[f32],
    dx: &[f32],
    drho: &[f32],
    g: &[f32],
    grads: BackGrads,
) -> Result<(), KernelError> {
    s.check(jac.len(), hdd.len(), gd.len())?;
    let (n, f, hw) = (s.n(), s.frames, s.pixels);
    if dx.len() != n || drho.len() != hw || g.len() != hw {
        return Err(KernelError::LengthMismatch);
    }
    let BackGrads { jac: mut djac, hdd: mut dhdd, gd: mut dgd, dx: ddx } = grads;
    if djac.as_ref().is_some_and(|d| d.len() != jac.len())
        || dhdd.as_ref().is_some_and(|d| d.len() != hw)
        || dgd.as_ref().is_some_and(|d| d.len() != hw)
        || ddx.as_ref().is_some_and(|d| d.len() != n)
    {
        return Err(KernelError::LengthMismatch);
    }
    let mut acc_dx = [0.0f32; MAX_SOLVE];
    for p in 0..hw {
        let px = pixel(s, jac, hdd, gd, p);
        let gp = g.get(p).copied().unwrap_or(0.0);
        // d drho / d(gd) = -1/h, d drho / dh = -drho / h.
        let k = -(gp / px.h);
        if let Some(o) = dgd.as_deref_mut().and_then(|d| d.get_mut(p)) {
            *o += k;
        }
        if let Some(o) = dhdd.as_deref_mut().and_then(|d| d.get_mut(p)) {
            *o += k * drho.get(p).copied().unwrap_or(0.0);
        }
        if ddx.is_some() {
            for a in 0..n {
                acc_dx[a] += k * px.v[a];
            }
        }
        if let Some(d) = djac.as_deref_mut() {
            let mut dc = [0.0f32; MAX_SOLVE / 6];
            for (a, &x) in dx.iter().enumerate() {
                let fa = a % f;
                if let Some(o) = d.get_mut(a * hw + p) {
                    *o += k * px.c[fa] * x;
                }
                dc[fa] += k * px.j[a] * x;
            }
            for (fr, &v) in dc.iter().enumerate().take(f) {
                if let Some(o) = d.get_mut((6 * f + fr) * hw + p) {
                    *o += v;
                }
            }
        }
    }
    if let Some(d) = ddx {
        for (o, &v) in d.iter_mut().zip(&acc_dx) {
            *o += v;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Pcg32;

    const S: SchurShape = SchurShape { frames: 2, pixels: 5 };

    fn data() -> (Vec<f32>, Vec<f32>, Vec<f32>, Vec<f32>) {
        let mut rng = Pcg32::new(3, 9);
        let jac: Vec<f32> = (0..S.jac_len()).map(|_| rng.uniform(-1.0, 1.0)).collect();
        let hdd: Vec<f32> = (0..S.pixels).map(|_| rng.uniform(1.0, 2.0)).collect();
        let gd: Vec<f32> = (0..S.pixels).map(|_| rng.uniform(-1.0, 1.0)).collect();
        let dx: Vec<f32> = (0..S.n()).map(|_| rng.uniform(-1.0, 1.0)).collect();
        (jac, hdd, gd, dx)
    }

    /// Central difference (f32 kernel, f64 loss) of `loss` in element `i` of `x`.
    fn fd(x: &[f32], i: usize, loss: &dyn Fn(&[f32]) -> f64) -> f64 {
        let h = 1e-2f32;
        let (mut p, mut m) = (x.to_vec(), x.to_vec());
        p[i] += h;
        m[i] -= h;
        (loss(&p) - loss(&m)) / (2.0 * h as f64)
    }

    fn close(what: &str, got: f32, want: f64) {
        assert!((got as f64 - want).abs() < 2e-3 * (1.0 + want.abs()), "{what}: {got} vs {want}");
    }

    #[test]
    fn reduce_matches_the_dense_elimination() {
        let (jac, hdd, gd, _) = data();
        let n = S.n();
        let mut out = vec![0.0; n * (n + 1)];
        schur_reduce(&S, 0.1, 1e-3, &jac, &hdd, &gd, &mut out).unwrap();
        // Dense: S = Hpp - Hpd diag(1/h) Hpd^T, f64.
        let (f, hw) = (S.frames, S.pixels);
        let at = |q: usize, fr: usize, p: usize| jac[(q * f + fr) * hw + p] as f64;
        for a in 0..n {
            for b in 0..n {
                let mut want = 0.0;
                for p in 0..hw {
                    let (ja, jb) = (at(a / f, a % f, p), at(b / f, b % f, p));
                    if a % f == b % f {
                        want += ja * jb * if a == b { 1.1 } else { 1.0 };
                    }
                    want -= ja * at(6, a % f, p) * jb * at(6, b % f, p) / hdd[p] as f64;
                }
                if a == b {
                    want += 1e-3;
                }
                close(&format!("S[{a},{b}]"), out[a * (n + 1) + b], want);
                assert_eq!(out[a * (n + 1) + b], out[b * (n + 1) + a], "S symmetric");
            }
            let want: f64 = (0..hw).map(|p| at(a / f, a % f, p) * at(7, a % f, p) - at(a / f, a % f, p) * at(6, a % f, p) * gd[p] as f64 / hdd[p] as f64).sum();
            close(&format!("g[{a}]"), out[a * (n + 1) + n], want);
        }
    }

    #[test]
    fn reduce_gradients_match_central_differences() {
        let (jac, hdd, gd, _) = data();
        let n = S.n();
        let mut rng = Pcg32::new(5, 2);
        let w: Vec<f32> = (0..n * (n + 1)).map(|_| rng.uniform(-1.0, 1.0)).collect();
        let lam = 0.1;
        let loss = |j: &[f32], h: &[f32], g: &[f32]| {
            let mut out = vec![0.0; n * (n + 1)];
            schur_reduce(&S, lam, 1e-3, j, h, g, &mut out).unwrap();
            out.iter().zip(&w).map(|(a, b)| *a as f64 * *b as f64).sum::<f64>()
        };
        let (mut dj, mut dh, mut dg) = (vec![0.0; jac.len()], vec![0.0; hdd.len()], vec![0.0; gd.len()]);
        for which in 0..3 {
            let grads = match which {
                0 => SchurGrads { jac: Some(&mut dj), hdd: None, gd: None },
                1 => SchurGrads { jac: None, hdd: Some(&mut dh), gd: None },
                _ => SchurGrads { jac: None, hdd: None, gd: Some(&mut dg) },
            };
            schur_reduce_backward(&S, lam, &jac, &hdd, &gd, &w, grads).unwrap();
        }
        for i in 0..jac.len() {
            close(&format!("d jac[{i}]"), dj[i], fd(&jac, i, &|x| loss(x, &hdd, &gd)));
        }
        for i in 0..hdd.len() {
            close(&format!("d hdd[{i}]"), dh[i], fd(&hdd, i, &|x| loss(&jac, x, &gd)));
            close(&format!("d gd[{i}]"), dg[i], fd(&gd, i, &|x| loss(&jac, &hdd, x)));
        }
    }

    #[test]
    fn back_substitution_and_its_gradients_match() {
        let (jac, hdd, gd, dx) = data();
        let mut rng = Pcg32::new(8, 4);
        let w: Vec<f32> = (0..S.pixels).map(|_| rng.uniform(-1.0, 1.0)).collect();
        let run = |j: &[f32], h: &[f32], g: &[f32], x: &[f32]| {
            let mut out = vec![0.0; S.pixels];
            back_substitute(&S, j, h, g, x, &mut out).unwrap();
            out
        };
        let loss = |j: &[f32], h: &[f32], g: &[f32], x: &[f32]| run(j, h, g, x).iter().zip(&w).map(|(a, b)| *a as f64 * *b as f64).sum::<f64>();
        let drho = run(&jac, &hdd, &gd, &dx);
        let (mut dj, mut dh, mut dg, mut ddx) = (vec![0.0; jac.len()], vec![0.0; hdd.len()], vec![0.0; gd.len()], vec![0.0; dx.len()]);
        let grads = BackGrads { jac: Some(&mut dj), hdd: Some(&mut dh), gd: Some(&mut dg), dx: Some(&mut ddx) };
        back_substitute_backward(&S, &jac, &hdd, &gd, &dx, &drho, &w, grads).unwrap();
        for i in 0..jac.len() {
            close(&format!("d jac[{i}]"), dj[i], fd(&jac, i, &|x| loss(x, &hdd, &gd, &dx)));
        }
        for i in 0..hdd.len() {
            close(&format!("d hdd[{i}]"), dh[i], fd(&hdd, i, &|x| loss(&jac, x, &gd, &dx)));
            close(&format!("d gd[{i}]"), dg[i], fd(&gd, i, &|x| loss(&jac, &hdd, x, &dx)));
        }
        for i in 0..dx.len() {
            close(&format!("d dx[{i}]"), ddx[i], fd(&dx, i, &|x| loss(&jac, &hdd, &gd, x)));
        }
    }

    #[test]
    fn wrong_sizes_are_errors() {
        let (jac, hdd, gd, _) = data();
        let mut out = vec![0.0; 3];
        assert_eq!(schur_reduce(&S, 0.0, 1e-3, &jac, &hdd, &gd, &mut out), Err(KernelError::LengthMismatch));
        let big = SchurShape { frames: 5, pixels: 1 };
        assert_eq!(schur_reduce(&big, 0.0, 1e-3, &[0.0; 40], &[1.0], &[0.0], &mut [0.0; 930]), Err(KernelError::TooLarge));
    }
}
