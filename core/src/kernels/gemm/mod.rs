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
    let (m, k, n) = (a.rows, a.cols, b.cols);
    if m == 0 || n == 0 {
        return Ok(());
    }
    if k == 0 {
        // An empty sum: c stays (accumulate) or becomes 0.0.
        if !accumulate {
            for row in c.chunks_mut(ldc).take(m) {
                row.iter_mut().take(n).for_each(|x| *x = 0.0);
            }
        }
        return Ok(());
    }
    match path {
        GemmPath::Scalar => reference(a, b, c, ldc, accumulate),
        #[cfg(target_arch = "x86_64")]
        GemmPath::Avx512 => x86::gemm_avx512(a, b, c, ldc, accumulate, pack),
        #[cfg(target_arch = "x86_64")]
        GemmPath::Avx2 => x86::gemm_avx2(a, b, c, ldc, accumulate, pack),
        #[cfg(target_arch = "aarch64")]
        GemmPath::Neon => neon::gemm_neon(a, b, c, ldc, accumulate, pack),
        #[allow(unreachable_patterns)]
        _ => return Err(GemmError::PathUnavailable),
    }
    Ok(())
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

/// f32 of per-worker scratch beyond [`PACK_LEN`] that lets [`gemm_par`]
/// compute a column block of C on its own (1 MB).
pub const PAR_BLOCK_LEN: usize = 1 << 18;

/// Per-worker scratch with which [`gemm_par`] can split by rows and by
/// columns: what an executor for the core's kernels should give each task.
pub const PAR_SCRATCH_LEN: usize = PACK_LEN + PAR_BLOCK_LEN;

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
/// - A C with enough row tiles for the workers is split into row blocks;
///   each task packs into its worker's scratch.
/// - A short C (a few output channels over many pixels: row blocks would be
///   one tile, or uneven) is split into column blocks: each task computes
///   `A * B[:, block]` into its worker's scratch (beyond [`PACK_LEN`]; after
///   copying the block of C there when accumulating) and copies it into C.
///   This needs scratch of [`PAR_SCRATCH_LEN`].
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
    let path = best_path();
    let (m, k, n) = (a.rows, a.cols, b.cols);
    let tile = row_tile(path);
    let tiles = m.div_ceil(tile);
    let fmas = m.saturating_mul(k).saturating_mul(n);
    #[allow(clippy::absurd_extreme_comparisons)]
    let scratch_ok = exec.scratch_len() >= PACK_LEN;
    let want = if scratch_ok { crate::exec::split_count(exec, fmas) } else { 1 };
    if want <= 1 {
        return gemm_on(path, a, b, c, ldc, accumulate, pack);
    }
    check(&a, &b, c, ldc)?;
    if pack.len() < pack_len(m, n, k) {
        return Err(GemmError::PackTooSmall);
    }
    let nr = col_tile(path);
    let block_max = (exec.scratch_len().saturating_sub(PACK_LEN) / m.max(1)) / nr * nr;
    let by_columns = tiles < 2 * want && block_max >= nr && n >= 2 * nr;
    let failed = core::sync::atomic::AtomicBool::new(false);
    let fail = || failed.store(true, core::sync::atomic::Ordering::Relaxed);
    if by_columns {
        let width = n.div_ceil(want).div_ceil(nr).saturating_mul(nr).min(block_max);
        let base = SharedC(c.as_mut_ptr());
        exec.run(n.div_ceil(width), &|t| {
            let j0 = t.index * width;
            let w = width.min(n - j0);
            // PACK_LEN is 0 on targets without a SIMD path (the `min` is
            // then trivially true there).
            #[allow(clippy::unnecessary_min_or_max)]
            let (pk, rest) = t.scratch.split_at_mut(PACK_LEN.min(t.scratch.len()));
            let Some(block) = rest.get_mut(..m * w) else { return fail() };
            if accumulate {
                for (i, row) in block.chunks_exact_mut(w).enumerate() {
                    for (j, x) in row.iter_mut().enumerate() {
                        // SAFETY: (i, j0 + j) lies in the checked extent of
                        // `c` and belongs to this block only (one task per
                        // index, the executor's contract).
                        #[allow(unsafe_code)]
                        unsafe {
                            *x = *base.at(i * ldc + j0 + j);
                        }
                    }
                }
            }
            let bj = MatRef { data: &b.data[j0 * b.cs..], cols: w, ..b };
            if gemm_on(path, a, bj, block, w, accumulate, pk).is_err() {
                return fail();
            }
            for (i, row) in block.chunks_exact(w).enumerate() {
                for (j, &x) in row.iter().enumerate() {
                    // SAFETY: as above.
                    #[allow(unsafe_code)]
                    unsafe {
                        *base.at(i * ldc + j0 + j) = x;
                    }
                }
            }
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
    let c_fits = m == 0
        || n == 0
        || matches!((m - 1).checked_mul(ldc).and_then(|x| x.checked_add(n)), Some(end) if end <= c.len());
    if !a.fits() || !b.fits() || !c_fits {
        return Err(GemmError::OutOfBounds);
    }
    Ok(())
}

/// The scalar loop that defines the bits (shapes already checked).
fn reference(a: MatRef, b: MatRef, c: &mut [f32], ldc: usize, accumulate: bool) {
    let (m, k, n) = (a.rows, a.cols, b.cols);
    for i in 0..m {
        for j in 0..n {
            let mut acc = if accumulate { c[i * ldc + j] } else { 0.0 };
            for p in 0..k {
                acc = libm::fmaf(a.at(i, p), b.at(p, j), acc);
            }
            c[i * ldc + j] = acc;
        }
    }
}
