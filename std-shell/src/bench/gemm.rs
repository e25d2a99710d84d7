//! `ovo bench gemm`: GFLOP/s of the core GEMM against faer (one thread,
//! `Par::Seq`) on the convolution shapes of FlowNet-S at 128x416.
//!
//! The machine may be shared, so the two libraries are timed interleaved
//! (alternating which goes first) on the same inputs, and the report gives
//! the best (fastest) and the median of `reps` timed calls of each. The best
//! is the headline number, since other processes only ever slow a call
//! down; the ratio core/faer is given for both. One warm-up call of each
//! precedes the timing. GFLOP/s = 2*M*N*K / seconds / 1e9. With
//! `--threads` > 1, each timed `gemm_par` call follows an untimed one, so
//! that it finds the pool's worker awake as in a network step.

use std::hint::black_box;
use std::time::Instant;

use anyhow::{anyhow, Result};
use faer::linalg::matmul::matmul;
use faer::{Accum, Par};
use ovo_core::kernels::gemm::{self, GemmPath, MatRef, PACK_LEN};
use ovo_core::rng::Pcg32;
use serde_json::json;

use super::{best_median, Options, Report};
use crate::pool::ThreadPool;
use ovo_core::exec::Executor;

/// One GEMM problem `C (m x n) = A (m x k) * B (k x n)`; the `*_t` flags say
/// that the operand is a transposed view (strides swapped), as in backward.
#[derive(Clone, Copy, Debug)]
pub struct Shape {
    pub label: &'static str,
    pub m: usize,
    pub k: usize,
    pub n: usize,
    pub a_t: bool,
    pub b_t: bool,
}

/// FlowNet-S at 128x416 as im2col GEMMs (M = out channels, K = 3x3 x in
/// channels, N = output pixels), two backward products of the first one, and
/// two thin GEMMs (few rows to reuse B, so bound by reading B): FlowNet-S's
/// 2-channel flow head and the depth net's 1-channel full-resolution
/// disparity head (16 input channels at 128x416).
pub const SHAPES: &[Shape] = &[
    Shape { label: "conv3_1 fwd (M=96,K=242*9,N=832)", m: 96, k: 242 * 9, n: 832, a_t: false, b_t: false },
    Shape { label: "conv2 fwd (M=64,K=576,N=13312)", m: 64, k: 576, n: 13312, a_t: false, b_t: false },
    Shape { label: "conv4 fwd (M=128,K=9*96,N=832)", m: 128, k: 9 * 96, n: 832, a_t: false, b_t: false },
    Shape { label: "conv3_1 dW = dY * X^T (B transposed)", m: 96, k: 832, n: 242 * 9, a_t: false, b_t: true },
    Shape { label: "conv3_1 dX = W^T * dY (A transposed)", m: 242 * 9, k: 96, n: 832, a_t: true, b_t: false },
    Shape { label: "predict_flow2 fwd (M=2,K=194*9,N=3328)", m: 2, k: 194 * 9, n: 3328, a_t: false, b_t: false },
    Shape { label: "depth disp0 fwd (M=1,K=16*9,N=53248)", m: 1, k: 16 * 9, n: 53248, a_t: false, b_t: false },
];

/// Timings of one shape.
#[derive(Clone, Debug)]
pub struct Row {
    pub shape: Shape,
    pub core_best: f64,
    pub core_median: f64,
    pub faer_best: f64,
    pub faer_median: f64,
    /// max |core - faer| / max |faer|: both compute the same product.
    pub rel_diff: f64,
    /// The AVX2 path too when the best path is another one (AVX-512):
    /// (best, median) GFLOP/s, and whether its output has the same bits.
    pub avx2: Option<(f64, f64, bool)>,
    /// `gemm_par` on the pool when `--threads` > 1: (threads, best, median
    /// GFLOP/s, same bits as the 1-thread call).
    pub par: Option<(usize, f64, f64, bool)>,
}

fn gflops(s: &Shape, seconds: f64) -> f64 {
    2.0 * (s.m * s.n * s.k) as f64 / seconds / 1e9
}

fn random(len: usize, seed: u64) -> Vec<f32> {
    let mut rng = Pcg32::new(seed, 7);
    (0..len).map(|_| rng.uniform(-1.0, 1.0)).collect()
}

/// Times one shape, `reps` calls of each library, interleaved.
pub fn measure(s: &Shape, reps: usize, pool: Option<&ThreadPool>) -> Result<Row> {
    let reps = reps.max(1);
    let a_data = random(s.m * s.k, 1);
    let b_data = random(s.k * s.n, 2);
    // Stored row-major as the view's transpose when the operand is transposed.
    let (a_core, a_faer) = if s.a_t {
        (MatRef::row_major(&a_data, s.k, s.m).t(), faer::MatRef::from_row_major_slice(&a_data, s.k, s.m).transpose())
    } else {
        (MatRef::row_major(&a_data, s.m, s.k), faer::MatRef::from_row_major_slice(&a_data, s.m, s.k))
    };
    let (b_core, b_faer) = if s.b_t {
        (MatRef::row_major(&b_data, s.n, s.k).t(), faer::MatRef::from_row_major_slice(&b_data, s.n, s.k).transpose())
    } else {
        (MatRef::row_major(&b_data, s.k, s.n), faer::MatRef::from_row_major_slice(&b_data, s.k, s.n))
    };
    let mut c_core = vec![0.0f32; s.m * s.n];
    let mut c_faer = vec![0.0f32; s.m * s.n];
    let mut pack = vec![0.0f32; PACK_LEN];

    let run_core = |path: GemmPath, c: &mut [f32], pack: &mut [f32]| -> Result<f64> {
        let t = Instant::now();
        gemm::gemm_on(path, a_core, b_core, black_box(c), s.n, false, pack)
            .map_err(|e| anyhow!("core gemm ({}) refused {s:?}: {e:?}", path.name()))?;
        Ok(t.elapsed().as_secs_f64())
    };
    let run_faer = |c: &mut [f32]| -> f64 {
        let t = Instant::now();
        let dst = faer::MatMut::from_row_major_slice_mut(black_box(c), s.m, s.n);
        matmul(dst, Accum::Replace, a_faer, b_faer, 1.0f32, Par::Seq);
        t.elapsed().as_secs_f64()
    };

    // The same product split over the pool's threads (`gemm_par`), timed
    // after the others in each rep; its bits must equal the 1-thread call.
    let mut c_par = vec![0.0f32; if pool.is_some() { s.m * s.n } else { 0 }];
    let run_par = |pool: &ThreadPool, c: &mut [f32], pack: &mut [f32]| -> Result<f64> {
        let t = Instant::now();
        gemm::gemm_par(pool, a_core, b_core, black_box(c), s.n, false, pack).map_err(|e| anyhow!("core gemm_par refused {s:?}: {e:?}"))?;
        Ok(t.elapsed().as_secs_f64())
    };
    let mut tp = Vec::with_capacity(reps);
    if let Some(pool) = pool {
        run_par(pool, &mut c_par, &mut pack)?;
    }
    let best = gemm::best_path();
    let alt = (best != GemmPath::Avx2 && GemmPath::Avx2.available()).then_some(GemmPath::Avx2);
    let mut c_alt = vec![0.0f32; if alt.is_some() { s.m * s.n } else { 0 }];
    run_core(best, &mut c_core, &mut pack)?;
    run_faer(&mut c_faer);
    if let Some(path) = alt {
        run_core(path, &mut c_alt, &mut pack)?;
    }
    let (mut tc, mut tf, mut ta) = (Vec::with_capacity(reps), Vec::with_capacity(reps), Vec::with_capacity(reps));
    for rep in 0..reps {
        if rep % 2 == 0 {
            tc.push(run_core(best, &mut c_core, &mut pack)?);
            tf.push(run_faer(&mut c_faer));
        } else {
            tf.push(run_faer(&mut c_faer));
            tc.push(run_core(best, &mut c_core, &mut pack)?);
        }
        if let Some(path) = alt {
            ta.push(run_core(path, &mut c_alt, &mut pack)?);
        }
        if let Some(pool) = pool {
            // An untimed call first: the one-thread calls above let the
            // worker fall asleep, and a timed call that has to wake it
            // measures the wake-up (0.5-1 ms on a shared VM), not the
            // kernel; inside a network step the kernels follow each other.
            run_par(pool, &mut c_par, &mut pack)?;
            tp.push(run_par(pool, &mut c_par, &mut pack)?);
        }
    }
    let par = pool.map(|p| {
        let same = c_par.iter().zip(&c_core).all(|(x, y)| x.to_bits() == y.to_bits());
        let (b, m) = best_median(std::mem::take(&mut tp));
        (p.workers(), gflops(s, b), gflops(s, m), same)
    });
    let scale = c_faer.iter().fold(0.0f32, |m, x| m.max(x.abs())).max(f32::MIN_POSITIVE);
    let diff = c_core.iter().zip(&c_faer).fold(0.0f32, |m, (x, y)| m.max((x - y).abs()));
    let (core_best, core_median) = best_median(tc);
    let (faer_best, faer_median) = best_median(tf);
    let avx2 = alt.map(|_| {
        let same = c_alt.iter().zip(&c_core).all(|(x, y)| x.to_bits() == y.to_bits());
        let (b, m) = best_median(ta);
        (gflops(s, b), gflops(s, m), same)
    });
    Ok(Row {
        shape: *s,
        core_best: gflops(s, core_best),
        core_median: gflops(s, core_median),
        faer_best: gflops(s, faer_best),
        faer_median: gflops(s, faer_median),
        rel_diff: (diff / scale) as f64,
        avx2,
        par,
    })
}

/// The `gemm` entry of [`super::BENCHES`].
pub fn run(options: &Options) -> Result<Report> {
    let pool = if options.threads > 1 { Some(ThreadPool::for_kernels(options.threads)?) } else { None };
    let rows = SHAPES.iter().map(|s| measure(s, options.reps, pool.as_ref())).collect::<Result<Vec<_>>>()?;
    let path = gemm::best_path().name();
    let mut text = format!(
        "core GEMM ({path} path) vs faer 0.24 (Par::Seq); GFLOP/s = 2MNK/t, {} interleaved reps, best (median)\n",
        options.reps
    );
    text.push_str(&format!("{:<40} {:>16} {:>16} {:>14} {:>16} {:>22}\n", "shape", "core", "faer", "core/faer", "core avx2 path", "core gemm_par threads"));
    for r in &rows {
        text.push_str(&format!(
            "{:<40} {:>7.1} ({:>6.1}) {:>7.1} ({:>6.1}) {:>5.2} ({:>5.2}) {}{}\n",
            r.shape.label,
            r.core_best,
            r.core_median,
            r.faer_best,
            r.faer_median,
            r.core_best / r.faer_best,
            r.core_median / r.faer_median,
            match r.avx2 {
                Some((b, m, same)) => format!("{b:>7.1} ({m:>6.1}){}", if same { "" } else { " BITS DIFFER" }),
                None => "-".to_string(),
            },
            match r.par {
                Some((t, b, m, same)) => format!("  {t}: {b:>7.1} ({m:>6.1}){}", if same { "" } else { " BITS DIFFER" }),
                None => "  -".to_string(),
            }
        ));
    }
    let json = json!({
        "bench": "gemm",
        "core_path": path,
        "reference": "faer 0.24, Par::Seq",
        "reps": options.reps,
        "gflops": "2*M*N*K / seconds / 1e9",
        "headline": "best of reps (median also given)",
        "shapes": rows.iter().map(|r| json!({
            "label": r.shape.label,
            "m": r.shape.m, "k": r.shape.k, "n": r.shape.n,
            "a_transposed": r.shape.a_t, "b_transposed": r.shape.b_t,
            "core_gflops_median": r.core_median,
            "core_gflops_best": r.core_best,
            "faer_gflops_median": r.faer_median,
            "faer_gflops_best": r.faer_best,
            "ratio_median": r.core_median / r.faer_median,
            "ratio_best": r.core_best / r.faer_best,
            "max_rel_diff_vs_faer": r.rel_diff,
            "avx2_gflops_best": r.avx2.map(|a| a.0),
            "avx2_gflops_median": r.avx2.map(|a| a.1),
            "avx2_bits_equal_best_path": r.avx2.map(|a| a.2),
            "par_threads": r.par.map(|a| a.0),
            "par_gflops_best": r.par.map(|a| a.1),
            "par_gflops_median": r.par.map(|a| a.2),
            "par_bits_equal_one_thread": r.par.map(|a| a.3),
        })).collect::<Vec<_>>(),
    });
    Ok(Report { json, text })
}
