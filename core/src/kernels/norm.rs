//! Instance normalisation without affine parameters (`F.instance_norm` defaults).
//!
//! Each plane (one `(n, c)` of an NCHW tensor) is normalised on its own:
//! `y = (x - mean) * inv_std` with `inv_std = 1 / sqrt(var + eps)` and the
//! biased variance `var = mean((x - mean)^2)` (two passes).
//!
//! Every plane sum is [`pairwise_sum`]: a binary split whose shape depends only
//! on the length, with sequential runs of at most [`PAIRWISE_BLOCK`] values
//! at the leaves, so the result is the same bits everywhere and the rounding
//! error grows with `log(len)` rather than `len` (planes are up to ~50k pixels).
//!
//! Backward (`y` is `x_hat`):
//! `dx += inv_std * ((dy - mean(dy)) - y * mean(dy * y))`.
//! Products and sums are plain `a * b + c` (two roundings, no `fmaf`); the
//! square root is `libm::sqrtf`.

use super::pool::Planes;
use crate::exec::{for_each_part, for_each_part2, split_count, Executor};

/// Leaves of [`pairwise_sum`] add up to this many values sequentially.
pub const PAIRWISE_BLOCK: usize = 16;

/// `sum_{i < len} f(i)` by a fixed pairwise tree: lengths up to
/// [`PAIRWISE_BLOCK`] are summed left to right; longer ones are split at
/// `len / 2` (floor) and the two halves' sums added (left + right).
pub fn pairwise_sum(len: usize, f: &impl Fn(usize) -> f32) -> f32 {
    fn go(start: usize, len: usize, f: &impl Fn(usize) -> f32) -> f32 {
        if len <= PAIRWISE_BLOCK {
            let mut s = 0.0;
            for i in start..start + len {
                s += f(i);
            }
            s
        } else {
            let half = len / 2;
            go(start, half, f) + go(start + half, len - half, f)
        }
    }
    go(0, len, f)
}

/// Why an instance-norm call was refused (nothing is written then).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum NormError {
    /// There are no planes or a plane is empty.
    ZeroSize,
    /// `eps` must be finite and positive (else a constant plane divides by zero).
    BadEps,
    /// A size product overflows `usize`.
    Overflow,
    /// A slice does not have the length the shape implies (`stats` is `2 * count`).
    LengthMismatch,
}

fn check(s: Planes, a: usize, b: usize, stats: usize) -> Result<usize, NormError> {
    if s.is_empty() {
        return Err(NormError::ZeroSize);
    }
    let n = s.len().ok_or(NormError::Overflow)?;
    if a != n || b != n || Some(stats) != s.count.checked_mul(2) {
        return Err(NormError::LengthMismatch);
    }
    Ok(s.h * s.w)
}

/// Normalises every plane of `x` into `y` and writes `stats[2p] = mean`,
/// `stats[2p + 1] = inv_std` of plane `p` (what the backward needs).
///
/// Requires `x.len() == y.len() == count * h * w`, `stats.len() == 2 * count`,
/// and `eps > 0` finite.
pub fn instance_norm_forward(shape: Planes, eps: f32, x: &[f32], y: &mut [f32], stats: &mut [f32]) -> Result<(), NormError> {
    let len = check(shape, x.len(), y.len(), stats.len())?;
    if !(eps.is_finite() && eps > 0.0) {
        return Err(NormError::BadEps);
    }
    let n = len as f32;
    for ((xp, yp), st) in x.chunks_exact(len).zip(y.chunks_exact_mut(len)).zip(stats.chunks_exact_mut(2)) {
        let mean = pairwise_sum(len, &|i| xp[i]) / n;
        let var = pairwise_sum(len, &|i| {
            let d = xp[i] - mean;
            d * d
        }) / n;
        let inv_std = 1.0 / libm::sqrtf(var + eps);
        for (o, &v) in yp.iter_mut().zip(xp) {
            *o = (v - mean) * inv_std;
        }
        st[0] = mean;
        st[1] = inv_std;
    }
    Ok(())
}

/// Adds the gradient of [`instance_norm_forward`] to `dx`, from its output `y`,
/// its `stats` and `dy` (all as written/required by the forward).
pub fn instance_norm_backward(shape: Planes, y: &[f32], stats: &[f32], dy: &[f32], dx: &mut [f32]) -> Result<(), NormError> {
    let len = check(shape, y.len(), dy.len(), stats.len())?;
    if dx.len() != y.len() {
        return Err(NormError::LengthMismatch);
    }
    let n = len as f32;
    for (((yp, gp), dxp), st) in y.chunks_exact(len).zip(dy.chunks_exact(len)).zip(dx.chunks_exact_mut(len)).zip(stats.chunks_exact(2)) {
        let inv_std = st[1];
        let mean_g = pairwise_sum(len, &|i| gp[i]) / n;
        let mean_gy = pairwise_sum(len, &|i| gp[i] * yp[i]) / n;
        for ((d, &g), &yv) in dxp.iter_mut().zip(gp).zip(yp) {
            *d += inv_std * ((g - mean_g) - yv * mean_gy);
        }
    }
    Ok(())
}

/// Planes per task for `exec`, or `None` to run on the calling thread: a
/// plane is never split (its sums are one pairwise tree), so tasks own
/// whole planes. `passes` is how often a plane is read.
fn planes_per_task(exec: &dyn Executor, shape: Planes, len: usize, passes: usize) -> Option<usize> {
    let tasks = split_count(exec, len.saturating_mul(shape.count).saturating_mul(passes)).min(shape.count);
    (tasks >= 2).then(|| shape.count.div_ceil(tasks))
}

/// [`instance_norm_forward`] split over `exec`'s workers by whole planes:
/// every plane is normalised by the same code, so the bits are the same.
pub fn instance_norm_forward_par(exec: &dyn Executor, shape: Planes, eps: f32, x: &[f32], y: &mut [f32], stats: &mut [f32]) -> Result<(), NormError> {
    let len = check(shape, x.len(), y.len(), stats.len())?;
    if !(eps.is_finite() && eps > 0.0) {
        return Err(NormError::BadEps);
    }
    let Some(per) = planes_per_task(exec, shape, len, 3) else { return instance_norm_forward(shape, eps, x, y, stats) };
    for_each_part2(exec, y, per * len, stats, per * 2, &|t, yp, st, _| {
        let count = st.len() / 2;
        let xp = &x[t * per * len..(t * per + count) * len];
        let _ = instance_norm_forward(Planes { count, ..shape }, eps, xp, yp, st);
    });
    Ok(())
}

/// [`instance_norm_backward`] split over `exec`'s workers by whole planes
/// (same bits).
pub fn instance_norm_backward_par(exec: &dyn Executor, shape: Planes, y: &[f32], stats: &[f32], dy: &[f32], dx: &mut [f32]) -> Result<(), NormError> {
    let len = check(shape, y.len(), dy.len(), stats.len())?;
    if dx.len() != y.len() {
        return Err(NormError::LengthMismatch);
    }
    let Some(per) = planes_per_task(exec, shape, len, 3) else { return instance_norm_backward(shape, y, stats, dy, dx) };
    for_each_part(exec, dx, per * len, &|t, dxp, _| {
        let count = dxp.len() / len;
        let (a, b) = (t * per * len, (t * per + count) * len);
        let _ = instance_norm_backward(Planes { count, ..shape }, &y[a..b], &stats[2 * t * per..2 * (t * per + count)], &dy[a..b], dxp);
    });
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::super::im2col::testutil::*;
    use super::*;

    fn naive(s: Planes, eps: f64, x: &[f64]) -> Vec<f64> {
        let len = s.h * s.w;
        let mut y = Vec::new();
        for p in x.chunks(len) {
            let mean = p.iter().sum::<f64>() / len as f64;
            let var = p.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>() / len as f64;
            y.extend(p.iter().map(|v| (v - mean) / libm::sqrt(var + eps)));
        }
        y
    }

    #[test]
    fn pairwise_sum_stays_exact_where_sequential_f32_saturates() {
        for len in [0usize, 1, 15, 16, 17, 100, 1001] {
            let want = (len * len.saturating_sub(1) / 2) as f32;
            assert_eq!(pairwise_sum(len, &|i| i as f32), want, "len {len}");
        }
        // Sequential f32 summation of these ones sticks at 2^24; the tree is exact.
        let len = (1 << 24) + 32;
        assert_eq!(pairwise_sum(len, &|_| 1.0), len as f32);
    }

    #[test]
    fn forward_and_backward_match_f64() {
        let eps = 1e-5;
        for s in [Planes { count: 3, h: 7, w: 9 }, Planes { count: 2, h: 1, w: 5 }, Planes { count: 1, h: 13, w: 11 }] {
            let x = random(s.len().unwrap(), 31, -2.0, 3.0);
            let mut y = vec![0.0; x.len()];
            let mut stats = vec![0.0; 2 * s.count];
            instance_norm_forward(s, eps as f32, &x, &mut y, &mut stats).unwrap();
            assert_close("y", &y, &naive(s, eps, &wide(&x)), 1e-5, 1e-5);
            let g = random(x.len(), 32, -1.0, 1.0);
            let mut dx = vec![0.0; x.len()];
            instance_norm_backward(s, &y, &stats, &g, &mut dx).unwrap();
            let want = central_diff(&wide(&x), 1e-4, |xv| dot(&naive(s, eps, xv), &wide(&g)));
            assert_close("dx", &dx, &want, 1e-4, 1e-4);
        }
    }

    #[test]
    fn constant_plane_is_finite() {
        let s = Planes { count: 1, h: 3, w: 3 };
        let x = [2.5f32; 9];
        let (mut y, mut st) = ([1.0f32; 9], [0.0f32; 2]);
        instance_norm_forward(s, 1e-5, &x, &mut y, &mut st).unwrap();
        assert!(y.iter().all(|&v| v == 0.0));
        let mut dx = [0.0f32; 9];
        instance_norm_backward(s, &y, &st, &[1.0; 9], &mut dx).unwrap();
        assert!(dx.iter().all(|v| v.is_finite()));
    }

    #[test]
    fn bad_eps_and_lengths_are_errors() {
        let s = Planes { count: 1, h: 2, w: 2 };
        let (mut y, mut st) = ([0.0f32; 4], [0.0f32; 2]);
        assert_eq!(instance_norm_forward(s, 0.0, &[1.0; 4], &mut y, &mut st), Err(NormError::BadEps));
        assert_eq!(instance_norm_forward(s, 1e-5, &[1.0; 4], &mut y, &mut [0.0]), Err(NormError::LengthMismatch));
        assert_eq!(instance_norm_backward(s, &y, &st, &[0.0; 4], &mut [0.0; 3]), Err(NormError::LengthMismatch));
    }
}
