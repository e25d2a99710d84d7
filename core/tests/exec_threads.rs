//! The kernels that split their work over an `Executor` give the bits of
//! the sequential call for any number of workers, with a real
//! multi-threaded executor that splits even the smallest work and runs the
//! tasks in an order that varies between runs. (The self-golden with
//! threads is in `self_golden.rs`; whole networks with the shell's pool in
//! `tests/tests/nets_threads.rs`.)

#[path = "common/threads.rs"]
mod threads;

use ovo_core::exec::{fill_par, Executor, SEQUENTIAL};
use ovo_core::kernels::conv::{conv2d_backward, conv2d_forward, conv2d_scratch_len, Conv2dParams, WeightPart};
use ovo_core::kernels::gemm::{gemm, gemm_par, gemm_par_building_b, gemm_par_by, Blocks, CStart, Filled, MatRef, PACK_LEN};
use ovo_core::kernels::im2col::{ConvGeom, Padding};
use ovo_core::rng::Pcg32;
use threads::Threads;

fn values(len: usize, seed: u64) -> Vec<f32> {
    let mut rng = Pcg32::new(seed, 11);
    (0..len).map(|_| rng.uniform(-1.0, 1.0) * libm::ldexpf(1.0, rng.below(13) as i32 - 6)).collect()
}

fn bits(v: &[f32]) -> Vec<u32> {
    v.iter().map(|x| x.to_bits()).collect()
}

#[test]
fn gemm_par_gives_the_sequential_bits_for_every_shape_layout_and_worker_count() {
    let mut pack = vec![0.0; PACK_LEN];
    let mut split = false;
    // Column blocks (C wider than tall: (2, 300, 1000), (16, 50, 700),
    // (48, 100, 130), (97, 31, 257), the last block ragged), row blocks
    // ((130, 300, 70), (25, 64, 9)) and too small to split at all; (40,
    // 600, 2100) has several cache panels of B both ways.
    let shapes = [(1, 5, 7), (12, 3, 40), (13, 17, 33), (25, 64, 9), (48, 100, 130), (97, 31, 257), (130, 300, 70), (2, 300, 1000), (16, 50, 700), (40, 600, 2100)];
    for (si, &(m, k, n)) in shapes.iter().enumerate() {
        for (transposed_a, transposed_b) in [(false, false), (true, false), (false, true)] {
            for accumulate in [false, true] {
                let a = values(m * k, si as u64);
                let b = values(k * n, 100 + si as u64);
                let ldc = n + 3;
                let c0 = values(m * ldc, 200 + si as u64);
                let av = if transposed_a { MatRef::row_major(&a, k, m).t() } else { MatRef::row_major(&a, m, k) };
                let bv = if transposed_b { MatRef::row_major(&b, n, k).t() } else { MatRef::row_major(&b, k, n) };
                let mut want = c0.clone();
                gemm(av, bv, &mut want, ldc, accumulate, &mut pack).unwrap();
                for workers in [1, 2, 3, 5] {
                    let exec = Threads::new(workers);
                    let mut got = c0.clone();
                    gemm_par(&exec, av, bv, &mut got, ldc, accumulate, &mut pack).unwrap();
                    split |= exec.splits() > 0;
                    assert_eq!(bits(&got), bits(&want), "m {m} k {k} n {n} transposed {transposed_a}/{transposed_b} accumulate {accumulate} workers {workers}");
                }
            }
        }
    }
    assert!(split, "no GEMM was split: the test checks nothing");
}

#[test]
fn gemm_par_refuses_bad_shapes_before_splitting() {
    let exec = Threads::new(3);
    let mut pack = vec![0.0; PACK_LEN];
    let (a, b) = (vec![1.0; 40 * 8], vec![1.0; 8 * 30]);
    let mut c = vec![0.0; 40 * 30 - 1];
    assert!(gemm_par(&exec, MatRef::row_major(&a, 40, 8), MatRef::row_major(&b, 8, 30), &mut c, 30, false, &mut pack).is_err());
    assert!(c.iter().all(|&x| x == 0.0), "nothing is written on a refusal");
}

/// Row blocks only, where `gemm_par` would take columns: same bits.
#[test]
fn gemm_par_by_rows_gives_the_sequential_bits() {
    let mut pack = vec![0.0; PACK_LEN];
    for (si, &(m, k, n)) in [(16usize, 50usize, 700usize), (97, 31, 257), (130, 300, 70)].iter().enumerate() {
        let (a, b) = (values(m * k, 3000 + si as u64), values(k * n, 3100 + si as u64));
        let c0 = values(m * n, 3200 + si as u64);
        let mut want = c0.clone();
        gemm(MatRef::row_major(&a, m, k), MatRef::row_major(&b, k, n), &mut want, n, true, &mut pack).unwrap();
        for workers in [1, 2, 3, 5] {
            let exec = Threads::new(workers);
            let mut got = c0.clone();
            gemm_par_by(&exec, Blocks::Rows, MatRef::row_major(&a, m, k), MatRef::row_major(&b, k, n), &mut got, n, true, &mut pack).unwrap();
            assert_eq!(bits(&got), bits(&want), "m {m} k {k} n {n} workers {workers}");
        }
    }
}

/// B written by the tasks themselves, unit by unit: the bits of `gemm` by
/// the whole B for every split (units that do and do not divide among the
/// workers, a C wider than its columns), `Ok(false)` and nothing written
/// where it does not split, and a failing fill refused.
#[test]
fn gemm_par_building_b_gives_the_sequential_bits() {
    let mut pack = vec![0.0; PACK_LEN];
    // (m, k, units, unit, ldc extra)
    for (si, &(m, k, units, unit, extra)) in [(16usize, 27usize, 7usize, 52usize, 0usize), (30, 72, 5, 21, 3), (8, 9, 2, 200, 1), (64, 40, 3, 20, 0)].iter().enumerate() {
        let n = units * unit;
        let ldc = n + extra;
        let a = values(m * k, 3300 + si as u64);
        let whole = values(k * n, 3400 + si as u64);
        for filled in [Filled::Rows, Filled::Columns] {
            // B's columns of units u0..u1, as `fill` must write them.
            let fill = |u0: usize, u1: usize, part: &mut [f32]| {
                let w = (u1 - u0) * unit;
                if part.len() != k * w {
                    return false;
                }
                match filled {
                    Filled::Rows => {
                        for (p, row) in part.chunks_exact_mut(w).enumerate() {
                            row.copy_from_slice(&whole[p * n + u0 * unit..][..w]);
                        }
                    }
                    Filled::Columns => {
                        for (j, col) in part.chunks_exact_mut(k).enumerate() {
                            for (p, v) in col.iter_mut().enumerate() {
                                *v = whole[p * n + u0 * unit + j];
                            }
                        }
                    }
                }
                true
            };
            let c0 = values(m * ldc, 3500 + si as u64);
            let bias = values(m, 3600 + si as u64);
            let mut split = false;
            for (sk, start) in [CStart::Keep, CStart::Zero, CStart::PerRow(&bias)].into_iter().enumerate() {
                // What each start means, the sequential way: C set first, then
                // an accumulating `gemm` by the whole B.
                let mut want = c0.clone();
                for (i, row) in want.chunks_mut(ldc).enumerate() {
                    match start {
                        CStart::Keep => {}
                        CStart::Zero => row[..n].fill(0.0),
                        CStart::PerRow(r) => row[..n].fill(r[i]),
                    }
                }
                gemm(MatRef::row_major(&a, m, k), MatRef::row_major(&whole, k, n), &mut want, ldc, true, &mut pack).unwrap();
                for workers in [1, 2, 3, 5] {
                    let exec = Threads::new(workers);
                    let mut got = c0.clone();
                    let mut b_buf = vec![0.0; k * n];
                    let did = gemm_par_building_b(&exec, MatRef::row_major(&a, m, k), units, unit, &mut b_buf, filled, &fill, start, &mut got, ldc).unwrap();
                    if did {
                        split = true;
                        assert_eq!(bits(&got), bits(&want), "case {si} {filled:?} start {sk} workers {workers}");
                    } else {
                        assert_eq!(bits(&got), bits(&c0), "case {si} workers {workers}: nothing written when it does not split");
                    }
                    assert_eq!(did, workers > 1 && n > m, "case {si} workers {workers}: splits exactly when it should");
                }
            }
            assert!(split || n <= m, "case {si} never split");
            let exec = Threads::new(2);
            let mut b_buf = vec![0.0; k * n];
            let refuse = |_: usize, _: usize, _: &mut [f32]| false;
            if n > m {
                assert!(gemm_par_building_b(&exec, MatRef::row_major(&a, m, k), units, unit, &mut b_buf, filled, &refuse, CStart::Keep, &mut c0.clone(), ldc).is_err(), "a failing fill is refused");
                assert!(gemm_par_building_b(&exec, MatRef::row_major(&a, m, k), units, unit, &mut b_buf[1..], filled, &fill, CStart::Keep, &mut c0.clone(), ldc).is_err(), "a short B buffer is refused");
                assert!(gemm_par_building_b(&exec, MatRef::row_major(&a, m, k), units, unit, &mut b_buf, filled, &fill, CStart::Keep, &mut c0.clone()[..(m - 1) * ldc + n - 1], ldc).is_err(), "a short C is refused");
                assert!(gemm_par_building_b(&exec, MatRef::row_major(&a, m, k), units, unit, &mut b_buf, filled, &fill, CStart::PerRow(&bias[1..]), &mut c0.clone(), ldc).is_err(), "a short start row is refused");
            }
        }
    }
}

#[test]
fn fill_par_sets_every_element_whatever_the_split() {
    for len in [0usize, 1, 15, 16, 17, 100, 1000, 4097] {
        for workers in [1, 2, 3, 5] {
            let exec = Threads::new(workers);
            let mut v = values(len, 3700 + len as u64);
            fill_par(&exec, &mut v, -0.0);
            assert!(v.iter().all(|x| x.to_bits() == (-0.0f32).to_bits()), "len {len} workers {workers}");
            if workers > 1 && len > 16 {
                assert!(exec.splits() > 0, "len {len} workers {workers}: not split");
            }
        }
    }
}

#[test]
fn conv_par_forward_and_backward_give_the_sequential_bits() {
    // (cin, h, w, k, stride, pad, padding, cout): 3x3, strided, 7x7, 1x1, reflect.
    let cases = [
        (3, 20, 24, 3, 1, 1, Padding::Zeros, 16),
        (8, 17, 21, 3, 2, 1, Padding::Zeros, 30),
        (3, 32, 40, 7, 2, 3, Padding::Zeros, 24),
        (40, 9, 11, 1, 1, 0, Padding::Zeros, 26),
        (5, 12, 13, 3, 1, 1, Padding::Reflect, 2),
    ];
    for (ci, &(cin, h, w, k, stride, pad, padding, cout)) in cases.iter().enumerate() {
        let p = Conv2dParams { n: 2, cout, geom: ConvGeom { cin, h, w, kh: k, kw: k, stride, pad, padding } };
        p.check().unwrap();
        let s = ci as u64 * 10;
        let (x, wt, b) = (values(p.x_len(), s), values(p.w_len(), s + 1), values(cout, s + 2));
        let dy = values(p.y_len(), s + 3);
        let run = |exec: &dyn Executor| {
            let mut scratch = vec![0.0; conv2d_scratch_len(&p)];
            let mut pack = vec![0.0; PACK_LEN];
            let mut y = vec![f32::NAN; p.y_len()];
            conv2d_forward(exec, &p, &x, &wt, Some(&b), &mut y, &mut scratch, &mut pack).unwrap();
            let (mut dx, mut dw, mut db) = (values(p.x_len(), s + 4), values(p.w_len(), s + 5), values(cout, s + 6));
            conv2d_backward(exec, &p, &x, &wt, WeightPart::whole(p.geom.cin), &dy, Some(&mut dx), Some(&mut dw), Some(&mut db), &mut scratch, &mut pack).unwrap();
            [bits(&y), bits(&dx), bits(&dw), bits(&db)]
        };
        let want = run(&SEQUENTIAL);
        for workers in [2, 3, 4] {
            let exec = Threads::new(workers);
            assert_eq!(run(&exec), want, "case {ci} workers {workers}");
            assert!(exec.splits() > 0, "case {ci}: no GEMM of the convolution was split");
        }
        // The same input read through a part of a wider weight (channels
        // 2.. of cin + 3): the weight gradient's columns have the whole
        // weight's row stride.
        let part = WeightPart { first: 2, total: cin + 3 };
        let kk = k * k;
        let wide = values(cout * part.total * kk, s + 7);
        let run_part = |exec: &dyn Executor| {
            let mut scratch = vec![0.0; conv2d_scratch_len(&p)];
            let mut pack = vec![0.0; PACK_LEN];
            let (mut dx, mut dw) = (values(p.x_len(), s + 8), values(wide.len(), s + 9));
            conv2d_backward(exec, &p, &x, &wide, part, &dy, Some(&mut dx), Some(&mut dw), None, &mut scratch, &mut pack).unwrap();
            [bits(&dx), bits(&dw)]
        };
        let want = run_part(&SEQUENTIAL);
        for workers in [2, 3] {
            assert_eq!(run_part(&Threads::new(workers)), want, "case {ci} weight part, workers {workers}");
        }
    }
}

/// RAFT's lookup (4 levels, radius 3) and smaller ones, with centres inside,
/// near the border, outside, NaN and infinite: the split forward and both
/// split backward passes give the sequential kernels' bits.
#[test]
fn corr_lookup_par_forward_and_backward_give_the_sequential_bits() {
    use ovo_core::kernels::corr::{corr_lookup_backward, corr_lookup_backward_par, corr_lookup_forward, corr_lookup_forward_par, CorrLookup, CorrPyramid};
    let mut split = false;
    for (si, &(planes, h, w, levels, radius)) in [(37, 9, 13, 4, 3), (50, 16, 16, 2, 1), (7, 5, 6, 3, 2), (20, 8, 8, 1, 3)].iter().enumerate() {
        let lk = CorrLookup { pyramid: CorrPyramid { planes, h, w, levels }, radius };
        let (cl, ol) = lk.lengths().unwrap();
        let pyr = values(lk.pyramid.len(), 300 + si as u64);
        let mut rng = Pcg32::new(400 + si as u64, 3);
        let mut coords: Vec<f32> = (0..cl).map(|i| if i < planes { rng.uniform(-3.0, w as f32 + 3.0) } else { rng.uniform(-3.0, h as f32 + 3.0) }).collect();
        coords[1] = f32::NAN;
        coords[planes + 2] = f32::INFINITY;
        let dout = values(ol, 500 + si as u64);
        let mut want = vec![0.0; ol];
        corr_lookup_forward(&lk, &pyr, &coords, &mut want).unwrap();
        let (dp0, dc0) = (values(pyr.len(), 600 + si as u64), values(cl, 700 + si as u64));
        let (mut want_dp, mut want_dc) = (dp0.clone(), dc0.clone());
        corr_lookup_backward(&lk, &pyr, &coords, &dout, Some(&mut want_dp), None).unwrap();
        corr_lookup_backward(&lk, &pyr, &coords, &dout, None, Some(&mut want_dc)).unwrap();
        for workers in [1, 2, 3, 5] {
            let exec = Threads::new(workers);
            let mut got = vec![0.0; ol];
            corr_lookup_forward_par(&exec, &lk, &pyr, &coords, &mut got).unwrap();
            assert_eq!(bits(&got), bits(&want), "forward, case {si}, workers {workers}");
            let (mut dp, mut dc) = (dp0.clone(), dc0.clone());
            corr_lookup_backward_par(&exec, &lk, &pyr, &coords, &dout, Some(&mut dp), None).unwrap();
            corr_lookup_backward_par(&exec, &lk, &pyr, &coords, &dout, None, Some(&mut dc)).unwrap();
            assert_eq!(bits(&dp), bits(&want_dp), "pyramid gradient, case {si}, workers {workers}");
            assert_eq!(bits(&dc), bits(&want_dc), "coordinate gradient, case {si}, workers {workers}");
            split |= exec.splits() > 0;
        }
        let exec = Threads::new(2);
        assert!(corr_lookup_forward_par(&exec, &lk, &pyr, &coords[1..], &mut vec![0.0; ol]).is_err(), "a short coordinate buffer is refused");
    }
    assert!(split, "no lookup was split: the test checks nothing");
}

/// The correlation pyramid (RAFT's 4 levels and smaller ones, square and
/// not): the split forward, and the split backward that folds the levels
/// once for both features, give the bits of the sequential block run once
/// per feature on its own copy of the pyramid gradient, as the tape ran it
/// before; one tensor as both features takes f1's share, then f2's.
#[test]
fn corr_block_par_forward_and_backward_give_the_sequential_bits() {
    use ovo_core::kernels::corr::{copy_par, corr_block_backward, corr_block_backward_par, corr_block_forward, corr_block_forward_par, corr_volume_scratch_len, CorrGrads, CorrShape};
    let mut pack = vec![0.0; PACK_LEN];
    let mut split = false;
    for (si, &(d, h1, w1, h2, w2, levels)) in [(32, 16, 20, 16, 20, 4), (7, 5, 9, 6, 8, 3), (16, 3, 3, 4, 4, 1), (24, 16, 52, 16, 52, 4)].iter().enumerate() {
        let s = CorrShape { d, h1, w1, h2, w2 };
        let len = s.pyramid(levels).len();
        let (f1, f2) = (values(d * h1 * w1, 800 + si as u64), values(d * h2 * w2, 900 + si as u64));
        let mut want = vec![0.0; len];
        corr_block_forward(&s, levels, &f1, &f2, &mut want, &mut pack).unwrap();
        let g = values(len, 1000 + si as u64);
        let (d10, d20) = (values(f1.len(), 1100 + si as u64), values(f2.len(), 1200 + si as u64));
        let mut scratch = vec![0.0; corr_volume_scratch_len(&s)];
        let (mut want1, mut want2) = (d10.clone(), d20.clone());
        let mut fold = g.clone();
        corr_block_backward(&s, levels, &f1, &f2, &mut fold, Some(&mut want1), None, &mut scratch, &mut pack).unwrap();
        let mut fold = g.clone();
        corr_block_backward(&s, levels, &f1, &f2, &mut fold, None, Some(&mut want2), &mut scratch, &mut pack).unwrap();
        // One tensor as both features (square shapes only).
        let same = (h1, w1) == (h2, w2);
        let mut want_same = d10.clone();
        if same {
            let mut fold = g.clone();
            corr_block_backward(&s, levels, &f1, &f1, &mut fold, Some(&mut want_same), None, &mut scratch, &mut pack).unwrap();
            let mut fold = g.clone();
            corr_block_backward(&s, levels, &f1, &f1, &mut fold, None, Some(&mut want_same), &mut scratch, &mut pack).unwrap();
        }
        for workers in [1, 2, 3, 5] {
            let exec = Threads::new(workers);
            let mut got = vec![0.0; len];
            corr_block_forward_par(&exec, &s, levels, &f1, &f2, &mut got, &mut pack).unwrap();
            assert_eq!(bits(&got), bits(&want), "forward, case {si}, workers {workers}");
            let mut fold = vec![0.0; len];
            copy_par(&exec, &g, &mut fold).unwrap();
            assert_eq!(bits(&fold), bits(&g), "copy, case {si}, workers {workers}");
            let (mut got1, mut got2) = (d10.clone(), d20.clone());
            corr_block_backward_par(&exec, &s, levels, &f1, &f2, &mut fold, CorrGrads::Each(Some(&mut got1), Some(&mut got2)), &mut scratch, &mut pack).unwrap();
            assert_eq!(bits(&got1), bits(&want1), "df1, case {si}, workers {workers}");
            assert_eq!(bits(&got2), bits(&want2), "df2, case {si}, workers {workers}");
            if same {
                let mut fold = g.clone();
                let mut got = d10.clone();
                corr_block_backward_par(&exec, &s, levels, &f1, &f1, &mut fold, CorrGrads::Same(&mut got), &mut scratch, &mut pack).unwrap();
                assert_eq!(bits(&got), bits(&want_same), "one tensor as both, case {si}, workers {workers}");
            }
            split |= exec.splits() > 0;
        }
        let exec = Threads::new(2);
        assert!(copy_par(&exec, &g, &mut vec![0.0; len - 1]).is_err(), "a short copy is refused");
    }
    assert!(split, "no correlation kernel was split: the test checks nothing");
}

/// Column blocks of a matrix (ragged last block, one-column rows, blocks
/// wider than the matrix): every element is written by exactly one task,
/// with its own row and column.
#[test]
fn column_blocks_cover_every_element_once() {
    use ovo_core::exec::for_each_column_block;
    for (rows, row_len, width) in [(3, 10, 4), (1, 7, 7), (5, 1, 3), (4, 9, 20), (2, 16, 1)] {
        for workers in [1, 2, 3, 5] {
            let exec = Threads::new(workers);
            let mut m = vec![0.0f32; rows * row_len];
            for_each_column_block(&exec, &mut m, row_len, width, &|i, mut block| {
                let first = block.first();
                assert_eq!(first, i * width);
                for r in 0..rows {
                    for (j, v) in block.row(r).iter_mut().enumerate() {
                        *v += (r * row_len + first + j) as f32 + 1.0;
                    }
                }
                assert!(block.row(rows).is_empty(), "a row past the end is empty");
            });
            let want: Vec<f32> = (0..rows * row_len).map(|k| k as f32 + 1.0).collect();
            assert_eq!(m, want, "rows {rows} row_len {row_len} width {width} workers {workers}");
        }
    }
}

/// Bilinear sampling at coordinates inside, on the border, outside, NaN
/// and infinite, two images of three channels, both paddings: the split
/// forward and coordinate gradient give the sequential bits (and the
/// image gradient, which stays sequential, is unchanged beside them).
#[test]
fn grid_sample_par_gives_the_sequential_bits() {
    use ovo_core::kernels::sample::{grid_sample_backward, grid_sample_backward_par, grid_sample_forward, grid_sample_forward_par, GridSampleParams, SamplePadding};
    let mut split = false;
    for padding in [SamplePadding::Border, SamplePadding::Zeros] {
        for (si, &(n, c, h, w, ho, wo)) in [(2, 3, 9, 13, 7, 11), (1, 1, 5, 4, 8, 8), (1, 3, 16, 52, 16, 52)].iter().enumerate() {
            let p = GridSampleParams { n, c, h, w, ho, wo, padding };
            let (xl, cl, yl) = p.lengths().unwrap();
            let x = values(xl, 1300 + si as u64);
            let mut rng = Pcg32::new(1400 + si as u64, 5);
            let q = ho * wo;
            let mut coords: Vec<f32> = (0..cl).map(|i| if (i / q) % 2 == 0 { rng.uniform(-2.0, w as f32 + 1.0) } else { rng.uniform(-2.0, h as f32 + 1.0) }).collect();
            coords[3] = f32::NAN;
            coords[q + 5] = f32::INFINITY;
            coords[6] = (w - 1) as f32;
            let dy = values(yl, 1500 + si as u64);
            let mut want = vec![0.0; yl];
            grid_sample_forward(&p, &x, &coords, &mut want).unwrap();
            let (dx0, dc0) = (values(xl, 1600 + si as u64), values(cl, 1700 + si as u64));
            let (mut want_dx, mut want_dc) = (dx0.clone(), dc0.clone());
            grid_sample_backward(&p, &x, &coords, &dy, Some(&mut want_dx), Some(&mut want_dc)).unwrap();
            for workers in [1, 2, 3, 5] {
                let exec = Threads::new(workers);
                let mut got = vec![0.0; yl];
                grid_sample_forward_par(&exec, &p, &x, &coords, &mut got).unwrap();
                assert_eq!(bits(&got), bits(&want), "forward, case {si}, {padding:?}, workers {workers}");
                let (mut dx, mut dc) = (dx0.clone(), dc0.clone());
                grid_sample_backward_par(&exec, &p, &x, &coords, &dy, Some(&mut dx), Some(&mut dc)).unwrap();
                assert_eq!(bits(&dx), bits(&want_dx), "image gradient, case {si}, {padding:?}, workers {workers}");
                assert_eq!(bits(&dc), bits(&want_dc), "coordinate gradient, case {si}, {padding:?}, workers {workers}");
                split |= exec.splits() > 0;
            }
            let exec = Threads::new(2);
            assert!(grid_sample_forward_par(&exec, &p, &x, &coords[1..], &mut vec![0.0; yl]).is_err(), "short coordinates are refused");
            assert!(grid_sample_backward_par(&exec, &p, &x, &coords, &dy[1..], None, Some(&mut vec![0.0; cl])).is_err(), "a short gradient is refused");
        }
    }
    assert!(split, "no sampling was split: the test checks nothing");
}

/// Forward differences along both axes, over plane counts that do and do
/// not divide among the workers: the split forward, and the backward
/// written as a gather, give the bits of the definition's output-by-output
/// scatter (written here as the reference) into a gradient that already
/// holds values.
#[test]
fn diff_par_gives_the_bits_of_the_definition() {
    use ovo_core::kernels::diff::{diff_backward_par, diff_forward, diff_forward_par, diff_shape, DiffAxis};
    use ovo_core::kernels::pool::Planes;
    let mut split = false;
    for axis in [DiffAxis::X, DiffAxis::Y] {
        for (si, &(count, h, w)) in [(3, 128, 416), (1, 2, 2), (5, 7, 3), (2, 1, 9), (2, 9, 1)].iter().enumerate() {
            let p = Planes { count, h, w };
            let Ok(o) = diff_shape(p, axis) else { continue };
            let (ip, op) = (h * w, o.h * o.w);
            let x = values(count * ip, 1800 + si as u64);
            let g = values(count * op, 1900 + si as u64);
            let dx0 = values(count * ip, 2000 + si as u64);
            let mut want = vec![0.0; count * op];
            diff_forward(p, axis, &x, &mut want).unwrap();
            let mut want_dx = dx0.clone();
            for plane in 0..count {
                for k in 0..op {
                    let (i, j) = (k / o.w, k % o.w);
                    let (later, earlier) = match axis {
                        DiffAxis::X => (i * w + j + 1, i * w + j),
                        DiffAxis::Y => ((i + 1) * w + j, i * w + j),
                    };
                    want_dx[plane * ip + later] += g[plane * op + k];
                    want_dx[plane * ip + earlier] -= g[plane * op + k];
                }
            }
            for workers in [1, 2, 3, 5] {
                let exec = Threads::new(workers);
                let mut got = vec![0.0; count * op];
                diff_forward_par(&exec, p, axis, &x, &mut got).unwrap();
                assert_eq!(bits(&got), bits(&want), "forward, {axis:?}, case {si}, workers {workers}");
                let mut dx = dx0.clone();
                diff_backward_par(&exec, p, axis, &g, &mut dx).unwrap();
                assert_eq!(bits(&dx), bits(&want_dx), "backward, {axis:?}, case {si}, workers {workers}");
                split |= exec.splits() > 0;
            }
        }
    }
    assert!(split, "no difference was split: the test checks nothing");
}

/// Instance norm over plane counts that do and do not divide among the
/// workers (and a single plane, which cannot split): same bits.
#[test]
fn instance_norm_par_forward_and_backward_give_the_sequential_bits() {
    use ovo_core::kernels::norm::{instance_norm_backward, instance_norm_backward_par, instance_norm_forward, instance_norm_forward_par};
    use ovo_core::kernels::pool::Planes;
    let mut split = false;
    for (si, &(count, h, w)) in [(1, 9, 11), (7, 13, 17), (32, 8, 52), (5, 1, 3)].iter().enumerate() {
        let shape = Planes { count, h, w };
        let n = count * h * w;
        let x = values(n, 800 + si as u64);
        let dy = values(n, 900 + si as u64);
        let (mut want_y, mut want_st) = (vec![0.0; n], vec![0.0; 2 * count]);
        instance_norm_forward(shape, 1e-5, &x, &mut want_y, &mut want_st).unwrap();
        let dx0 = values(n, 1000 + si as u64);
        let mut want_dx = dx0.clone();
        instance_norm_backward(shape, &want_y, &want_st, &dy, &mut want_dx).unwrap();
        for workers in [1, 2, 3, 5] {
            let exec = Threads::new(workers);
            let (mut y, mut st) = (vec![0.0; n], vec![0.0; 2 * count]);
            instance_norm_forward_par(&exec, shape, 1e-5, &x, &mut y, &mut st).unwrap();
            assert_eq!((bits(&y), bits(&st)), (bits(&want_y), bits(&want_st)), "forward, case {si}, workers {workers}");
            let mut dx = dx0.clone();
            instance_norm_backward_par(&exec, shape, &want_y, &want_st, &dy, &mut dx).unwrap();
            assert_eq!(bits(&dx), bits(&want_dx), "backward, case {si}, workers {workers}");
            split |= exec.splits() > 0;
        }
        let exec = Threads::new(2);
        assert!(instance_norm_forward_par(&exec, shape, 0.0, &x, &mut vec![0.0; n], &mut vec![0.0; 2 * count]).is_err(), "eps 0 is refused");
    }
    assert!(split, "no instance norm was split: the test checks nothing");
}

/// Elementwise binary ops, with and without a per-channel `b`, forward and
/// both gradients: same bits split or not.
#[test]
fn binary_par_forward_and_gradients_give_the_sequential_bits() {
    use ovo_core::kernels::elementwise::{binary, binary_grad_a, binary_grad_a_par, binary_grad_b, binary_grad_b_par, binary_par, BinaryKind, Broadcast};
    let mut split = false;
    for (si, &(len, bc)) in [(1001, Broadcast::None), (3 * 5 * 37, Broadcast::Channel { channels: 5, inner: 37 }), (2 * 7 * 9, Broadcast::Channel { channels: 7, inner: 9 }), (3, Broadcast::None)].iter().enumerate() {
        let blen = match bc {
            Broadcast::None => len,
            Broadcast::Channel { channels, .. } => channels,
        };
        let a = values(len, 1100 + si as u64);
        let b: Vec<f32> = values(blen, 1200 + si as u64).iter().map(|v| v + 2.5).collect();
        let g = values(len, 1300 + si as u64);
        for kind in [BinaryKind::Add, BinaryKind::Sub, BinaryKind::Mul, BinaryKind::Div] {
            let mut want = vec![0.0; len];
            binary(kind, &a, &b, bc, &mut want).unwrap();
            let (ga0, gb0) = (values(len, 1400 + si as u64), values(blen, 1500 + si as u64));
            let (mut want_ga, mut want_gb) = (ga0.clone(), gb0.clone());
            binary_grad_a(kind, &a, &b, bc, &g, &mut want_ga).unwrap();
            binary_grad_b(kind, &a, &b, bc, &g, &mut want_gb).unwrap();
            for workers in [1, 2, 3, 5] {
                let exec = Threads::new(workers);
                let mut got = vec![0.0; len];
                binary_par(&exec, kind, &a, &b, bc, &mut got).unwrap();
                let (mut ga, mut gb) = (ga0.clone(), gb0.clone());
                binary_grad_a_par(&exec, kind, &a, &b, bc, &g, &mut ga).unwrap();
                binary_grad_b_par(&exec, kind, &a, &b, bc, &g, &mut gb).unwrap();
                assert_eq!([bits(&got), bits(&ga), bits(&gb)], [bits(&want), bits(&want_ga), bits(&want_gb)], "case {si} {kind:?} workers {workers}");
                split |= exec.splits() > 0;
            }
        }
        let exec = Threads::new(2);
        assert!(binary_par(&exec, BinaryKind::Add, &a, &b[1..], bc, &mut vec![0.0; len]).is_err(), "a short b is refused");
    }
    assert!(split, "no binary op was split: the test checks nothing");
}

/// Bilinear resizing up and down, both `align_corners`, over plane counts
/// that do and do not divide among the workers: same bits.
#[test]
fn resize_bilinear_par_gives_the_sequential_bits() {
    use ovo_core::kernels::pool::Planes;
    use ovo_core::kernels::resize::{resize_bilinear_backward, resize_bilinear_backward_par, resize_bilinear_forward, resize_bilinear_forward_par};
    let mut split = false;
    for (si, &(count, h, w, oh, ow)) in [(2, 16, 52, 128, 416), (3, 9, 7, 4, 3), (1, 5, 5, 13, 11), (7, 8, 8, 8, 8)].iter().enumerate() {
        let x_shape = Planes { count, h, w };
        let x = values(count * h * w, 1600 + si as u64);
        let dy = values(count * oh * ow, 1700 + si as u64);
        for align in [false, true] {
            let mut want = vec![0.0; count * oh * ow];
            resize_bilinear_forward(x_shape, oh, ow, align, &x, &mut want).unwrap();
            let dx0 = values(count * h * w, 1800 + si as u64);
            let mut want_dx = dx0.clone();
            resize_bilinear_backward(x_shape, oh, ow, align, &dy, &mut want_dx).unwrap();
            for workers in [1, 2, 3, 5] {
                let exec = Threads::new(workers);
                let mut got = vec![0.0; count * oh * ow];
                resize_bilinear_forward_par(&exec, x_shape, oh, ow, align, &x, &mut got).unwrap();
                let mut dx = dx0.clone();
                resize_bilinear_backward_par(&exec, x_shape, oh, ow, align, &dy, &mut dx).unwrap();
                assert_eq!([bits(&got), bits(&dx)], [bits(&want), bits(&want_dx)], "case {si} align {align} workers {workers}");
                split |= exec.splits() > 0;
            }
        }
    }
    assert!(split, "no resize was split: the test checks nothing");
}

/// Average pooling, nearest upsampling and max pooling (the ResNet stem's
/// 3x3 stride 2 pad 1, and a 2x2 window), forward and backward, over plane
/// counts that do and do not divide among the workers: same bits.
#[test]
fn pooling_and_upsampling_par_give_the_sequential_bits() {
    use ovo_core::kernels::maxpool::{max_pool_backward, max_pool_backward_par, max_pool_forward, max_pool_forward_par, MaxPoolParams};
    use ovo_core::kernels::pool::*;
    let mut split = false;
    for (si, &(count, h, w)) in [(1, 8, 10), (5, 9, 13), (16, 32, 52)].iter().enumerate() {
        let x_shape = Planes { count, h, w };
        let n = count * h * w;
        let x = values(n, 1900 + si as u64);
        let (ap, up) = (avg_pool2_shape(x_shape), upsample_nearest2_shape(x_shape));
        let (alen, ulen) = (ap.len().unwrap(), up.len().unwrap());
        let (ga, gu) = (values(alen, 2000 + si as u64), values(ulen, 2100 + si as u64));
        let dx0 = values(n, 2200 + si as u64);
        let seq = {
            let (mut a, mut u) = (vec![0.0; alen], vec![0.0; ulen]);
            avg_pool2_forward(x_shape, &x, &mut a).unwrap();
            upsample_nearest2_forward(x_shape, &x, &mut u).unwrap();
            let (mut da, mut du) = (dx0.clone(), dx0.clone());
            avg_pool2_backward(x_shape, &ga, &mut da).unwrap();
            upsample_nearest2_backward(x_shape, &gu, &mut du).unwrap();
            [bits(&a), bits(&u), bits(&da), bits(&du)]
        };
        let pools = [MaxPoolParams { planes: x_shape, k: 3, stride: 2, pad: 1 }, MaxPoolParams { planes: x_shape, k: 2, stride: 2, pad: 0 }];
        let seq_max: Vec<[Vec<u32>; 2]> = pools
            .iter()
            .map(|p| {
                let olen = p.out().unwrap().len().unwrap();
                let mut y = vec![0.0; olen];
                max_pool_forward(p, &x, &mut y).unwrap();
                let mut dx = dx0.clone();
                max_pool_backward(p, &x, &values(olen, 2300), &mut dx).unwrap();
                [bits(&y), bits(&dx)]
            })
            .collect();
        for workers in [1, 2, 3, 5] {
            let exec = Threads::new(workers);
            let (mut a, mut u) = (vec![0.0; alen], vec![0.0; ulen]);
            avg_pool2_forward_par(&exec, x_shape, &x, &mut a).unwrap();
            upsample_nearest2_forward_par(&exec, x_shape, &x, &mut u).unwrap();
            let (mut da, mut du) = (dx0.clone(), dx0.clone());
            avg_pool2_backward_par(&exec, x_shape, &ga, &mut da).unwrap();
            upsample_nearest2_backward_par(&exec, x_shape, &gu, &mut du).unwrap();
            assert_eq!([bits(&a), bits(&u), bits(&da), bits(&du)], seq, "case {si} workers {workers}");
            for (p, want) in pools.iter().zip(&seq_max) {
                let olen = p.out().unwrap().len().unwrap();
                let mut y = vec![0.0; olen];
                max_pool_forward_par(&exec, p, &x, &mut y).unwrap();
                let mut dx = dx0.clone();
                max_pool_backward_par(&exec, p, &x, &values(olen, 2300), &mut dx).unwrap();
                assert_eq!(&[bits(&y), bits(&dx)], want, "max pool {p:?}, case {si}, workers {workers}");
            }
            split |= exec.splits() > 0;
        }
    }
    assert!(split, "no pooling was split: the test checks nothing");
}

/// The sparse tracker with its corners split over the workers: the same
/// stats and the same match bits as the sequential tracker, frame after
/// frame (so that points lost in one frame are skipped in the next).
#[test]
fn klt_track_on_gives_the_sequential_matches() {
    use ovo_core::sparse::{KltConfig, KltTracker};
    let (w, h) = (160usize, 120usize);
    let image = |dx: f32, dy: f32| -> Vec<f32> {
        (0..w * h)
            .map(|i| {
                let (x, y) = ((i % w) as f32 - dx, (i / w) as f32 - dy);
                0.5 + 0.2 * libm::sinf(0.31 * x + 0.17 * y) + 0.15 * libm::sinf(0.073 * x * 1.7 - 0.29 * y) + 0.1 * libm::cosf(0.011 * x * y)
            })
            .collect()
    };
    let cfg = KltConfig::new(w, h);
    let key = image(0.0, 0.0);
    let frames: Vec<Vec<f32>> = [(0.4, -0.3), (2.5, 1.1), (6.0, 3.5), (11.0, -7.0)].iter().map(|&(dx, dy)| image(dx, dy)).collect();
    let run = |exec: Option<&Threads>| {
        let mut mem = vec![0.0f32; KltTracker::memory_len(&cfg).unwrap()];
        let mut klt = Box::new(KltTracker::new(&cfg, &mut mem).unwrap());
        klt.set_keyframe(&key).unwrap();
        let mut out = Vec::new();
        for f in &frames {
            let stats = match exec {
                Some(e) => klt.track_on(e, f).unwrap(),
                None => klt.track(f).unwrap(),
            };
            let m: Vec<[u32; 5]> = klt.matches().iter().map(|c| [c.p0[0].to_bits(), c.p0[1].to_bits(), c.p1[0].to_bits(), c.p1[1].to_bits(), c.inconsistency.to_bits()]).collect();
            out.push((format!("{stats:?}"), m));
        }
        out
    };
    let want = run(None);
    assert!(want.iter().any(|(_, m)| !m.is_empty()), "nothing tracked: the test checks nothing");
    let mut split = false;
    for workers in [1, 2, 3, 5] {
        let exec = Threads::new(workers);
        assert_eq!(run(Some(&exec)), want, "workers {workers}");
        split |= exec.splits() > 0;
    }
    assert!(split, "no tracking was split: the test checks nothing");
}
