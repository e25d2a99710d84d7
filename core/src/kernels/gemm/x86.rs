//! x86_64 paths: run-time feature detection (no `std`) and the AVX-512F and
//! AVX2+FMA microkernels.
//!
//! Why `unsafe` is allowed here: SIMD intrinsics on raw pointers, CPUID /
//! XGETBV, and calling `#[target_feature]` functions, which is only sound
//! once the features were detected; each block says why it holds.
//! `_mm512_fmadd_ps` / `_mm256_fmadd_ps` round once, exactly like
//! `libm::fmaf`, so every lane reproduces the reference bits.

use core::arch::x86_64::*;
use core::sync::atomic::{AtomicU8, Ordering};

use super::blocked::{self, Micro};
use super::MatRef;

/// What this CPU and OS can run.
#[derive(Clone, Copy, Debug)]
pub(super) struct Features {
    pub avx2_fma: bool,
    pub avx512f: bool,
}

const KNOWN: u8 = 1;
const AVX2_FMA: u8 = 2;
const AVX512F: u8 = 4;
/// Detection result, 0 until first asked (detecting twice is harmless).
static FEATURES: AtomicU8 = AtomicU8::new(0);

/// The cached detection result.
pub(super) fn features() -> Features {
    let mut bits = FEATURES.load(Ordering::Relaxed);
    if bits & KNOWN == 0 {
        bits = detect();
        FEATURES.store(bits, Ordering::Relaxed);
    }
    Features { avx2_fma: bits & AVX2_FMA != 0, avx512f: bits & AVX512F != 0 }
}

/// CPUID says what the CPU has; XCR0 (read by XGETBV) says which register
/// states the OS saves on a context switch; a path needs both.
fn detect() -> u8 {
    let mut bits = KNOWN;
    // SAFETY (for the `unsafe` the older signatures of `__cpuid*` need):
    // the CPUID instruction exists on every x86_64 CPU.
    #[allow(unused_unsafe)]
    let (max_leaf, leaf1) = unsafe { (__cpuid(0).eax, __cpuid(1)) };
    let osxsave = leaf1.ecx & (1 << 27) != 0;
    let avx = leaf1.ecx & (1 << 28) != 0;
    let fma = leaf1.ecx & (1 << 12) != 0;
    if !osxsave || !avx || max_leaf < 7 {
        return bits;
    }
    // SAFETY: OSXSAVE is set, so XGETBV is enabled (that is what the bit means).
    let xcr0 = unsafe { xgetbv0() };
    #[allow(unused_unsafe)]
    // SAFETY: leaf 7 exists (max_leaf >= 7).
    let leaf7 = unsafe { __cpuid_count(7, 0) };
    let ymm_saved = xcr0 & 0b110 == 0b110; // SSE and AVX state
    let zmm_saved = xcr0 & 0b1110_0110 == 0b1110_0110; // + opmask, ZMM_Hi256, Hi16_ZMM
    if ymm_saved && fma && leaf7.ebx & (1 << 5) != 0 {
        bits |= AVX2_FMA;
    }
    if zmm_saved && leaf7.ebx & (1 << 16) != 0 {
        bits |= AVX512F;
    }
    bits
}

/// XCR0.
///
/// # Safety
/// CPUID.1:ECX.OSXSAVE must be set.
#[target_feature(enable = "xsave")]
unsafe fn xgetbv0() -> u64 {
    _xgetbv(0)
}

/// The AVX-512 path; falls back to the reference loop if the CPU lacks
/// AVX-512F (the caller already checked, this keeps the fn sound on its own).
///
/// # Safety
/// C as in `super::gemm_raw`'s contract; `a`, `b` checked, m, n, k > 0.
pub(super) unsafe fn gemm_avx512(a: MatRef, b: MatRef, c: *mut f32, ldc: usize, accumulate: bool, pack: &mut [f32]) {
    if !features().avx512f {
        // SAFETY: the caller's contract, forwarded.
        return unsafe { super::reference_raw(a, b, c, ldc, accumulate) };
    }
    // A thin A over a B too large to stay cached: stream B (see `thin512`).
    // A cached B goes to the register-tiled kernels, which do not pay a C
    // load and store per multiply-add (measured M=3, K=64, N=1000: tiled ~100
    // vs streamed ~46 GFLOP/s; M=2, K=1746, N=3328: streamed ~27 vs ~19).
    if a.rows <= THIN_MAX_ROWS && b.cs == 1 && a.cols.saturating_mul(b.cols) > THIN_MIN_B {
        // SAFETY: AVX-512F detected above; `a`, `b` were checked and C is
        // valid (the caller's contract), and m, n, k > 0.
        return unsafe { thin512_dispatch(a, b, c, ldc, accumulate) };
    }
    // SAFETY: AVX-512F (and its OS state) was detected just above; C as
    // the caller guarantees.
    unsafe { run_avx512(a, b, c, ldc, accumulate, pack) }
}

/// Heights of A up to which the AVX-512 path streams B row by row.
const THIN_MAX_ROWS: usize = 4;
/// Elements of B above which a thin GEMM streams B (1 MB: past a per-core
/// L2 share, B comes from memory anyway).
const THIN_MIN_B: usize = 256 * 1024;
/// f32 of C updated per block of the row-streaming path (256 KB: L2-resident).
const THIN_BLOCK: usize = 64 * 1024;

/// Picks the row-streaming kernel for `a.rows` (1..=THIN_MAX_ROWS).
///
/// # Safety
/// AVX-512F present; shapes and bounds checked, `1 <= m <= THIN_MAX_ROWS`,
/// `n, k > 0`, `b.cs == 1`; C as in `super::gemm_raw`'s contract.
#[target_feature(enable = "avx512f")]
unsafe fn thin512_dispatch(a: MatRef, b: MatRef, c: *mut f32, ldc: usize, accumulate: bool) {
    // SAFETY (each arm): the caller's contract, with `M == a.rows`.
    unsafe {
        match a.rows {
            1 => thin512::<1>(a, b, c, ldc, accumulate),
            2 => thin512::<2>(a, b, c, ldc, accumulate),
            3 => thin512::<3>(a, b, c, ldc, accumulate),
            _ => thin512::<4>(a, b, c, ldc, accumulate),
        }
    }
}

/// A thin GEMM (`M` rows, row-major B) is bound by reading B from memory,
/// so this reads B exactly once, front to back, row by row: for each block
/// of columns (C kept in cache), for each term `p`, every output of the
/// block gets `c = fma(a[i][p], b[p][j], c)`: the same sums in the same
/// order as the reference, with C (exact f32 stores) between the terms.
///
/// # Safety
/// AVX-512F present; `a.rows == M`, shapes and bounds checked, `n, k > 0`,
/// `b.cs == 1`; C as in `super::gemm_raw`'s contract.
#[target_feature(enable = "avx512f")]
unsafe fn thin512<const M: usize>(a: MatRef, b: MatRef, c: *mut f32, ldc: usize, accumulate: bool) {
    let (k, n) = (a.cols, b.cols);
    let jb_max = (THIN_BLOCK / M) / 16 * 16;
    let mut j0 = 0;
    while j0 < n {
        let jb = jb_max.min(n - j0);
        if !accumulate {
            for i in 0..M {
                for j in j0..j0 + jb {
                    // SAFETY: (i, j) with i < M = m, j < n is in C's extent.
                    unsafe { *c.add(i * ldc + j) = 0.0 };
                }
            }
        }
        let full = jb / 16 * 16;
        let tail = ((1u32 << (jb - full)) - 1) as u16;
        for p in 0..k {
            let brow = &b.data[p * b.rs + j0..][..jb];
            let mut av = [_mm512_setzero_ps(); M];
            for (i, x) in av.iter_mut().enumerate() {
                *x = _mm512_set1_ps(a.at(i, p));
            }
            let crow = c.wrapping_add(j0);
            // SAFETY: `brow` holds `jb` elements and lanes `j..j+16` with
            // `j + 16 <= full <= jb` are read whole, the tail only under its
            // mask (masked-off lanes are not touched); C row `i < M` has
            // elements `j0 .. j0 + jb` (the caller's contract).
            unsafe {
                let mut j = 0;
                while j < full {
                    let bv = _mm512_loadu_ps(brow.as_ptr().add(j));
                    for (i, &x) in av.iter().enumerate() {
                        let cp = crow.add(i * ldc + j);
                        _mm512_storeu_ps(cp, _mm512_fmadd_ps(x, bv, _mm512_loadu_ps(cp)));
                    }
                    j += 16;
                }
                if tail != 0 {
                    let bv = _mm512_maskz_loadu_ps(tail, brow.as_ptr().wrapping_add(full));
                    for (i, &x) in av.iter().enumerate() {
                        let cp = crow.wrapping_add(i * ldc + full);
                        _mm512_mask_storeu_ps(cp, tail, _mm512_fmadd_ps(x, bv, _mm512_maskz_loadu_ps(tail, cp)));
                    }
                }
            }
        }
        j0 += jb;
    }
}

/// The AVX2+FMA path; falls back like [`gemm_avx512`].
///
/// # Safety
/// As [`gemm_avx512`].
pub(super) unsafe fn gemm_avx2(a: MatRef, b: MatRef, c: *mut f32, ldc: usize, accumulate: bool, pack: &mut [f32]) {
    if !features().avx2_fma {
        // SAFETY: the caller's contract, forwarded.
        return unsafe { super::reference_raw(a, b, c, ldc, accumulate) };
    }
    // SAFETY: AVX2 and FMA (and the OS's YMM state) were detected just
    // above; C as the caller guarantees.
    unsafe { run_avx2(a, b, c, ldc, accumulate, pack) }
}

/// The driver compiled with AVX-512F enabled so the microkernel inlines.
///
/// # Safety
/// The CPU supports AVX-512F; C as in `blocked::run`'s contract.
#[target_feature(enable = "avx512f")]
unsafe fn run_avx512(a: MatRef, b: MatRef, c: *mut f32, ldc: usize, accumulate: bool, pack: &mut [f32]) {
    // SAFETY: forwarded (AVX-512F present).
    unsafe { blocked::run::<Avx512Tile>(a, b, c, ldc, accumulate, pack) }
}

/// The driver compiled with AVX2+FMA enabled so the microkernel inlines.
///
/// # Safety
/// The CPU supports AVX2 and FMA; C as in `blocked::run`'s contract.
#[target_feature(enable = "avx2,fma")]
unsafe fn run_avx2(a: MatRef, b: MatRef, c: *mut f32, ldc: usize, accumulate: bool, pack: &mut [f32]) {
    // SAFETY: forwarded (AVX2+FMA present).
    unsafe { blocked::run::<Avx2Tile>(a, b, c, ldc, accumulate, pack) }
}

/// Rows and 16-lane vectors of the AVX-512 register tile: 12 x 2 = 24
/// accumulators + 2 B vectors + 1 broadcast of the 32 ZMM registers.
const MR512: usize = 12;
const NV512: usize = 2;

struct Avx512Tile;
impl Micro for Avx512Tile {
    const MR: usize = MR512;
    const NR: usize = 16 * NV512;
    const MC: usize = 192;
    const KC: usize = 256;
    const NC: usize = 1024;
    #[inline(always)]
    unsafe fn tile(kc: usize, a: *const f32, b: *const f32, bs: usize, c: *mut f32, ldc: usize, load: bool) {
        // SAFETY: the trait's contract (pointers, features) is forwarded.
        unsafe { tile512::<MR512, NV512, MR512, false>(kc, a, b, bs, c, ldc, load, [0; NV512]) }
    }
    #[inline(always)]
    unsafe fn pack_b_cols(data: &[f32], base: usize, cs: usize, kc: usize, cols: usize, strip: &mut [f32]) -> bool {
        // SAFETY: the trait's contract (bounds, features) is forwarded.
        unsafe { pack_b_cols512::<NV512>(data, base, cs, kc, cols, strip) };
        true
    }
    #[inline(always)]
    unsafe fn pack_a_rows(data: &[f32], base: usize, rs: usize, rows: usize, kc: usize, strip: &mut [f32]) -> bool {
        // SAFETY: the trait's contract (bounds, features) is forwarded.
        unsafe { pack_a_rows512(data, base, rs, rows, kc, strip) };
        true
    }
    #[inline(always)]
    unsafe fn tile_edge(mr: usize, nr: usize, kc: usize, a: *const f32, b: *const f32, bs: usize, c: *mut f32, ldc: usize, load: bool) -> bool {
        let mut masks = [0u16; NV512];
        for (v, m) in masks.iter_mut().enumerate() {
            let valid = nr.saturating_sub(16 * v).min(16);
            *m = ((1u32 << valid) - 1) as u16;
        }
        macro_rules! rows {
            ($($r:literal)*) => {
                match mr {
                    // SAFETY: the trait's contract, with C valid for `mr` rows
                    // and `nr` columns and the kernel touching exactly
                    // `$r == mr` rows and the `nr` lanes the masks let through.
                    $($r => unsafe { tile512::<$r, NV512, MR512, true>(kc, a, b, bs, c, ldc, load, masks) },)*
                    _ => return false,
                }
            };
        }
        rows!(1 2 3 4 5 6 7 8 9 10 11 12);
        true
    }
}

/// The AVX-512 register tile: `MR` rows x `NV` vectors of 16 outputs, from
/// an A panel packed with `AS >= MR` values per term. With `MASKED`, lane
/// `l` of vector `v` of C is read and written only if bit `l` of `masks[v]`
/// is set (a right-edge tile); B is always read whole (a zero-padded strip).
///
/// # Safety
/// As [`Micro::tile`] with `NR = 16 * NV` and A valid for `kc * AS` f32,
/// C only where the masks say when `MASKED`; AVX-512F present.
#[target_feature(enable = "avx512f")]
#[inline]
#[allow(clippy::too_many_arguments)]
unsafe fn tile512<const MR: usize, const NV: usize, const AS: usize, const MASKED: bool>(
    kc: usize,
    a: *const f32,
    b: *const f32,
    bs: usize,
    c: *mut f32,
    ldc: usize,
    load: bool,
    masks: [u16; NV],
) {
    // SAFETY (whole body): every pointer offset stays inside the regions the
    // caller guarantees: C rows `r < MR`, lanes `16*v + 0..16 < NR` (masked
    // lanes are not accessed: AVX-512 masked loads/stores do not touch, nor
    // fault on, masked-off elements); A `p*AS + r` and B `p*bs + 16*v + 0..16`
    // for `p < kc`.
    unsafe {
        let mut acc = [[_mm512_setzero_ps(); NV]; MR];
        if load {
            for (r, row) in acc.iter_mut().enumerate() {
                for (v, x) in row.iter_mut().enumerate() {
                    let at = c.wrapping_add(r * ldc + 16 * v);
                    *x = if MASKED { _mm512_maskz_loadu_ps(masks[v], at) } else { _mm512_loadu_ps(at) };
                }
            }
        }
        let (mut ap, mut bp) = (a, b);
        for _ in 0..kc {
            let mut bv = [_mm512_setzero_ps(); NV];
            for (v, x) in bv.iter_mut().enumerate() {
                *x = _mm512_loadu_ps(bp.add(16 * v));
            }
            for (r, row) in acc.iter_mut().enumerate() {
                let av = _mm512_set1_ps(*ap.add(r));
                for (x, &bb) in row.iter_mut().zip(bv.iter()) {
                    // acc + a * b, rounded once: libm::fmaf(a, b, acc).
                    *x = _mm512_fmadd_ps(av, bb, *x);
                }
            }
            // Stepping past the last term may point beyond the operand (B
            // read in place): `wrapping_add` makes that pointer harmless,
            // and it is never dereferenced.
            ap = ap.wrapping_add(AS);
            bp = bp.wrapping_add(bs);
        }
        for (r, row) in acc.iter().enumerate() {
            for (v, x) in row.iter().enumerate() {
                let at = c.wrapping_add(r * ldc + 16 * v);
                if MASKED {
                    _mm512_mask_storeu_ps(at, masks[v], *x);
                } else {
                    _mm512_storeu_ps(at, *x);
                }
            }
        }
    }
}

/// Transposes a 16 x 16 block held as 16 row vectors: afterwards `t[j]`
/// holds column `j` (lane `i` = old row `i`). Pure data movement, so no
/// value changes; four rounds of 16 shuffles (pairs of rows, then of
/// pairs, then of 128-bit lanes twice).
///
/// Why: packing a row-major A (the weights) or a column-major B (`X^T`
/// in `dW = dY X^T`) is a transpose; element by element it ran as
/// scatters or gathers, a quarter of the GEMM's time in a FlowNet step.
#[target_feature(enable = "avx512f")]
#[inline]
fn transpose16(t: &mut [__m512; 16]) {
    let mut a = [_mm512_setzero_ps(); 16];
    for k in 0..8 {
        // Lane L: [r(2k)[4L], r(2k+1)[4L], r(2k)[4L+1], r(2k+1)[4L+1]] and
        // the same for elements 4L+2, 4L+3.
        a[2 * k] = _mm512_unpacklo_ps(t[2 * k], t[2 * k + 1]);
        a[2 * k + 1] = _mm512_unpackhi_ps(t[2 * k], t[2 * k + 1]);
    }
    let mut b = [_mm512_setzero_ps(); 16];
    for k in 0..4 {
        // b[4k + c], lane L: rows 4k..4k+4 of column 4L + c.
        b[4 * k] = _mm512_shuffle_ps::<0x44>(a[4 * k], a[4 * k + 2]);
        b[4 * k + 1] = _mm512_shuffle_ps::<0xEE>(a[4 * k], a[4 * k + 2]);
        b[4 * k + 2] = _mm512_shuffle_ps::<0x44>(a[4 * k + 1], a[4 * k + 3]);
        b[4 * k + 3] = _mm512_shuffle_ps::<0xEE>(a[4 * k + 1], a[4 * k + 3]);
    }
    for c in 0..4 {
        // Column 4L + c is [b[c].L, b[4+c].L, b[8+c].L, b[12+c].L].
        let d0 = _mm512_shuffle_f32x4::<0x88>(b[c], b[4 + c]);
        let d1 = _mm512_shuffle_f32x4::<0xDD>(b[c], b[4 + c]);
        let e0 = _mm512_shuffle_f32x4::<0x88>(b[8 + c], b[12 + c]);
        let e1 = _mm512_shuffle_f32x4::<0xDD>(b[8 + c], b[12 + c]);
        t[c] = _mm512_shuffle_f32x4::<0x88>(d0, e0);
        t[4 + c] = _mm512_shuffle_f32x4::<0x88>(d1, e1);
        t[8 + c] = _mm512_shuffle_f32x4::<0xDD>(d0, e0);
        t[12 + c] = _mm512_shuffle_f32x4::<0xDD>(d1, e1);
    }
}

/// Packs a `16*NV`-wide strip of column-major B: term `p`, column `16v +
/// l` of the strip is `data[base + (16v + l) * cs + p]` (zero for columns
/// at or past `cols`). Each column's terms are contiguous, so 16 columns
/// by 16 terms are read as 16 row loads and transposed in registers.
///
/// # Safety
/// As [`Micro::pack_b_cols`] with `NR = 16 * NV`; AVX-512F present.
#[target_feature(enable = "avx512f")]
#[inline]
unsafe fn pack_b_cols512<const NV: usize>(data: &[f32], base: usize, cs: usize, kc: usize, cols: usize, strip: &mut [f32]) {
    // SAFETY: AVX-512F present (the contract); bounds are checked slices.
    unsafe { pack_transposed::<Zmm, 16>(data, base, cs, cols, 16 * NV, kc, strip) }
}

/// Packs one `MR512`-tall strip of row-major A: term `p`, row `r` of the
/// strip is `data[base + r * rs + p]` for `r < rows`, zero below; the
/// same 16 x 16 transposes as [`pack_b_cols512`], 12 lanes kept.
///
/// # Safety
/// As [`Micro::pack_a_rows`] with `MR = MR512`; AVX-512F present.
#[target_feature(enable = "avx512f")]
#[inline]
unsafe fn pack_a_rows512(data: &[f32], base: usize, rs: usize, rows: usize, kc: usize, strip: &mut [f32]) {
    // SAFETY: as in `pack_b_cols512`.
    unsafe { pack_transposed::<Zmm, 16>(data, base, rs, rows.min(MR512), MR512, kc, strip) }
}

/// One SIMD width's pieces of [`pack_transposed`]: `L` f32 lanes.
///
/// # Safety
/// Every method needs the CPU features of its width (the callers are
/// `#[target_feature]` functions that inline these).
trait Lanes<const L: usize> {
    type V: Copy;
    /// All lanes zero.
    unsafe fn zero() -> Self::V;
    /// The first `src.len() <= L` lanes from `src`, zero in the others;
    /// reads nothing past `src`.
    unsafe fn load_first(src: &[f32]) -> Self::V;
    /// Transposes `L` row vectors (afterwards `t[j]` lane `i` = old `t[i]`
    /// lane `j`).
    unsafe fn transpose(t: &mut [Self::V; L]);
    /// Writes the first `dst.len() <= L` lanes of `v` into `dst`, nothing past it.
    unsafe fn store_first(dst: &mut [f32], v: Self::V);
}

/// A 512-bit vector (AVX-512F).
struct Zmm;
impl Lanes<16> for Zmm {
    type V = __m512;
    #[inline(always)]
    unsafe fn zero() -> __m512 {
        // SAFETY: AVX-512F present (the trait's contract).
        unsafe { _mm512_setzero_ps() }
    }
    #[inline(always)]
    unsafe fn load_first(src: &[f32]) -> __m512 {
        let lanes = ((1u32 << src.len().min(16)) - 1) as u16;
        // SAFETY: lanes past `src.len()` are masked off (not read, cannot
        // fault); AVX-512F present.
        unsafe { _mm512_maskz_loadu_ps(lanes, src.as_ptr()) }
    }
    #[inline(always)]
    unsafe fn transpose(t: &mut [__m512; 16]) {
        // SAFETY: AVX-512F present.
        unsafe { transpose16(t) }
    }
    #[inline(always)]
    unsafe fn store_first(dst: &mut [f32], v: __m512) {
        if dst.len() >= 16 {
            // SAFETY: `dst` holds the 16 f32 written; AVX-512F present.
            unsafe { _mm512_storeu_ps(dst.as_mut_ptr(), v) }
        } else {
            let lanes = ((1u32 << dst.len()) - 1) as u16;
            // SAFETY: the mask writes exactly the `dst.len()` f32 of `dst`.
            unsafe { _mm512_mask_storeu_ps(dst.as_mut_ptr(), lanes, v) }
        }
    }
}

/// Packs `kc` terms of `lines` strided lines into a transposed strip: line
/// `l`'s term `p` is `data[base + l * stride + p]` and goes to
/// `strip[p * width + l]`; lines `lines..width` are zero. Blocks of `L`
/// lines by `L` terms are read as `L` vector loads, transposed in
/// registers and stored as `L` vectors of terms: a column-major B strip
/// (lines are its columns, `width = NR`) and a row-major A strip (lines
/// are its rows, `width = MR`) alike. A copy: no value changes.
///
/// # Safety
/// The features of `S`'s width present; `lines <= width`; every
/// `data[base + l * stride + p]` with `l < lines`, `p < kc` and
/// `strip[..kc * width]` in bounds (checked slices: out of bounds panics
/// instead of reading past).
#[inline(always)]
unsafe fn pack_transposed<S: Lanes<L>, const L: usize>(data: &[f32], base: usize, stride: usize, lines: usize, width: usize, kc: usize, strip: &mut [f32]) {
    let strip = &mut strip[..kc * width];
    let mut p0 = 0;
    while p0 < kc {
        let np = (kc - p0).min(L);
        for g in (0..width).step_by(L) {
            // SAFETY (all calls below): the features of `S` (the contract);
            // each slice handed over is exactly what is read or written.
            let mut t = [unsafe { S::zero() }; L];
            for (l, x) in t.iter_mut().enumerate().take(lines.saturating_sub(g).min(L)) {
                *x = unsafe { S::load_first(&data[base + (g + l) * stride + p0..][..np]) };
            }
            unsafe { S::transpose(&mut t) };
            let w = (width - g).min(L);
            for (p, x) in t.iter().enumerate().take(np) {
                unsafe { S::store_first(&mut strip[(p0 + p) * width + g..][..w], *x) };
            }
        }
        p0 += L;
    }
}

/// Rows and 8-lane vectors of the AVX2 register tile: 6 x 2 = 12
/// accumulators + 2 B vectors + 1 broadcast of the 16 YMM registers.
const MR256: usize = 6;
const NV256: usize = 2;

struct Avx2Tile;
impl Micro for Avx2Tile {
    const MR: usize = MR256;
    const NR: usize = 8 * NV256;
    const MC: usize = 24 * MR256;
    const KC: usize = 256;
    const NC: usize = 1024;
    #[inline(always)]
    unsafe fn tile(kc: usize, a: *const f32, b: *const f32, bs: usize, c: *mut f32, ldc: usize, load: bool) {
        // SAFETY: the trait's contract (pointers, features) is forwarded.
        unsafe { tile256::<MR256, NV256, MR256>(kc, a, b, bs, c, ldc, load) }
    }
    #[inline(always)]
    unsafe fn pack_b_cols(data: &[f32], base: usize, cs: usize, kc: usize, cols: usize, strip: &mut [f32]) -> bool {
        // SAFETY: the trait's contract (bounds, features) is forwarded.
        unsafe { pack_b_cols256::<NV256>(data, base, cs, kc, cols, strip) };
        true
    }
    #[inline(always)]
    unsafe fn pack_a_rows(data: &[f32], base: usize, rs: usize, rows: usize, kc: usize, strip: &mut [f32]) -> bool {
        // SAFETY: the trait's contract (bounds, features) is forwarded.
        unsafe { pack_a_rows256(data, base, rs, rows, kc, strip) };
        true
    }
    #[inline(always)]
    unsafe fn tile_edge(mr: usize, nr: usize, kc: usize, a: *const f32, b: *const f32, bs: usize, c: *mut f32, ldc: usize, load: bool) -> bool {
        if nr != Self::NR {
            return false;
        }
        macro_rules! rows {
            ($($r:literal)*) => {
                match mr {
                    // SAFETY: the trait's contract, with C valid for `mr` rows
                    // and the kernel touching exactly `$r == mr` rows.
                    $($r => unsafe { tile256::<$r, NV256, MR256>(kc, a, b, bs, c, ldc, load) },)*
                    _ => return false,
                }
            };
        }
        rows!(1 2 3 4 5);
        true
    }
}

/// Transposes an 8 x 8 block held as 8 row vectors: afterwards `t[j]`
/// holds column `j` (lane `i` = old row `i`). Pure data movement, as
/// [`transpose16`]: three rounds of 8 shuffles.
#[target_feature(enable = "avx2,fma")]
#[inline]
fn transpose8(t: &mut [__m256; 8]) {
    let mut a = [_mm256_setzero_ps(); 8];
    for k in 0..4 {
        // 128-bit lane L: [r(2k)[4L], r(2k+1)[4L], r(2k)[4L+1], r(2k+1)[4L+1]]
        // and the same for elements 4L+2, 4L+3.
        a[2 * k] = _mm256_unpacklo_ps(t[2 * k], t[2 * k + 1]);
        a[2 * k + 1] = _mm256_unpackhi_ps(t[2 * k], t[2 * k + 1]);
    }
    let mut b = [_mm256_setzero_ps(); 8];
    for k in 0..2 {
        // b[4k + c], 128-bit lane L: rows 4k..4k+4 of column 4L + c.
        b[4 * k] = _mm256_shuffle_ps::<0x44>(a[4 * k], a[4 * k + 2]);
        b[4 * k + 1] = _mm256_shuffle_ps::<0xEE>(a[4 * k], a[4 * k + 2]);
        b[4 * k + 2] = _mm256_shuffle_ps::<0x44>(a[4 * k + 1], a[4 * k + 3]);
        b[4 * k + 3] = _mm256_shuffle_ps::<0xEE>(a[4 * k + 1], a[4 * k + 3]);
    }
    for c in 0..4 {
        // Column c is the low lanes of b[c] and b[4 + c], column 4 + c
        // their high lanes.
        t[c] = _mm256_permute2f128_ps::<0x20>(b[c], b[4 + c]);
        t[4 + c] = _mm256_permute2f128_ps::<0x31>(b[c], b[4 + c]);
    }
}

/// The first `n <= 8` f32 at `src`, zero in the other lanes.
///
/// # Safety
/// `src` is valid for reads of `n` f32; AVX2 present.
#[target_feature(enable = "avx2,fma")]
#[inline]
unsafe fn load_first256(src: *const f32, n: usize) -> __m256 {
    if n == 8 {
        // SAFETY: 8 f32 readable (the contract).
        unsafe { _mm256_loadu_ps(src) }
    } else {
        let lanes = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
        let mask = _mm256_cmpgt_epi32(_mm256_set1_epi32(n as i32), lanes);
        // SAFETY: lanes past `n` are masked off (not read, cannot fault).
        unsafe { _mm256_maskload_ps(src, mask) }
    }
}

/// Packs an `8*NV`-wide strip of column-major B as [`pack_b_cols512`]
/// does, with 8 x 8 blocks.
///
/// # Safety
/// As [`Micro::pack_b_cols`] with `NR = 8 * NV`; AVX2 present.
#[target_feature(enable = "avx2,fma")]
#[inline]
unsafe fn pack_b_cols256<const NV: usize>(data: &[f32], base: usize, cs: usize, kc: usize, cols: usize, strip: &mut [f32]) {
    // SAFETY: AVX2 present (the contract); bounds are checked slices.
    unsafe { pack_transposed::<Ymm, 8>(data, base, cs, cols, 8 * NV, kc, strip) }
}

/// Packs one `MR256`-tall strip of row-major A as [`pack_a_rows512`]
/// does, with 8 x 8 blocks of which 6 lanes are kept.
///
/// # Safety
/// As [`Micro::pack_a_rows`] with `MR = MR256`; AVX2 present.
#[target_feature(enable = "avx2,fma")]
#[inline]
unsafe fn pack_a_rows256(data: &[f32], base: usize, rs: usize, rows: usize, kc: usize, strip: &mut [f32]) {
    // SAFETY: as in `pack_b_cols256`.
    unsafe { pack_transposed::<Ymm, 8>(data, base, rs, rows.min(MR256), MR256, kc, strip) }
}

/// A 256-bit vector (AVX2).
struct Ymm;
impl Lanes<8> for Ymm {
    type V = __m256;
    #[inline(always)]
    unsafe fn zero() -> __m256 {
        // SAFETY: AVX2 present (the trait's contract).
        unsafe { _mm256_setzero_ps() }
    }
    #[inline(always)]
    unsafe fn load_first(src: &[f32]) -> __m256 {
        // SAFETY: `src` holds the `src.len()` f32 read; AVX2 present.
        unsafe { load_first256(src.as_ptr(), src.len().min(8)) }
    }
    #[inline(always)]
    unsafe fn transpose(t: &mut [__m256; 8]) {
        // SAFETY: AVX2 present.
        unsafe { transpose8(t) }
    }
    #[inline(always)]
    unsafe fn store_first(dst: &mut [f32], v: __m256) {
        match dst.len() {
            // SAFETY: `dst` holds the 8 f32 written.
            8.. => unsafe { _mm256_storeu_ps(dst.as_mut_ptr(), v) },
            // SAFETY: `dst` holds the 6 f32 written (A's strip, `MR256`): 4
            // from the low half, then 2 (one 64-bit store) from the high
            // half. A masked store would do, but is slow on AMD cores.
            6 => unsafe {
                _mm_storeu_ps(dst.as_mut_ptr(), _mm256_castps256_ps128(v));
                _mm_storel_epi64(dst.as_mut_ptr().add(4).cast::<__m128i>(), _mm_castps_si128(_mm256_extractf128_ps::<1>(v)));
            },
            n => {
                let mut all = [0.0f32; 8];
                // SAFETY: `all` holds the 8 f32 written.
                unsafe { _mm256_storeu_ps(all.as_mut_ptr(), v) };
                dst.copy_from_slice(&all[..n]);
            }
        }
    }
}

/// The AVX2 register tile: `MR` rows x `NV` vectors of 8 outputs, from an A
/// panel packed with `AS >= MR` values per term.
///
/// # Safety
/// As [`Micro::tile`] with `NR = 8 * NV` and A valid for `kc * AS` f32;
/// AVX2 and FMA present.
#[target_feature(enable = "avx2,fma")]
#[inline]
unsafe fn tile256<const MR: usize, const NV: usize, const AS: usize>(kc: usize, a: *const f32, b: *const f32, bs: usize, c: *mut f32, ldc: usize, load: bool) {
    // SAFETY (whole body): offsets as in `tile512` with 8-lane vectors.
    unsafe {
        let mut acc = [[_mm256_setzero_ps(); NV]; MR];
        if load {
            for (r, row) in acc.iter_mut().enumerate() {
                for (v, x) in row.iter_mut().enumerate() {
                    *x = _mm256_loadu_ps(c.add(r * ldc + 8 * v));
                }
            }
        }
        // The tile below this one (the next the macro-tile visits) starts
        // by loading its C rows: ask for them now, `kc` terms ahead. A
        // prefetch never faults and changes no value, so one past the last
        // row of C is harmless.
        for r in 0..MR {
            let next = c.wrapping_add((MR + r) * ldc) as *const i8;
            _mm_prefetch::<_MM_HINT_T0>(next);
            _mm_prefetch::<_MM_HINT_T0>(next.wrapping_add(4 * 8 * NV - 1));
        }
        let (mut ap, mut bp) = (a, b);
        for _ in 0..kc {
            let mut bv = [_mm256_setzero_ps(); NV];
            for (v, x) in bv.iter_mut().enumerate() {
                *x = _mm256_loadu_ps(bp.add(8 * v));
            }
            for (r, row) in acc.iter_mut().enumerate() {
                let av = _mm256_set1_ps(*ap.add(r));
                for (x, &bb) in row.iter_mut().zip(bv.iter()) {
                    // acc + a * b, rounded once: libm::fmaf(a, b, acc).
                    *x = _mm256_fmadd_ps(av, bb, *x);
                }
            }
            // Stepping past the last term may point beyond the operand (B
            // read in place): `wrapping_add` makes that pointer harmless,
            // and it is never dereferenced.
            ap = ap.wrapping_add(AS);
            bp = bp.wrapping_add(bs);
        }
        for (r, row) in acc.iter().enumerate() {
            for (v, x) in row.iter().enumerate() {
                _mm256_storeu_ps(c.add(r * ldc + 8 * v), *x);
            }
        }
    }
}
