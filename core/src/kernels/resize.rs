//! Bilinear resize of independent planes, as `F.interpolate(mode="bilinear")`
//! with an explicit output size.
//!
//! Source index of output `d` along an axis of `in -> out` samples (PyTorch's
//! `area_pixel_compute_source_index`, computed in f32):
//! - `align_corners = true`: `s = d * (in - 1) / (out - 1)` (`s = 0` when `out == 1`);
//! - `align_corners = false`: `s = (d + 0.5) * in / out - 0.5`, and a negative
//!   `s` is clamped to 0.
//!
//! Then `i0 = min(floor(s), in - 1)`, `i1 = i0 + 1` unless `i0 == in - 1`,
//! `l1 = clamp(s - i0, 0, 1)`, `l0 = 1 - l1`, and
//! `y = l0h * (l0w * x00 + l1w * x01) + l1h * (l0w * x10 + l1w * x11)`
//! (multiply-adds as `a * b + c`, two roundings). The backward adds
//! `(lh * lw) * dy` to the four taps in the order 00, 01, 10, 11, output
//! pixels in row-major order.

use super::pool::Planes;
use crate::exec::{for_each_part, split_count, Executor};

/// Why a resize call was refused (nothing is written then).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ResizeError {
    /// An input or output size is zero.
    ZeroSize,
    /// A size product overflows `usize`.
    Overflow,
    /// A slice does not have the length the shapes imply.
    LengthMismatch,
}

/// One axis' taps for an output index.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Tap {
    i0: usize,
    i1: usize,
    l0: f32,
    l1: f32,
}

/// The per-axis source mapping of an `input -> output` resize.
#[derive(Clone, Copy, Debug)]
struct AxisMap {
    input: usize,
    scale: f32,
    align_corners: bool,
}

impl AxisMap {
    fn new(input: usize, output: usize, align_corners: bool) -> Self {
        let scale = if align_corners {
            if output > 1 {
                (input - 1) as f32 / (output - 1) as f32
            } else {
                0.0
            }
        } else {
            input as f32 / output as f32
        };
        AxisMap { input, scale, align_corners }
    }
    fn tap(&self, d: usize) -> Tap {
        let s = if self.align_corners {
            self.scale * d as f32
        } else {
            let s = self.scale * (d as f32 + 0.5) - 0.5;
            if s < 0.0 {
                0.0
            } else {
                s
            }
        };
        let last = self.input - 1;
        // `s >= 0` here, so truncation is floor (and a cast saturates, never panics).
        let i0 = (s as usize).min(last);
        let l1 = (s - i0 as f32).clamp(0.0, 1.0);
        Tap { i0, i1: if i0 < last { i0 + 1 } else { i0 }, l0: 1.0 - l1, l1 }
    }
}

fn check(x: Planes, out_h: usize, out_w: usize, xl: usize, yl: usize) -> Result<(), ResizeError> {
    let y = x.with_size(out_h, out_w);
    if x.is_empty() || y.is_empty() {
        return Err(ResizeError::ZeroSize);
    }
    let (Some(xn), Some(yn)) = (x.len(), y.len()) else { return Err(ResizeError::Overflow) };
    if xn != xl || yn != yl {
        return Err(ResizeError::LengthMismatch);
    }
    Ok(())
}

fn maps(x: Planes, out_h: usize, out_w: usize, align_corners: bool) -> (AxisMap, AxisMap) {
    (AxisMap::new(x.h, out_h, align_corners), AxisMap::new(x.w, out_w, align_corners))
}

/// Output row `oy` of one plane `xp` (`w` wide).
fn resize_row(my: &AxisMap, mx: &AxisMap, xp: &[f32], w: usize, oy: usize, yr: &mut [f32]) {
    let ty = my.tap(oy);
    let r0 = &xp[ty.i0 * w..(ty.i0 + 1) * w];
    let r1 = &xp[ty.i1 * w..(ty.i1 + 1) * w];
    for (ox, o) in yr.iter_mut().enumerate() {
        let tx = mx.tap(ox);
        let top = tx.l0 * r0[tx.i0] + tx.l1 * r0[tx.i1];
        let bottom = tx.l0 * r1[tx.i0] + tx.l1 * r1[tx.i1];
        *o = ty.l0 * top + ty.l1 * bottom;
    }
}

/// `y = interpolate(x, size=(out_h, out_w), mode="bilinear", align_corners)`
/// for planes `x` and `y` of `x.count` planes of `out_h x out_w`.
pub fn resize_bilinear_forward(x_shape: Planes, out_h: usize, out_w: usize, align_corners: bool, x: &[f32], y: &mut [f32]) -> Result<(), ResizeError> {
    check(x_shape, out_h, out_w, x.len(), y.len())?;
    let (my, mx) = maps(x_shape, out_h, out_w, align_corners);
    let w = x_shape.w;
    for (xp, yp) in x.chunks_exact(x_shape.h * w).zip(y.chunks_exact_mut(out_h * out_w)) {
        for (oy, yr) in yp.chunks_exact_mut(out_w).enumerate() {
            resize_row(&my, &mx, xp, w, oy, yr);
        }
    }
    Ok(())
}

/// Adds the gradient of [`resize_bilinear_forward`] to `dx` given `dy`.
pub fn resize_bilinear_backward(x_shape: Planes, out_h: usize, out_w: usize, align_corners: bool, dy: &[f32], dx: &mut [f32]) -> Result<(), ResizeError> {
    check(x_shape, out_h, out_w, dx.len(), dy.len())?;
    let (my, mx) = maps(x_shape, out_h, out_w, align_corners);
    let w = x_shape.w;
    for (dxp, dyp) in dx.chunks_exact_mut(x_shape.h * w).zip(dy.chunks_exact(out_h * out_w)) {
        for (oy, dyr) in dyp.chunks_exact(out_w).enumerate() {
            let ty = my.tap(oy);
            for (ox, &g) in dyr.iter().enumerate() {
                let tx = mx.tap(ox);
                dxp[ty.i0 * w + tx.i0] += (ty.l0 * tx.l0) * g;
                dxp[ty.i0 * w + tx.i1] += (ty.l0 * tx.l1) * g;
                dxp[ty.i1 * w + tx.i0] += (ty.l1 * tx.l0) * g;
                dxp[ty.i1 * w + tx.i1] += (ty.l1 * tx.l1) * g;
            }
        }
    }
    Ok(())
}

/// [`resize_bilinear_forward`] split over `exec`'s workers by output rows
/// (of all planes, in order): every output is computed by the same
/// expression as sequentially, so the bits are the same.
pub fn resize_bilinear_forward_par(exec: &dyn Executor, x_shape: Planes, out_h: usize, out_w: usize, align_corners: bool, x: &[f32], y: &mut [f32]) -> Result<(), ResizeError> {
    check(x_shape, out_h, out_w, x.len(), y.len())?;
    let rows = x_shape.count * out_h;
    let tasks = split_count(exec, y.len().saturating_mul(6)).min(rows);
    if tasks < 2 {
        return resize_bilinear_forward(x_shape, out_h, out_w, align_corners, x, y);
    }
    let (my, mx) = maps(x_shape, out_h, out_w, align_corners);
    let w = x_shape.w;
    let per = rows.div_ceil(tasks);
    for_each_part(exec, y, per * out_w, &|t, part, _| {
        for (q, yr) in part.chunks_exact_mut(out_w).enumerate() {
            let row = t * per + q;
            let (plane, oy) = (row / out_h, row % out_h);
            resize_row(&my, &mx, &x[plane * x_shape.h * w..(plane + 1) * x_shape.h * w], w, oy, yr);
        }
    });
    Ok(())
}

/// [`resize_bilinear_backward`] split over `exec`'s workers by whole input
/// planes (a plane's gradient gathers from its own output plane only, in
/// the sequential order): same bits.
pub fn resize_bilinear_backward_par(exec: &dyn Executor, x_shape: Planes, out_h: usize, out_w: usize, align_corners: bool, dy: &[f32], dx: &mut [f32]) -> Result<(), ResizeError> {
    check(x_shape, out_h, out_w, dx.len(), dy.len())?;
    let tasks = split_count(exec, dy.len().saturating_mul(4)).min(x_shape.count);
    if tasks < 2 {
        return resize_bilinear_backward(x_shape, out_h, out_w, align_corners, dy, dx);
    }
    let (plane_in, plane_out) = (x_shape.h * x_shape.w, out_h * out_w);
    let per = x_shape.count.div_ceil(tasks);
    for_each_part(exec, dx, per * plane_in, &|t, part, _| {
        let count = part.len() / plane_in;
        let dyp = &dy[t * per * plane_out..(t * per + count) * plane_out];
        let _ = resize_bilinear_backward(Planes { count, ..x_shape }, out_h, out_w, align_corners, dyp, part);
    });
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::super::im2col::testutil::*;
    use super::*;

    /// PyTorch's formulas, in f64 and written out per axis.
    fn taps64(input: usize, output: usize, align: bool, d: usize) -> (usize, usize, f64) {
        let s = if align {
            if output > 1 {
                d as f64 * (input - 1) as f64 / (output - 1) as f64
            } else {
                0.0
            }
        } else {
            ((d as f64 + 0.5) * input as f64 / output as f64 - 0.5).max(0.0)
        };
        let i0 = (s.floor() as usize).min(input - 1);
        let i1 = if i0 + 1 < input { i0 + 1 } else { i0 };
        (i0, i1, (s - i0 as f64).clamp(0.0, 1.0))
    }

    fn naive(s: Planes, oh: usize, ow: usize, align: bool, x: &[f64]) -> Vec<f64> {
        let mut y = Vec::new();
        for p in 0..s.count {
            for i in 0..oh {
                let (y0, y1, fy) = taps64(s.h, oh, align, i);
                for j in 0..ow {
                    let (x0, x1, fx) = taps64(s.w, ow, align, j);
                    let at = |r: usize, c: usize| x[(p * s.h + r) * s.w + c];
                    let top = (1.0 - fx) * at(y0, x0) + fx * at(y0, x1);
                    let bot = (1.0 - fx) * at(y1, x0) + fx * at(y1, x1);
                    y.push((1.0 - fy) * top + fy * bot);
                }
            }
        }
        y
    }

    fn run(s: Planes, oh: usize, ow: usize, align: bool, x: &[f32]) -> Vec<f32> {
        let mut y = vec![f32::NAN; s.count * oh * ow];
        resize_bilinear_forward(s, oh, ow, align, x, &mut y).unwrap();
        y
    }

    #[test]
    fn hand_derived_one_dimensional_cases() {
        let row = Planes { count: 1, h: 1, w: 2 };
        let (a, b) = (1.0f32, 3.0f32);
        // 2 -> 3, either mode: a, (a + b) / 2, b (align false clamps -1/6 to 0 and 7/6 to the last pixel).
        assert_eq!(run(row, 1, 3, true, &[a, b]), vec![a, 2.0, b]);
        assert_eq!(run(row, 1, 3, false, &[a, b]), vec![a, 2.0, b]);
        // 2 -> 4, align false: sources -0.25 (clamped), 0.25, 0.75, 1.25.
        assert_eq!(run(row, 1, 4, false, &[a, b]), vec![a, 1.5, 2.5, b]);
        // 2 -> 4, align true: sources 0, 1/3, 2/3, 1.
        let y = run(row, 1, 4, true, &[a, b]);
        assert_close("2->4 align", &y, &[1.0, 1.0 + 2.0 / 3.0, 1.0 + 4.0 / 3.0, 3.0], 1e-6, 0.0);
        // 4 -> 2: align false averages pairs, align true keeps the ends.
        let row4 = Planes { count: 1, h: 1, w: 4 };
        assert_eq!(run(row4, 1, 2, false, &[1.0, 2.0, 4.0, 8.0]), vec![1.5, 6.0]);
        assert_eq!(run(row4, 1, 2, true, &[1.0, 2.0, 4.0, 8.0]), vec![1.0, 8.0]);
        // Output size 1, align true: the first sample.
        assert_eq!(run(row4, 1, 1, true, &[5.0, 2.0, 4.0, 8.0]), vec![5.0]);
    }

    #[test]
    fn matches_formulas_and_central_differences_up_and_down() {
        let s = Planes { count: 2, h: 5, w: 7 };
        let x = random(s.len().unwrap(), 21, -1.0, 1.0);
        for (oh, ow) in [(9, 13), (3, 4), (5, 7), (1, 2)] {
            for align in [true, false] {
                let y = run(s, oh, ow, align, &x);
                let name = format!("{oh}x{ow} align {align}");
                assert_close(&name, &y, &naive(s, oh, ow, align, &wide(&x)), 1e-6, 1e-5);
                let g = random(y.len(), 22, -1.0, 1.0);
                let mut dx = vec![0.0; x.len()];
                resize_bilinear_backward(s, oh, ow, align, &g, &mut dx).unwrap();
                let want = central_diff(&wide(&x), 1e-3, |xv| dot(&naive(s, oh, ow, align, xv), &wide(&g)));
                assert_close(&name, &dx, &want, 1e-5, 1e-5);
            }
        }
    }

    #[test]
    fn wrong_lengths_are_errors() {
        let s = Planes { count: 1, h: 2, w: 2 };
        assert_eq!(resize_bilinear_forward(s, 3, 3, true, &[0.0; 4], &mut [0.0; 8]), Err(ResizeError::LengthMismatch));
        assert_eq!(resize_bilinear_forward(s, 0, 3, true, &[0.0; 4], &mut []), Err(ResizeError::ZeroSize));
    }
}
