//! Benchmarks behind `ovo bench <name>`: each one measures something and
//! returns a report that prints as text or as one JSON object.
//!
//! Adding a bench: a submodule with a `run(&Options) -> Result<Report>` and
//! one line in [`BENCHES`].

pub mod gemm;

/// Options every bench understands.
#[derive(Clone, Copy, Debug)]
pub struct Options {
    /// Timed repetitions per measurement (the best and the median are reported).
    pub reps: usize,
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
    about: "core GEMM vs faer (one thread) on FlowNet-S convolution shapes, GFLOP/s",
    run: gemm::run,
}];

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
