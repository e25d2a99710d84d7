//! im2col and its adjoint col2im: turn a convolution into one GEMM.
//!
//! For one image `x[cin, h, w]` the column matrix is row-major
//! `cols[cin * kh * kw, ho * wo]` with
//! `cols[(c * kh + ki) * kw + kj, oy * wo + ox] = xpad[c, oy * s + ki - p, ox * s + kj - p]`,
//! so a weight tensor `w[cout, cin, kh, kw]` (PyTorch's layout, row-major) is
//! already the `[cout, cin * kh * kw]` left factor.
//!
//! Padding is either zeros or PyTorch's `"reflect"` (the edge sample is not
//! repeated: index `-1` reads `1`, index `h` reads `h - 2`), which is what
//! `F.pad(x, (p, p, p, p), mode="reflect")` followed by an unpadded
//! convolution computes.
//!
//! [`col2im`] is the exact adjoint of [`im2col`]: it *adds* every column entry
//! into the input position it was read from (reflected positions included,
//! zero-padding positions dropped), in a fixed order: rows `(c, ki, kj)`
//! ascending, then `oy`, then `ox` ascending. (Pure copies and additions: no
//! rounding choices beyond the order.)

/// How samples outside the input are produced.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Padding {
    /// Outside samples are 0.
    Zeros,
    /// Mirror without repeating the edge (PyTorch `"reflect"`); needs `pad < h` and `pad < w`.
    Reflect,
}

/// Geometry of a 2-D convolution over one image (dilation 1, square stride and padding).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ConvGeom {
    /// Input channels.
    pub cin: usize,
    /// Input height.
    pub h: usize,
    /// Input width.
    pub w: usize,
    /// Kernel height.
    pub kh: usize,
    /// Kernel width.
    pub kw: usize,
    /// Stride along both axes.
    pub stride: usize,
    /// Padding on each of the four sides.
    pub pad: usize,
    /// How padded samples are produced.
    pub padding: Padding,
}

/// Why an im2col/col2im call was refused (nothing is written then).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Im2colError {
    /// A size (channels, height, width, kernel) or the stride is zero.
    ZeroSize,
    /// Reflection padding needs `pad < h` and `pad < w` (as PyTorch).
    ReflectPadTooLarge,
    /// The padded input is smaller than the kernel: there would be no output.
    KernelLargerThanInput,
    /// A size product overflows `usize`.
    Overflow,
    /// A slice does not have the length the geometry implies.
    LengthMismatch,
}

impl ConvGeom {
    /// Checks the geometry. The size helpers below saturate instead of
    /// overflowing, and are exact once this passed.
    pub fn check(&self) -> Result<(), Im2colError> {
        if self.cin == 0 || self.h == 0 || self.w == 0 || self.kh == 0 || self.kw == 0 || self.stride == 0 {
            return Err(Im2colError::ZeroSize);
        }
        if self.padding == Padding::Reflect && (self.pad >= self.h || self.pad >= self.w) {
            return Err(Im2colError::ReflectPadTooLarge);
        }
        let ph = self.pad.checked_mul(2).and_then(|p| p.checked_add(self.h)).ok_or(Im2colError::Overflow)?;
        let pw = self.pad.checked_mul(2).and_then(|p| p.checked_add(self.w)).ok_or(Im2colError::Overflow)?;
        if ph < self.kh || pw < self.kw {
            return Err(Im2colError::KernelLargerThanInput);
        }
        let rows = self.cin.checked_mul(self.kh).and_then(|r| r.checked_mul(self.kw));
        let cols = self.out_h().checked_mul(self.out_w());
        let input = self.cin.checked_mul(self.h).and_then(|r| r.checked_mul(self.w));
        match (rows, cols, input) {
            (Some(r), Some(c), Some(_)) if r.checked_mul(c).is_some() => Ok(()),
            _ => Err(Im2colError::Overflow),
        }
    }
    /// Output height `(h + 2 pad - kh) / stride + 1` (floor).
    pub fn out_h(&self) -> usize {
        self.pad.saturating_mul(2).saturating_add(self.h).saturating_sub(self.kh) / self.stride.max(1) + 1
    }
    /// Output width `(w + 2 pad - kw) / stride + 1` (floor).
    pub fn out_w(&self) -> usize {
        self.pad.saturating_mul(2).saturating_add(self.w).saturating_sub(self.kw) / self.stride.max(1) + 1
    }
    /// Rows of the column matrix: `cin * kh * kw` (the GEMM's k).
    pub fn col_rows(&self) -> usize {
        self.cin.saturating_mul(self.kh).saturating_mul(self.kw)
    }
    /// Columns of the column matrix: `out_h * out_w` (the GEMM's n).
    pub fn col_cols(&self) -> usize {
        self.out_h().saturating_mul(self.out_w())
    }
    /// f32 elements of the column matrix.
    pub fn cols_len(&self) -> usize {
        self.col_rows().saturating_mul(self.col_cols())
    }
    /// f32 elements of one input image `cin * h * w`.
    pub fn input_len(&self) -> usize {
        self.cin.saturating_mul(self.h).saturating_mul(self.w)
    }
    /// True when the column matrix equals the input (1x1 kernel, stride 1, no padding),
    /// so callers may skip im2col and use the input directly.
    pub fn is_pointwise(&self) -> bool {
        self.kh == 1 && self.kw == 1 && self.stride == 1 && self.pad == 0
    }
}

/// One axis of the mapping from output position `o` and kernel offset `k`
/// to input position `o * stride + k - pad` of an axis of length `n`.
#[derive(Clone, Copy)]
struct Axis {
    n: usize,
    out: usize,
    stride: usize,
    pad: usize,
    padding: Padding,
}

impl Axis {
    /// Output positions `lo..hi` whose input position is inside `0..n` for offset `k`.
    fn interior(&self, k: usize) -> (usize, usize) {
        let lo = if self.pad > k { (self.pad - k).div_ceil(self.stride) } else { 0 };
        let hi = if self.n - 1 + self.pad >= k { (self.n - 1 + self.pad - k) / self.stride + 1 } else { 0 };
        let hi = hi.min(self.out);
        (lo.min(hi), hi)
    }
    /// Input index read for output `o` and offset `k`, or `None` for a zero sample.
    /// Needs a checked geometry (reflected indices then stay inside `0..n`).
    fn source(&self, o: usize, k: usize) -> Option<usize> {
        let s = (o * self.stride + k) as isize - self.pad as isize;
        let n = self.n as isize;
        if (0..n).contains(&s) {
            return Some(s as usize);
        }
        match self.padding {
            Padding::Zeros => None,
            Padding::Reflect => {
                let r = if s < 0 { -s } else { 2 * (n - 1) - s };
                if (0..n).contains(&r) {
                    Some(r as usize)
                } else {
                    None
                }
            }
        }
    }
}

fn axes(g: &ConvGeom) -> (Axis, Axis) {
    (
        Axis { n: g.h, out: g.out_h(), stride: g.stride, pad: g.pad, padding: g.padding },
        Axis { n: g.w, out: g.out_w(), stride: g.stride, pad: g.pad, padding: g.padding },
    )
}

/// Writes the column matrix of one image `x[cin, h, w]` into `cols` (length
/// [`ConvGeom::cols_len`]); every element of `cols` is overwritten.
pub fn im2col(g: &ConvGeom, x: &[f32], cols: &mut [f32]) -> Result<(), Im2colError> {
    im2col_rows(g, x, 0, g.out_h(), cols)
}

/// The columns of output rows `oy0..oy1` only: `cols[(c * kh + ki) * kw + kj,
/// (oy - oy0) * wo + ox]`, length `col_rows * (oy1 - oy0) * wo` (a band of
/// [`im2col`]'s matrix, for convolutions that go band by band).
pub fn im2col_rows(g: &ConvGeom, x: &[f32], oy0: usize, oy1: usize, cols: &mut [f32]) -> Result<(), Im2colError> {
    check_band(g, x, oy0, oy1, cols.len())?;
    let wo = g.out_w();
    im2col_planes(g, x, 0, oy0 * wo, oy1 * wo, cols)
}

/// The columns of output pixels `q0..q1` only (pixels counted row-major over
/// the whole output, `q = oy * wo + ox`; a range may start or end inside a
/// row): `cols[(c * kh + ki) * kw + kj, q - q0]`, length `col_rows * (q1 -
/// q0)`. A task that multiplies its own pixels (a forward pass split by
/// pixels, so that two workers get equal halves of a band of five rows)
/// builds them with this, where it reads them.
pub fn im2col_pixels(g: &ConvGeom, x: &[f32], q0: usize, q1: usize, cols: &mut [f32]) -> Result<(), Im2colError> {
    g.check()?;
    if q0 >= q1 || q1 > g.col_cols() || x.len() != g.input_len() || cols.len() != g.col_rows() * (q1 - q0) {
        return Err(Im2colError::LengthMismatch);
    }
    im2col_planes(g, x, 0, q0, q1, cols)
}

/// The rows of input channels `c0..c1` of [`im2col_rows`]'s band:
/// `cols[((c - c0) * kh + ki) * kw + kj, (oy - oy0) * wo + ox]`, length
/// `(c1 - c0) * kh * kw * (oy1 - oy0) * wo`. A task that multiplies its own
/// channels' rows (a weight gradient split by input channel) builds them
/// with this, where it reads them.
pub fn im2col_channels(g: &ConvGeom, x: &[f32], c0: usize, c1: usize, oy0: usize, oy1: usize, cols: &mut [f32]) -> Result<(), Im2colError> {
    g.check()?;
    let (ho, wo) = (g.out_h(), g.out_w());
    if oy0 >= oy1 || oy1 > ho || c0 >= c1 || c1 > g.cin || x.len() != g.input_len() {
        return Err(Im2colError::LengthMismatch);
    }
    let band = (oy1 - oy0) * wo;
    if cols.len() != (c1 - c0) * g.kh * g.kw * band {
        return Err(Im2colError::LengthMismatch);
    }
    im2col_planes(g, x, c0, oy0 * wo, oy1 * wo, cols)
}

/// [`im2col_rows`] with the input channels split over `exec`'s workers
/// (each task writes the rows of its own channels: a copy, so the bits
/// cannot differ).
pub fn im2col_rows_par(exec: &dyn crate::exec::Executor, g: &ConvGeom, x: &[f32], oy0: usize, oy1: usize, cols: &mut [f32]) -> Result<(), Im2colError> {
    let band = check_band(g, x, oy0, oy1, cols.len())?;
    let per_channel = g.kh * g.kw * band;
    let tasks = crate::exec::split_count(exec, cols.len()).min(g.cin);
    let (q0, q1) = (oy0 * g.out_w(), oy1 * g.out_w());
    if tasks <= 1 {
        return im2col_planes(g, x, 0, q0, q1, cols);
    }
    let channels = g.cin.div_ceil(tasks);
    crate::exec::for_each_part(exec, cols, channels * per_channel, &|i, part, _| {
        // Cannot fail: the geometry and lengths were checked above.
        let _ = im2col_planes(g, x, i * channels, q0, q1, part);
    });
    Ok(())
}

/// Checks the geometry and lengths of a band `oy0..oy1`; returns its pixels.
fn check_band(g: &ConvGeom, x: &[f32], oy0: usize, oy1: usize, cols_len: usize) -> Result<usize, Im2colError> {
    g.check()?;
    let (ho, wo) = (g.out_h(), g.out_w());
    if oy0 >= oy1 || oy1 > ho {
        return Err(Im2colError::LengthMismatch);
    }
    let band = (oy1 - oy0) * wo;
    if x.len() != g.input_len() || cols_len != g.col_rows() * band {
        return Err(Im2colError::LengthMismatch);
    }
    Ok(band)
}

/// The rows of input channels `c0..` (as many as `cols` holds) for the
/// checked output pixels `q0..q1` (row-major over the whole output, so a
/// range may start and end inside a row).
fn im2col_planes(g: &ConvGeom, x: &[f32], c0: usize, q0: usize, q1: usize, cols: &mut [f32]) -> Result<(), Im2colError> {
    let (ay, ax) = axes(g);
    let wo = ax.out;
    let band = q1 - q0;
    let planes = cols.len() / (g.kh * g.kw * band).max(1);
    let mut rows = cols.chunks_exact_mut(band);
    for plane in x.chunks_exact(g.h * g.w).skip(c0).take(planes) {
        for ki in 0..g.kh {
            for kj in 0..g.kw {
                let Some(row) = rows.next() else { return Err(Im2colError::LengthMismatch) };
                let (lo, hi) = ax.interior(kj);
                // One output row's share of the range at a time: columns
                // a..a + out.len() of row oy.
                let (mut oy, mut a) = (q0 / wo, q0 % wo);
                let mut rest = row;
                while !rest.is_empty() {
                    let (out, tail) = rest.split_at_mut((wo - a).min(rest.len()));
                    rest = tail;
                    let b = a + out.len();
                    match ay.source(oy, ki) {
                        None => out.fill(0.0),
                        Some(sy) => {
                            let line = &plane[sy * g.w..(sy + 1) * g.w];
                            let (ilo, ihi) = (lo.clamp(a, b), hi.clamp(a, b));
                            let (head, body) = out.split_at_mut(ilo - a);
                            let (inner, end) = body.split_at_mut(ihi - ilo);
                            for (ox, o) in (a..ilo).zip(head) {
                                *o = ax.source(ox, kj).map_or(0.0, |sx| line[sx]);
                            }
                            if ihi > ilo {
                                let first = ilo * g.stride + kj - g.pad;
                                if g.stride == 1 {
                                    inner.copy_from_slice(&line[first..first + (ihi - ilo)]);
                                } else {
                                    for (o, v) in inner.iter_mut().zip(line[first..].iter().step_by(g.stride)) {
                                        *o = *v;
                                    }
                                }
                            }
                            for (ox, o) in (ihi..b).zip(end) {
                                *o = ax.source(ox, kj).map_or(0.0, |sx| line[sx]);
                            }
                        }
                    }
                    (oy, a) = (oy + 1, 0);
                }
            }
        }
    }
    Ok(())
}

/// [`col2im`] with the input channels split over `exec`'s workers: each
/// task adds its own channels' rows into their own planes, in the order of
/// [`col2im`], so the bits are the same.
pub fn col2im_par(exec: &dyn crate::exec::Executor, g: &ConvGeom, cols: &[f32], dx: &mut [f32]) -> Result<(), Im2colError> {
    g.check()?;
    if dx.len() != g.input_len() || cols.len() != g.cols_len() {
        return Err(Im2colError::LengthMismatch);
    }
    let tasks = crate::exec::split_count(exec, cols.len()).min(g.cin);
    if tasks <= 1 {
        return col2im(g, cols, dx);
    }
    let channels = g.cin.div_ceil(tasks);
    let (plane, rows) = (g.h * g.w, g.kh * g.kw * g.col_cols());
    crate::exec::for_each_part(exec, dx, channels * plane, &|i, part, _| {
        let c0 = i * channels;
        let sub = ConvGeom { cin: part.len() / plane, ..*g };
        // Cannot fail: the sub-geometry of a checked one, exact lengths.
        let _ = col2im(&sub, &cols[c0 * rows..(c0 + sub.cin) * rows], part);
    });
    Ok(())
}

/// The adjoint of [`im2col`]: adds every entry of `cols` into `dx[cin, h, w]`
/// at the position it was read from (accumulates; zero `dx` first for a plain
/// result). Order: rows `(c, ki, kj)`, then `oy`, then `ox`, all ascending.
pub fn col2im(g: &ConvGeom, cols: &[f32], dx: &mut [f32]) -> Result<(), Im2colError> {
    g.check()?;
    if dx.len() != g.input_len() || cols.len() != g.cols_len() {
        return Err(Im2colError::LengthMismatch);
    }
    let (ay, ax) = axes(g);
    let (ho, wo) = (ay.out, ax.out);
    let mut rows = cols.chunks_exact(ho * wo);
    for plane in dx.chunks_exact_mut(g.h * g.w) {
        for ki in 0..g.kh {
            for kj in 0..g.kw {
                let Some(row) = rows.next() else { return Err(Im2colError::LengthMismatch) };
                let (lo, hi) = ax.interior(kj);
                for (oy, src) in row.chunks_exact(wo).enumerate() {
                    let Some(sy) = ay.source(oy, ki) else { continue };
                    let line = &mut plane[sy * g.w..(sy + 1) * g.w];
                    for (ox, v) in src.iter().enumerate().take(lo) {
                        if let Some(sx) = ax.source(ox, kj) {
                            line[sx] += *v;
                        }
                    }
                    if hi > lo {
                        let first = lo * g.stride + kj - g.pad;
                        if g.stride == 1 {
                            for (d, v) in line[first..first + (hi - lo)].iter_mut().zip(&src[lo..hi]) {
                                *d += *v;
                            }
                        } else {
                            for (d, v) in line[first..].iter_mut().step_by(g.stride).zip(&src[lo..hi]) {
                                *d += *v;
                            }
                        }
                    }
                    for (ox, v) in src.iter().enumerate().skip(hi) {
                        if let Some(sx) = ax.source(ox, kj) {
                            line[sx] += *v;
                        }
                    }
                }
            }
        }
    }
    Ok(())
}

/// Test-only helpers shared by the kernel tests: seeded data and f64 central differences.
#[cfg(test)]
pub(crate) mod testutil {
    use crate::rng::Pcg32;

    /// `n` values uniform in `[lo, hi)` (exact in f32) from a seeded generator.
    pub fn random(n: usize, seed: u64, lo: f32, hi: f32) -> Vec<f32> {
        let mut r = Pcg32::new(seed, 7);
        (0..n).map(|_| r.uniform(lo, hi)).collect()
    }

    /// f64 copy of an f32 slice.
    pub fn wide(x: &[f32]) -> Vec<f64> {
        x.iter().map(|&v| v as f64).collect()
    }

    /// Gradient of `f` at `x` by central differences with step `h`, in f64.
    pub fn central_diff(x: &[f64], h: f64, mut f: impl FnMut(&[f64]) -> f64) -> Vec<f64> {
        let mut x = x.to_vec();
        (0..x.len())
            .map(|i| {
                let v = x[i];
                x[i] = v + h;
                let up = f(&x);
                x[i] = v - h;
                let down = f(&x);
                x[i] = v;
                (up - down) / (2.0 * h)
            })
            .collect()
    }

    /// `sum(a * b)` in f64.
    pub fn dot(a: &[f64], b: &[f64]) -> f64 {
        a.iter().zip(b).map(|(x, y)| x * y).sum()
    }

    /// Asserts `|got - want| <= atol + rtol * |want|` elementwise, naming the first failure.
    pub fn assert_close(what: &str, got: &[f32], want: &[f64], atol: f64, rtol: f64) {
        assert_eq!(got.len(), want.len(), "{what}: length");
        for (i, (g, w)) in got.iter().zip(want).enumerate() {
            let err = (*g as f64 - w).abs();
            assert!(err <= atol + rtol * w.abs(), "{what}[{i}]: got {g}, want {w} (err {err:e})");
        }
    }
}

#[cfg(test)]
mod tests {
    use super::testutil::*;
    use super::*;

    fn geom(cin: usize, h: usize, w: usize, k: usize, stride: usize, pad: usize, padding: Padding) -> ConvGeom {
        ConvGeom { cin, h, w, kh: k, kw: k, stride, pad, padding }
    }

    /// PyTorch's F.pad reflect, written independently: an explicit padded copy.
    fn padded(g: &ConvGeom, x: &[f32]) -> (Vec<f32>, usize, usize) {
        let (hp, wp) = (g.h + 2 * g.pad, g.w + 2 * g.pad);
        let mut out = vec![0.0; g.cin * hp * wp];
        for c in 0..g.cin {
            for y in 0..hp {
                for xx in 0..wp {
                    let mut sy = y as i64 - g.pad as i64;
                    let mut sx = xx as i64 - g.pad as i64;
                    let inside = sy >= 0 && sy < g.h as i64 && sx >= 0 && sx < g.w as i64;
                    if g.padding == Padding::Reflect {
                        sy = sy.abs();
                        sx = sx.abs();
                        if sy >= g.h as i64 {
                            sy = 2 * (g.h as i64 - 1) - sy;
                        }
                        if sx >= g.w as i64 {
                            sx = 2 * (g.w as i64 - 1) - sx;
                        }
                    } else if !inside {
                        continue;
                    }
                    out[(c * hp + y) * wp + xx] = x[(c * g.h + sy as usize) * g.w + sx as usize];
                }
            }
        }
        (out, hp, wp)
    }

    fn naive_im2col(g: &ConvGeom, x: &[f32]) -> Vec<f32> {
        let (xp, _hp, wp) = padded(g, x);
        let hp = g.h + 2 * g.pad;
        let (ho, wo) = (g.out_h(), g.out_w());
        let mut cols = Vec::new();
        for c in 0..g.cin {
            for ki in 0..g.kh {
                for kj in 0..g.kw {
                    for oy in 0..ho {
                        for ox in 0..wo {
                            cols.push(xp[(c * hp + oy * g.stride + ki) * wp + ox * g.stride + kj]);
                        }
                    }
                }
            }
        }
        cols
    }

    #[test]
    fn im2col_matches_explicit_padding_for_kernels_1_to_7() {
        let mut seed = 1;
        for k in 1..=7 {
            for stride in 1..=3 {
                for pad in 0..=k / 2 + 1 {
                    for padding in [Padding::Zeros, Padding::Reflect] {
                        let g = geom(2, 7, 9, k, stride, pad, padding);
                        if g.check().is_err() {
                            continue;
                        }
                        seed += 1;
                        let x = random(g.input_len(), seed, -1.0, 1.0);
                        let mut cols = vec![f32::NAN; g.cols_len()];
                        im2col(&g, &x, &mut cols).unwrap();
                        assert_eq!(cols, naive_im2col(&g, &x), "k{k} s{stride} p{pad} {padding:?}");
                    }
                }
            }
        }
    }

    #[test]
    fn every_pixel_range_is_its_columns_of_the_whole_matrix() {
        // Ranges that start and end inside rows, span several rows, cover
        // one pixel or all of them, over padded and strided borders.
        for (k, stride, pad, padding) in [(3, 1, 1, Padding::Reflect), (3, 2, 1, Padding::Zeros), (5, 1, 2, Padding::Zeros), (1, 1, 0, Padding::Zeros)] {
            let g = geom(2, 6, 7, k, stride, pad, padding);
            let x = random(g.input_len(), 21, -1.0, 1.0);
            let mut whole = vec![f32::NAN; g.cols_len()];
            im2col(&g, &x, &mut whole).unwrap();
            let q = g.col_cols();
            for (q0, q1) in [(0, q), (0, 1), (q - 1, q), (2, 5), (3, 3 + g.out_w()), (1, q - 2), (g.out_w() - 1, 2 * g.out_w() + 1)] {
                let mut part = vec![f32::NAN; g.col_rows() * (q1 - q0)];
                im2col_pixels(&g, &x, q0, q1, &mut part).unwrap();
                for r in 0..g.col_rows() {
                    assert_eq!(part[r * (q1 - q0)..(r + 1) * (q1 - q0)], whole[r * q + q0..r * q + q1], "k{k} s{stride} {padding:?} pixels {q0}..{q1} row {r}");
                }
            }
            let mut one = vec![0.0; g.col_rows()];
            assert_eq!(im2col_pixels(&g, &x, 1, 1, &mut one[..0]), Err(Im2colError::LengthMismatch));
            assert_eq!(im2col_pixels(&g, &x, q, q + 1, &mut one), Err(Im2colError::LengthMismatch));
            assert_eq!(im2col_pixels(&g, &x, 0, 2, &mut one), Err(Im2colError::LengthMismatch));
        }
    }

    #[test]
    fn reflect_does_not_repeat_the_edge() {
        // 1 channel, one row 1..=5, 3-wide kernel, pad 2: the padded row is 3 2 1 2 3 4 5 4 3.
        let g = ConvGeom { cin: 1, h: 1, w: 5, kh: 1, kw: 1, stride: 1, pad: 0, padding: Padding::Reflect };
        assert!(g.check().is_ok());
        let g = ConvGeom { h: 3, w: 5, kh: 3, kw: 1, pad: 2, ..g };
        let x: Vec<f32> = (0..15).map(|i| (i % 5 + 1) as f32).collect();
        let mut cols = vec![0.0; g.cols_len()];
        im2col(&g, &x, &mut cols).unwrap();
        // Row ki = 0 (kj = 0) at oy = 0 reads padded row 0 = input row 2; its 9 columns:
        assert_eq!(g.out_w(), 9);
        assert_eq!(&cols[..9], &[3.0, 2.0, 1.0, 2.0, 3.0, 4.0, 5.0, 4.0, 3.0]);
    }

    #[test]
    fn col2im_is_the_adjoint_of_im2col() {
        for (k, stride, pad, padding) in
            [(3, 1, 1, Padding::Zeros), (3, 2, 1, Padding::Reflect), (7, 2, 3, Padding::Reflect), (5, 1, 2, Padding::Zeros), (2, 2, 0, Padding::Zeros)]
        {
            let g = geom(3, 7, 9, k, stride, pad, padding);
            let x = random(g.input_len(), 11, -1.0, 1.0);
            let c = random(g.cols_len(), 12, -1.0, 1.0);
            let mut cols = vec![0.0; g.cols_len()];
            im2col(&g, &x, &mut cols).unwrap();
            let mut dx = vec![0.0; g.input_len()];
            col2im(&g, &c, &mut dx).unwrap();
            let lhs = dot(&wide(&cols), &wide(&c));
            let rhs = dot(&wide(&x), &wide(&dx));
            assert!((lhs - rhs).abs() < 1e-4, "k{k} s{stride} {padding:?}: {lhs} vs {rhs}");
        }
    }

    #[test]
    fn bad_geometry_and_lengths_are_errors() {
        let g = geom(1, 3, 3, 3, 1, 3, Padding::Reflect);
        assert_eq!(g.check(), Err(Im2colError::ReflectPadTooLarge));
        let g = geom(1, 3, 3, 5, 1, 0, Padding::Zeros);
        assert_eq!(g.check(), Err(Im2colError::KernelLargerThanInput));
        let g = geom(1, 3, 3, 3, 0, 0, Padding::Zeros);
        assert_eq!(g.check(), Err(Im2colError::ZeroSize));
        let g = geom(1, 3, 3, 3, 1, 1, Padding::Zeros);
        let mut cols = vec![0.0; g.cols_len() - 1];
        assert_eq!(im2col(&g, &[0.0; 9], &mut cols), Err(Im2colError::LengthMismatch));
        assert_eq!(col2im(&g, &cols, &mut [0.0; 9]), Err(Im2colError::LengthMismatch));
    }
}
