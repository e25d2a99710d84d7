//! Bilinear sampling of planes at per-pixel PIXEL coordinates, with gradients
//! to the planes and to the coordinates.
//!
//! This is `F.grid_sample(x, grid, mode="bilinear", align_corners=True)` with
//! `grid = (2x / (W - 1) - 1, 2y / (H - 1) - 1)`, written directly in pixel
//! coordinates (no normalise/unnormalise round trip, so a 1-pixel-wide or
//! -high plane is well defined: its only sample sits at coordinate 0).
//!
//! At pixel coordinate `(x, y)` (after the border clip, if any):
//! `x0 = floor(x)`, `wx0 = (x0 + 1) - x`, `wx1 = x - x0` (same for y), and
//! `out = v00 wx0 wy0 + v01 wx1 wy0 + v10 wx0 wy1 + v11 wx1 wy1`, summed in
//! that order (PyTorch's nw, ne, sw, se) over the taps inside the plane;
//! taps outside read 0 (`Zeros`), and `Border` first clips the coordinate to
//! `[0, W - 1]` (its gradient is then 0 when the coordinate is `<= 0` or
//! `>= W - 1`, as PyTorch's `clip_coordinates_set_grad`).
//!
//! Coordinate gradient, per channel and in PyTorch's order:
//! `gx = (-v00 wy0 + v01 wy0 - v10 wy1 + v11 wy1) * g`,
//! `gy = (-v00 wx0 - v01 wx1 + v10 wx0 + v11 wx1) * g`, accumulated over the
//! channels in order (terms of taps outside the plane are skipped), then
//! multiplied by the clip gradient. Multiply-adds are
//! `a * b + c`.
//!
//! A NaN coordinate gives a NaN output and a NaN coordinate gradient, and adds
//! nothing to the plane gradient (so a bad flow is visible, not hidden).

use crate::exec::{for_each_column_block, split_count, Executor};

/// What a tap outside the plane reads.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SamplePadding {
    /// Clip the coordinate to the plane (`padding_mode="border"`).
    Border,
    /// Outside taps read 0 (`padding_mode="zeros"`).
    Zeros,
}

/// The four taps of one bilinear lookup in a `h x w` plane, resolved once per
/// coordinate and reused for every channel.
#[derive(Clone, Copy, Debug)]
pub struct Taps {
    /// Flat plane index of the nw, ne, sw, se taps, `None` when outside the plane.
    idx: [Option<usize>; 4],
    /// Their weights `wx * wy`.
    wgt: [f32; 4],
    /// Per tap, the factor of `v * g` in `d out / d x`: `-wy0, wy0, -wy1, wy1`.
    dx: [f32; 4],
    /// Per tap, the factor of `v * g` in `d out / d y`: `-wx0, -wx1, wx0, wx1`.
    dy: [f32; 4],
    /// d(clipped x)/dx and d(clipped y)/dy (0 or 1).
    clip_gx: f32,
    clip_gy: f32,
    nan: bool,
}

fn clip(v: f32, n: usize, padding: SamplePadding) -> (f32, f32) {
    match padding {
        SamplePadding::Zeros => (v, 1.0),
        SamplePadding::Border => {
            let max = (n - 1) as f32;
            if v <= 0.0 {
                (0.0, 0.0)
            } else if v >= max {
                (max, 0.0)
            } else {
                (v, 1.0)
            }
        }
    }
}

fn index(v: f32, n: usize) -> Option<usize> {
    if v >= 0.0 && v < n as f32 {
        Some(v as usize)
    } else {
        None
    }
}

impl Taps {
    /// The taps of pixel coordinate `(x, y)` in a plane of `h x w` (`h, w >= 1`).
    pub fn new(h: usize, w: usize, x: f32, y: f32, padding: SamplePadding) -> Taps {
        let nan = x.is_nan() || y.is_nan();
        let (cx, clip_gx) = clip(x, w.max(1), padding);
        let (cy, clip_gy) = clip(y, h.max(1), padding);
        let (x0, y0) = (libm::floorf(cx), libm::floorf(cy));
        let (x1, y1) = (x0 + 1.0, y0 + 1.0);
        let (ix, iy) = ([index(x0, w), index(x1, w)], [index(y0, h), index(y1, h)]);
        let (wx, wy) = ([x1 - cx, cx - x0], [y1 - cy, cy - y0]);
        let flat = |r: Option<usize>, c: Option<usize>| match (r, c) {
            (Some(r), Some(c)) => Some(r * w + c),
            _ => None,
        };
        Taps {
            idx: [flat(iy[0], ix[0]), flat(iy[0], ix[1]), flat(iy[1], ix[0]), flat(iy[1], ix[1])],
            wgt: [wx[0] * wy[0], wx[1] * wy[0], wx[0] * wy[1], wx[1] * wy[1]],
            dx: [-wy[0], wy[0], -wy[1], wy[1]],
            dy: [-wx[0], -wx[1], wx[0], wx[1]],
            clip_gx,
            clip_gy,
            nan,
        }
    }

    /// The bilinear value in `plane` (row-major `h x w`; a short plane reads 0 past its end).
    pub fn sample(&self, plane: &[f32]) -> f32 {
        if self.nan {
            return f32::NAN;
        }
        let mut acc = 0.0;
        for (i, wgt) in self.idx.iter().zip(self.wgt) {
            if let Some(v) = i.and_then(|i| plane.get(i)) {
                acc += *v * wgt;
            }
        }
        acc
    }

    /// Adds `weight * g` to the taps of `dplane` (nothing for a NaN coordinate).
    pub fn scatter(&self, dplane: &mut [f32], g: f32) {
        if self.nan {
            return;
        }
        for (i, wgt) in self.idx.iter().zip(self.wgt) {
            if let Some(d) = i.and_then(|i| dplane.get_mut(i)) {
                *d += wgt * g;
            }
        }
    }

    /// `(d out / d x, d out / d y) * g` for one plane, before the clip gradient
    /// (sum these over channels, then call [`Taps::finish_coord_grad`]).
    /// Only taps inside the plane contribute (as PyTorch's bounds checks), so an
    /// infinite coordinate under zero padding gets 0, not `0 * inf`.
    pub fn coord_grad(&self, plane: &[f32], g: f32) -> (f32, f32) {
        let (mut gx, mut gy) = (0.0, 0.0);
        for t in 0..4 {
            if let Some(v) = self.idx[t].and_then(|i| plane.get(i)) {
                gx += *v * self.dx[t] * g;
                gy += *v * self.dy[t] * g;
            }
        }
        (gx, gy)
    }

    /// Applies the border clip's gradient (and NaN for a NaN coordinate) to a channel-summed coordinate gradient.
    pub fn finish_coord_grad(&self, gx: f32, gy: f32) -> (f32, f32) {
        if self.nan {
            return (f32::NAN, f32::NAN);
        }
        (gx * self.clip_gx, gy * self.clip_gy)
    }
}

/// Shapes of a batched sampling: `x[n, c, h, w]` sampled at `coords[n, 2, ho, wo]`
/// (channel 0 = x, channel 1 = y, in pixels) into `y[n, c, ho, wo]`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct GridSampleParams {
    /// Batch size.
    pub n: usize,
    /// Channels of the sampled tensor.
    pub c: usize,
    /// Height of the sampled tensor.
    pub h: usize,
    /// Width of the sampled tensor.
    pub w: usize,
    /// Height of the coordinate field and output.
    pub ho: usize,
    /// Width of the coordinate field and output.
    pub wo: usize,
    /// What taps outside the input read.
    pub padding: SamplePadding,
}

/// Why a sampling call was refused (nothing is written then).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SampleError {
    /// A size is zero.
    ZeroSize,
    /// A size product overflows `usize`.
    Overflow,
    /// A slice does not have the length the shapes imply.
    LengthMismatch,
}

impl GridSampleParams {
    /// f32 elements of `x`, `coords` and `y`.
    pub fn lengths(&self) -> Result<(usize, usize, usize), SampleError> {
        if self.n == 0 || self.c == 0 || self.h == 0 || self.w == 0 || self.ho == 0 || self.wo == 0 {
            return Err(SampleError::ZeroSize);
        }
        let img = self.h.checked_mul(self.w);
        let out = self.ho.checked_mul(self.wo);
        let nc = self.n.checked_mul(self.c);
        match (img, out, nc) {
            (Some(i), Some(o), Some(nc)) => match (nc.checked_mul(i), nc.checked_mul(o), self.n.checked_mul(2).and_then(|v| v.checked_mul(o))) {
                (Some(x), Some(y), Some(c)) => Ok((x, c, y)),
                _ => Err(SampleError::Overflow),
            },
            _ => Err(SampleError::Overflow),
        }
    }
}

/// `y = grid_sample(x, coords)` as described in the module docs; requires
/// `x`, `coords`, `y` of the lengths of [`GridSampleParams::lengths`].
pub fn grid_sample_forward(p: &GridSampleParams, x: &[f32], coords: &[f32], y: &mut [f32]) -> Result<(), SampleError> {
    let (xl, cl, yl) = p.lengths()?;
    if x.len() != xl || coords.len() != cl || y.len() != yl {
        return Err(SampleError::LengthMismatch);
    }
    let (hw, q) = (p.h * p.w, p.ho * p.wo);
    for ((xn, cn), yn) in x.chunks_exact(p.c * hw).zip(coords.chunks_exact(2 * q)).zip(y.chunks_exact_mut(p.c * q)) {
        let (cx, cy) = cn.split_at(q);
        for (k, (&u, &v)) in cx.iter().zip(cy).enumerate() {
            let t = Taps::new(p.h, p.w, u, v, p.padding);
            for (plane, out) in xn.chunks_exact(hw).zip(yn.chunks_exact_mut(q)) {
                out[k] = t.sample(plane);
            }
        }
    }
    Ok(())
}

/// Adds the gradients of [`grid_sample_forward`] to `dx` (shape of `x`) and
/// `dcoords` (shape of `coords`) given `dy`; either may be `None`. Order:
/// batch, output pixel (row-major), channel.
pub fn grid_sample_backward(
    p: &GridSampleParams,
    x: &[f32],
    coords: &[f32],
    dy: &[f32],
    mut dx: Option<&mut [f32]>,
    mut dcoords: Option<&mut [f32]>,
) -> Result<(), SampleError> {
    let (xl, cl, yl) = p.lengths()?;
    if x.len() != xl
        || coords.len() != cl
        || dy.len() != yl
        || dx.as_ref().is_some_and(|d| d.len() != xl)
        || dcoords.as_ref().is_some_and(|d| d.len() != cl)
    {
        return Err(SampleError::LengthMismatch);
    }
    let (hw, q) = (p.h * p.w, p.ho * p.wo);
    for b in 0..p.n {
        let xn = &x[b * p.c * hw..(b + 1) * p.c * hw];
        let cn = &coords[b * 2 * q..(b + 1) * 2 * q];
        let gn = &dy[b * p.c * q..(b + 1) * p.c * q];
        for k in 0..q {
            let t = Taps::new(p.h, p.w, cn[k], cn[q + k], p.padding);
            let (mut gx, mut gy) = (0.0, 0.0);
            for ch in 0..p.c {
                let g = gn[ch * q + k];
                if let Some(dx) = dx.as_deref_mut() {
                    let base = (b * p.c + ch) * hw;
                    t.scatter(&mut dx[base..base + hw], g);
                }
                if dcoords.is_some() {
                    let (ux, uy) = t.coord_grad(&xn[ch * hw..(ch + 1) * hw], g);
                    gx += ux;
                    gy += uy;
                }
            }
            if let Some(dc) = dcoords.as_deref_mut() {
                let (gx, gy) = t.finish_coord_grad(gx, gy);
                dc[b * 2 * q + k] += gx;
                dc[b * 2 * q + q + k] += gy;
            }
        }
    }
    Ok(())
}

/// Output pixels per task below which [`grid_sample_forward_par`] and
/// [`grid_sample_backward_par`] do not split (at most one task per worker).
fn pixel_blocks(exec: &dyn Executor, p: &GridSampleParams) -> usize {
    let q = p.ho * p.wo;
    // About 20 operations per pixel and channel (the taps, four reads).
    split_count(exec, q.saturating_mul(p.n * p.c).saturating_mul(20)).min(q)
}

/// [`grid_sample_forward`] split over `exec` by output pixels: a task
/// computes its pixels' taps once and samples every channel there. Same
/// bits.
pub fn grid_sample_forward_par(exec: &dyn Executor, p: &GridSampleParams, x: &[f32], coords: &[f32], y: &mut [f32]) -> Result<(), SampleError> {
    let (xl, cl, yl) = p.lengths()?;
    if x.len() != xl || coords.len() != cl || y.len() != yl {
        return Err(SampleError::LengthMismatch);
    }
    let tasks = pixel_blocks(exec, p);
    if tasks < 2 {
        return grid_sample_forward(p, x, coords, y);
    }
    let (hw, q) = (p.h * p.w, p.ho * p.wo);
    let width = q.div_ceil(tasks);
    for_each_column_block(exec, y, q, width, &|_, mut block| {
        let k0 = block.first();
        for b in 0..p.n {
            let (xn, cn) = (&x[b * p.c * hw..(b + 1) * p.c * hw], &coords[b * 2 * q..(b + 1) * 2 * q]);
            for k in k0..k0 + block.width() {
                let t = Taps::new(p.h, p.w, cn[k], cn[q + k], p.padding);
                for (ch, plane) in xn.chunks_exact(hw).enumerate() {
                    block.row(b * p.c + ch)[k - k0] = t.sample(plane);
                }
            }
        }
    });
    Ok(())
}

/// [`grid_sample_backward`] with the coordinate gradient split over
/// `exec` by output pixels (each pixel's sum over channels is its own, in
/// channel order); the image gradient, a scatter, stays on the calling
/// thread. Same bits.
pub fn grid_sample_backward_par(
    exec: &dyn Executor,
    p: &GridSampleParams,
    x: &[f32],
    coords: &[f32],
    dy: &[f32],
    dx: Option<&mut [f32]>,
    dcoords: Option<&mut [f32]>,
) -> Result<(), SampleError> {
    let (xl, cl, yl) = p.lengths()?;
    if x.len() != xl || coords.len() != cl || dy.len() != yl || dx.as_ref().is_some_and(|d| d.len() != xl) || dcoords.as_ref().is_some_and(|d| d.len() != cl) {
        return Err(SampleError::LengthMismatch);
    }
    let tasks = pixel_blocks(exec, p);
    let dc = match dcoords {
        Some(dc) if tasks >= 2 => dc,
        other => return grid_sample_backward(p, x, coords, dy, dx, other),
    };
    if dx.is_some() {
        grid_sample_backward(p, x, coords, dy, dx, None)?;
    }
    let (hw, q) = (p.h * p.w, p.ho * p.wo);
    let width = q.div_ceil(tasks);
    for_each_column_block(exec, dc, q, width, &|_, mut block| {
        let k0 = block.first();
        for b in 0..p.n {
            let (xn, cn, gn) = (&x[b * p.c * hw..(b + 1) * p.c * hw], &coords[b * 2 * q..(b + 1) * 2 * q], &dy[b * p.c * q..(b + 1) * p.c * q]);
            for k in k0..k0 + block.width() {
                let t = Taps::new(p.h, p.w, cn[k], cn[q + k], p.padding);
                let (mut gx, mut gy) = (0.0, 0.0);
                for ch in 0..p.c {
                    let (ux, uy) = t.coord_grad(&xn[ch * hw..(ch + 1) * hw], gn[ch * q + k]);
                    gx += ux;
                    gy += uy;
                }
                let (gx, gy) = t.finish_coord_grad(gx, gy);
                block.row(2 * b)[k - k0] += gx;
                block.row(2 * b + 1)[k - k0] += gy;
            }
        }
    });
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::super::im2col::testutil::*;
    use super::*;

    /// Bilinear sampling in f64 written independently (clamped edge reads, explicit weights).
    fn naive(p: &GridSampleParams, x: &[f64], coords: &[f64]) -> Vec<f64> {
        let (hw, q) = (p.h * p.w, p.ho * p.wo);
        let mut y = vec![0.0; p.n * p.c * q];
        for b in 0..p.n {
            for k in 0..q {
                let (mut u, mut v) = (coords[b * 2 * q + k], coords[b * 2 * q + q + k]);
                if p.padding == SamplePadding::Border {
                    u = u.clamp(0.0, (p.w - 1) as f64);
                    v = v.clamp(0.0, (p.h - 1) as f64);
                }
                let (u0, v0) = (u.floor(), v.floor());
                let (fu, fv) = (u - u0, v - v0);
                for ch in 0..p.c {
                    let at = |r: f64, c: f64| -> f64 {
                        if r < 0.0 || c < 0.0 || r >= p.h as f64 || c >= p.w as f64 {
                            0.0
                        } else {
                            x[(b * p.c + ch) * hw + r as usize * p.w + c as usize]
                        }
                    };
                    y[(b * p.c + ch) * q + k] = (1.0 - fv) * ((1.0 - fu) * at(v0, u0) + fu * at(v0, u0 + 1.0))
                        + fv * ((1.0 - fu) * at(v0 + 1.0, u0) + fu * at(v0 + 1.0, u0 + 1.0));
                }
            }
        }
        y
    }

    /// Coordinates away from integers (and so from the kinks of bilinear sampling
    /// and of the border clip), some of them outside the `h x w` image.
    fn coords(p: &GridSampleParams, seed: u64) -> Vec<f32> {
        let q = p.ho * p.wo;
        let int = random(2 * p.n * q, seed, 0.0, 1.0);
        let frac = random(2 * p.n * q, seed + 1, 0.1, 0.9);
        (0..2 * p.n * q)
            .map(|i| {
                let size = [p.w, p.h][(i / q) % 2] as f32;
                libm::floorf(int[i] * (size + 3.0)) - 2.0 + frac[i]
            })
            .collect()
    }

    #[test]
    fn forward_and_gradients_match_f64_for_both_paddings() {
        for padding in [SamplePadding::Zeros, SamplePadding::Border] {
            for (n, c, h, w, ho, wo) in [(2, 3, 5, 7, 3, 4), (1, 2, 1, 6, 2, 5), (1, 1, 4, 1, 3, 3)] {
                let p = GridSampleParams { n, c, h, w, ho, wo, padding };
                let (xl, cl, yl) = p.lengths().unwrap();
                let x = random(xl, 41, -1.0, 1.0);
                let co = coords(&p, 42);
                let mut y = vec![0.0; yl];
                grid_sample_forward(&p, &x, &co, &mut y).unwrap();
                let name = format!("{p:?}");
                assert_close(&name, &y, &naive(&p, &wide(&x), &wide(&co)), 1e-6, 1e-5);
                let g = random(yl, 43, -1.0, 1.0);
                let mut dx = vec![0.0; xl];
                let mut dc = vec![0.0; cl];
                grid_sample_backward(&p, &x, &co, &g, Some(&mut dx), Some(&mut dc)).unwrap();
                let fx = central_diff(&wide(&x), 1e-3, |xv| dot(&naive(&p, xv, &wide(&co)), &wide(&g)));
                assert_close(&format!("dx {name}"), &dx, &fx, 1e-5, 1e-5);
                let fc = central_diff(&wide(&co), 1e-4, |cv| dot(&naive(&p, &wide(&x), cv), &wide(&g)));
                assert_close(&format!("dcoords {name}"), &dc, &fc, 1e-4, 1e-4);
            }
        }
    }

    #[test]
    fn sampling_outside_the_image() {
        // 2x2 plane [[1, 2], [3, 4]].
        let plane = [1.0f32, 2.0, 3.0, 4.0];
        let at = |x: f32, y: f32, pad| Taps::new(2, 2, x, y, pad).sample(&plane);
        // Far outside: zeros read 0, border reads the nearest corner.
        assert_eq!(at(-5.0, 0.0, SamplePadding::Zeros), 0.0);
        assert_eq!(at(9.0, 9.0, SamplePadding::Zeros), 0.0);
        assert_eq!(at(-5.0, 0.0, SamplePadding::Border), 1.0);
        assert_eq!(at(9.0, 9.0, SamplePadding::Border), 4.0);
        assert_eq!(at(f32::INFINITY, -f32::INFINITY, SamplePadding::Border), 2.0);
        // Half a pixel outside the left edge: half the edge value with zeros, the edge with border.
        assert_eq!(at(-0.5, 1.0, SamplePadding::Zeros), 1.5);
        assert_eq!(at(-0.5, 1.0, SamplePadding::Border), 3.0);
        // Clipped coordinates get no gradient under border padding.
        let t = Taps::new(2, 2, -0.5, 0.5, SamplePadding::Border);
        let (gx, gy) = t.coord_grad(&plane, 1.0);
        assert_eq!(t.finish_coord_grad(gx, gy), (0.0, 2.0));
        // An infinite coordinate under zero padding reads 0 and gets a zero (not NaN) gradient.
        let t = Taps::new(2, 2, f32::INFINITY, 0.5, SamplePadding::Zeros);
        assert_eq!(t.sample(&plane), 0.0);
        let (gx, gy) = t.coord_grad(&plane, 1.0);
        assert_eq!(t.finish_coord_grad(gx, gy), (0.0, 0.0));
    }

    #[test]
    fn nan_coordinates_give_nan_not_a_silent_value() {
        let p = GridSampleParams { n: 1, c: 1, h: 2, w: 2, ho: 1, wo: 1, padding: SamplePadding::Border };
        let x = [1.0f32, 2.0, 3.0, 4.0];
        let co = [f32::NAN, 0.5];
        let mut y = [0.0];
        grid_sample_forward(&p, &x, &co, &mut y).unwrap();
        assert!(y[0].is_nan());
        let (mut dx, mut dc) = ([0.0f32; 4], [0.0f32; 2]);
        grid_sample_backward(&p, &x, &co, &[1.0], Some(&mut dx), Some(&mut dc)).unwrap();
        assert_eq!(dx, [0.0; 4]);
        assert!(dc.iter().all(|v| v.is_nan()));
    }

    #[test]
    fn wrong_lengths_are_errors() {
        let p = GridSampleParams { n: 1, c: 1, h: 2, w: 2, ho: 1, wo: 1, padding: SamplePadding::Zeros };
        assert_eq!(grid_sample_forward(&p, &[0.0; 4], &[0.0; 1], &mut [0.0]), Err(SampleError::LengthMismatch));
        let z = GridSampleParams { c: 0, ..p };
        assert_eq!(grid_sample_forward(&z, &[], &[0.0; 2], &mut []), Err(SampleError::ZeroSize));
        assert_eq!(grid_sample_backward(&p, &[0.0; 4], &[0.0; 2], &[0.0], Some(&mut [0.0; 3]), None), Err(SampleError::LengthMismatch));
    }
}
