//! Deterministic GEMM: `C = [C +] A * B`.
//!
//! The contract that makes golden files portable: every output `c[i][j]` is
//! accumulated over `p = 0..k` in increasing order, one `libm::fmaf` per term,
//! starting from `c[i][j]` (when accumulating) or from `0.0`. Any faster path
//! must give the same bits (it vectorises across outputs, never along `k`).
//!
//! How the fast paths keep that contract:
//! - each SIMD lane holds one output `c[i][j]`; a lane only ever sees
//!   `acc = fma(a[i][p], b[p][j], acc)` for increasing `p`, with a hardware
//!   fused multiply-add (one rounding, as `libm::fmaf`);
//! - blocking over `k` (BLIS-style `KC` panels) stores the running sums into
//!   `c` after one panel and reloads them for the next, so the sum still
//!   runs through `c` in `p` order; only the first panel starts from `0.0`
//!   when not accumulating;
//! - edge tiles run the full register tile on zero-padded packed panels and
//!   write only the valid rows/lanes (in place, or via a scratch tile); the
//!   padded lanes are discarded, the valid ones are unaffected.
//!
//! Speed (see `docs/bench.md`, `ovo bench gemm`): on the FlowNet-S conv
//! shapes the AVX-512 path runs at about faer's single-thread speed.
//!
//! NaN payloads are not part of the contract (any NaN in gives a NaN out on
//! every path, but which NaN may differ); every other bit is.
//!
//! Paths: [`GemmPath::Avx512`] (x86_64 with AVX-512F, 12x32 microkernel;
//! a thin A of at most 4 rows over a large B streams B row by row instead),
//! [`GemmPath::Avx2`] (x86_64 with AVX2+FMA, 6x16), [`GemmPath::Neon`]
//! (aarch64, 8x12) and [`GemmPath::Scalar`] (the reference loop, every
//! target). x86 features are detected at run time without `std` (CPUID +
//! XGETBV) and the answer is cached.

#[allow(unsafe_code)]
mod blocked;
#[cfg(target_arch = "aarch64")]
#[allow(unsafe_code)]
mod neon;
#[cfg(test)]
mod tests;
#[cfg(target_arch = "x86_64")]
#[allow(unsafe_code)]
mod x86;

/// A read-only strided matrix view: element `(i, j)` is `data[i * rs + j * cs]`.
/// Transposes are views with swapped strides.
#[derive(Clone, Copy, Debug)]
pub struct MatRef<'a> {
    pub data: &'a [f32],
    pub rows: usize,
    pub cols: usize,
    pub rs: usize,
    pub cs: usize,
}

impl<'a> MatRef<'a> {
    /// Row-major `rows x cols` with contiguous rows.
    pub fn row_major(data: &'a [f32], rows: usize, cols: usize) -> Self {
        MatRef { data, rows, cols, rs: cols, cs: 1 }
    }
    /// The transpose, without copying.
    pub fn t(self) -> Self {
        MatRef { data: self.data, rows: self.cols, cols: self.rows, rs: self.cs, cs: self.rs }
    }
    /// Every element `(i, j)` lies inside `data` (checked arithmetic, so a
    /// huge stride is a refusal rather than an overflow).
    fn fits(&self) -> bool {
        if self.rows == 0 || self.cols == 0 {
            return true;
        }
        let last = (self.rows - 1)
            .checked_mul(self.rs)
            .and_then(|r| (self.cols - 1).checked_mul(self.cs).and_then(|c| r.checked_add(c)));
        matches!(last, Some(last) if last < self.data.len())
    }
    #[inline(always)]
    fn at(&self, i: usize, j: usize) -> f32 {
        self.data[i * self.rs + j * self.cs]
    }
}

/// Why a GEMM call was refused (nothing is written then).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum GemmError {
    /// `a.cols != b.rows` or `c` is not `a.rows x b.cols`.
    ShapeMismatch,
    /// A view or `c` points past the end of its slice.
    OutOfBounds,
    /// The packing buffer is shorter than [`pack_len`] of the product.
    PackTooSmall,
    /// [`gemm_on`] was asked for a path this CPU or target does not have.
    PathUnavailable,
}

/// f32 elements of packing scratch a [`gemm`] call needs, whatever the shape
/// and whichever path runs: on x86_64 and aarch64 the largest blocking of
/// all SIMD paths plus room to align the panels to 64 bytes (327,696, about
/// 1.3 MB); on other targets (thumbv7em) only the scalar loop exists and
/// needs none, so a microcontroller does not pay for it.
#[cfg(any(target_arch = "x86_64", target_arch = "aarch64"))]
pub const PACK_LEN: usize = blocked::PACK_LEN;
/// See the x86_64/aarch64 definition: no SIMD path here, so no scratch.
#[cfg(not(any(target_arch = "x86_64", target_arch = "aarch64")))]
pub const PACK_LEN: usize = 0;

/// f32 elements of packing scratch a [`gemm`] of an `m x k` A by a `k x n`
/// B needs on any path: at most [`PACK_LEN`], and much less for a small
/// product (the panels are sized to it). A caller that plans its memory
/// per call (the tape's convolutions) passes this much; 0 on targets
/// without a SIMD path.
#[cfg(any(target_arch = "x86_64", target_arch = "aarch64"))]
pub fn pack_len(m: usize, n: usize, k: usize) -> usize {
    blocked::pack_len_for(m, n, k)
}
/// See the x86_64/aarch64 definition.
#[cfg(not(any(target_arch = "x86_64", target_arch = "aarch64")))]
pub fn pack_len(_m: usize, _n: usize, _k: usize) -> usize {
    0
}

/// An implementation of the same contract; all give identical bits.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum GemmPath {
    /// The reference triple loop: portable, slow.
    Scalar,
    /// x86_64 AVX2 + FMA, packed panels, 6x16 register tile.
    Avx2,
    /// x86_64 AVX-512F, packed panels, 12x32 register tile.
    Avx512,
    /// aarch64 NEON, packed panels, 8x12 register tile.
    Neon,
}

impl GemmPath {
    /// A short lower-case name (for benchmark output).
    pub fn name(self) -> &'static str {
        match self {
            GemmPath::Scalar => "scalar",
            GemmPath::Avx2 => "avx2",
            GemmPath::Avx512 => "avx512",
            GemmPath::Neon => "neon",
        }
    }
    /// Whether this path can run here (CPU features and target).
    pub fn available(self) -> bool {
        match self {
            GemmPath::Scalar => true,
            #[cfg(target_arch = "x86_64")]
            GemmPath::Avx2 => x86::features().avx2_fma,
            #[cfg(target_arch = "x86_64")]
            GemmPath::Avx512 => x86::features().avx512f,
            #[cfg(target_arch = "aarch64")]
            GemmPath::Neon => true,
            #[allow(unreachable_patterns)]
            _ => false,
        }
    }
}

/// The fastest path available here; what [`gemm`] uses.
pub fn best_path() -> GemmPath {
    [GemmPath::Avx512, GemmPath::Avx2, GemmPath::Neon]
        .into_iter()
        .find(|p| p.available())
        .unwrap_or(GemmPath::Scalar)
}

/// `c = [c +] a * b` where `c` is row-major `a.rows x b.cols` with row stride `ldc`.
///
/// `pack` is scratch of at least [`pack_len`]`(a.rows, b.cols, a.cols)`
/// elements ([`PACK_LEN`] fits any shape; its contents on return are
/// unspecified). Errors are returned before anything is written.
pub fn gemm(a: MatRef, b: MatRef, c: &mut [f32], ldc: usize, accumulate: bool, pack: &mut [f32]) -> Result<(), GemmError> {
    gemm_on(best_path(), a, b, c, ldc, accumulate, pack)
}

/// [`gemm`] on a chosen path (for tests and benchmarks); the bits are the same
/// on every path.
pub fn gemm_on(
    path: GemmPath,
    a: MatRef,
    b: MatRef,
    c: &mut [f32],
    ldc: usize,
    accumulate: bool,
    pack: &mut [f32],
) -> Result<(), GemmError> {
    check(&a, &b, c, ldc)?;
    if pack.len() < pack_len(a.rows, b.cols, a.cols) {
        return Err(GemmError::PackTooSmall);
    }
    if !path.available() {
        return Err(GemmError::PathUnavailable);
    }
    // SAFETY: `check` established that every (i, j) with i < a.rows,
    // j < b.cols lies in `c` at `i * ldc + j`; `c` is held mutably for the
    // call, so nothing else touches those elements.
    #[allow(unsafe_code)]
    unsafe {
        gemm_raw(path, a, b, c.as_mut_ptr(), ldc, accumulate, pack)
    };
    Ok(())
}

/// The dispatch behind [`gemm_on`] and the column blocks of [`gemm_par`]:
/// C as a pointer, so that tasks can own interleaved column blocks of one
/// row-major C (a slice per block would overlap its neighbours).
///
/// # Safety
/// `path` is available; `a` and `b` passed [`check`]'s view checks with
/// `b.rows == a.cols`; `pack.len() >= pack_len(a.rows, b.cols, a.cols)`; for
/// every `i < a.rows`, `j < b.cols` the f32 at `c + i * ldc + j` is valid for
/// reads and writes and no other thread or reference touches it during the
/// call.
#[allow(unsafe_code)]
unsafe fn gemm_raw(path: GemmPath, a: MatRef, b: MatRef, c: *mut f32, ldc: usize, accumulate: bool, pack: &mut [f32]) {
    let (m, k, n) = (a.rows, a.cols, b.cols);
    if m == 0 || n == 0 {
        return;
    }
    if k == 0 {
        // An empty sum: c stays (accumulate) or becomes 0.0.
        if !accumulate {
            for i in 0..m {
                for j in 0..n {
                    // SAFETY: (i, j) is in C's extent (the caller's contract).
                    unsafe { *c.add(i * ldc + j) = 0.0 };
                }
            }
        }
        return;
    }
    // Only the SIMD paths pack (thumbv7em has none).
    #[cfg(not(any(target_arch = "x86_64", target_arch = "aarch64")))]
    let _ = pack;
    // SAFETY (each arm): the caller's contract, forwarded; m, n, k > 0.
    unsafe {
        match path {
            GemmPath::Scalar => reference_raw(a, b, c, ldc, accumulate),
            #[cfg(target_arch = "x86_64")]
            GemmPath::Avx512 => x86::gemm_avx512(a, b, c, ldc, accumulate, pack),
            #[cfg(target_arch = "x86_64")]
            GemmPath::Avx2 => x86::gemm_avx2(a, b, c, ldc, accumulate, pack),
            #[cfg(target_arch = "aarch64")]
            GemmPath::Neon => neon::gemm_neon(a, b, c, ldc, accumulate, pack),
            // `gemm_on` refused unavailable paths; nothing is written.
            #[allow(unreachable_patterns)]
            _ => {}
        }
    }
}

/// Rows of C one register tile of `path` covers: parallel row blocks are
/// cut at multiples of it so that no task runs a padded edge tile that a
/// sequential call would not.
fn row_tile(path: GemmPath) -> usize {
    match path {
        GemmPath::Avx512 => 12,
        GemmPath::Avx2 => 6,
        GemmPath::Neon => 8,
        GemmPath::Scalar => 1,
    }
}

/// Columns of C one register tile of `path` covers: column blocks are cut
/// at multiples of it.
fn col_tile(path: GemmPath) -> usize {
    match path {
        GemmPath::Avx512 => 32,
        GemmPath::Avx2 => 16,
        GemmPath::Neon => 12,
        GemmPath::Scalar => 1,
    }
}

/// Per-worker scratch with which [`gemm_par`] can split a product: what an
/// executor for the core's kernels should give each task (one packing
/// buffer; column blocks are written straight into C).
pub const PAR_SCRATCH_LEN: usize = PACK_LEN;

/// C's base pointer, shared by column-block tasks that each touch only
/// their own elements (see [`gemm_par`]).
struct SharedC(*mut f32);

// SAFETY: the tasks of one `gemm_par` call read and write disjoint
// elements through it while the call holds `c` mutably.
#[allow(unsafe_code)]
unsafe impl Sync for SharedC {}

impl SharedC {
    fn at(&self, offset: usize) -> *mut f32 {
        self.0.wrapping_add(offset)
    }
}

/// [`gemm`] split into tasks on `exec`, with the same bits whatever `exec`
/// is: every `c[i][j]` is still one whole sum over `p` in order, computed
/// by the same path.
///
/// The split that packs less wins. A row block packs its rows of A and all
/// of B; a column block packs all of A and its columns of B. For a
/// convolution (few output channels, many pixels) B is the large operand,
/// and row blocks would each pack it whole: measured on conv2's shape (M=64,
/// K=576, N=13312), two row blocks reached 1.4x one thread, two column
/// blocks 1.8x (`examples/gemm_scaling.rs`, docs/bench.md). So:
///
/// - columns when `n > m` and C has at least two register tiles of columns
///   per task: each task runs the path on `A * B[:, block]` straight into
///   its columns of C (through a pointer: the blocks interleave in memory);
/// - rows otherwise, when C has a row tile per task.
///
/// Blocks are cut at multiples of the register tile, so no task runs an
/// edge tile a sequential call would not (that is speed only: edge tiles
/// give the same bits). Each task packs into its worker's scratch.
///
/// With one worker, scratch shorter than [`PACK_LEN`], or a GEMM too small
/// (under [`crate::exec::Executor::min_task_work`] multiply-adds a task),
/// this is exactly [`gemm`] on `pack`. Errors are returned before anything
/// is written.
#[allow(clippy::too_many_arguments)]
pub fn gemm_par(
    exec: &dyn crate::exec::Executor,
    a: MatRef,
    b: MatRef,
    c: &mut [f32],
    ldc: usize,
    accumulate: bool,
    pack: &mut [f32],
) -> Result<(), GemmError> {
    gemm_par_by(exec, Blocks::Either, a, b, c, ldc, accumulate, pack)
}

/// Which blocks [`gemm_par_by`] may cut C into.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Blocks {
    /// Columns or rows, as [`gemm_par`] chooses.
    Either,
    /// Rows only, for a C that the next kernel reads by rows on the same
    /// split: a convolution's input gradient `W^T dY`, whose rows are
    /// input channels that `col2im_par` then splits by channel. Column
    /// blocks would pack less, but the reader of each block would be the
    /// other core (see [`gemm_par_building_b`] for what that costs).
    Rows,
}

/// [`gemm_par`] restricted to `blocks`.
#[allow(clippy::too_many_arguments)]
pub fn gemm_par_by(
    exec: &dyn crate::exec::Executor,
    blocks: Blocks,
    a: MatRef,
    b: MatRef,
    c: &mut [f32],
    ldc: usize,
    accumulate: bool,
    pack: &mut [f32],
) -> Result<(), GemmError> {
    let path = best_path();
    let (m, k, n) = (a.rows, a.cols, b.cols);
    let tile = row_tile(path);
    let tiles = m.div_ceil(tile);
    let want = task_count(exec, m, k, n);
    if want <= 1 {
        return gemm_on(path, a, b, c, ldc, accumulate, pack);
    }
    check(&a, &b, c, ldc)?;
    if pack.len() < pack_len(m, n, k) {
        return Err(GemmError::PackTooSmall);
    }
    if !path.available() {
        return Err(GemmError::PathUnavailable);
    }
    let nr = col_tile(path);
    let col_tiles = n.div_ceil(nr);
    let by_columns = blocks == Blocks::Either && col_tiles >= 2 * want && (n > m || tiles < want);
    if !by_columns && tiles < 2 {
        return gemm_on(path, a, b, c, ldc, accumulate, pack);
    }
    let failed = core::sync::atomic::AtomicBool::new(false);
    let fail = || failed.store(true, core::sync::atomic::Ordering::Relaxed);
    if by_columns {
        let width = col_tiles.div_ceil(want) * nr;
        let base = SharedC(c.as_mut_ptr());
        exec.run(n.div_ceil(width), &|t| {
            let j0 = t.index * width;
            if j0 >= n {
                return;
            }
            let w = width.min(n - j0);
            let Some(bdata) = b.data.get(j0 * b.cs..) else { return fail() };
            let bj = MatRef { data: bdata, cols: w, ..b };
            if t.scratch.len() < pack_len(m, w, k) || !bj.fits() {
                return fail();
            }
            // SAFETY: `check` put every (i, j) with i < m, j < n inside `c`,
            // which this call holds mutably; this task touches only columns
            // j0..j0 + w of C (one task per index, the executor's contract),
            // so no two tasks share an element; `bj` fits its slice, its rows
            // equal A's columns; the path is available; the scratch is long
            // enough (checked just above).
            #[allow(unsafe_code)]
            unsafe {
                gemm_raw(path, a, bj, base.at(j0), ldc, accumulate, t.scratch)
            };
        });
    } else {
        let tasks = want.min(tiles);
        let rows_per = tiles.div_ceil(tasks) * tile;
        // Only the rows C really has: the slice may run past row m.
        let used = ((m - 1) * ldc + n).min(c.len());
        crate::exec::for_each_part(exec, &mut c[..used], rows_per * ldc, &|i, part, scratch| {
            let r0 = i * rows_per;
            let rows = rows_per.min(m - r0);
            let ai = MatRef { data: &a.data[r0 * a.rs..], rows, ..a };
            if gemm_on(path, ai, b, part, ldc, accumulate, scratch).is_err() {
                fail();
            }
        });
    }
    // Unreachable after the checks above; kept as a value, never a panic.
    if failed.load(core::sync::atomic::Ordering::Relaxed) {
        return Err(GemmError::OutOfBounds);
    }
    Ok(())
}

/// Where [`gemm_par_building_b`]'s sums start.
#[derive(Clone, Copy, Debug)]
pub enum CStart<'a> {
    /// From C's values (accumulate).
    Keep,
    /// From `0.0`: C is only written.
    Zero,
    /// Row `i` from `row[i]` (a convolution's bias): each task writes its
    /// own columns first, so no other core has touched them.
    PerRow(&'a [f32]),
}

/// What [`gemm_par_building_b`] calls to write B's columns of units
/// `u0..u1` into `part`, laid out as [`Filled`] says; `false` if it could
/// not (the product is then refused).
pub type FillB<'f> = dyn Fn(usize, usize, &mut [f32]) -> bool + Sync + 'f;

/// How [`gemm_par_building_b`]'s `fill` lays out a part of B (`k` rows,
/// `w` columns).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Filled {
    /// Row-major: `k` rows of `w` values (a convolution's column matrix,
    /// multiplied by the weights in the forward pass).
    Rows,
    /// Column by column: `w` runs of `k` values (the same column matrix
    /// seen transposed, as the weight gradient `dY * cols^T` reads it:
    /// each run is one row of cols).
    Columns,
}

/// `c = start + a * B` where B (`k x units * unit`) is written by `fill`
/// as part of the product, each part laid out as `filled` says (the
/// stretch of `b_buf` a part takes is the same either way, `k` times its
/// columns): each task fills the columns of its
/// own units into its own stretch of `b_buf` and multiplies them into its
/// own columns of C, so the thread that reads a piece of B is the one that
/// wrote it.
///
/// Why: a convolution's column matrix is many times its input, and on a
/// machine whose cores share no cache (here: lines another core has just
/// written read at 9-10 GB/s, the core's own at 35-60 GB/s; docs/bench.md),
/// building B split one way and multiplying it split another sends half of
/// it from core to core.
///
/// Returns `Ok(false)`, having done nothing, when this product is not
/// worth splitting this way (one worker, too little work, fewer than two
/// units, or C not wider than tall, where [`gemm_par`] splits rows): the
/// caller then builds B and calls [`gemm_par`] as usual. A unit is a whole
/// number of columns that `fill` can build on its own (a convolution's
/// pixel, or the `kh * kw` columns of one input channel), so tasks split at
/// units, not at register tiles (a task may end in an edge tile: the
/// largest part decides the time, and equal parts keep it smallest). Bits: every output is the same sum as in [`gemm`] of `a` by the whole
/// B, whatever the split.
///
/// Shape errors are returned before anything is written; a `fill` that
/// returns `false` makes the call fail with C partly written (callers
/// check what `fill` needs beforehand).
#[allow(clippy::too_many_arguments)]
pub fn gemm_par_building_b(
    exec: &dyn crate::exec::Executor,
    a: MatRef,
    units: usize,
    unit: usize,
    b_buf: &mut [f32],
    filled: Filled,
    fill: &FillB<'_>,
    start: CStart<'_>,
    c: &mut [f32],
    ldc: usize,
) -> Result<bool, GemmError> {
    let path = best_path();
    let (m, k) = (a.rows, a.cols);
    let n = units.checked_mul(unit).ok_or(GemmError::ShapeMismatch)?;
    let b_len = k.checked_mul(n).ok_or(GemmError::ShapeMismatch)?;
    let want = task_count(exec, m, k, n).min(units);
    if want <= 1 || n <= m || k == 0 || !path.available() {
        return Ok(false);
    }
    let b_buf = b_buf.get_mut(..b_len).ok_or(GemmError::OutOfBounds)?;
    if ldc < n {
        return Err(GemmError::ShapeMismatch);
    }
    if !a.fits() || !c_fits(m, n, ldc, c.len()) || matches!(start, CStart::PerRow(r) if r.len() < m) {
        return Err(GemmError::OutOfBounds);
    }
    let per = units.div_ceil(want);
    let failed = core::sync::atomic::AtomicBool::new(false);
    let base = SharedC(c.as_mut_ptr());
    crate::exec::for_each_part(exec, b_buf, k * per * unit, &|i, part, scratch| {
        let u0 = i * per;
        let u1 = (u0 + per).min(units);
        let (j0, w) = (u0 * unit, (u1 - u0) * unit);
        if part.len() != k * w || scratch.len() < pack_len(m, w, k) || !fill(u0, u1, part) {
            failed.store(true, core::sync::atomic::Ordering::Relaxed);
            return;
        }
        let bj = match filled {
            Filled::Rows => MatRef::row_major(part, k, w),
            Filled::Columns => MatRef::row_major(part, w, k).t(),
        };
        if let CStart::PerRow(r) = start {
            for (i, &v) in r.iter().take(m).enumerate() {
                for j in j0..j0 + w {
                    // SAFETY: (i, j) is in C's checked extent and in this
                    // task's columns (see below).
                    #[allow(unsafe_code)]
                    unsafe {
                        *base.at(i * ldc + j) = v
                    };
                }
            }
        }
        let accumulate = !matches!(start, CStart::Zero);
        // SAFETY: C's extent for rows < m, columns < n was checked above and
        // `c` is held mutably by this call; this task touches only columns
        // j0..j0 + w (one task per part), so no two tasks share an element;
        // `bj` is exactly its part, with `k` rows as A has columns; the path
        // is available; the scratch is long enough (checked just above).
        #[allow(unsafe_code)]
        unsafe {
            gemm_raw(path, a, bj, base.at(j0), ldc, accumulate, scratch)
        };
    });
    if failed.load(core::sync::atomic::Ordering::Relaxed) {
        return Err(GemmError::OutOfBounds);
    }
    Ok(true)
}

/// The reference implementation of the contract, needing no scratch; the
/// fast paths are tested against it bit for bit.
pub fn gemm_reference(a: MatRef, b: MatRef, c: &mut [f32], ldc: usize, accumulate: bool) -> Result<(), GemmError> {
    check(&a, &b, c, ldc)?;
    reference(a, b, c, ldc, accumulate);
    Ok(())
}

/// Shape and bounds checks shared by every entry point.
fn check(a: &MatRef, b: &MatRef, c: &[f32], ldc: usize) -> Result<(), GemmError> {
    let (m, k, n) = (a.rows, a.cols, b.cols);
    if b.rows != k || ldc < n {
        return Err(GemmError::ShapeMismatch);
    }
    if !a.fits() || !b.fits() || !c_fits(m, n, ldc, c.len()) {
        return Err(GemmError::OutOfBounds);
    }
    Ok(())
}

/// Every `(i, j)` with `i < m`, `j < n` of a C with row stride `ldc` lies
/// in a slice of `len` (checked arithmetic: a huge stride is a refusal).
fn c_fits(m: usize, n: usize, ldc: usize, len: usize) -> bool {
    m == 0 || n == 0 || matches!((m - 1).checked_mul(ldc).and_then(|x| x.checked_add(n)), Some(end) if end <= len)
}

/// Tasks worth splitting an `m x k` by `k x n` product into on `exec`: 1
/// when the workers' scratch cannot hold a packing buffer, else
/// [`crate::exec::split_count`] of its multiply-adds. Public for kernels
/// that split a product together with what they do to its result (a
/// convolution's input gradient and its col2im): each task then calls
/// [`gemm`] with its own scratch.
pub fn task_count(exec: &dyn crate::exec::Executor, m: usize, k: usize, n: usize) -> usize {
    // PACK_LEN is 0 on targets without a SIMD path.
    #[allow(clippy::absurd_extreme_comparisons)]
    let scratch_ok = exec.scratch_len() >= PACK_LEN;
    if scratch_ok {
        crate::exec::split_count(exec, m.saturating_mul(k).saturating_mul(n))
    } else {
        1
    }
}

/// The scalar loop that defines the bits (shapes already checked).
fn reference(a: MatRef, b: MatRef, c: &mut [f32], ldc: usize, accumulate: bool) {
    // SAFETY: `check` put every (i, j) of C inside `c`, held mutably here.
    #[allow(unsafe_code)]
    unsafe {
        reference_raw(a, b, c.as_mut_ptr(), ldc, accumulate)
    }
}

/// [`reference`] on C as a pointer (see [`gemm_raw`]).
///
/// # Safety
/// As [`gemm_raw`]'s contract for C; `a` and `b` fit their slices.
#[allow(unsafe_code)]
unsafe fn reference_raw(a: MatRef, b: MatRef, c: *mut f32, ldc: usize, accumulate: bool) {
    let (m, k, n) = (a.rows, a.cols, b.cols);
    for i in 0..m {
        for j in 0..n {
            // SAFETY: (i, j) is in C's extent (the caller's contract).
            let at = unsafe { c.add(i * ldc + j) };
            let mut acc = if accumulate { unsafe { *at } } else { 0.0 };
            for p in 0..k {
                acc = libm::fmaf(a.at(i, p), b.at(p, j), acc);
            }
            // SAFETY: as above.
            unsafe { *at = acc };
        }
    }
}
