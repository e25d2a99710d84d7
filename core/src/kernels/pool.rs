//! 2x2 average pooling (stride 2) and nearest-neighbour x2 upsampling.
//!
//! Both act on independent `h x w` planes (an `[n, c, h, w]` tensor is `n * c`
//! planes). Pooling floors odd sizes as PyTorch's `avg_pool2d(2, stride=2)`:
//! the last row/column of an odd plane is dropped (and gets no gradient).
//!
//! Arithmetic: a pooled value is `((a + b) + c + d) * 0.25` over the window in
//! row-major order; its backward adds `dy * 0.25` to the four inputs. The
//! upsampling backward adds `((d00 + d01) + d10) + d11` to its source.
//! Backward functions accumulate into their gradient slice.

/// `count` independent planes of `h x w` f32, stored one after the other.
use crate::exec::{for_each_part, split_count, Executor};

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Planes {
    /// Number of planes (`n * c` for an NCHW tensor).
    pub count: usize,
    /// Plane height.
    pub h: usize,
    /// Plane width.
    pub w: usize,
}

impl Planes {
    /// Total f32 elements, or `None` on overflow.
    pub fn len(&self) -> Option<usize> {
        self.count.checked_mul(self.h)?.checked_mul(self.w)
    }
    /// True when there are no elements.
    pub fn is_empty(&self) -> bool {
        self.count == 0 || self.h == 0 || self.w == 0
    }
    /// The same planes resized to `h x w`.
    pub fn with_size(&self, h: usize, w: usize) -> Planes {
        Planes { count: self.count, h, w }
    }
}

/// Why a pooling/upsampling call was refused (nothing is written then).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PoolError {
    /// There are no planes or a plane is empty.
    ZeroSize,
    /// Pooling needs planes at least 2x2 (otherwise the output is empty).
    TooSmall,
    /// A size product overflows `usize`.
    Overflow,
    /// A slice does not have the length the shape implies.
    LengthMismatch,
}

/// The pooled shape: `h / 2 x w / 2` (floor).
pub fn avg_pool2_shape(x: Planes) -> Planes {
    x.with_size(x.h / 2, x.w / 2)
}

/// The upsampled shape: `2h x 2w`.
pub fn upsample_nearest2_shape(x: Planes) -> Planes {
    x.with_size(x.h.saturating_mul(2), x.w.saturating_mul(2))
}

fn lengths(x: Planes, y: Planes, xl: usize, yl: usize) -> Result<(), PoolError> {
    if x.is_empty() {
        return Err(PoolError::ZeroSize);
    }
    if y.is_empty() {
        return Err(PoolError::TooSmall);
    }
    let (Some(xn), Some(yn)) = (x.len(), y.len()) else { return Err(PoolError::Overflow) };
    if xn != xl || yn != yl {
        return Err(PoolError::LengthMismatch);
    }
    Ok(())
}

/// `y = avg_pool2d(x, 2, stride=2)` for `x` of shape `x` and `y` of
/// [`avg_pool2_shape`]`(x)`; needs `h >= 2` and `w >= 2`.
pub fn avg_pool2_forward(x_shape: Planes, x: &[f32], y: &mut [f32]) -> Result<(), PoolError> {
    let ys = avg_pool2_shape(x_shape);
    lengths(x_shape, ys, x.len(), y.len())?;
    let (w, ho, wo) = (x_shape.w, ys.h, ys.w);
    for (xp, yp) in x.chunks_exact(x_shape.h * w).zip(y.chunks_exact_mut(ho * wo)) {
        for (oy, yr) in yp.chunks_exact_mut(wo).enumerate() {
            let r0 = &xp[2 * oy * w..2 * oy * w + w];
            let r1 = &xp[(2 * oy + 1) * w..(2 * oy + 2) * w];
            for (ox, o) in yr.iter_mut().enumerate() {
                let j = 2 * ox;
                *o = (((r0[j] + r0[j + 1]) + r1[j]) + r1[j + 1]) * 0.25;
            }
        }
    }
    Ok(())
}

/// Adds the gradient of [`avg_pool2_forward`] to `dx` (shape `x_shape`) given `dy`.
pub fn avg_pool2_backward(x_shape: Planes, dy: &[f32], dx: &mut [f32]) -> Result<(), PoolError> {
    let ys = avg_pool2_shape(x_shape);
    lengths(x_shape, ys, dx.len(), dy.len())?;
    let (w, ho, wo) = (x_shape.w, ys.h, ys.w);
    for (dxp, dyp) in dx.chunks_exact_mut(x_shape.h * w).zip(dy.chunks_exact(ho * wo)) {
        for (oy, dyr) in dyp.chunks_exact(wo).enumerate() {
            for r in [2 * oy, 2 * oy + 1] {
                let row = &mut dxp[r * w..(r + 1) * w];
                for (pair, &g) in row.chunks_exact_mut(2).zip(dyr) {
                    let q = g * 0.25;
                    pair[0] += q;
                    pair[1] += q;
                }
            }
        }
    }
    Ok(())
}

/// `y = interpolate(x, scale_factor=2, mode="nearest")`: `y[2i + a, 2j + b] = x[i, j]`.
pub fn upsample_nearest2_forward(x_shape: Planes, x: &[f32], y: &mut [f32]) -> Result<(), PoolError> {
    let ys = upsample_nearest2_shape(x_shape);
    lengths(x_shape, ys, x.len(), y.len())?;
    let w = x_shape.w;
    for (xr, yr) in x.chunks_exact(w).zip(y.chunks_exact_mut(4 * w)) {
        let (top, bottom) = yr.split_at_mut(2 * w);
        for (pair, &v) in top.chunks_exact_mut(2).zip(xr) {
            pair[0] = v;
            pair[1] = v;
        }
        bottom.copy_from_slice(top);
    }
    Ok(())
}

/// Adds the gradient of [`upsample_nearest2_forward`] to `dx` given `dy`.
pub fn upsample_nearest2_backward(x_shape: Planes, dy: &[f32], dx: &mut [f32]) -> Result<(), PoolError> {
    let ys = upsample_nearest2_shape(x_shape);
    lengths(x_shape, ys, dx.len(), dy.len())?;
    let w = x_shape.w;
    for (dxr, dyr) in dx.chunks_exact_mut(w).zip(dy.chunks_exact(4 * w)) {
        let (top, bottom) = dyr.split_at(2 * w);
        for ((d, t), b) in dxr.iter_mut().zip(top.chunks_exact(2)).zip(bottom.chunks_exact(2)) {
            *d += ((t[0] + t[1]) + b[0]) + b[1];
        }
    }
    Ok(())
}

/// Runs `f(first, count, part)` over consecutive whole planes of `out`
/// (`out_plane` values each, `count` planes in all), split over `exec` when
/// `work` is worth it, else once over every plane. Kernels whose planes are
/// independent (pooling, upsampling, and their gradients, which stay in
/// their own plane) give the same bits either way.
pub(crate) fn by_planes(exec: &dyn Executor, count: usize, out_plane: usize, work: usize, out: &mut [f32], f: &(dyn Fn(usize, usize, &mut [f32]) + Sync)) {
    let tasks = split_count(exec, work).min(count);
    if tasks < 2 || out_plane == 0 {
        f(0, count, out);
        return;
    }
    let per = count.div_ceil(tasks);
    for_each_part(exec, out, per * out_plane, &|t, part, _| f(t * per, part.len() / out_plane, part));
}

/// A per-plane kernel of this module: `(planes, src, dst)`.
type PlaneKernel = fn(Planes, &[f32], &mut [f32]) -> Result<(), PoolError>;

/// A per-plane kernel `kernel(planes, src, dst)` over whole planes split
/// over `exec`: `src_plane` and `dst_plane` values per plane, lengths
/// already checked. The kernel itself runs on each task's planes, so the
/// bits are the sequential call's.
fn planes_par(
    exec: &dyn Executor,
    shape: Planes,
    src: &[f32],
    src_plane: usize,
    dst: &mut [f32],
    dst_plane: usize,
    kernel: PlaneKernel,
) {
    let work = src.len().max(dst.len());
    by_planes(exec, shape.count, dst_plane, work, dst, &|p0, count, part| {
        // Cannot fail: whole planes of checked lengths.
        let _ = kernel(Planes { count, ..shape }, &src[p0 * src_plane..(p0 + count) * src_plane], part);
    });
}

/// A plane-wise forward kernel (`x` of `x_shape` to `y` of `ys`) split
/// over `exec` by planes, after the length checks.
fn forward_par(exec: &dyn Executor, x_shape: Planes, ys: Planes, x: &[f32], y: &mut [f32], kernel: PlaneKernel) -> Result<(), PoolError> {
    lengths(x_shape, ys, x.len(), y.len())?;
    planes_par(exec, x_shape, x, x_shape.h * x_shape.w, y, ys.h * ys.w, kernel);
    Ok(())
}

/// Its backward: `dy` of `ys` to `dx` of `x_shape`.
fn backward_par(exec: &dyn Executor, x_shape: Planes, ys: Planes, dy: &[f32], dx: &mut [f32], kernel: PlaneKernel) -> Result<(), PoolError> {
    lengths(x_shape, ys, dx.len(), dy.len())?;
    planes_par(exec, x_shape, dy, ys.h * ys.w, dx, x_shape.h * x_shape.w, kernel);
    Ok(())
}

/// [`avg_pool2_forward`] split over `exec` by planes (same bits).
pub fn avg_pool2_forward_par(exec: &dyn Executor, x_shape: Planes, x: &[f32], y: &mut [f32]) -> Result<(), PoolError> {
    forward_par(exec, x_shape, avg_pool2_shape(x_shape), x, y, avg_pool2_forward)
}

/// [`avg_pool2_backward`] split over `exec` by planes (same bits).
pub fn avg_pool2_backward_par(exec: &dyn Executor, x_shape: Planes, dy: &[f32], dx: &mut [f32]) -> Result<(), PoolError> {
    backward_par(exec, x_shape, avg_pool2_shape(x_shape), dy, dx, avg_pool2_backward)
}

/// [`upsample_nearest2_forward`] split over `exec` by planes (same bits).
pub fn upsample_nearest2_forward_par(exec: &dyn Executor, x_shape: Planes, x: &[f32], y: &mut [f32]) -> Result<(), PoolError> {
    forward_par(exec, x_shape, upsample_nearest2_shape(x_shape), x, y, upsample_nearest2_forward)
}

/// [`upsample_nearest2_backward`] split over `exec` by planes (same bits).
pub fn upsample_nearest2_backward_par(exec: &dyn Executor, x_shape: Planes, dy: &[f32], dx: &mut [f32]) -> Result<(), PoolError> {
    backward_par(exec, x_shape, upsample_nearest2_shape(x_shape), dy, dx, upsample_nearest2_backward)
}

#[cfg(test)]
mod tests {
    use super::super::im2col::testutil::*;
    use super::*;

    fn naive_pool(s: Planes, x: &[f64]) -> Vec<f64> {
        let mut y = Vec::new();
        for p in 0..s.count {
            for i in 0..s.h / 2 {
                for j in 0..s.w / 2 {
                    let at = |a: usize, b: usize| x[(p * s.h + 2 * i + a) * s.w + 2 * j + b];
                    y.push((at(0, 0) + at(0, 1) + at(1, 0) + at(1, 1)) / 4.0);
                }
            }
        }
        y
    }

    fn naive_up(s: Planes, x: &[f64]) -> Vec<f64> {
        let mut y = Vec::new();
        for p in 0..s.count {
            for i in 0..2 * s.h {
                for j in 0..2 * s.w {
                    y.push(x[(p * s.h + i / 2) * s.w + j / 2]);
                }
            }
        }
        y
    }

    #[test]
    fn avg_pool2_floors_odd_sizes_and_matches_central_differences() {
        for s in [Planes { count: 3, h: 7, w: 9 }, Planes { count: 2, h: 4, w: 2 }, Planes { count: 1, h: 3, w: 3 }] {
            let x = random(s.len().unwrap(), 5, -1.0, 1.0);
            let ys = avg_pool2_shape(s);
            assert_eq!((ys.h, ys.w), (s.h / 2, s.w / 2));
            let mut y = vec![0.0; ys.len().unwrap()];
            avg_pool2_forward(s, &x, &mut y).unwrap();
            assert_close("pool", &y, &naive_pool(s, &wide(&x)), 1e-6, 1e-6);
            let g = random(y.len(), 6, -1.0, 1.0);
            let mut dx = vec![0.5; x.len()];
            avg_pool2_backward(s, &g, &mut dx).unwrap();
            let want = central_diff(&wide(&x), 1e-3, |xv| dot(&naive_pool(s, xv), &wide(&g)));
            let want: Vec<f64> = want.iter().map(|v| v + 0.5).collect();
            assert_close("pool grad", &dx, &want, 1e-5, 1e-5);
            // The dropped last row of an odd plane gets no gradient.
            if s.h % 2 == 1 {
                assert!(dx[(s.h - 1) * s.w..s.h * s.w].iter().all(|&v| v == 0.5));
            }
        }
    }

    #[test]
    fn upsample_nearest2_matches_naive_and_central_differences() {
        let s = Planes { count: 2, h: 3, w: 5 };
        let x = random(s.len().unwrap(), 8, -1.0, 1.0);
        let mut y = vec![0.0; upsample_nearest2_shape(s).len().unwrap()];
        upsample_nearest2_forward(s, &x, &mut y).unwrap();
        assert_close("up", &y, &naive_up(s, &wide(&x)), 0.0, 0.0);
        let g = random(y.len(), 9, -1.0, 1.0);
        let mut dx = vec![0.0; x.len()];
        upsample_nearest2_backward(s, &g, &mut dx).unwrap();
        let want = central_diff(&wide(&x), 1e-3, |xv| dot(&naive_up(s, xv), &wide(&g)));
        assert_close("up grad", &dx, &want, 1e-5, 1e-5);
    }

    #[test]
    fn too_small_or_wrong_lengths_are_errors() {
        let s = Planes { count: 1, h: 1, w: 4 };
        assert_eq!(avg_pool2_forward(s, &[0.0; 4], &mut []), Err(PoolError::TooSmall));
        let s = Planes { count: 1, h: 2, w: 2 };
        assert_eq!(avg_pool2_forward(s, &[0.0; 3], &mut [0.0]), Err(PoolError::LengthMismatch));
        assert_eq!(upsample_nearest2_backward(s, &[0.0; 15], &mut [0.0; 4]), Err(PoolError::LengthMismatch));
        assert_eq!(upsample_nearest2_forward(Planes { count: 0, h: 2, w: 2 }, &[], &mut []), Err(PoolError::ZeroSize));
    }
}
