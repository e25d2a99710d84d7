//! Max pooling with a square `k x k` window, stride and padding (the
//! ResNet stem's `max_pool2d(3, stride 2, padding 1)`), forward and backward.
//!
//! Padded positions count as `-inf` (they never win). Within a window the
//! scan is row-major and a later value wins only when strictly larger (or
//! NaN), so ties go to the first position in scan order, as PyTorch's CPU
//! kernel does; backward routes each output gradient to that position
//! (recomputed from the input, nothing saved), adding in output order.

use super::pool::{by_planes, Planes};
use crate::exec::Executor;

/// Geometry of a max pooling over `planes`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct MaxPoolParams {
    pub planes: Planes,
    pub k: usize,
    pub stride: usize,
    pub pad: usize,
}

/// Why a max-pool call was refused (nothing is written then).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MaxPoolError {
    /// A size, the window or the stride is zero.
    ZeroSize,
    /// `pad > k / 2` (PyTorch refuses it too: a window could be all padding).
    PadTooLarge,
    /// The padded plane is smaller than the window.
    TooSmall,
    /// A size product overflows `usize`.
    Overflow,
    /// A slice does not have the length the shape implies.
    LengthMismatch,
}

impl MaxPoolParams {
    /// Checks the geometry and returns the output planes.
    pub fn out(&self) -> Result<Planes, MaxPoolError> {
        let p = self.planes;
        if p.is_empty() || self.k == 0 || self.stride == 0 {
            return Err(MaxPoolError::ZeroSize);
        }
        if 2 * self.pad > self.k {
            return Err(MaxPoolError::PadTooLarge);
        }
        let (hp, wp) = (p.h + 2 * self.pad, p.w + 2 * self.pad);
        if hp < self.k || wp < self.k {
            return Err(MaxPoolError::TooSmall);
        }
        let o = p.with_size((hp - self.k) / self.stride + 1, (wp - self.k) / self.stride + 1);
        o.len().ok_or(MaxPoolError::Overflow)?;
        p.len().ok_or(MaxPoolError::Overflow)?;
        Ok(o)
    }

    fn check(&self, x_len: usize, y_len: usize) -> Result<Planes, MaxPoolError> {
        let o = self.out()?;
        if self.planes.len() != Some(x_len) || o.len() != Some(y_len) {
            return Err(MaxPoolError::LengthMismatch);
        }
        Ok(o)
    }

    /// Index in the plane of the winner of output `(oy, ox)` and its value.
    #[inline]
    fn winner(&self, plane: &[f32], oy: usize, ox: usize) -> (usize, f32) {
        let (h, w) = (self.planes.h, self.planes.w);
        let y0 = (oy * self.stride) as isize - self.pad as isize;
        let x0 = (ox * self.stride) as isize - self.pad as isize;
        let mut best = (usize::MAX, f32::NEG_INFINITY);
        for ki in 0..self.k as isize {
            let y = y0 + ki;
            if y < 0 || y >= h as isize {
                continue;
            }
            for kj in 0..self.k as isize {
                let x = x0 + kj;
                if x < 0 || x >= w as isize {
                    continue;
                }
                let i = y as usize * w + x as usize;
                let v = plane.get(i).copied().unwrap_or(f32::NEG_INFINITY);
                if best.0 == usize::MAX || v > best.1 || v.is_nan() && !best.1.is_nan() {
                    best = (i, v);
                }
            }
        }
        best
    }
}

/// `y = max_pool2d(x, k, stride, pad)`.
pub fn max_pool_forward(p: &MaxPoolParams, x: &[f32], y: &mut [f32]) -> Result<(), MaxPoolError> {
    let o = p.check(x.len(), y.len())?;
    let (pin, pout) = (p.planes.h * p.planes.w, o.h * o.w);
    for (plane, out) in x.chunks_exact(pin).zip(y.chunks_exact_mut(pout)) {
        for oy in 0..o.h {
            for ox in 0..o.w {
                if let Some(v) = out.get_mut(oy * o.w + ox) {
                    *v = p.winner(plane, oy, ox).1;
                }
            }
        }
    }
    Ok(())
}

/// `dx += d max_pool2d / dx . dy` (each `dy` goes to its window's winner).
pub fn max_pool_backward(p: &MaxPoolParams, x: &[f32], dy: &[f32], dx: &mut [f32]) -> Result<(), MaxPoolError> {
    let o = p.check(x.len(), dy.len())?;
    if dx.len() != x.len() {
        return Err(MaxPoolError::LengthMismatch);
    }
    let (pin, pout) = (p.planes.h * p.planes.w, o.h * o.w);
    for ((plane, g), d) in x.chunks_exact(pin).zip(dy.chunks_exact(pout)).zip(dx.chunks_exact_mut(pin)) {
        for oy in 0..o.h {
            for ox in 0..o.w {
                let (i, _) = p.winner(plane, oy, ox);
                if let (Some(t), Some(&gv)) = (d.get_mut(i), g.get(oy * o.w + ox)) {
                    *t += gv;
                }
            }
        }
    }
    Ok(())
}

/// [`max_pool_forward`] split over `exec` by planes (same bits).
pub fn max_pool_forward_par(exec: &dyn Executor, p: &MaxPoolParams, x: &[f32], y: &mut [f32]) -> Result<(), MaxPoolError> {
    let o = p.check(x.len(), y.len())?;
    let pin = p.planes.h * p.planes.w;
    let work = y.len().saturating_mul(p.k * p.k);
    by_planes(exec, p.planes.count, o.h * o.w, work, y, &|p0, count, part| {
        let sub = MaxPoolParams { planes: Planes { count, ..p.planes }, ..*p };
        let _ = max_pool_forward(&sub, &x[p0 * pin..(p0 + count) * pin], part);
    });
    Ok(())
}

/// [`max_pool_backward`] split over `exec` by planes: each `dy` goes to a
/// winner in its own plane (same bits).
pub fn max_pool_backward_par(exec: &dyn Executor, p: &MaxPoolParams, x: &[f32], dy: &[f32], dx: &mut [f32]) -> Result<(), MaxPoolError> {
    let o = p.check(x.len(), dy.len())?;
    if dx.len() != x.len() {
        return Err(MaxPoolError::LengthMismatch);
    }
    let (pin, pout) = (p.planes.h * p.planes.w, o.h * o.w);
    let work = dy.len().saturating_mul(p.k * p.k);
    by_planes(exec, p.planes.count, pin, work, dx, &|p0, count, part| {
        let sub = MaxPoolParams { planes: Planes { count, ..p.planes }, ..*p };
        let _ = max_pool_backward(&sub, &x[p0 * pin..(p0 + count) * pin], &dy[p0 * pout..(p0 + count) * pout], part);
    });
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn max_pool_3x3_s2_p1_matches_a_direct_window_scan_and_routes_gradients_to_first_max() {
        // 1 plane 4x5 with a tie (two 9s) in the first window.
        let x = [9.0, 1.0, 2.0, 3.0, 4.0, 9.0, 0.0, -1.0, 7.0, 5.0, 1.0, 1.0, 1.0, 1.0, 8.0, 0.0, 2.0, 3.0, 6.0, 0.0];
        let p = MaxPoolParams { planes: Planes { count: 1, h: 4, w: 5 }, k: 3, stride: 2, pad: 1 };
        let o = p.out().unwrap();
        assert_eq!((o.h, o.w), (2, 3));
        let mut y = [0.0; 6];
        max_pool_forward(&p, &x, &mut y).unwrap();
        assert_eq!(y, [9.0, 7.0, 7.0, 9.0, 7.0, 8.0]);
        let mut dx = [0.0; 20];
        max_pool_backward(&p, &x, &[1.0, 2.0, 3.0, 4.0, 5.0, 6.0], &mut dx).unwrap();
        // The first window's tie (x[0] and x[5]) goes to x[0]; x[5] wins
        // the window below it; the 7 at x[8] wins three windows.
        assert_eq!(dx[0], 1.0);
        assert_eq!(dx[5], 4.0);
        assert_eq!(dx[8], 2.0 + 3.0 + 5.0);
        assert_eq!(dx[14], 6.0);
        assert_eq!(dx.iter().sum::<f32>(), 21.0);
    }
}
