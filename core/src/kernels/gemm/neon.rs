//! aarch64 path: a NEON microkernel (NEON is part of the aarch64 baseline,
//! so there is nothing to detect).
//!
//! Why `unsafe` is allowed here: SIMD loads and stores through raw pointers
//! into the packed panels and the C tile. `vfmaq_f32` rounds once, exactly
//! like `libm::fmaf`, so every lane reproduces the reference bits.

use core::arch::aarch64::*;

use super::blocked::{self, Micro};
use super::MatRef;

/// Rows and 4-lane vectors of the register tile: 8 x 3 = 24 accumulators +
/// 3 B vectors + 1 broadcast of the 32 V registers.
const MR: usize = 8;
const NV: usize = 3;

struct NeonTile;
impl Micro for NeonTile {
    const MR: usize = MR;
    const NR: usize = 4 * NV;
    const MC: usize = 24 * MR;
    const KC: usize = 256;
    const NC: usize = 85 * 4 * NV;
    #[inline(always)]
    unsafe fn tile(kc: usize, a: *const f32, b: *const f32, bs: usize, c: *mut f32, ldc: usize, load: bool) {
        // SAFETY: the trait's contract (pointers) is forwarded.
        unsafe { tile_neon::<MR>(kc, a, b, bs, c, ldc, load) }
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
                    $($r => unsafe { tile_neon::<$r>(kc, a, b, bs, c, ldc, load) },)*
                    _ => return false,
                }
            };
        }
        rows!(1 2 3 4 5 6 7);
        true
    }
}

/// The NEON path.
///
/// # Safety
/// C as in `super::gemm_raw`'s contract; `a`, `b` checked, m, n, k > 0.
pub(super) unsafe fn gemm_neon(a: MatRef, b: MatRef, c: *mut f32, ldc: usize, accumulate: bool, pack: &mut [f32]) {
    // SAFETY: `NeonTile` needs only NEON, which every aarch64 CPU has; C
    // as the caller guarantees.
    unsafe { blocked::run::<NeonTile>(a, b, c, ldc, accumulate, pack) }
}

/// The register tile: `ROWS <= MR` rows x `NV` vectors of 4 outputs, from an
/// A panel packed with `MR` values per term.
///
/// # Safety
/// As [`Micro::tile`] with `NR = 4 * NV` and C valid for `ROWS` rows.
#[inline]
#[allow(unused_unsafe)]
unsafe fn tile_neon<const ROWS: usize>(kc: usize, a: *const f32, b: *const f32, bs: usize, c: *mut f32, ldc: usize, load: bool) {
    // SAFETY (whole body): every offset stays inside the regions the caller
    // guarantees: C rows `r < ROWS`, lanes `4*v + 0..4 < NR`; A `p*MR + r` and
    // B `p*NR + 4*v + 0..4` for `p < kc`.
    unsafe {
        let mut acc = [[vdupq_n_f32(0.0); NV]; ROWS];
        if load {
            for (r, row) in acc.iter_mut().enumerate() {
                for (v, x) in row.iter_mut().enumerate() {
                    *x = vld1q_f32(c.add(r * ldc + 4 * v));
                }
            }
        }
        let (mut ap, mut bp) = (a, b);
        for _ in 0..kc {
            let mut bv = [vdupq_n_f32(0.0); NV];
            for (v, x) in bv.iter_mut().enumerate() {
                *x = vld1q_f32(bp.add(4 * v));
            }
            for (r, row) in acc.iter_mut().enumerate() {
                let av = vdupq_n_f32(*ap.add(r));
                for (x, &bb) in row.iter_mut().zip(bv.iter()) {
                    // acc + b * a, rounded once: libm::fmaf(a, b, acc).
                    *x = vfmaq_f32(*x, bb, av);
                }
            }
            // Stepping past the last term may point beyond the operand (B
            // read in place): `wrapping_add` makes that pointer harmless,
            // and it is never dereferenced.
            ap = ap.wrapping_add(MR);
            bp = bp.wrapping_add(bs);
        }
        for (r, row) in acc.iter().enumerate() {
            for (v, x) in row.iter().enumerate() {
                vst1q_f32(c.add(r * ldc + 4 * v), *x);
            }
        }
    }
}
