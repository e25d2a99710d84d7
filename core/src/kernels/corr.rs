//! RAFT's correlation block (batch 1): the all-pairs volume, its average-pooled
//! pyramid and the `(2r + 1)^2` window lookup, forward and backward.
//!
//! - Volume: `vol[i, j] = (sum_d f1[d, i] * f2[d, j]) / sqrt(D)` for feature maps
//!   `f1[D, h1 * w1]`, `f2[D, h2 * w2]`, i.e. `[h1*w1, h2, w2]` = RAFT's
//!   `CorrBlock.corr` reshaped to `[h1*w1, 1, h2, w2]`. The sum is the GEMM's
//!   (`d` ascending, `fmaf`); then one division by `sqrtf(D)`.
//! - Pyramid: level 0 is the volume; level `l` is `avg_pool2d(2, stride 2)` of
//!   level `l - 1` (floor), each level stored after the previous one in one
//!   buffer ([`CorrPyramid`] gives the layout).
//! - Lookup: for query pixel `p` with coordinates `(x, y) = coords[0/1, p]`
//!   (level-0 pixels), level `l` samples plane `p` of level `l` bilinearly with
//!   zero padding at `(x / 2^l + dx, y / 2^l + dy)`, `dx, dy` in `-r..=r`, in
//!   pixel coordinates (`align_corners=True`). Output channel
//!   `l * (2r+1)^2 + a * (2r+1) + b` holds offset `dx = a - r`, `dy = b - r`:
//!   RAFT stacks `meshgrid(dy, dx)` as `(x, y)` offsets, so the FIRST window
//!   index runs over x (x-offset major).
//!   All samples of a window share the centre's bilinear weights (computed
//!   once from `x / 2^l`), which equals sampling at `x / 2^l + dx` up to the
//!   f32 rounding of that sum, and is several times faster.
//!
//! A level that is 1 pixel high or wide: RAFT normalises by `W - 1 = 0` there
//! and gets NaN. Here sampling is done in pixel coordinates, so such a level
//! is well defined: its single row/column sits at coordinate 0, a sample at
//! `x` reads it with weight `1 - |x|` for `|x| < 1` and 0 beyond (the same zero
//! padding as everywhere else), and gradients follow the same formulas.
//!
//! Backward functions accumulate into their gradient slices. Outside the GEMM,
//! multiply-adds are plain `a * b + c` (two roundings, no `fmaf`).
//!
//! Use (RAFT's `CorrBlock(f1, f2, L, r)(coords)`): [`corr_block_forward`] into a
//! pyramid buffer of [`CorrPyramid::len`], then [`corr_lookup_forward`]. Backward:
//! [`corr_lookup_backward`] into a zeroed `dpyr` (and `dcoords`), then
//! [`corr_block_backward`] on that `dpyr` into `df1`, `df2` (scratch of
//! [`corr_volume_scratch_len`]).

use super::gemm::{gemm_par, GemmError, MatRef};
use super::pool::{avg_pool2_backward_par, avg_pool2_forward_par, Planes};
use crate::exec::{for_each_part, for_each_part2, for_each_range, split_count, Executor, SEQUENTIAL};

/// Why a correlation call was refused.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CorrError {
    /// A size, the number of levels, or the feature dimension is zero.
    ZeroSize,
    /// A pyramid level would be empty: level `l - 1` must be at least 2x2.
    LevelTooSmall,
    /// A size product overflows `usize`.
    Overflow,
    /// A slice does not have the length the shapes imply.
    LengthMismatch,
    /// The scratch buffer is shorter than [`corr_volume_scratch_len`].
    ScratchTooSmall,
    /// The GEMM refused (its packing buffer is too small).
    Gemm(GemmError),
}

impl From<GemmError> for CorrError {
    fn from(e: GemmError) -> Self {
        CorrError::Gemm(e)
    }
}

/// Feature maps `f1[d, h1, w1]` and `f2[d, h2, w2]` (RAFT: the same size).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct CorrShape {
    /// Feature channels `D`.
    pub d: usize,
    /// Height of `f1` (query pixels).
    pub h1: usize,
    /// Width of `f1`.
    pub w1: usize,
    /// Height of `f2` (the volume's planes).
    pub h2: usize,
    /// Width of `f2`.
    pub w2: usize,
}

impl CorrShape {
    /// `(h1 * w1, h2 * w2)`, checked.
    fn pixels(&self) -> Result<(usize, usize), CorrError> {
        if self.d == 0 || self.h1 == 0 || self.w1 == 0 || self.h2 == 0 || self.w2 == 0 {
            return Err(CorrError::ZeroSize);
        }
        let (Some(a), Some(b)) = (self.h1.checked_mul(self.w1), self.h2.checked_mul(self.w2)) else {
            return Err(CorrError::Overflow);
        };
        match (a.checked_mul(b), self.d.checked_mul(a.max(b))) {
            (Some(_), Some(_)) => Ok((a, b)),
            _ => Err(CorrError::Overflow),
        }
    }
    /// The pyramid of `levels` levels over this shape's volume.
    pub fn pyramid(&self, levels: usize) -> CorrPyramid {
        CorrPyramid { planes: self.h1.saturating_mul(self.w1), h: self.h2, w: self.w2, levels }
    }
}

/// f32 scratch [`corr_volume_backward_par`] needs: `d * max(h1*w1, h2*w2)`.
pub fn corr_volume_scratch_len(s: &CorrShape) -> usize {
    s.d.saturating_mul(s.h1.saturating_mul(s.w1).max(s.h2.saturating_mul(s.w2)))
}

/// `vol = f1^T f2 / sqrt(D)`, overwriting `vol[h1*w1, h2*w2]`; `pack` is the GEMM's.
pub fn corr_volume_forward(s: &CorrShape, f1: &[f32], f2: &[f32], vol: &mut [f32], pack: &mut [f32]) -> Result<(), CorrError> {
    corr_volume_forward_par(&SEQUENTIAL, s, f1, f2, vol, pack)
}

/// [`corr_volume_forward`] split over `exec`: the product by blocks of the
/// volume (`gemm_par`), the division by element ranges. Same bits.
pub fn corr_volume_forward_par(exec: &dyn Executor, s: &CorrShape, f1: &[f32], f2: &[f32], vol: &mut [f32], pack: &mut [f32]) -> Result<(), CorrError> {
    let (a, b) = s.pixels()?;
    if f1.len() != s.d * a || f2.len() != s.d * b || vol.len() != a * b {
        return Err(CorrError::LengthMismatch);
    }
    let f1t = MatRef::row_major(f1, s.d, a).t();
    gemm_par(exec, f1t, MatRef::row_major(f2, s.d, b), vol, b, false, pack)?;
    let root = libm::sqrtf(s.d as f32);
    for_each_range(exec, vol, 1, &|_, part| {
        for v in part.iter_mut() {
            *v /= root;
        }
    });
    Ok(())
}

/// Adds the gradients of [`corr_volume_forward`] to `df1` and/or `df2` given
/// `dvol`: `df1 += (f2 dvol^T) / sqrt(D)`, `df2 += (f1 dvol) / sqrt(D)` (GEMM
/// into `scratch`, then one division and one addition per element), split
/// over `exec` ([`SEQUENTIAL`] for none): each product by blocks
/// (`gemm_par`), each division and addition by element ranges. Same bits.
#[allow(clippy::too_many_arguments)]
pub fn corr_volume_backward_par(
    exec: &dyn Executor,
    s: &CorrShape,
    f1: &[f32],
    f2: &[f32],
    dvol: &[f32],
    df1: Option<&mut [f32]>,
    df2: Option<&mut [f32]>,
    scratch: &mut [f32],
    pack: &mut [f32],
) -> Result<(), CorrError> {
    let (a, b) = s.pixels()?;
    if f1.len() != s.d * a
        || f2.len() != s.d * b
        || dvol.len() != a * b
        || df1.as_ref().is_some_and(|d| d.len() != s.d * a)
        || df2.as_ref().is_some_and(|d| d.len() != s.d * b)
    {
        return Err(CorrError::LengthMismatch);
    }
    if scratch.len() < corr_volume_scratch_len(s) {
        return Err(CorrError::ScratchTooSmall);
    }
    let root = libm::sqrtf(s.d as f32);
    let dv = MatRef::row_major(dvol, a, b);
    let add_divided = |d: &mut [f32], t: &[f32]| {
        for_each_range(exec, d, 1, &|first, part| {
            for (x, &v) in part.iter_mut().zip(&t[first..]) {
                *x += v / root;
            }
        });
    };
    if let Some(df1) = df1 {
        let t = &mut scratch[..s.d * a];
        gemm_par(exec, MatRef::row_major(f2, s.d, b), dv.t(), t, a, false, pack)?;
        add_divided(df1, t);
    }
    if let Some(df2) = df2 {
        let t = &mut scratch[..s.d * b];
        gemm_par(exec, MatRef::row_major(f1, s.d, a), dv, t, b, false, pack)?;
        add_divided(df2, t);
    }
    Ok(())
}

/// Layout of a correlation pyramid: `levels` levels of `planes` planes each,
/// level `l` of size `(h >> l) x (w >> l)` (floors of repeated halving),
/// stored level after level.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct CorrPyramid {
    /// Planes per level (query pixels `h1 * w1`).
    pub planes: usize,
    /// Level-0 plane height (`h2`).
    pub h: usize,
    /// Level-0 plane width (`w2`).
    pub w: usize,
    /// Number of levels (>= 1).
    pub levels: usize,
}

impl CorrPyramid {
    /// Checks that every level is non-empty and the total length fits `usize`.
    pub fn check(&self) -> Result<(), CorrError> {
        if self.planes == 0 || self.h == 0 || self.w == 0 || self.levels == 0 {
            return Err(CorrError::ZeroSize);
        }
        let mut total = 0usize;
        let (mut h, mut w) = (self.h, self.w);
        for l in 0..self.levels {
            if l > 0 {
                if h < 2 || w < 2 {
                    return Err(CorrError::LevelTooSmall);
                }
                h /= 2;
                w /= 2;
            }
            let n = self.planes.checked_mul(h).and_then(|v| v.checked_mul(w)).ok_or(CorrError::Overflow)?;
            total = total.checked_add(n).ok_or(CorrError::Overflow)?;
        }
        Ok(())
    }
    /// Plane size of level `l`.
    pub fn level_size(&self, l: usize) -> (usize, usize) {
        let s = l.min(usize::BITS as usize - 1);
        (self.h >> s, self.w >> s)
    }
    /// The planes of level `l`.
    pub fn level_planes(&self, l: usize) -> Planes {
        let (h, w) = self.level_size(l);
        Planes { count: self.planes, h, w }
    }
    /// First f32 of level `l` in the pyramid buffer (saturating: exact once [`CorrPyramid::check`] passed).
    pub fn level_offset(&self, l: usize) -> usize {
        (0..l).fold(0usize, |acc, i| acc.saturating_add(self.level_len(i)))
    }
    /// f32 elements of level `l` (saturating).
    pub fn level_len(&self, l: usize) -> usize {
        let (h, w) = self.level_size(l);
        self.planes.saturating_mul(h).saturating_mul(w)
    }
    /// f32 elements of the whole pyramid.
    pub fn len(&self) -> usize {
        self.level_offset(self.levels)
    }
    /// True when the pyramid holds no elements.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// Fills levels `1..levels` of `pyr` by pooling; level 0 (the volume, e.g.
/// written by [`corr_volume_forward`] into `pyr[..level_len(0)]`) is read.
pub fn corr_pyramid_forward(p: &CorrPyramid, pyr: &mut [f32]) -> Result<(), CorrError> {
    corr_pyramid_forward_par(&SEQUENTIAL, p, pyr)
}

/// [`corr_pyramid_forward`] with each level's pooling split over `exec`
/// by planes (same bits).
pub fn corr_pyramid_forward_par(exec: &dyn Executor, p: &CorrPyramid, pyr: &mut [f32]) -> Result<(), CorrError> {
    p.check()?;
    if pyr.len() != p.len() {
        return Err(CorrError::LengthMismatch);
    }
    for l in 1..p.levels {
        let (below, above) = pyr.split_at_mut(p.level_offset(l));
        let src = &below[p.level_offset(l - 1)..];
        avg_pool2_forward_par(exec, p.level_planes(l - 1), src, &mut above[..p.level_len(l)]).map_err(|_| CorrError::LengthMismatch)?;
    }
    Ok(())
}

/// Folds the gradients of levels `levels-1 .. 1` (top down) into the level
/// below, so that afterwards `dpyr[..level_len(0)]` is the full gradient of the
/// volume. `dpyr` is updated in place (upper levels are left as they were).
pub fn corr_pyramid_backward(p: &CorrPyramid, dpyr: &mut [f32]) -> Result<(), CorrError> {
    corr_pyramid_backward_par(&SEQUENTIAL, p, dpyr)
}

/// [`corr_pyramid_backward`] with each level's fold split over `exec` by
/// planes (same bits: a plane's gradient stays in its plane).
pub fn corr_pyramid_backward_par(exec: &dyn Executor, p: &CorrPyramid, dpyr: &mut [f32]) -> Result<(), CorrError> {
    p.check()?;
    if dpyr.len() != p.len() {
        return Err(CorrError::LengthMismatch);
    }
    for l in (1..p.levels).rev() {
        let (below, above) = dpyr.split_at_mut(p.level_offset(l));
        let dst = &mut below[p.level_offset(l - 1)..];
        avg_pool2_backward_par(exec, p.level_planes(l - 1), &above[..p.level_len(l)], dst).map_err(|_| CorrError::LengthMismatch)?;
    }
    Ok(())
}

/// The whole block's forward: the volume into level 0 of `pyr`, then the pyramid.
pub fn corr_block_forward(s: &CorrShape, levels: usize, f1: &[f32], f2: &[f32], pyr: &mut [f32], pack: &mut [f32]) -> Result<(), CorrError> {
    corr_block_forward_par(&SEQUENTIAL, s, levels, f1, f2, pyr, pack)
}

/// [`corr_block_forward`] split over `exec` (same bits).
pub fn corr_block_forward_par(exec: &dyn Executor, s: &CorrShape, levels: usize, f1: &[f32], f2: &[f32], pyr: &mut [f32], pack: &mut [f32]) -> Result<(), CorrError> {
    let p = s.pyramid(levels);
    s.pixels()?;
    p.check()?;
    if pyr.len() != p.len() {
        return Err(CorrError::LengthMismatch);
    }
    corr_volume_forward_par(exec, s, f1, f2, &mut pyr[..p.level_len(0)], pack)?;
    corr_pyramid_forward_par(exec, &p, pyr)
}

/// The whole block's backward: [`corr_pyramid_backward`] on `dpyr` (in place),
/// then [`corr_volume_backward_par`] into `df1`/`df2` (accumulated).
#[allow(clippy::too_many_arguments)]
pub fn corr_block_backward(
    s: &CorrShape,
    levels: usize,
    f1: &[f32],
    f2: &[f32],
    dpyr: &mut [f32],
    df1: Option<&mut [f32]>,
    df2: Option<&mut [f32]>,
    scratch: &mut [f32],
    pack: &mut [f32],
) -> Result<(), CorrError> {
    corr_block_backward_par(&SEQUENTIAL, s, levels, f1, f2, dpyr, CorrGrads::Each(df1, df2), scratch, pack)
}

/// Where [`corr_block_backward_par`] adds the features' gradients.
#[derive(Debug)]
pub enum CorrGrads<'g> {
    /// `df1` and `df2`, either of which may be left out.
    Each(Option<&'g mut [f32]>, Option<&'g mut [f32]>),
    /// `f1` and `f2` are one tensor: both gradients go into this slice,
    /// `f1`'s first, as two separate accumulations would add them.
    Same(&'g mut [f32]),
}

/// [`corr_block_backward`] split over `exec`: the pyramid is folded once
/// (by planes) whichever gradients are asked for, then each product and
/// addition is split ([`corr_volume_backward_par`]). Same bits.
#[allow(clippy::too_many_arguments)]
pub fn corr_block_backward_par(
    exec: &dyn Executor,
    s: &CorrShape,
    levels: usize,
    f1: &[f32],
    f2: &[f32],
    dpyr: &mut [f32],
    grads: CorrGrads<'_>,
    scratch: &mut [f32],
    pack: &mut [f32],
) -> Result<(), CorrError> {
    let p = s.pyramid(levels);
    s.pixels()?;
    corr_pyramid_backward_par(exec, &p, dpyr)?;
    let dvol = &dpyr[..p.level_len(0)];
    match grads {
        CorrGrads::Each(df1, df2) => corr_volume_backward_par(exec, s, f1, f2, dvol, df1, df2, scratch, pack),
        CorrGrads::Same(d) => {
            corr_volume_backward_par(exec, s, f1, f2, dvol, Some(&mut *d), None, scratch, pack)?;
            corr_volume_backward_par(exec, s, f1, f2, dvol, None, Some(d), scratch, pack)
        }
    }
}

/// Copies `src` into `dst` (one length), split over `exec` by ranges: the
/// backward's private copy of a pyramid gradient before it is folded.
pub fn copy_par(exec: &dyn Executor, src: &[f32], dst: &mut [f32]) -> Result<(), CorrError> {
    if src.len() != dst.len() {
        return Err(CorrError::LengthMismatch);
    }
    for_each_range(exec, dst, 1, &|first, part| part.copy_from_slice(&src[first..first + part.len()]));
    Ok(())
}

/// A window lookup into a pyramid: `(2 radius + 1)^2` samples per level.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct CorrLookup {
    /// The pyramid looked into (`planes` = query pixels).
    pub pyramid: CorrPyramid,
    /// Window radius `r`.
    pub radius: usize,
}

impl CorrLookup {
    /// Window side `2r + 1`.
    pub fn side(&self) -> usize {
        2 * self.radius + 1
    }
    /// Output channels `levels * (2r + 1)^2`.
    pub fn channels(&self) -> usize {
        self.pyramid.levels * self.side() * self.side()
    }
    /// f32 elements of `coords` (`2 * planes`) and of the output (`channels * planes`).
    pub fn lengths(&self) -> Result<(usize, usize), CorrError> {
        self.pyramid.check()?;
        let k = self.radius.checked_mul(2).and_then(|v| v.checked_add(1)).ok_or(CorrError::Overflow)?;
        let c = k.checked_mul(k).and_then(|v| v.checked_mul(self.pyramid.levels));
        match (c.and_then(|c| c.checked_mul(self.pyramid.planes)), self.pyramid.planes.checked_mul(2)) {
            (Some(o), Some(co)) => Ok((co, o)),
            _ => Err(CorrError::Overflow),
        }
    }
}

/// `1 / 2^l`, exact.
fn level_scale(l: usize) -> f32 {
    libm::ldexpf(1.0, -(l.min(126) as i32))
}

/// Centres farther than this from the origin read only zero padding.
const FAR: f32 = (1u32 << 30) as f32;

/// The `(2r+1)^2` bilinear window around one centre in one `h x w` plane.
///
/// All samples of a window share the centre's weights: sample `(a, b)` reads
/// the 2x2 taps at column `floor(cx) + a - r (+1)` and row `floor(cy) + b - r
/// (+1)` with weights `wx = ((x0 + 1) - cx, cx - x0)` and likewise `wy`. This
/// is RAFT's sampling at `cx + dx` (integer `dx`), except that the
/// fractional part is not re-rounded per sample.
#[derive(Clone, Copy, Debug)]
struct Window {
    /// Column of tap 0 of sample `a = 0`: `floor(cx) - r`.
    x0: i64,
    /// Row of tap 0 of sample `b = 0`: `floor(cy) - r`.
    y0: i64,
    wx: [f32; 2],
    wy: [f32; 2],
    /// Centre is NaN: every sample is NaN.
    nan: bool,
    /// Centre is infinite or beyond [`FAR`]: every sample reads zero padding.
    far: bool,
    h: i64,
    w: i64,
}

impl Window {
    fn new(h: usize, w: usize, cx: f32, cy: f32, radius: usize) -> Window {
        let (fx, fy) = (libm::floorf(cx), libm::floorf(cy));
        let nan = cx.is_nan() || cy.is_nan();
        let far = !nan && (fx.abs() >= FAR || fy.abs() >= FAR);
        let (x0, y0) = if nan || far { (0, 0) } else { (fx as i64 - radius as i64, fy as i64 - radius as i64) };
        Window { x0, y0, wx: [(fx + 1.0) - cx, cx - fx], wy: [(fy + 1.0) - cy, cy - fy], nan, far, h: h as i64, w: w as i64 }
    }

    /// Flat index of tap `(i, j)` (row, column offset 0/1) of sample `(a, b)`, if inside the plane.
    fn at(&self, a: usize, b: usize, i: usize, j: usize) -> Option<usize> {
        let c = self.x0 + (a + j) as i64;
        let r = self.y0 + (b + i) as i64;
        if (0..self.w).contains(&c) && (0..self.h).contains(&r) {
            Some((r * self.w + c) as usize)
        } else {
            None
        }
    }

    /// The bilinear value of sample `(a, b)`; taps in the order nw, ne, sw, se.
    fn sample(&self, plane: &[f32], a: usize, b: usize) -> f32 {
        if self.nan {
            return f32::NAN;
        }
        if self.far {
            return 0.0;
        }
        let mut acc = 0.0;
        for (i, j) in [(0, 0), (0, 1), (1, 0), (1, 1)] {
            if let Some(v) = self.at(a, b, i, j).and_then(|t| plane.get(t)) {
                acc += *v * (self.wx[j] * self.wy[i]);
            }
        }
        acc
    }

    /// Scatters `g` of sample `(a, b)` into `dplane` and returns its
    /// `(d/dcx, d/dcy) * g` (the formulas of [`super::sample`]).
    fn backward(&self, plane: &[f32], dplane: Option<&mut [f32]>, a: usize, b: usize, g: f32) -> (f32, f32) {
        if self.nan {
            return (f32::NAN, f32::NAN);
        }
        if self.far {
            return (0.0, 0.0);
        }
        if let Some(d) = dplane {
            for (i, j) in [(0, 0), (0, 1), (1, 0), (1, 1)] {
                if let Some(v) = self.at(a, b, i, j).and_then(|t| d.get_mut(t)) {
                    *v += (self.wx[j] * self.wy[i]) * g;
                }
            }
        }
        let v = |i: usize, j: usize| self.at(a, b, i, j).and_then(|t| plane.get(t).copied());
        let (mut gx, mut gy) = (0.0, 0.0);
        if let Some(v00) = v(0, 0) {
            gx -= v00 * self.wy[0] * g;
            gy -= v00 * self.wx[0] * g;
        }
        if let Some(v01) = v(0, 1) {
            gx += v01 * self.wy[0] * g;
            gy -= v01 * self.wx[1] * g;
        }
        if let Some(v10) = v(1, 0) {
            gx -= v10 * self.wy[1] * g;
            gy += v10 * self.wx[0] * g;
        }
        if let Some(v11) = v(1, 1) {
            gx += v11 * self.wy[1] * g;
            gy += v11 * self.wx[1] * g;
        }
        (gx, gy)
    }
}

/// Samples the windows: `out[l*(2r+1)^2 + a*(2r+1) + b, p]` = plane `p` of level
/// `l` at `(x_p / 2^l + a - r, y_p / 2^l + b - r)`, zero padding, for
/// `coords[2, planes]` (row 0 = x, row 1 = y) and `out[channels, planes]`.
/// A NaN coordinate gives NaN samples.
pub fn corr_lookup_forward(lk: &CorrLookup, pyr: &[f32], coords: &[f32], out: &mut [f32]) -> Result<(), CorrError> {
    let (cl, ol) = lk.lengths()?;
    let py = &lk.pyramid;
    if pyr.len() != py.len() || coords.len() != cl || out.len() != ol {
        return Err(CorrError::LengthMismatch);
    }
    let (n, k) = (py.planes, lk.side());
    for (l, out_l) in out.chunks_exact_mut(k * k * n).enumerate() {
        lookup_level(lk, pyr, coords, l, out_l);
    }
    Ok(())
}

/// Level `l`'s output channels (`out_l`, `(2r+1)^2 * planes` values) of a
/// checked lookup.
fn lookup_level(lk: &CorrLookup, pyr: &[f32], coords: &[f32], l: usize, out_l: &mut [f32]) {
    let py = &lk.pyramid;
    let (n, k) = (py.planes, lk.side());
    let (xs, ys) = coords.split_at(n);
    let (h, w) = py.level_size(l);
    let level = &pyr[py.level_offset(l)..py.level_offset(l) + py.level_len(l)];
    let scale = level_scale(l);
    for (p, (plane, (&x, &y))) in level.chunks_exact(h * w).zip(xs.iter().zip(ys)).enumerate() {
        let win = Window::new(h, w, x * scale, y * scale, lk.radius);
        for a in 0..k {
            for b in 0..k {
                out_l[(a * k + b) * n + p] = win.sample(plane, a, b);
            }
        }
    }
}

/// [`corr_lookup_forward`] split over `exec`'s workers, one level per task
/// (each level is a contiguous block of output channels, and every level
/// costs the same: `(2r+1)^2` samples per query pixel). Every sample is
/// computed by the same code as the sequential kernel's: same bits.
pub fn corr_lookup_forward_par(exec: &dyn Executor, lk: &CorrLookup, pyr: &[f32], coords: &[f32], out: &mut [f32]) -> Result<(), CorrError> {
    let (cl, ol) = lk.lengths()?;
    let py = &lk.pyramid;
    if pyr.len() != py.len() || coords.len() != cl || out.len() != ol {
        return Err(CorrError::LengthMismatch);
    }
    // Four taps per sample.
    if py.levels < 2 || split_count(exec, ol.saturating_mul(4)) < 2 {
        return corr_lookup_forward(lk, pyr, coords, out);
    }
    let (n, k) = (py.planes, lk.side());
    for_each_part(exec, out, k * k * n, &|l, out_l, _| lookup_level(lk, pyr, coords, l, out_l));
    Ok(())
}

/// The lengths of a lookup's backward call; the output's length.
fn check_backward(lk: &CorrLookup, pyr: &[f32], coords: &[f32], dout: &[f32], dpyr: Option<&[f32]>, dcoords: Option<&[f32]>) -> Result<usize, CorrError> {
    let (cl, ol) = lk.lengths()?;
    let py = &lk.pyramid;
    if pyr.len() != py.len() || coords.len() != cl || dout.len() != ol || dpyr.is_some_and(|d| d.len() != py.len()) || dcoords.is_some_and(|d| d.len() != cl) {
        return Err(CorrError::LengthMismatch);
    }
    Ok(ol)
}

/// [`corr_lookup_backward`] split over `exec`'s workers by query pixel:
/// pixel `p`'s window scatters only into its own plane of `dpyr`, and its
/// coordinate gradient sums its own levels in order, so each task owns the
/// planes, or the coordinates, of a range of pixels. Same bits as the
/// sequential kernel. With both `dpyr` and `dcoords` it runs sequentially.
pub fn corr_lookup_backward_par(
    exec: &dyn Executor,
    lk: &CorrLookup,
    pyr: &[f32],
    coords: &[f32],
    dout: &[f32],
    dpyr: Option<&mut [f32]>,
    dcoords: Option<&mut [f32]>,
) -> Result<(), CorrError> {
    let ol = check_backward(lk, pyr, coords, dout, dpyr.as_deref(), dcoords.as_deref())?;
    let py = &lk.pyramid;
    let (n, k) = (py.planes, lk.side());
    // Pixels per task, or sequential.
    let tasks = split_count(exec, ol.saturating_mul(8));
    let both = dpyr.is_some() && dcoords.is_some();
    if tasks < 2 || both || n < 2 {
        return corr_lookup_backward(lk, pyr, coords, dout, dpyr, dcoords);
    }
    let per = n.div_ceil(tasks);
    // The window of pixel `p` at level `l`, and the gradient of sample (a, b).
    let window = |l: usize, p: usize| {
        let (h, w) = py.level_size(l);
        let scale = level_scale(l);
        Window::new(h, w, coords[p] * scale, coords[n + p] * scale, lk.radius)
    };
    let g_at = |l: usize, a: usize, b: usize, p: usize| dout[((l * k + a) * k + b) * n + p];
    if let Some(dpyr) = dpyr {
        for l in 0..py.levels {
            let (h, w) = py.level_size(l);
            let (off, len) = (py.level_offset(l), py.level_len(l));
            let level = &pyr[off..off + len];
            for_each_part(exec, &mut dpyr[off..off + len], per * h * w, &|t, dlevel, _| {
                for (q, dplane) in dlevel.chunks_exact_mut(h * w).enumerate() {
                    let p = t * per + q;
                    let plane = &level[p * h * w..(p + 1) * h * w];
                    let win = window(l, p);
                    for a in 0..k {
                        for b in 0..k {
                            let _ = win.backward(plane, Some(&mut *dplane), a, b, g_at(l, a, b, p));
                        }
                    }
                }
            });
        }
    }
    if let Some(dc) = dcoords {
        let (dx, dy) = dc.split_at_mut(n);
        for_each_part2(exec, dx, per, dy, per, &|t, dx, dy, _| {
            for (q, (gxp, gyp)) in dx.iter_mut().zip(dy.iter_mut()).enumerate() {
                let p = t * per + q;
                for l in 0..py.levels {
                    let (h, w) = py.level_size(l);
                    let off = py.level_offset(l);
                    let plane = &pyr[off + p * h * w..off + (p + 1) * h * w];
                    let win = window(l, p);
                    let (mut gx, mut gy) = (0.0, 0.0);
                    for a in 0..k {
                        for b in 0..k {
                            let (ux, uy) = win.backward(plane, None, a, b, g_at(l, a, b, p));
                            gx += ux;
                            gy += uy;
                        }
                    }
                    let scale = level_scale(l);
                    *gxp += gx * scale;
                    *gyp += gy * scale;
                }
            }
        });
    }
    Ok(())
}

/// Adds the gradients of [`corr_lookup_forward`] to `dpyr` (shape of `pyr`)
/// and `dcoords` (shape of `coords`) given `dout`; either may be `None`.
/// Order: level, query pixel, `a`, `b`; a query pixel's coordinate gradient
/// of one level is summed over its window, scaled by `1 / 2^l` and added.
pub fn corr_lookup_backward(
    lk: &CorrLookup,
    pyr: &[f32],
    coords: &[f32],
    dout: &[f32],
    mut dpyr: Option<&mut [f32]>,
    mut dcoords: Option<&mut [f32]>,
) -> Result<(), CorrError> {
    check_backward(lk, pyr, coords, dout, dpyr.as_deref(), dcoords.as_deref())?;
    let py = &lk.pyramid;
    let (n, k) = (py.planes, lk.side());
    for l in 0..py.levels {
        let (h, w) = py.level_size(l);
        let off = py.level_offset(l);
        let scale = level_scale(l);
        for p in 0..n {
            let span = off + p * h * w..off + (p + 1) * h * w;
            let plane = &pyr[span.clone()];
            let win = Window::new(h, w, coords[p] * scale, coords[n + p] * scale, lk.radius);
            let (mut gx, mut gy) = (0.0, 0.0);
            for a in 0..k {
                for b in 0..k {
                    let g = dout[((l * k + a) * k + b) * n + p];
                    let dplane = dpyr.as_deref_mut().map(|d| &mut d[span.clone()]);
                    let (ux, uy) = win.backward(plane, dplane, a, b, g);
                    gx += ux;
                    gy += uy;
                }
            }
            if let Some(d) = dcoords.as_deref_mut() {
                d[p] += gx * scale;
                d[n + p] += gy * scale;
            }
        }
    }
    Ok(())
}

#[cfg(test)]
// The packing buffer is a Vec on purpose: PACK_LEN may grow past what fits on a stack.
#[allow(clippy::useless_vec)]
mod tests {
    use super::super::gemm::PACK_LEN;
    use super::super::im2col::testutil::*;
    use super::*;

    /// RAFT's CorrBlock in f64, written independently (explicit loops).
    fn naive_block(s: &CorrShape, levels: usize, r: usize, f1: &[f64], f2: &[f64], coords: &[f64]) -> Vec<f64> {
        let (a, b) = (s.h1 * s.w1, s.h2 * s.w2);
        let mut level: Vec<f64> = (0..a * b)
            .map(|ij| {
                let (i, j) = (ij / b, ij % b);
                (0..s.d).map(|d| f1[d * a + i] * f2[d * b + j]).sum::<f64>() / libm::sqrt(s.d as f64)
            })
            .collect();
        let (mut h, mut w) = (s.h2, s.w2);
        let k = 2 * r + 1;
        let mut out = vec![0.0; levels * k * k * a];
        for l in 0..levels {
            if l > 0 {
                let (nh, nw) = (h / 2, w / 2);
                let mut next = vec![0.0; a * nh * nw];
                for p in 0..a {
                    for y in 0..nh {
                        for x in 0..nw {
                            let at = |yy: usize, xx: usize| level[p * h * w + yy * w + xx];
                            next[p * nh * nw + y * nw + x] = (at(2 * y, 2 * x) + at(2 * y, 2 * x + 1) + at(2 * y + 1, 2 * x) + at(2 * y + 1, 2 * x + 1)) / 4.0;
                        }
                    }
                }
                level = next;
                h = nh;
                w = nw;
            }
            let scale = 1.0 / (1u64 << l) as f64;
            for p in 0..a {
                for ia in 0..k {
                    for ib in 0..k {
                        let x = coords[p] * scale + ia as f64 - r as f64;
                        let y = coords[a + p] * scale + ib as f64 - r as f64;
                        let (x0, y0) = (x.floor(), y.floor());
                        let at = |yy: f64, xx: f64| {
                            if yy < 0.0 || xx < 0.0 || yy >= h as f64 || xx >= w as f64 {
                                0.0
                            } else {
                                level[p * h * w + yy as usize * w + xx as usize]
                            }
                        };
                        let (fx, fy) = (x - x0, y - y0);
                        out[((l * k + ia) * k + ib) * a + p] = (1.0 - fy) * ((1.0 - fx) * at(y0, x0) + fx * at(y0, x0 + 1.0))
                            + fy * ((1.0 - fx) * at(y0 + 1.0, x0) + fx * at(y0 + 1.0, x0 + 1.0));
                    }
                }
            }
        }
        out
    }

    fn run_block(s: &CorrShape, levels: usize, f1: &[f32], f2: &[f32]) -> Vec<f32> {
        let mut pyr = vec![f32::NAN; s.pyramid(levels).len()];
        corr_block_forward(s, levels, f1, f2, &mut pyr, &mut vec![0.0; PACK_LEN]).unwrap();
        pyr
    }

    /// Coordinates `int + frac`, `frac` in [0.1, 0.9], some outside the image, so
    /// that no level samples at an integer (a kink of bilinear sampling).
    fn coords(n: usize, w: usize, h: usize, seed: u64) -> Vec<f32> {
        let int = random(2 * n, seed, 0.0, 1.0);
        let frac = random(2 * n, seed + 1, 0.1, 0.9);
        (0..2 * n).map(|i| libm::floorf(int[i] * ((if i < n { w } else { h }) as f32 + 4.0)) - 2.0 + frac[i]).collect()
    }

    #[test]
    fn volume_is_f1_transpose_f2_over_sqrt_d() {
        let s = CorrShape { d: 5, h1: 3, w1: 4, h2: 2, w2: 5 };
        let f1 = random(5 * 12, 51, -1.0, 1.0);
        let f2 = random(5 * 10, 52, -1.0, 1.0);
        let mut vol = vec![0.0; 120];
        corr_volume_forward(&s, &f1, &f2, &mut vol, &mut vec![0.0; PACK_LEN]).unwrap();
        let want: Vec<f64> = (0..120).map(|ij| (0..5).map(|d| f1[d * 12 + ij / 10] as f64 * f2[d * 10 + ij % 10] as f64).sum::<f64>() / libm::sqrt(5.0)).collect();
        assert_close("vol", &vol, &want, 1e-6, 1e-5);
    }

    #[test]
    fn lookup_channel_order_is_x_offset_major() {
        // One query pixel, one level, a 6x7 plane holding v(y, x) = 100 x + y: bilinear
        // sampling of a linear function is exact, so each channel's value names its offset.
        let py = CorrPyramid { planes: 1, h: 6, w: 7, levels: 1 };
        let plane: Vec<f32> = (0..42).map(|i| (100 * (i % 7) + i / 7) as f32).collect();
        let lk = CorrLookup { pyramid: py, radius: 2 };
        let (cx, cy) = (5.25f32, 0.5f32);
        let mut out = vec![0.0; lk.channels()];
        corr_lookup_forward(&lk, &plane, &[cx, cy], &mut out).unwrap();
        let (mut inside, mut outside) = (0, 0);
        for a in 0..5 {
            for b in 0..5 {
                let (x, y) = (cx + a as f32 - 2.0, cy + b as f32 - 2.0);
                let got = out[a * 5 + b];
                if (0.0..=6.0).contains(&x) && (0.0..=5.0).contains(&y) {
                    assert!((got - (100.0 * x + y)).abs() < 1e-3, "channel {a}*5+{b}: {got} vs x {x} y {y}");
                    inside += 1;
                } else if x <= -1.0 || y <= -1.0 || x >= 7.0 || y >= 6.0 {
                    assert_eq!(got, 0.0, "channel {a}*5+{b} is fully outside");
                    outside += 1;
                }
            }
        }
        assert_eq!((inside, outside), (9, 9));
        // Half outside: the query at y = -0.5 reads half of row 0.
        corr_lookup_forward(&lk, &plane, &[3.0, 1.5], &mut out).unwrap();
        assert!((out[2 * 5] - 0.5 * 300.0).abs() < 1e-3, "dy = -2 at y = -0.5: {}", out[2 * 5]);
    }

    #[test]
    fn block_forward_matches_f64_raft_including_a_one_pixel_level() {
        // 4x6 with 3 levels: level 2 is 1x1.
        let s = CorrShape { d: 3, h1: 4, w1: 6, h2: 4, w2: 6 };
        let (levels, r) = (3, 1);
        let f1 = random(3 * 24, 61, -1.0, 1.0);
        let f2 = random(3 * 24, 62, -1.0, 1.0);
        let co = coords(24, 6, 4, 63);
        let pyr = run_block(&s, levels, &f1, &f2);
        let lk = CorrLookup { pyramid: s.pyramid(levels), radius: r };
        assert_eq!(lk.pyramid.level_size(2), (1, 1));
        let mut out = vec![0.0; lk.lengths().unwrap().1];
        corr_lookup_forward(&lk, &pyr, &co, &mut out).unwrap();
        assert!(out.iter().all(|v| v.is_finite()));
        assert_close("lookup", &out, &naive_block(&s, levels, r, &wide(&f1), &wide(&f2), &wide(&co)), 1e-5, 1e-5);
    }

    #[test]
    fn block_gradients_match_f64_central_differences() {
        // 4x6 with 3 levels: the last level is 1x1.
        let s = CorrShape { d: 2, h1: 3, w1: 5, h2: 4, w2: 6 };
        let (levels, r) = (3, 1);
        let n = 15;
        let f1 = random(2 * n, 71, -1.0, 1.0);
        let f2 = random(2 * 24, 72, -1.0, 1.0);
        let co = coords(n, 6, 4, 73);
        let pyr = run_block(&s, levels, &f1, &f2);
        let lk = CorrLookup { pyramid: s.pyramid(levels), radius: r };
        let g = random(lk.lengths().unwrap().1, 74, -1.0, 1.0);
        let mut dpyr = vec![0.0; pyr.len()];
        let mut dco = vec![0.0; co.len()];
        corr_lookup_backward(&lk, &pyr, &co, &g, Some(&mut dpyr), Some(&mut dco)).unwrap();
        let (mut df1, mut df2) = (vec![0.0; f1.len()], vec![0.0; f2.len()]);
        let mut scratch = vec![0.0; corr_volume_scratch_len(&s)];
        corr_block_backward(&s, levels, &f1, &f2, &mut dpyr, Some(&mut df1), Some(&mut df2), &mut scratch, &mut vec![0.0; PACK_LEN]).unwrap();
        let (f1d, f2d, cod, gd) = (wide(&f1), wide(&f2), wide(&co), wide(&g));
        let want = central_diff(&f1d, 1e-4, |v| dot(&naive_block(&s, levels, r, v, &f2d, &cod), &gd));
        assert_close("df1", &df1, &want, 1e-4, 1e-4);
        let want = central_diff(&f2d, 1e-4, |v| dot(&naive_block(&s, levels, r, &f1d, v, &cod), &gd));
        assert_close("df2", &df2, &want, 1e-4, 1e-4);
        let want = central_diff(&cod, 1e-5, |v| dot(&naive_block(&s, levels, r, &f1d, &f2d, v), &gd));
        assert_close("dcoords", &dco, &want, 1e-4, 1e-4);
    }

    #[test]
    fn one_pixel_level_reads_with_tent_weights() {
        let py = CorrPyramid { planes: 1, h: 1, w: 1, levels: 1 };
        let lk = CorrLookup { pyramid: py, radius: 0 };
        let mut out = [0.0f32];
        for (x, want) in [(0.25f32, 0.75f32), (-0.5, 0.5), (1.5, 0.0), (0.0, 1.0)] {
            corr_lookup_forward(&lk, &[1.0], &[x, 0.0], &mut out).unwrap();
            assert_eq!(out[0], want, "x = {x}");
        }
    }

    #[test]
    fn far_and_nan_centres() {
        let py = CorrPyramid { planes: 1, h: 3, w: 3, levels: 1 };
        let lk = CorrLookup { pyramid: py, radius: 1 };
        let plane = [1.0f32; 9];
        let mut out = [0.0f32; 9];
        for far in [f32::INFINITY, -1e30, 3e9] {
            corr_lookup_forward(&lk, &plane, &[far, 1.0], &mut out).unwrap();
            assert_eq!(out, [0.0; 9], "centre x = {far}");
            let (mut dp, mut dc) = ([0.0f32; 9], [0.0f32; 2]);
            corr_lookup_backward(&lk, &plane, &[far, 1.0], &[1.0; 9], Some(&mut dp), Some(&mut dc)).unwrap();
            assert_eq!((dp, dc), ([0.0; 9], [0.0; 2]));
        }
        corr_lookup_forward(&lk, &plane, &[1.0, f32::NAN], &mut out).unwrap();
        assert!(out.iter().all(|v| v.is_nan()));
        let (mut dp, mut dc) = ([0.0f32; 9], [0.0f32; 2]);
        corr_lookup_backward(&lk, &plane, &[1.0, f32::NAN], &[1.0; 9], Some(&mut dp), Some(&mut dc)).unwrap();
        assert_eq!(dp, [0.0; 9]);
        assert!(dc.iter().all(|v| v.is_nan()));
    }

    #[test]
    fn bad_shapes_are_errors() {
        let s = CorrShape { d: 1, h1: 2, w1: 2, h2: 3, w2: 2 };
        assert_eq!(s.pyramid(3).check(), Err(CorrError::LevelTooSmall));
        assert_eq!(s.pyramid(0).check(), Err(CorrError::ZeroSize));
        let mut pyr = vec![0.0; s.pyramid(2).len() - 1];
        assert_eq!(corr_block_forward(&s, 2, &[0.0; 4], &[0.0; 6], &mut pyr, &mut vec![0.0; PACK_LEN]), Err(CorrError::LengthMismatch));
        let mut scratch = [0.0; 1];
        let mut dvol = vec![0.0; 24];
        assert_eq!(
            corr_volume_backward_par(&SEQUENTIAL, &s, &[0.0; 4], &[0.0; 6], &dvol, Some(&mut [0.0; 4]), None, &mut scratch, &mut vec![0.0; PACK_LEN]),
            Err(CorrError::ScratchTooSmall)
        );
        dvol.pop();
        let lk = CorrLookup { pyramid: s.pyramid(1), radius: 1 };
        assert_eq!(corr_lookup_forward(&lk, &dvol, &[0.0; 8], &mut [0.0; 36]), Err(CorrError::LengthMismatch));
    }
}
