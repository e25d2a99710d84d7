//! The BLIS-style blocked driver shared by every SIMD path.
//!
//! Loop nest (outer to inner): `jc` over `NC` columns of B/C, `pc` over `KC`
//! terms of the sum (pack a `KC x NC` panel of B), `ic` over `MC` rows (pack
//! an `MC x KC` panel of A), `jr` over `NR`-wide strips, `ir` over `MR`-tall
//! strips, then one register-tile microkernel call that runs `kc` fused
//! multiply-adds per output in increasing `p`.
//!
//! The `pc` loop is the only split of the sum: the microkernel starts from
//! `0.0` only on the first `KC` panel of a non-accumulating call and
//! otherwise reloads the running sums from `c`, so every output's sum runs
//! in `p = 0..k` order as the contract demands.
//!
//! For a thin A (at most `MR` rows) a row-major B may be read in place
//! instead of packed (see `run`); only its ragged last strip is packed.
//!
//! Why `unsafe` is allowed here: the microkernels read packed panels and
//! read/write C tiles through raw pointers (SIMD loads and stores of a
//! whole register tile); the driver is where the bounds that make those
//! pointers valid are established, so the unsafe calls live next to them.

// Only the SIMD targets instantiate the driver (thumbv7em runs the reference).
#![cfg_attr(not(any(target_arch = "x86_64", target_arch = "aarch64")), allow(dead_code))]

use super::MatRef;

/// f32 elements reserved for the packed A panel (`MC * KC` of any path).
pub(super) const A_LEN: usize = 64 * 1024;
/// f32 elements reserved for the packed B panel (`KC * NC` of any path).
pub(super) const B_LEN: usize = 256 * 1024;
/// Slack so that both panels can start on a 64-byte boundary.
const ALIGN_SLACK: usize = 16;
/// Total scratch: see [`super::PACK_LEN`].
pub(super) const PACK_LEN: usize = ALIGN_SLACK + A_LEN + B_LEN;
/// Bounds of every path's blocking ([`Micro::CHECK`] holds each path to
/// them), so that [`pack_len_for`] is one figure for all paths.
const MR_MAX: usize = 12;
const NR_MAX: usize = 32;
const MC_MAX: usize = 192;
const KC_MAX: usize = 256;
const NC_MAX: usize = 1024;

/// f32 of the packed A panels an `m x k` A needs on any path: at most
/// `MC` rows padded to the register tile, times `KC` terms; rounded to 16
/// so that the B panels after it stay 64-byte aligned.
fn a_len_for(m: usize, k: usize) -> usize {
    let a = (m.min(MC_MAX) + MR_MAX).saturating_mul(k.min(KC_MAX)).min(A_LEN);
    a.div_ceil(16).saturating_mul(16).min(A_LEN)
}

/// f32 of the packed B panel a `k x n` B needs on any path.
fn b_len_for(n: usize, k: usize) -> usize {
    (n.min(NC_MAX) + NR_MAX).saturating_mul(k.min(KC_MAX)).min(B_LEN)
}

/// Packing scratch an `m x k` by `k x n` product needs on any path: a
/// small GEMM (a convolution's band of a few hundred pixels, a thin head)
/// needs far less than [`PACK_LEN`], which is the largest blocking's.
pub(super) fn pack_len_for(m: usize, n: usize, k: usize) -> usize {
    ALIGN_SLACK + a_len_for(m, k) + b_len_for(n, k)
}
/// Largest B (elements) read in place for a thin A whatever its height:
/// about 1 MB, which a per-core L2 holds.
const IN_PLACE_MAX_B: usize = 256 * 1024;
/// Largest register tile (`MR * NR`) of any path (edge tiles go through a
/// stack buffer of this size).
const TILE_MAX: usize = 512;

/// One register-tile microkernel and its cache blocking.
///
/// Invariants every implementation states with [`Micro::CHECK`]:
/// `MC % MR == 0`, `NC % NR == 0`, `MC * KC <= A_LEN`, `KC * NC <= B_LEN`,
/// `MR * NR <= TILE_MAX`.
pub(super) trait Micro {
    /// Rows of the register tile.
    const MR: usize;
    /// Columns of the register tile (a multiple of the SIMD width).
    const NR: usize;
    /// Rows of A packed at once.
    const MC: usize;
    /// Terms of the sum per panel.
    const KC: usize;
    /// Columns of B packed at once.
    const NC: usize;
    /// Evaluated (at compile time) where the path is used.
    const CHECK: () = assert!(
        Self::MC % Self::MR == 0
            && Self::NC % Self::NR == 0
            && Self::MC * Self::KC <= A_LEN
            && Self::KC * Self::NC <= B_LEN
            && Self::MR * Self::NR <= TILE_MAX
            && Self::MR > 0
            && Self::NR > 0
            && Self::KC > 0
            && Self::MR <= MR_MAX
            && Self::NR <= NR_MAX
            && Self::MC <= MC_MAX
            && Self::KC <= KC_MAX
            && Self::NC <= NC_MAX
    );

    /// `tile[r][j] = (load ? tile[r][j] : 0) + sum_p a[p][r] * b[p][j]`, one
    /// fused multiply-add per term in increasing `p`, for the full
    /// `MR x NR` tile; term `p` of B is the `NR` f32 at `b + p * bs` (`bs`
    /// is `NR` for a packed strip, B's row stride when read in place).
    ///
    /// # Safety
    /// `a` is valid for reads of `kc * MR` f32, `b + p * bs` for reads of
    /// `NR` f32 for every `p < kc`, and for every `r < MR` the `NR` f32 at
    /// `c + r * ldc` are valid for reads and writes and overlap neither `a`
    /// nor `b`; the CPU has the features the implementation needs.
    unsafe fn tile(kc: usize, a: *const f32, b: *const f32, bs: usize, c: *mut f32, ldc: usize, load: bool);

    /// Packs one `NR`-wide strip of a column-major B (`b.rs == 1`): element
    /// `(p, j)` of the strip is `data[base + j * cs + p]` for `j < cols`, zero
    /// for `cols <= j < NR`, stored at `strip[p * NR + j]` for `p < kc`.
    /// Returns `false` (and does nothing) when the implementation has no
    /// such packer for these arguments; the driver then packs in scalar code.
    ///
    /// # Safety
    /// Every `data[base + j * cs + p]` with `j < cols`, `p < kc` is in
    /// bounds, `strip.len() >= kc * NR`, the CPU has the features of `tile`.
    #[inline(always)]
    unsafe fn pack_b_cols(data: &[f32], base: usize, cs: usize, kc: usize, cols: usize, strip: &mut [f32]) -> bool {
        let _ = (data, base, cs, kc, cols, strip);
        false
    }

    /// Packs one `MR`-tall strip of a row-major A (`a.cs == 1`): element
    /// `(r, p)` of the strip is `data[base + r * rs + p]` for `r < rows`,
    /// zero for `rows <= r < MR`, stored at `strip[p * MR + r]` for `p < kc`.
    /// Returns `false` (and does nothing) when the implementation has no
    /// such packer; the driver then packs in scalar code.
    ///
    /// # Safety
    /// `rows <= MR`, every `data[base + r * rs + p]` with `r < rows`,
    /// `p < kc` is in bounds, `strip.len() >= kc * MR`, the CPU has the
    /// features of `tile`.
    #[inline(always)]
    unsafe fn pack_a_rows(data: &[f32], base: usize, rs: usize, rows: usize, kc: usize, strip: &mut [f32]) -> bool {
        let _ = (data, base, rs, rows, kc, strip);
        false
    }

    /// [`Micro::tile`] for an edge tile: only the first `mr <= MR` rows and
    /// `nr <= NR` columns of C are read and written (B and A are still whole,
    /// zero-padded strips). Returns `false` (and does nothing) when the
    /// implementation has no kernel for this edge; the driver then goes
    /// through a scratch tile.
    ///
    /// # Safety
    /// As [`Micro::tile`], with C valid for rows `r < mr`, columns `j < nr` only.
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    unsafe fn tile_edge(mr: usize, nr: usize, kc: usize, a: *const f32, b: *const f32, bs: usize, c: *mut f32, ldc: usize, load: bool) -> bool {
        let _ = (mr, nr, kc, a, b, bs, c, ldc, load);
        false
    }
}

/// `c = [c +] a * b` through the blocked loop nest of `K`; `a` and `b` were
/// checked by the caller, `k > 0`, `m > 0`, `n > 0`,
/// `pack.len() >= pack_len_for(m, n, k)`.
///
/// # Safety
/// The CPU has the features `K::tile` needs; for every `i < m`, `j < n` the
/// f32 at `c + i * ldc + j` is valid for reads and writes and touched by
/// nothing else during the call (in particular it is outside `pack`, `a`
/// and `b`).
#[inline(always)]
pub(super) unsafe fn run<K: Micro>(a: MatRef, b: MatRef, c: *mut f32, ldc: usize, accumulate: bool, pack: &mut [f32]) {
    #[allow(clippy::let_unit_value)]
    let () = K::CHECK;
    let (m, k, n) = (a.rows, a.cols, b.cols);
    let off = pack.as_ptr().align_offset(64).min(ALIGN_SLACK);
    // Panels sized for this product (`pack_len_for`); every path's blocking
    // is within the bounds those lengths are computed from.
    let a_len = a_len_for(m, k);
    let (apack, bpack) = pack[off..off + a_len + b_len_for(n, k)].split_at_mut(a_len);
    // With at most MR rows every strip of B meets one register tile only, so
    // packing it buys no reuse: row-major B is then read in place when it is
    // small enough to be cached anyway or A is so thin that the copy would
    // cost as much as the arithmetic (a 2-channel flow head). A large B
    // streamed from memory is still packed: the packing reads it front to
    // back, which the prefetcher follows far better than the strided reads
    // of the kernel (measured: M=12, K=576, N=13312 packed 66 vs in place 44
    // GFLOP/s; M=6, K=128, N=1024 in place 139 vs packed 60; M=2, K=1746,
    // N=3328 in place 18 vs packed 13).
    let in_place = b.cs == 1 && m <= K::MR && (2 * m <= K::MR || k.saturating_mul(n) <= IN_PLACE_MAX_B);
    let mut jc = 0;
    while jc < n {
        let nc = K::NC.min(n - jc);
        let mut pc = 0;
        while pc < k {
            let kc = K::KC.min(k - pc);
            if in_place {
                // Only the ragged last strip (if any) needs packing, into strip 0.
                let full = nc / K::NR * K::NR;
                if full < nc {
                    // SAFETY: features forwarded from the caller; `b` was checked.
                    unsafe { pack_b::<K>(&b, pc, kc, jc + full, nc - full, bpack) };
                }
            } else {
                // SAFETY: features forwarded from the caller; `b` was checked.
                unsafe { pack_b::<K>(&b, pc, kc, jc, nc, bpack) };
            }
            let load = accumulate || pc > 0;
            let mut ic = 0;
            while ic < m {
                let mc = K::MC.min(m - ic);
                // SAFETY: features forwarded from the caller; `a` was checked.
                unsafe { pack_a::<K>(&a, ic, mc, pc, kc, apack) };
                // SAFETY: forwarded from the caller (CPU features); the panels
                // were packed for exactly (mc, kc, nc) (or, in place, only the
                // ragged last strip); `b` was checked.
                unsafe { macro_tile::<K>(kc, mc, nc, ic, jc, pc, apack, bpack, &b, in_place, c, ldc, load) };
                ic += mc;
            }
            pc += kc;
        }
        jc += nc;
    }
}

/// All `MR x NR` register tiles of one `mc x nc` block of C.
///
/// # Safety
/// The CPU has the features `K::tile` needs; `apack` holds
/// `ceil(mc / MR)` packed strips of `kc * MR`; `bpack` holds `ceil(nc / NR)`
/// strips of `kc * NR`, or, when `in_place` (then `b.cs == 1`), only the
/// ragged last strip as strip 0; `b` fits its slice and has terms
/// `pc..pc + kc`; rows `ic..ic + mc` and columns `jc..jc + nc` of C lie in
/// the extent `run`'s contract makes valid.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
unsafe fn macro_tile<K: Micro>(
    kc: usize,
    mc: usize,
    nc: usize,
    ic: usize,
    jc: usize,
    pc: usize,
    apack: &[f32],
    bpack: &[f32],
    b: &MatRef,
    in_place: bool,
    c: *mut f32,
    ldc: usize,
    load: bool,
) {
    let mut jr = 0;
    while jr < nc {
        let nr = K::NR.min(nc - jr);
        let (bp, bs) = if in_place && nr == K::NR {
            // The strip's first term; the kernel steps by B's row stride.
            // Terms pc..pc+kc and columns jc+jr..jc+jr+NR are elements of B
            // (jc + jr + NR <= n), which fits its slice; this slice check
            // covers the first term and `fits` the rest.
            (b.data[pc * b.rs + jc + jr..][..K::NR].as_ptr(), b.rs)
        } else if in_place {
            (bpack[..kc * K::NR].as_ptr(), K::NR)
        } else {
            (bpack[(jr / K::NR) * kc * K::NR..][..kc * K::NR].as_ptr(), K::NR)
        };
        let mut ir = 0;
        while ir < mc {
            let mr = K::MR.min(mc - ir);
            let ap = apack[(ir / K::MR) * kc * K::MR..][..kc * K::MR].as_ptr();
            let corner = (ic + ir) * ldc + jc + jr;
            if mr == K::MR && nr == K::NR {
                // SAFETY: `ap` comes from a slice of exactly `kc*MR` elements,
                // `bp + p*bs` for p < kc from a packed strip of `kc*NR` or from
                // B itself (see above); the full tile covers rows < m and
                // columns < n of C, valid and not shared with the panels by
                // `run`'s contract; features from the caller.
                unsafe { K::tile(kc, ap, bp, bs, c.wrapping_add(corner), ldc, load) };
            // SAFETY: as above, for rows `ic+ir .. ic+ir+mr` (<= m) and
            // columns `jc+jr .. jc+jr+nr` (<= n).
            } else if unsafe { K::tile_edge(mr, nr, kc, ap, bp, bs, c.wrapping_add(corner), ldc, load) } {
                // Edge tile done in place.
            } else {
                // Edge tile: run the full tile on a scratch buffer (the
                // packed panels are zero-padded) and copy the valid part.
                let mut tmp = [0.0f32; TILE_MAX];
                if load {
                    for r in 0..mr {
                        // SAFETY: rows `< mr` and columns `< nr` of this tile
                        // are in C's valid extent (as above); `tmp` is a local.
                        unsafe { core::ptr::copy_nonoverlapping(c.wrapping_add(corner + r * ldc), tmp[r * K::NR..].as_mut_ptr(), nr) };
                    }
                }
                // SAFETY: as above for `ap`/`bp`; `tmp` holds
                // `TILE_MAX >= MR*NR` elements at row stride `NR`.
                unsafe { K::tile(kc, ap, bp, bs, tmp.as_mut_ptr(), K::NR, load) };
                for r in 0..mr {
                    // SAFETY: as for the load above.
                    unsafe { core::ptr::copy_nonoverlapping(tmp[r * K::NR..].as_ptr(), c.wrapping_add(corner + r * ldc), nr) };
                }
            }
            ir += K::MR;
        }
        jr += K::NR;
    }
}

/// Packs rows `ic..ic+mc`, terms `pc..pc+kc` of A as `MR`-tall strips:
/// strip `s` holds `a[ic + s*MR + r][pc + p]` at `p * MR + r`, zero past `mc`.
///
/// # Safety
/// The CPU has the features `K` needs; `a` was checked by `super::check`.
#[inline(always)]
unsafe fn pack_a<K: Micro>(a: &MatRef, ic: usize, mc: usize, pc: usize, kc: usize, apack: &mut [f32]) {
    let strips = mc.div_ceil(K::MR);
    for (s, strip) in apack.chunks_exact_mut(kc * K::MR).take(strips).enumerate() {
        let rows = K::MR.min(mc - s * K::MR);
        let row0 = ic + s * K::MR;
        if a.cs == 1
            // SAFETY: `a` fits its slice (checked by `super::check`), so every
            // element (row0 + r, pc + p) with r < rows, p < kc is in bounds;
            // the strip has `kc * MR` elements; features from the caller.
            && unsafe { K::pack_a_rows(a.data, row0 * a.rs + pc, a.rs, rows, kc, strip) }
        {
            // Row-major A packed by the path's own packer.
        } else if a.cs == 1 {
            // Row-major A (weights): walk each row contiguously.
            for r in 0..K::MR {
                if r < rows {
                    let src = &a.data[(row0 + r) * a.rs + pc..][..kc];
                    for (p, &x) in src.iter().enumerate() {
                        strip[p * K::MR + r] = x;
                    }
                } else {
                    for p in 0..kc {
                        strip[p * K::MR + r] = 0.0;
                    }
                }
            }
        } else if a.rs == 1 {
            // Column-major A (a transposed view, as in dX = W^T * dY): a
            // term's rows are contiguous, one copy per term.
            for (p, dst) in strip.chunks_exact_mut(K::MR).enumerate() {
                let src = &a.data[row0 + (pc + p) * a.cs..];
                if rows == K::MR {
                    // A copy of constant length: moves in registers, not a
                    // call to `memcpy` for 12 floats.
                    dst.copy_from_slice(&src[..K::MR]);
                } else {
                    dst[..rows].copy_from_slice(&src[..rows]);
                    dst[rows..].iter_mut().for_each(|d| *d = 0.0);
                }
            }
        } else {
            for (p, dst) in strip.chunks_exact_mut(K::MR).enumerate() {
                for (r, d) in dst.iter_mut().enumerate() {
                    *d = if r < rows { a.at(row0 + r, pc + p) } else { 0.0 };
                }
            }
        }
    }
}

/// Packs terms `pc..pc+kc`, columns `jc..jc+nc` of B as `NR`-wide strips:
/// strip `s` holds `b[pc + p][jc + s*NR + j]` at `p * NR + j`, zero past `nc`.
///
/// # Safety
/// The CPU has the features `K` needs; `b` was checked by `super::check`.
#[inline(always)]
unsafe fn pack_b<K: Micro>(b: &MatRef, pc: usize, kc: usize, jc: usize, nc: usize, bpack: &mut [f32]) {
    let strips = nc.div_ceil(K::NR);
    if b.cs == 1 {
        // Row-major B (im2col columns): read each row of the panel once,
        // front to back (so the hardware prefetcher streams it from memory),
        // and deal its NR-wide pieces out to the strips.
        for p in 0..kc {
            let row = &b.data[(pc + p) * b.rs + jc..][..nc];
            for (s, piece) in row.chunks(K::NR).enumerate() {
                let dst = &mut bpack[s * kc * K::NR + p * K::NR..][..K::NR];
                if piece.len() == K::NR {
                    // A constant-length copy: vector moves, not a `memcpy` call.
                    dst.copy_from_slice(&piece[..K::NR]);
                } else {
                    dst[..piece.len()].copy_from_slice(piece);
                    dst[piece.len()..].iter_mut().for_each(|d| *d = 0.0);
                }
            }
        }
        return;
    }
    for (s, strip) in bpack.chunks_exact_mut(kc * K::NR).take(strips).enumerate() {
        let cols = K::NR.min(nc - s * K::NR);
        let col0 = jc + s * K::NR;
        if b.rs == 1
            // SAFETY: `b` fits its slice (checked by `super::check`), so every
            // element (pc + p, col0 + j) with p < kc, j < cols is in bounds;
            // the strip has `kc * NR` elements; features from the caller.
            && unsafe { K::pack_b_cols(b.data, col0 * b.cs + pc, b.cs, kc, cols, strip) }
        {
            // Column-major B packed by the path's own packer.
        } else if b.rs == 1 {
            // Column-major B (a transposed view, as in dW = dY * X^T): walk
            // each column contiguously.
            for j in 0..K::NR {
                if j < cols {
                    let src = &b.data[(col0 + j) * b.cs + pc..][..kc];
                    for (d, &x) in strip[j..].iter_mut().step_by(K::NR).zip(src) {
                        *d = x;
                    }
                } else {
                    for p in 0..kc {
                        strip[p * K::NR + j] = 0.0;
                    }
                }
            }
        } else {
            for j in 0..K::NR {
                if j < cols {
                    for p in 0..kc {
                        strip[p * K::NR + j] = b.at(pc + p, col0 + j);
                    }
                } else {
                    for p in 0..kc {
                        strip[p * K::NR + j] = 0.0;
                    }
                }
            }
        }
    }
}
