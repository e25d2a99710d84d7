//! Every fast path against the reference loop, bit for bit, and the refusals.
//!
//! Compiled only under #[cfg(test)] (declared `#[cfg(test)] mod tests;` in mod.rs).


use super::*;
use crate::rng::Pcg32;

const PATHS: [GemmPath; 4] = [GemmPath::Scalar, GemmPath::Avx2, GemmPath::Avx512, GemmPath::Neon];

/// Values spanning many binades, so that any change of rounding (unfused
/// multiply-add, another summation order) changes low bits.
fn values(len: usize, seed: u64) -> Vec<f32> {
    let mut rng = Pcg32::new(seed, 3);
    (0..len)
        .map(|_| {
            let e = rng.below(17) as i32 - 8;
            rng.uniform(-1.0, 1.0) * libm::ldexpf(1.0, e)
        })
        .collect()
}

/// How an operand is laid out in memory.
#[derive(Clone, Copy, Debug)]
enum Layout {
    /// Row-major, contiguous rows.
    Plain,
    /// The transpose of a row-major matrix (column-major).
    Transposed,
    /// Row-major with padded rows and every other column (cs = 2).
    Strided,
}

/// Storage and view parameters of a `rows x cols` operand in `layout`.
fn layout(rows: usize, cols: usize, l: Layout) -> (usize, usize, usize) {
    match l {
        Layout::Plain => (rows * cols, cols, 1),
        Layout::Transposed => (rows * cols, 1, rows),
        Layout::Strided => (rows * (2 * cols + 3), 2 * cols + 3, 2),
    }
}

fn view(data: &[f32], rows: usize, cols: usize, l: Layout) -> MatRef<'_> {
    let (_, rs, cs) = layout(rows, cols, l);
    MatRef { data, rows, cols, rs, cs }
}

fn bits(x: &[f32]) -> Vec<u32> {
    x.iter().map(|v| v.to_bits()).collect()
}

/// Runs every available path on one problem and compares to the reference.
fn check_shape(m: usize, k: usize, n: usize, la: Layout, lb: Layout, accumulate: bool, seed: u64) {
    let (alen, _, _) = layout(m, k, la);
    let (blen, _, _) = layout(k, n, lb);
    let a_data = values(alen.max(1), seed);
    let b_data = values(blen.max(1), seed + 1);
    let a = view(&a_data, m, k, la);
    let b = view(&b_data, k, n, lb);
    // Padded C rows: the padding must come back untouched.
    let ldc = n + 5;
    let c0 = values(m * ldc, seed + 2);
    let mut want = c0.clone();
    gemm_reference(a, b, &mut want, ldc, accumulate).unwrap();
    // NaN scratch: a kernel that read packing it had not written would show.
    // The offset varies the scratch's alignment (the driver aligns panels).
    // Exactly the product's `pack_len`: the panels are sized to the shape.
    let need = pack_len(m, n, k);
    assert!(need <= PACK_LEN);
    let mut pack = vec![f32::NAN; need + 3];
    let pack = &mut pack[(seed % 4) as usize..][..need];
    for path in PATHS.into_iter().filter(|p| p.available()) {
        let mut got = c0.clone();
        gemm_on(path, a, b, &mut got, ldc, accumulate, pack).unwrap();
        assert_eq!(
            bits(&got),
            bits(&want),
            "{path:?} differs from the reference: m={m} k={k} n={n} a={la:?} b={lb:?} accumulate={accumulate}"
        );
    }
}

#[test]
fn fast_paths_match_reference_bits_on_edge_and_blocked_shapes() {
    // Tiny, odd, exact-tile, edge-tile, and shapes crossing the KC (256),
    // MC and NC blocks of every path.
    let shapes = [
        (1, 1, 1),
        (1, 7, 1),
        (2, 3, 5),
        (6, 16, 16),
        (12, 9, 32),
        (13, 11, 33),
        (11, 257, 31),
        (25, 300, 70),
        (8, 12, 12),
        (9, 513, 13),
        (37, 45, 1100),
        (200, 20, 47),
        // Thin A (B read in place): full strips, a ragged one, KC and NC crossings.
        (5, 600, 1100),
        (12, 300, 71),
        (3, 40, 64),
    ];
    for (s, &(m, k, n)) in shapes.iter().enumerate() {
        for accumulate in [false, true] {
            check_shape(m, k, n, Layout::Plain, Layout::Plain, accumulate, 10 * s as u64);
        }
    }
}

#[test]
fn fast_paths_match_reference_bits_on_thin_gemms_over_a_large_b() {
    // m <= 4 with more than 256K elements of row-major B: the AVX-512 path
    // streams B row by row, in column blocks of 64K / m with a ragged tail.
    for (s, &(m, k, n)) in [(1, 5, 70001), (2, 9, 33000), (3, 300, 1000), (4, 20, 16390)].iter().enumerate() {
        for accumulate in [false, true] {
            check_shape(m, k, n, Layout::Plain, Layout::Plain, accumulate, 2000 + s as u64);
        }
    }
}

#[test]
fn fast_paths_match_reference_bits_for_every_bottom_edge_height() {
    // m = 1..=25 hits every remainder of every path's MR (6, 8, 12), both
    // with a full NR-wide strip (in-place edge kernels) and a ragged one.
    for m in 1..=25 {
        for accumulate in [false, true] {
            check_shape(m, 5, 40, Layout::Plain, Layout::Plain, accumulate, 1000 + m as u64);
        }
    }
}

#[test]
fn fast_paths_match_reference_bits_on_transposed_and_strided_views() {
    let layouts = [Layout::Plain, Layout::Transposed, Layout::Strided];
    // (26, 33, 50): full, 16..32-wide and 1..16-wide strips of a transposed
    // B, and 16-term blocks with a ragged last one in its transposing packers.
    for (s, &(m, k, n)) in [(13, 29, 35), (30, 260, 19), (5, 3, 70), (26, 33, 50)].iter().enumerate() {
        for la in layouts {
            for lb in layouts {
                for accumulate in [false, true] {
                    check_shape(m, k, n, la, lb, accumulate, 100 + s as u64);
                }
            }
        }
    }
}

#[test]
fn fast_paths_match_reference_bits_on_a_flownet_sized_shape() {
    // A scaled-down conv GEMM with several KC panels and full tiles.
    check_shape(48, 9 * 70, 400, Layout::Plain, Layout::Plain, false, 7);
}

#[test]
fn k_zero_gives_zero_or_leaves_c() {
    let a_data = [0.0f32; 0];
    let b_data = [0.0f32; 0];
    let a = MatRef { data: &a_data, rows: 3, cols: 0, rs: 0, cs: 1 };
    let b = MatRef { data: &b_data, rows: 0, cols: 4, rs: 4, cs: 1 };
    let mut pack = vec![0.0; PACK_LEN];
    for path in PATHS.into_iter().filter(|p| p.available()) {
        let mut c = vec![2.5f32; 12];
        gemm_on(path, a, b, &mut c, 4, true, &mut pack).unwrap();
        assert!(c.iter().all(|&x| x == 2.5), "{path:?} changed c on an empty accumulating sum");
        gemm_on(path, a, b, &mut c, 4, false, &mut pack).unwrap();
        assert!(c.iter().all(|&x| x.to_bits() == 0), "{path:?} did not write +0.0 for an empty sum");
    }
}

#[test]
fn fused_multiply_add_is_what_every_path_computes() {
    // 1 x 2 x 1: the first term leaves -(1 + 2^-11) in the sum, the second
    // adds (1 + 2^-12)^2 = 1 + 2^-11 + 2^-24, which leaves 2^-24 only when
    // the product is not rounded before the add.
    let x = 1.0 + libm::ldexpf(1.0, -12);
    let a_data = [1.0, x];
    let b_data = [-(1.0 + libm::ldexpf(1.0, -11)), x];
    let a = MatRef::row_major(&a_data, 1, 2);
    let b = MatRef::row_major(&b_data, 2, 1);
    let mut pack = vec![0.0; PACK_LEN];
    for path in PATHS.into_iter().filter(|p| p.available()) {
        let mut c = [0.0f32];
        gemm_on(path, a, b, &mut c, 1, false, &mut pack).unwrap();
        assert_eq!(c[0], libm::ldexpf(1.0, -24), "{path:?}");
    }
}

#[test]
fn bad_shapes_and_short_buffers_are_errors_and_write_nothing() {
    let data = values(64, 1);
    let mut pack = vec![0.0; PACK_LEN];
    let a = MatRef::row_major(&data[..12], 3, 4);
    let b = MatRef::row_major(&data[..20], 4, 5);
    let mut c = vec![9.0f32; 15];
    let cases: [(MatRef, MatRef, usize, usize, GemmError); 6] = [
        // inner dimensions disagree
        (a, MatRef::row_major(&data[..15], 3, 5), 5, 15, GemmError::ShapeMismatch),
        // ldc < n
        (a, b, 4, 15, GemmError::ShapeMismatch),
        // A's view runs past its slice
        (MatRef { data: &data[..11], ..a }, b, 5, 15, GemmError::OutOfBounds),
        // B's strides run past its slice
        (a, MatRef { cs: 2, ..b }, 5, 15, GemmError::OutOfBounds),
        // a stride whose offset overflows usize
        (MatRef { rs: usize::MAX / 2, ..a }, b, 5, 15, GemmError::OutOfBounds),
        // C too short for 3 rows of ldc 5
        (a, b, 5, 14, GemmError::OutOfBounds),
    ];
    for (i, (a, b, ldc, clen, err)) in cases.into_iter().enumerate() {
        for path in PATHS.into_iter().filter(|p| p.available()) {
            assert_eq!(gemm_on(path, a, b, &mut c[..clen], ldc, false, &mut pack), Err(err), "case {i} {path:?}");
            assert!(c.iter().all(|&x| x == 9.0), "case {i} {path:?} wrote into c");
        }
        assert_eq!(gemm_reference(a, b, &mut c[..clen], ldc, false), Err(err), "case {i} reference");
    }
    // (Targets without a SIMD path need no scratch: PACK_LEN = 0.)
    if let Some(short) = pack_len(a.rows, b.cols, a.cols).checked_sub(1) {
        assert_eq!(gemm(a, b, &mut c, 5, false, &mut pack[..short]), Err(GemmError::PackTooSmall));
        assert!(c.iter().all(|&x| x == 9.0));
    }
}

#[test]
fn unavailable_paths_are_refused_and_the_best_path_is_available() {
    let data = [1.0f32; 4];
    let a = MatRef::row_major(&data, 2, 2);
    let mut pack = vec![0.0; PACK_LEN];
    let mut c = [0.0f32; 4];
    for path in PATHS {
        let r = gemm_on(path, a, a, &mut c, 2, false, &mut pack);
        if path.available() {
            assert_eq!(r, Ok(()));
            assert_eq!(c, [2.0; 4]);
        } else {
            assert_eq!(r, Err(GemmError::PathUnavailable), "{path:?}");
        }
    }
    assert!(best_path().available());
    #[cfg(target_arch = "aarch64")]
    assert_eq!(best_path(), GemmPath::Neon);
}
