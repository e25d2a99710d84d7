//! The kernels that split their work over an `Executor` give the bits of
//! the sequential call for any number of workers, with a real
//! multi-threaded executor that splits even the smallest work and runs the
//! tasks in an order that varies between runs. (The self-golden with
//! threads is in `self_golden.rs`; whole networks with the shell's pool in
//! `tests/tests/nets_threads.rs`.)

#[path = "common/threads.rs"]
mod threads;

use ovo_core::exec::{Executor, SEQUENTIAL};
use ovo_core::kernels::conv::{conv2d_backward, conv2d_forward, conv2d_scratch_len, Conv2dParams, WeightPart};
use ovo_core::kernels::gemm::{gemm, gemm_par, MatRef, PACK_LEN};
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
    // Row blocks, column blocks (few rows over many columns: (2, 300, 1000),
    // (16, 50, 700), (48, 100, 130)) and too small to split at all.
    let shapes = [(1, 5, 7), (12, 3, 40), (13, 17, 33), (25, 64, 9), (48, 100, 130), (97, 31, 257), (130, 300, 70), (2, 300, 1000), (16, 50, 700)];
    for (si, &(m, k, n)) in shapes.iter().enumerate() {
        for transposed_a in [false, true] {
            for accumulate in [false, true] {
                let a = values(m * k, si as u64);
                let b = values(k * n, 100 + si as u64);
                let ldc = n + 3;
                let c0 = values(m * ldc, 200 + si as u64);
                let av = if transposed_a { MatRef::row_major(&a, k, m).t() } else { MatRef::row_major(&a, m, k) };
                let mut want = c0.clone();
                gemm(av, MatRef::row_major(&b, k, n), &mut want, ldc, accumulate, &mut pack).unwrap();
                for workers in [1, 2, 3, 5] {
                    let exec = Threads::new(workers);
                    let mut got = c0.clone();
                    gemm_par(&exec, av, MatRef::row_major(&b, k, n), &mut got, ldc, accumulate, &mut pack).unwrap();
                    split |= exec.splits() > 0;
                    assert_eq!(bits(&got), bits(&want), "m {m} k {k} n {n} transposed {transposed_a} accumulate {accumulate} workers {workers}");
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
    }
}
