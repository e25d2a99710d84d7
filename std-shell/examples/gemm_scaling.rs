//! How far two threads take the core's GEMM on this machine, four ways,
//! on FlowNet-S convolution shapes (docs/bench.md, issue 12):
//!
//! - `threads`: two plain std threads, each running `gemm` on half of A's
//!   rows (B shared), 30 products back to back: the kernel's own scaling,
//!   with no executor in between.
//! - `pool`: `gemm_par` through the shell's `ThreadPool`, 30 products back
//!   to back (the worker spinning between them, as inside a network step).
//! - `pool, woken`: the same with a 2 ms pause before each product, so the
//!   worker has gone to sleep and every product pays its wake-up.
//! - `whole each`: two plain std threads, each running the whole product
//!   on the same A and B (twice the work, counted so): what two threads
//!   reach when neither splits the product, against two processes
//!   (docs/bench.md: two processes reach 1.8-2.2x on these shapes, one
//!   process's split 1.1-1.7x). With `threads`, it separates the cost of
//!   packing all of B in each half from threads getting in each other's
//!   way.
//!
//! - `columns`: two plain std threads, each running `gemm` on half of B's
//!   columns into its own C (A shared): the split that packs B once in
//!   all, against `threads`, which packs it once per half.
//!
//! Each is reported as GFLOP/s next to one thread's `gemm` in the same
//! round. Run: `cargo run --release -p ovo --example gemm_scaling`.

use std::time::{Duration, Instant};

use ovo_core::kernels::gemm::{gemm, gemm_par, pack_len, MatRef, PACK_LEN};

const REPS: usize = 30;
const ROUNDS: usize = 3;
const PAUSE: Duration = Duration::from_millis(2);

/// Deterministic values in [0, 1): the products' speed does not depend on them.
fn values(len: usize, salt: u32) -> Vec<f32> {
    (0..len).map(|i| ((i as u32).wrapping_mul(2_654_435_761).wrapping_add(salt) % 1000) as f32 * 1e-3).collect()
}

/// `REPS` products of rows `a` (`rows x k`) by `b` (`k x n`); seconds.
fn serial(a: &[f32], b: &[f32], rows: usize, k: usize, n: usize) -> f64 {
    columns(a, b, rows, k, n, 0, n)
}

/// `REPS` products of `a` (`rows x k`) by columns `j0..j0 + w` of `b`
/// (`k x n`, read in place through a strided view); seconds.
fn columns(a: &[f32], b: &[f32], rows: usize, k: usize, n: usize, j0: usize, w: usize) -> f64 {
    let mut c = vec![0.0f32; rows * w];
    let mut pack = vec![0.0f32; pack_len(rows, w, k).max(PACK_LEN)];
    let bj = MatRef { data: &b[j0..], rows: k, cols: w, rs: n, cs: 1 };
    let t = Instant::now();
    for _ in 0..REPS {
        gemm(MatRef::row_major(a, rows, k), bj, &mut c, w, false, &mut pack).expect("gemm");
    }
    t.elapsed().as_secs_f64()
}

fn main() -> anyhow::Result<()> {
    let pool = ovo::pool::ThreadPool::for_kernels(2)?;
    println!("GFLOP/s, {REPS} products per measurement; one thread's gemm in the same round for comparison");
    for (label, m, k, n) in [("conv3_1 fwd", 96usize, 2178usize, 832usize), ("conv4 fwd", 128, 864, 832), ("conv2 fwd", 64, 576, 13312)] {
        let (a, b) = (values(m * k, 1), values(k * n, 2));
        let gflops = |secs: f64| 2.0 * (m * k * n) as f64 * REPS as f64 / secs / 1e9;
        let mut c = vec![0.0f32; m * n];
        let mut pack = vec![0.0f32; pack_len(m, n, k).max(PACK_LEN)];
        for round in 0..ROUNDS {
            let one = serial(&a, &b, m, k, n);
            let half = m / 2;
            let t = Instant::now();
            std::thread::scope(|s| {
                s.spawn(|| serial(&a[..half * k], &b, half, k, n));
                serial(&a[half * k..], &b, m - half, k, n);
            });
            let threads = t.elapsed().as_secs_f64();
            let w = n.div_ceil(32) * 16;
            let t = Instant::now();
            std::thread::scope(|s| {
                s.spawn(|| columns(&a, &b, m, k, n, 0, w));
                columns(&a, &b, m, k, n, w, n - w);
            });
            let columns_each = t.elapsed().as_secs_f64();
            let t = Instant::now();
            std::thread::scope(|s| {
                s.spawn(|| serial(&a, &b, m, k, n));
                serial(&a, &b, m, k, n);
            });
            let whole_each = t.elapsed().as_secs_f64() / 2.0;
            let t = Instant::now();
            for _ in 0..REPS {
                gemm_par(&pool, MatRef::row_major(&a, m, k), MatRef::row_major(&b, k, n), &mut c, n, false, &mut pack).expect("gemm_par");
            }
            let back_to_back = t.elapsed().as_secs_f64();
            let mut woken = 0.0;
            for _ in 0..REPS {
                std::thread::sleep(PAUSE);
                let t = Instant::now();
                gemm_par(&pool, MatRef::row_major(&a, m, k), MatRef::row_major(&b, k, n), &mut c, n, false, &mut pack).expect("gemm_par");
                woken += t.elapsed().as_secs_f64();
            }
            println!(
                "{label} (M={m}, K={k}, N={n}) round {round}: 1 thread {:.1}; threads {:.1}; pool {:.1}; pool, woken {:.1}; whole each {:.1}; columns {:.1}",
                gflops(one),
                gflops(threads),
                gflops(back_to_back),
                gflops(woken),
                gflops(whole_each),
                gflops(columns_each)
            );
        }
    }
    Ok(())
}
