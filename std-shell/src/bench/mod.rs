//! Benchmarks behind `ovo bench <name>`: each one measures something and
//! returns a report that prints as text or as one JSON object.
//!
//! Adding a bench: a submodule with a `run(&Options) -> Result<Report>` and
//! one line in [`BENCHES`].

pub mod frames;
pub mod gemm;
pub mod memory;
pub mod nets;
pub mod pretrain;

/// Options every bench understands.
#[derive(Clone, Copy, Debug)]
pub struct Options {
    /// Timed repetitions per measurement (the best and the median are reported).
    pub reps: usize,
    /// Worker threads of the core's kernels (`ovo::pool`); 1 = sequential.
    /// The bits of every result are the same for any value.
    pub threads: usize,
}

/// What a bench returns: the JSON object and a human-readable table.
pub struct Report {
    pub json: serde_json::Value,
    pub text: String,
}

/// A bench: its name on the command line, a one-line description, its runner.
pub struct Bench {
    pub name: &'static str,
    pub about: &'static str,
    pub run: fn(&Options) -> anyhow::Result<Report>,
}

/// Every bench `ovo bench` knows.
pub const BENCHES: &[Bench] = &[Bench {
    name: "gemm",
    about: "core GEMM (1 and --threads threads) vs faer (one thread) on FlowNet-S convolution shapes, GFLOP/s",
    run: gemm::run,
}, Bench {
    name: "nets",
    about: "FlowNet-S (8, 12 iterations) and DepthNet-0.5 forward and forward+backward, 128x416 and 192x256, on --threads threads",
    run: nets::run,
}, Bench {
    name: "memory",
    about: "caller memory of the per-frame loop of `ovo run` (networks, adaptation, odometry) at 128x416 and 192x256, planned and measured",
    run: memory::run,
}, Bench {
    name: "pretrain",
    about: "pretraining samples/s of FlowNet-S 8 and DepthNet-0.5 at 128x416, batch 2, on 1 thread and on --threads threads, same bits",
    run: pretrain::run,
}, Bench {
    name: "frames",
    about: "`ovo run` ms/frame (street-heldout-901, 10 frames) on 1 thread and on --threads threads, alternating frame by frame, same bits",
    run: frames::run,
}];

/// The sequence folder a bench reads: the one named by the environment
/// variable `var`, else `default` (relative to the repository root); an
/// error that says both when it is not a folder.
pub fn sequence_dir(var: &str, default: &str) -> anyhow::Result<std::path::PathBuf> {
    let p = std::env::var_os(var).map(std::path::PathBuf::from).unwrap_or_else(|| std::path::PathBuf::from(default));
    if !p.is_dir() {
        anyhow::bail!("{}: no sequence here (run from the repository root or set {var} to a sequence folder)", p.display());
    }
    Ok(p)
}

/// The median of `v` (the mean of the middle two for an even count); NaN
/// for no values. The alternating benches report it over their rounds.
pub fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    match v.len() {
        0 => f64::NAN,
        n if n % 2 == 1 => v[n / 2],
        n => 0.5 * (v[n / 2 - 1] + v[n / 2]),
    }
}

/// The fastest and the upper-middle of repeated timings (best of N, median
/// as the table shows it); NaN for both with no timings.
pub fn best_median(mut t: Vec<f64>) -> (f64, f64) {
    t.sort_by(f64::total_cmp);
    match t.first() {
        Some(&best) => (best, t[t.len() / 2]),
        None => (f64::NAN, f64::NAN),
    }
}

/// Runs the bench called `name`; an unknown name is an error that lists the known ones.
pub fn run_named(name: &str, options: &Options) -> anyhow::Result<Report> {
    match BENCHES.iter().find(|b| b.name == name) {
        Some(bench) => (bench.run)(options),
        None => {
            let known: Vec<&str> = BENCHES.iter().map(|b| b.name).collect();
            anyhow::bail!("unknown bench `{name}`; known benches: {}", known.join(", "))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unknown_bench_name_is_an_error_listing_the_known_ones() {
        let err = run_named("no-such-bench", &Options { reps: 1, threads: 1 }).err().expect("an unknown name must be refused");
        let msg = format!("{err}");
        assert!(msg.contains("no-such-bench"), "{msg}");
        for b in BENCHES {
            assert!(msg.contains(b.name), "{msg} does not list {}", b.name);
        }
    }

    #[test]
    fn medians_of_odd_even_and_no_rounds() {
        assert_eq!(median(vec![0.7, 0.5, 0.6]), 0.6);
        assert_eq!(median(vec![0.7, 0.5, 0.6, 0.4]), 0.55);
        assert!(median(Vec::new()).is_nan());
        assert_eq!(best_median(vec![3.0, 1.0, 2.0, 4.0]), (1.0, 3.0));
        let (b, m) = best_median(Vec::new());
        assert!(b.is_nan() && m.is_nan(), "no timings must not panic");
    }

    #[test]
    fn gemm_bench_core_and_faer_compute_the_same_product_in_every_layout() {
        for (a_t, b_t) in [(false, false), (true, false), (false, true), (true, true)] {
            let shape = gemm::Shape { label: "small", m: 19, k: 300, n: 45, a_t, b_t };
            let row = gemm::measure(&shape, 2, None).unwrap();
            assert!(row.rel_diff < 1e-5, "core and faer disagree on {shape:?}: {}", row.rel_diff);
            for g in [row.core_best, row.core_median, row.faer_best, row.faer_median] {
                assert!(g.is_finite() && g > 0.0, "{shape:?}: {g}");
            }
        }
    }
}
