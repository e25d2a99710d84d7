//! 2-D convolution (dilation 1) as im2col + GEMM, forward and backward.
//!
//! Layouts are PyTorch's, row-major: `x[n, cin, h, w]`, `w[cout, cin, kh, kw]`,
//! `b[cout]`, `y[n, cout, ho, wo]`. The batch loop is outermost: each image is
//! expanded into the caller's column buffer (length [`conv2d_scratch_len`]) and
//! multiplied, so scratch does not grow with `n`.
//!
//! Arithmetic (fixed, so results are the same bits everywhere):
//! - forward: `y[co, p]` starts from `b[co]` (or 0) and accumulates
//!   `w[co, k] * cols[k, p]` over `k` ascending in the GEMM (one `fmaf` each);
//! - `dw += dy x cols^T` per image, images in order (GEMM accumulate);
//! - `db[co] += dy[n, co, p]` sequentially over `n`, then `p`;
//! - `dx += col2im(w^T x dy)` per image.
//!
//! Pointwise convolutions (1x1, stride 1, no padding) skip im2col: the image
//! itself is the column matrix, and need no scratch.

use super::gemm::{gemm, gemm_par, gemm_par_building_b, gemm_par_by, task_count, Blocks, CStart, Filled, GemmError, MatRef};
use crate::exec::{for_each_part2, Executor};
use super::im2col::{col2im, col2im_par, im2col_channels, im2col_pixels, im2col_rows_par, ConvGeom, Im2colError};

/// A batched convolution: `n` images of geometry `geom` into `cout` channels.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Conv2dParams {
    /// Batch size.
    pub n: usize,
    /// Output channels.
    pub cout: usize,
    /// Per-image geometry (input channels, size, kernel, stride, padding).
    pub geom: ConvGeom,
}

/// Which input channels of a wider weight a convolution reads: the weight
/// is `[cout, total, kh, kw]` and the convolution uses channels `first ..
/// first + geom.cin` of it, read in place (its rows are strided views),
/// and `dw` is the gradient of the whole weight, of which only those
/// channels are touched. [`WeightPart::whole`] is the plain convolution.
/// With `conv2d_forward_onto` it takes a convolution over a concatenated
/// input without the concatenation or a copy of the weight's halves.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct WeightPart {
    pub first: usize,
    pub total: usize,
}

impl WeightPart {
    /// All `cin` channels of a `[cout, cin, kh, kw]` weight.
    pub const fn whole(cin: usize) -> WeightPart {
        WeightPart { first: 0, total: cin }
    }
}

/// Why a convolution call was refused.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ConvError {
    /// The geometry is invalid (see [`Im2colError`]).
    Geometry(Im2colError),
    /// `n` or `cout` is zero, or a size product overflows.
    ZeroSize,
    /// `x`, `w`, `b`, `y` or a gradient slice does not have the implied length.
    LengthMismatch,
    /// The column scratch is shorter than [`conv2d_scratch_len`].
    ScratchTooSmall,
    /// The GEMM refused (its packing buffer is too small).
    Gemm(GemmError),
}

impl From<Im2colError> for ConvError {
    fn from(e: Im2colError) -> Self {
        ConvError::Geometry(e)
    }
}

impl From<GemmError> for ConvError {
    fn from(e: GemmError) -> Self {
        ConvError::Gemm(e)
    }
}

impl Conv2dParams {
    /// Checks the parameters; the length helpers below saturate, and are exact once this passed.
    pub fn check(&self) -> Result<(), ConvError> {
        self.geom.check()?;
        if self.n == 0 || self.cout == 0 {
            return Err(ConvError::ZeroSize);
        }
        let x = self.n.checked_mul(self.geom.input_len());
        let y = self.n.checked_mul(self.cout).and_then(|v| v.checked_mul(self.geom.col_cols()));
        let w = self.cout.checked_mul(self.geom.col_rows());
        match (x, y, w) {
            (Some(_), Some(_), Some(_)) => Ok(()),
            _ => Err(ConvError::ZeroSize),
        }
    }
    /// f32 elements of `x`: `n * cin * h * w`.
    pub fn x_len(&self) -> usize {
        self.n.saturating_mul(self.geom.input_len())
    }
    /// f32 elements of `w`: `cout * cin * kh * kw`.
    pub fn w_len(&self) -> usize {
        self.cout.saturating_mul(self.geom.col_rows())
    }
    /// f32 elements of `y`: `n * cout * out_h * out_w`.
    pub fn y_len(&self) -> usize {
        self.n.saturating_mul(self.cout).saturating_mul(self.geom.col_cols())
    }
}

/// Column matrices above this many f32 (1 MB, half an L2 of the machines
/// measured) are processed in pieces that stay in cache: the forward pass
/// and `dw` band by band over output rows, `dx` group by group over input
/// channels. Neither changes a single bit: an output's sum over `k`, a
/// weight gradient's sum over pixels (chained GEMM accumulation over the
/// bands, in pixel order) and each input plane's `col2im` order are the
/// same as with the whole matrix.
pub const COLS_TARGET: usize = 1 << 18;

/// Fewest output pixels in a band (see [`tiling`]).
const MIN_BAND: usize = 1024;

/// The column budget of a call: at most `cols` f32 per piece, bands of at
/// least `min_band` pixels.
#[derive(Clone, Copy, Debug)]
struct Budget {
    cols: usize,
    min_band: usize,
}

const BUDGET: Budget = Budget { cols: COLS_TARGET, min_band: MIN_BAND };

/// How a forward call cuts its columns. Neither choice changes a bit (the
/// bands only partition the outputs); they trade time against memory.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Columns {
    /// Bands of up to [`COLS_TARGET`] f32 and at least 1024 pixels: the
    /// fastest cut (measured), used by training steps.
    Fast,
    /// Bands of up to 64 Ki f32 and at least 256 pixels: an inference step
    /// planned by liveness needs its peak of live tensors, and at a U-Net's
    /// skip connections a convolution's workspace is the largest part of it
    /// (DepthNet-0.5 at 128x416: 1.9 MB of columns and packing at its
    /// peak with `Fast`, 0.5 MB with `Lean`).
    Lean,
}

impl Columns {
    fn budget(self) -> Budget {
        match self {
            Columns::Fast => BUDGET,
            Columns::Lean => Budget { cols: 1 << 16, min_band: 256 },
        }
    }
}

/// How a convolution is cut: output rows per band (forward, `dw`) and input
/// channels per group (`dx`), for a column budget of `target` f32.
fn tiling(g: &ConvGeom, budget: Budget) -> (usize, usize) {
    let Budget { cols: target, min_band } = budget;
    let (ho, wo) = (g.out_h(), g.out_w());
    if g.cols_len() <= target {
        return (ho, g.cin);
    }
    let per_row = g.col_rows().saturating_mul(wo).max(1);
    let per_channel = g.kh.saturating_mul(g.kw).saturating_mul(g.col_cols()).max(1);
    // Bands of at least MIN_BAND pixels: narrower GEMMs would spend more on
    // repacking the weights for every band than the cache saves (measured).
    let min_rows = min_band.div_ceil(wo.max(1));
    ((target / per_row).max(min_rows).clamp(1, ho), (target / per_channel).clamp(1, g.cin))
}

fn scratch_for(g: &ConvGeom, budget: Budget) -> usize {
    let (_, chans) = tiling(g, budget);
    let group = chans.saturating_mul(g.kh * g.kw).saturating_mul(g.col_cols());
    band_for(g, budget).max(group)
}

/// The forward's part of [`scratch_for`]: one band of output rows' columns.
fn band_for(g: &ConvGeom, budget: Budget) -> usize {
    let (rows, _) = tiling(g, budget);
    g.col_rows().saturating_mul(rows).saturating_mul(g.out_w())
}

/// f32 elements of column scratch that [`conv2d_forward`] and [`conv2d_backward`]
/// need: one band / channel group of the column matrix (the whole matrix
/// when it is at most [`COLS_TARGET`]), or 0 for a pointwise convolution.
pub fn conv2d_scratch_len(p: &Conv2dParams) -> usize {
    if p.geom.is_pointwise() {
        0
    } else {
        scratch_for(&p.geom, BUDGET)
    }
}

/// f32 elements of column scratch that [`conv2d_forward`] alone needs: one
/// band of the column matrix. Backward's `dx` pass works on channel groups,
/// which for a wide kernel over a large image need far more than a band (a
/// 5x5 head at 128x416: 1.33 M f32 against 0.25 M), so an inference step,
/// which never runs backward, plans only this. The band, and so the bits,
/// are the same with either length.
pub fn conv2d_forward_scratch_len(p: &Conv2dParams, cut: Columns) -> usize {
    if p.geom.is_pointwise() {
        0
    } else {
        band_for(&p.geom, cut.budget())
    }
}

/// f32 of GEMM packing scratch [`conv2d_forward`] (and
/// [`conv2d_forward_onto`]) needs: that of its largest product, one band of
/// columns (`gemm::pack_len`), far below `gemm::PACK_LEN` for a band of a
/// few hundred pixels. Backward's products are larger; it takes `PACK_LEN`.
pub fn conv2d_forward_pack_len(p: &Conv2dParams, cut: Columns) -> usize {
    let g = &p.geom;
    if g.is_pointwise() {
        crate::kernels::gemm::pack_len(p.cout, g.col_cols(), g.col_rows())
    } else {
        let (rows, _) = tiling(g, cut.budget());
        crate::kernels::gemm::pack_len(p.cout, rows.saturating_mul(g.out_w()), g.col_rows())
    }
}

/// Checks the lengths and that `scratch` holds the columns for `target`.
fn check_lengths(p: &Conv2dParams, x: &[f32], w: &[f32], wp: WeightPart, scratch: &[f32], need: fn(&ConvGeom, Budget) -> usize, target: Budget) -> Result<(), ConvError> {
    p.check()?;
    let kk = p.geom.kh * p.geom.kw;
    let w_len = p.cout.checked_mul(wp.total).and_then(|v| v.checked_mul(kk)).ok_or(ConvError::ZeroSize)?;
    if x.len() != p.x_len() || w.len() != w_len || wp.first.checked_add(p.geom.cin).is_none_or(|e| e > wp.total) {
        return Err(ConvError::LengthMismatch);
    }
    if !p.geom.is_pointwise() && scratch.len() < need(&p.geom, target) {
        return Err(ConvError::ScratchTooSmall);
    }
    Ok(())
}

/// `y = conv(x, w) [+ b]`, overwriting `y`.
///
/// Requires `x.len() == n*cin*h*w`, `w.len() == cout*cin*kh*kw`, `b` (if any)
/// of length `cout`, `y.len() == n*cout*ho*wo`, `scratch.len() >=
/// conv2d_forward_scratch_len`, and `pack.len() >= conv2d_forward_pack_len`. On error nothing
/// meaningful is written. The GEMMs split over `exec`'s workers by rows of
/// the output, so the bits are those of [`crate::exec::Sequential`] whatever `exec` is.
#[allow(clippy::too_many_arguments)]
pub fn conv2d_forward(
    exec: &dyn Executor,
    p: &Conv2dParams,
    x: &[f32],
    w: &[f32],
    b: Option<&[f32]>,
    y: &mut [f32],
    scratch: &mut [f32],
    pack: &mut [f32],
) -> Result<(), ConvError> {
    forward_with(exec, p, x, w, WeightPart::whole(p.geom.cin), Start::Bias(b), y, scratch, pack, BUDGET)
}

/// [`conv2d_forward`] cut as `cut` says (the same bits either way);
/// `scratch` and `pack` sized by [`conv2d_forward_scratch_len`] and
/// [`conv2d_forward_pack_len`] for the same `cut`.
#[allow(clippy::too_many_arguments)]
pub fn conv2d_forward_cut(exec: &dyn Executor, p: &Conv2dParams, x: &[f32], w: &[f32], wp: WeightPart, b: Option<&[f32]>, y: &mut [f32], scratch: &mut [f32], pack: &mut [f32], cut: Columns) -> Result<(), ConvError> {
    forward_with(exec, p, x, w, wp, Start::Bias(b), y, scratch, pack, cut.budget())
}

/// `y += conv(x, w)`: the GEMM continues each output's sum from the value
/// `y` holds, term after term in the contract's order. Because a
/// convolution's column rows are channel-major, `conv2d(concat([a, b]), w,
/// bias)` is, bit for bit, `conv2d_forward_cut(a, w, channels ..ca, bias)`
/// followed by `conv2d_forward_onto(b, w, channels ca..)` ([`WeightPart`]):
/// the same terms in the same
/// order, without the concatenated input in memory. Lengths as
/// [`conv2d_forward_cut`].
#[allow(clippy::too_many_arguments)]
pub fn conv2d_forward_onto(exec: &dyn Executor, p: &Conv2dParams, x: &[f32], w: &[f32], wp: WeightPart, y: &mut [f32], scratch: &mut [f32], pack: &mut [f32], cut: Columns) -> Result<(), ConvError> {
    forward_with(exec, p, x, w, wp, Start::Keep, y, scratch, pack, cut.budget())
}

/// Where a forward's sums start: at the bias (or 0), or at what `y` holds.
#[derive(Clone, Copy)]
enum Start<'b> {
    Bias(Option<&'b [f32]>),
    Keep,
}

/// Sets where the sums of pixels `p0..p0 + len` of every output channel
/// start: the bias, zero, or (`Keep`) what `y` holds.
fn start_rows(start: Start<'_>, yn: &mut [f32], hw: usize, p0: usize, len: usize) {
    let rows = yn.chunks_exact_mut(hw).map(|r| &mut r[p0..p0 + len]);
    match start {
        Start::Bias(Some(b)) => rows.zip(b).for_each(|(r, &v)| r.fill(v)),
        Start::Bias(None) => rows.for_each(|r| r.fill(0.0)),
        Start::Keep => {}
    }
}

#[allow(clippy::too_many_arguments)]
fn forward_with(exec: &dyn Executor, p: &Conv2dParams, x: &[f32], w: &[f32], wp: WeightPart, start: Start<'_>, y: &mut [f32], scratch: &mut [f32], pack: &mut [f32], target: Budget) -> Result<(), ConvError> {
    check_lengths(p, x, w, wp, scratch, band_for, target)?;
    if y.len() != p.y_len() || matches!(start, Start::Bias(Some(b)) if b.len() != p.cout) {
        return Err(ConvError::LengthMismatch);
    }
    let g = &p.geom;
    let (k, hw, wo, ho) = (g.col_rows(), g.col_cols(), g.out_w(), g.out_h());
    let (band_rows, _) = tiling(g, target);
    let kk = g.kh * g.kw;
    // Rows of the weight's part: `k` of the row's `total * kk` values.
    let wm = MatRef { data: w.get(wp.first * kk..).ok_or(ConvError::LengthMismatch)?, rows: p.cout, cols: k, rs: wp.total * kk, cs: 1 };
    let cstart = match start {
        Start::Bias(Some(b)) => CStart::PerRow(b),
        Start::Bias(None) => CStart::Zero,
        Start::Keep => CStart::Keep,
    };
    for (xn, yn) in x.chunks_exact(g.input_len()).zip(y.chunks_exact_mut(p.cout * hw)) {
        if g.is_pointwise() {
            start_rows(start, yn, hw, 0, hw);
            gemm_par(exec, wm, MatRef::row_major(xn, k, hw), yn, hw, true, pack)?;
            continue;
        }
        let mut oy0 = 0;
        while oy0 < ho {
            let oy1 = (oy0 + band_rows).min(ho);
            let n = (oy1 - oy0) * wo;
            let c = &mut scratch[..k * n];
            let yb = &mut yn[oy0 * wo..];
            // Each task builds the columns of its own output pixels, starts
            // its own columns of y and multiplies (`gemm_par_building_b`);
            // the geometry was checked, so the fill cannot fail. Pixels, not
            // rows: a band is often five rows, which two workers would
            // share 3 to 2 (measured: a fifth of these products' time was
            // the second worker waiting, docs/bench.md).
            let q0 = oy0 * wo;
            let fill = |p0: usize, p1: usize, part: &mut [f32]| im2col_pixels(g, xn, q0 + p0, q0 + p1, part).is_ok();
            if !gemm_par_building_b(exec, wm, n, 1, c, Filled::Rows, &fill, cstart, yb, hw)? {
                start_rows(start, yn, hw, oy0 * wo, n);
                im2col_rows_par(exec, g, xn, oy0, oy1, c)?;
                gemm_par(exec, wm, MatRef::row_major(c, k, n), &mut yn[oy0 * wo..], hw, true, pack)?;
            }
            oy0 = oy1;
        }
    }
    Ok(())
}

/// Adds the gradients of `L` to `dx`, `dw`, `db` given `dy = dL/dy` (each is
/// optional: pass `None` for what is not needed; each present one is
/// *accumulated into*, so zero it first for a plain gradient).
///
/// Requires the lengths of [`conv2d_forward`], with `dy` of `y`'s length, `dx`
/// of `x`'s, `dw` of `w`'s and `db` of `cout`. The column scratch is reused:
/// first for `x`'s columns (for `dw`), then for `w^T dy` (for `dx`).
/// `wp` names the input channels of `w` the convolution reads
/// ([`WeightPart::whole`] for a plain convolution); `dw` is the whole
/// weight's gradient, of which only those channels are accumulated into.
#[allow(clippy::too_many_arguments)]
pub fn conv2d_backward(
    exec: &dyn Executor,
    p: &Conv2dParams,
    x: &[f32],
    w: &[f32],
    wp: WeightPart,
    dy: &[f32],
    dx: Option<&mut [f32]>,
    dw: Option<&mut [f32]>,
    db: Option<&mut [f32]>,
    scratch: &mut [f32],
    pack: &mut [f32],
) -> Result<(), ConvError> {
    backward_with(exec, p, x, w, wp, dy, dx, dw, db, scratch, pack, BUDGET)
}

#[allow(clippy::too_many_arguments)]
fn backward_with(
    exec: &dyn Executor,
    p: &Conv2dParams,
    x: &[f32],
    w: &[f32],
    wp: WeightPart,
    dy: &[f32],
    mut dx: Option<&mut [f32]>,
    mut dw: Option<&mut [f32]>,
    db: Option<&mut [f32]>,
    scratch: &mut [f32],
    pack: &mut [f32],
    target: Budget,
) -> Result<(), ConvError> {
    check_lengths(p, x, w, wp, scratch, scratch_for, target)?;
    if dy.len() != p.y_len()
        || dx.as_ref().is_some_and(|d| d.len() != p.x_len())
        || dw.as_ref().is_some_and(|d| d.len() != w.len())
        || db.as_ref().is_some_and(|d| d.len() != p.cout)
    {
        return Err(ConvError::LengthMismatch);
    }
    let g = &p.geom;
    let (k, hw, il) = (g.col_rows(), g.col_cols(), g.input_len());
    if let Some(db) = db {
        // Each bias sums its own channel of every image, in order: split by
        // channel, the same bits.
        let tasks = crate::exec::split_count(exec, dy.len()).min(p.cout);
        let per = p.cout.div_ceil(tasks.max(1));
        crate::exec::for_each_part(exec, db, per, &|t, part, _| {
            for (q, acc) in part.iter_mut().enumerate() {
                let co = t * per + q;
                let mut s = *acc;
                for img in dy.chunks_exact(p.cout * hw) {
                    for &v in &img[co * hw..(co + 1) * hw] {
                        s += v;
                    }
                }
                *acc = s;
            }
        });
    }
    let (ho, wo, kk) = (g.out_h(), g.out_w(), g.kh * g.kw);
    // The part's rows within the whole weight (and its gradient): row
    // stride `wld`, starting `w0` values in.
    let (w0, wld) = (wp.first * kk, wp.total * kk);
    let wpart = w.get(w0..).ok_or(ConvError::LengthMismatch)?;
    let wt = MatRef { data: wpart, rows: p.cout, cols: k, rs: wld, cs: 1 }.t();
    let (band_rows, group) = tiling(g, target);
    for (i, dyn_) in dy.chunks_exact(p.cout * hw).enumerate() {
        let xn = &x[i * il..(i + 1) * il];
        let dym = MatRef::row_major(dyn_, p.cout, hw);
        if let Some(dw) = dw.as_deref_mut() {
            let dw = dw.get_mut(w0..).ok_or(ConvError::LengthMismatch)?;
            if g.is_pointwise() {
                gemm_par(exec, dym, MatRef::row_major(xn, k, hw).t(), dw, wld, true, pack)?;
            } else {
                // dw += dy[:, band] cols[:, band]^T, bands in pixel order.
                let mut oy0 = 0;
                while oy0 < ho {
                    let oy1 = (oy0 + band_rows).min(ho);
                    let n = (oy1 - oy0) * wo;
                    let c = &mut scratch[..k * n];
                    let dyb = MatRef { data: &dyn_[oy0 * wo..], rows: p.cout, cols: n, rs: hw, cs: 1 };
                    // Each task builds the rows of cols of its own input
                    // channels (its columns of dw) and multiplies them, as
                    // in the forward pass; the geometry was checked, so the
                    // fill cannot fail.
                    let fill = |c0: usize, c1: usize, part: &mut [f32]| im2col_channels(g, xn, c0, c1, oy0, oy1, part).is_ok();
                    if !gemm_par_building_b(exec, dyb, g.cin, kk, c, Filled::Columns, &fill, CStart::Keep, dw, wld)? {
                        im2col_rows_par(exec, g, xn, oy0, oy1, c)?;
                        gemm_par(exec, dyb, MatRef::row_major(c, k, n).t(), dw, wld, true, pack)?;
                    }
                    oy0 = oy1;
                }
            }
        }
        if let Some(dx) = dx.as_deref_mut() {
            let dxn = &mut dx[i * il..(i + 1) * il];
            if g.is_pointwise() {
                gemm_par(exec, wt, dym, dxn, hw, true, pack)?;
            } else {
                // Channel groups: the rows of channels c0..c1 of w^T dy, then
                // their col2im into those channels' planes only.
                let plane = g.h * g.w;
                let mut c0 = 0;
                while c0 < g.cin {
                    let c1 = (c0 + group).min(g.cin);
                    let rows = (c1 - c0) * kk;
                    let wg = MatRef { data: &wpart[c0 * kk..], rows, cols: p.cout, rs: 1, cs: wld };
                    let c = &mut scratch[..rows * hw];
                    let dxg = &mut dxn[c0 * plane..c1 * plane];
                    let tasks = task_count(exec, rows, p.cout, hw).min(c1 - c0);
                    if tasks <= 1 {
                        gemm_par_by(exec, Blocks::Rows, wg, dym, c, hw, false, pack)?;
                        col2im_par(exec, &ConvGeom { cin: c1 - c0, ..*g }, c, dxg)?;
                    } else {
                        // Each task computes the rows of w^T dy of its own
                        // channels and adds them into those channels'
                        // planes: the core that reads a row is the one that
                        // wrote it, and one hand-out instead of two. Row
                        // blocks and channel-split col2im are each the
                        // sequential bits.
                        let per = (c1 - c0).div_ceil(tasks);
                        let failed = core::sync::atomic::AtomicBool::new(false);
                        let ran = for_each_part2(exec, c, per * kk * hw, dxg, per * plane, &|t, rows_t, dx_t, scratch| {
                            let (ch0, nch) = (t * per, dx_t.len() / plane);
                            let Some(data) = wg.data.get(ch0 * kk..) else { return failed.store(true, core::sync::atomic::Ordering::Relaxed) };
                            let wt_t = MatRef { data, rows: nch * kk, ..wg };
                            let sub_t = ConvGeom { cin: nch, ..*g };
                            if gemm(wt_t, dym, rows_t, hw, false, scratch).is_err() || col2im(&sub_t, rows_t, dx_t).is_err() {
                                failed.store(true, core::sync::atomic::Ordering::Relaxed);
                            }
                        });
                        if !ran || failed.load(core::sync::atomic::Ordering::Relaxed) {
                            return Err(ConvError::Gemm(GemmError::OutOfBounds));
                        }
                    }
                    c0 = c1;
                }
            }
        }
    }
    Ok(())
}

#[cfg(test)]
// The packing buffer is a Vec on purpose: PACK_LEN may grow past what fits on a stack.
#[allow(clippy::useless_vec)]
mod tests {
    use crate::exec::SEQUENTIAL;
    use super::super::gemm::PACK_LEN;
    use super::super::im2col::testutil::*;
    use super::super::im2col::Padding;
    use super::*;

    /// Direct convolution in f64 over an explicitly padded input (independent of im2col).
    fn naive(p: &Conv2dParams, x: &[f64], w: &[f64], b: Option<&[f64]>) -> Vec<f64> {
        let g = &p.geom;
        let (ho, wo) = (g.out_h(), g.out_w());
        let pad = g.pad as i64;
        let at = |n: usize, c: usize, y: i64, xx: i64| -> f64 {
            let (h, w) = (g.h as i64, g.w as i64);
            let (mut sy, mut sx) = (y - pad, xx - pad);
            if g.padding == Padding::Reflect {
                if sy < 0 {
                    sy = -sy;
                }
                if sy >= h {
                    sy = 2 * h - 2 - sy;
                }
                if sx < 0 {
                    sx = -sx;
                }
                if sx >= w {
                    sx = 2 * w - 2 - sx;
                }
            } else if sy < 0 || sy >= h || sx < 0 || sx >= w {
                return 0.0;
            }
            x[((n * g.cin + c) * g.h + sy as usize) * g.w + sx as usize]
        };
        let mut y = vec![0.0; p.y_len()];
        for n in 0..p.n {
            for co in 0..p.cout {
                for oy in 0..ho {
                    for ox in 0..wo {
                        let mut s = b.map_or(0.0, |b| b[co]);
                        for c in 0..g.cin {
                            for ki in 0..g.kh {
                                for kj in 0..g.kw {
                                    let wv = w[((co * g.cin + c) * g.kh + ki) * g.kw + kj];
                                    s += wv * at(n, c, (oy * g.stride + ki) as i64, (ox * g.stride + kj) as i64);
                                }
                            }
                        }
                        y[((n * p.cout + co) * ho + oy) * wo + ox] = s;
                    }
                }
            }
        }
        y
    }

    #[allow(clippy::too_many_arguments)]
    fn params(n: usize, cin: usize, cout: usize, h: usize, w: usize, k: usize, stride: usize, pad: usize, padding: Padding) -> Conv2dParams {
        Conv2dParams { n, cout, geom: ConvGeom { cin, h, w, kh: k, kw: k, stride, pad, padding } }
    }

    fn cases() -> Vec<(Conv2dParams, bool)> {
        vec![
            (params(2, 2, 3, 5, 7, 3, 1, 1, Padding::Zeros), true),
            (params(1, 2, 3, 7, 9, 3, 2, 1, Padding::Zeros), true),
            (params(1, 2, 2, 9, 11, 7, 2, 3, Padding::Zeros), true),
            (params(2, 3, 2, 5, 7, 1, 1, 0, Padding::Zeros), true),
            (params(1, 2, 3, 5, 7, 3, 1, 1, Padding::Reflect), true),
            (params(1, 2, 2, 7, 9, 3, 2, 1, Padding::Reflect), false),
            (params(1, 1, 2, 7, 9, 5, 1, 2, Padding::Zeros), false),
            (params(1, 1, 2, 9, 11, 7, 2, 3, Padding::Reflect), true),
        ]
    }

    #[test]
    fn forward_matches_direct_convolution() {
        for (i, (p, bias)) in cases().into_iter().enumerate() {
            let x = random(p.x_len(), 100 + i as u64, -1.0, 1.0);
            let w = random(p.w_len(), 200 + i as u64, -0.5, 0.5);
            let b = random(p.cout, 300 + i as u64, -0.5, 0.5);
            let mut y = vec![f32::NAN; p.y_len()];
            let mut scratch = vec![0.0; conv2d_scratch_len(&p)];
            let mut pack = vec![0.0; PACK_LEN];
            conv2d_forward(&SEQUENTIAL, &p, &x, &w, bias.then_some(&b[..]), &mut y, &mut scratch, &mut pack).unwrap();
            let wb = wide(&b);
            let want = naive(&p, &wide(&x), &wide(&w), bias.then_some(&wb[..]));
            assert_close(&format!("case {i} {p:?}"), &y, &want, 1e-5, 1e-5);
        }
    }

    #[test]
    fn backward_matches_f64_central_differences() {
        for (i, (p, bias)) in cases().into_iter().enumerate() {
            let x = random(p.x_len(), 400 + i as u64, -1.0, 1.0);
            let w = random(p.w_len(), 500 + i as u64, -0.5, 0.5);
            let b = random(p.cout, 600 + i as u64, -0.5, 0.5);
            let g = random(p.y_len(), 700 + i as u64, -1.0, 1.0);
            let (xd, wd, bd, gd) = (wide(&x), wide(&w), wide(&b), wide(&g));
            // Gradients start from a nonzero value to check that they accumulate.
            let mut dx = vec![0.25; p.x_len()];
            let mut dw = vec![0.25; p.w_len()];
            let mut db = vec![0.25; p.cout];
            let mut scratch = vec![0.0; conv2d_scratch_len(&p)];
            let mut pack = vec![0.0; PACK_LEN];
            conv2d_backward(&SEQUENTIAL, &p, &x, &w, WeightPart::whole(p.geom.cin), &g, Some(&mut dx), Some(&mut dw), bias.then_some(&mut db[..]), &mut scratch, &mut pack).unwrap();
            let bo = bias.then_some(&bd[..]);
            let shift = |v: Vec<f64>| v.into_iter().map(|d| d + 0.25).collect::<Vec<_>>();
            let fx = central_diff(&xd, 1e-3, |xv| dot(&naive(&p, xv, &wd, bo), &gd));
            assert_close(&format!("dx case {i}"), &dx, &shift(fx), 1e-4, 1e-4);
            let fw = central_diff(&wd, 1e-3, |wv| dot(&naive(&p, &xd, wv, bo), &gd));
            assert_close(&format!("dw case {i}"), &dw, &shift(fw), 1e-4, 1e-4);
            if bias {
                let fb = central_diff(&bd, 1e-3, |bv| dot(&naive(&p, &xd, &wd, Some(bv)), &gd));
                assert_close(&format!("db case {i}"), &db, &shift(fb), 1e-4, 1e-4);
            }
        }
    }

    #[test]
    fn cache_sized_bands_and_channel_groups_give_the_same_bits_as_whole_column_matrices() {
        let cases = [
            params(2, 3, 4, 12, 10, 3, 1, 1, Padding::Reflect),
            params(1, 5, 3, 13, 11, 3, 2, 1, Padding::Zeros),
            params(1, 2, 1, 9, 14, 5, 1, 2, Padding::Reflect),
        ];
        for (i, p) in cases.into_iter().enumerate() {
            let x = random(p.x_len(), 800 + i as u64, -1.0, 1.0);
            let w = random(p.w_len(), 810 + i as u64, -0.5, 0.5);
            let b = random(p.cout, 820 + i as u64, -0.5, 0.5);
            let g = random(p.y_len(), 830 + i as u64, -1.0, 1.0);
            let mut pack = vec![0.0; PACK_LEN];
            let run = |cols: usize, pack: &mut [f32]| {
                let target = Budget { cols, min_band: 1 };
                if cols < p.geom.cols_len() {
                    let (rows, chans) = tiling(&p.geom, target);
                    assert!(rows < p.geom.out_h() && chans < p.geom.cin, "case {i} must be tiled both ways");
                }
                let mut scratch = vec![f32::NAN; scratch_for(&p.geom, target)];
                let mut y = vec![f32::NAN; p.y_len()];
                forward_with(&SEQUENTIAL, &p, &x, &w, WeightPart::whole(p.geom.cin), Start::Bias(Some(&b)), &mut y, &mut scratch, pack, target).unwrap();
                let (mut dx, mut dw, mut db) = (vec![0.5; p.x_len()], vec![0.5; p.w_len()], vec![0.5; p.cout]);
                backward_with(&SEQUENTIAL, &p, &x, &w, WeightPart::whole(p.geom.cin), &g, Some(&mut dx), Some(&mut dw), Some(&mut db), &mut scratch, pack, target).unwrap();
                [y, dx, dw, db].map(|v| v.iter().map(|f| f.to_bits()).collect::<Vec<u32>>())
            };
            let whole = run(usize::MAX, &mut pack);
            for target in [1, 60, 300] {
                assert_eq!(run(target, &mut pack), whole, "case {i} target {target}");
            }
        }
    }

    #[test]
    fn backward_computes_only_what_is_asked() {
        let (p, _) = cases()[1];
        let x = random(p.x_len(), 1, -1.0, 1.0);
        let w = random(p.w_len(), 2, -1.0, 1.0);
        let g = random(p.y_len(), 3, -1.0, 1.0);
        let mut scratch = vec![0.0; conv2d_scratch_len(&p)];
        let mut pack = vec![0.0; PACK_LEN];
        let mut dw_only = vec![0.0; p.w_len()];
        conv2d_backward(&SEQUENTIAL, &p, &x, &w, WeightPart::whole(p.geom.cin), &g, None, Some(&mut dw_only), None, &mut scratch, &mut pack).unwrap();
        let mut dw_all = vec![0.0; p.w_len()];
        let mut dx = vec![0.0; p.x_len()];
        conv2d_backward(&SEQUENTIAL, &p, &x, &w, WeightPart::whole(p.geom.cin), &g, Some(&mut dx), Some(&mut dw_all), None, &mut scratch, &mut pack).unwrap();
        assert_eq!(dw_only, dw_all);
    }

    #[test]
    fn bad_lengths_and_scratch_are_errors() {
        let (p, _) = cases()[0];
        let x = vec![0.0; p.x_len()];
        let w = vec![0.0; p.w_len()];
        let mut y = vec![0.0; p.y_len()];
        let mut small = vec![0.0; conv2d_scratch_len(&p) - 1];
        let mut ok = vec![0.0; conv2d_scratch_len(&p)];
        let mut pack = vec![0.0; PACK_LEN];
        assert_eq!(conv2d_forward(&SEQUENTIAL, &p, &x, &w, None, &mut y, &mut small, &mut pack), Err(ConvError::ScratchTooSmall));
        assert_eq!(conv2d_forward(&SEQUENTIAL, &p, &x[1..], &w, None, &mut y, &mut ok, &mut pack), Err(ConvError::LengthMismatch));
        assert_eq!(conv2d_forward(&SEQUENTIAL, &p, &x, &w, Some(&[0.0]), &mut y, &mut ok, &mut pack), Err(ConvError::LengthMismatch));
        let bad = Conv2dParams { n: 0, ..p };
        assert_eq!(conv2d_forward(&SEQUENTIAL, &bad, &[], &w, None, &mut [], &mut ok, &mut pack), Err(ConvError::ZeroSize));
    }
}
