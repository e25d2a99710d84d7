//! `ovo bench <name> [--json] [--reps N]`: runs one benchmark of `ovo::bench`.

use clap::Parser;

use crate::bench::{self, Options};

#[derive(Parser, Debug)]
#[command(name = "ovo bench", bin_name = "ovo bench", about = "Run a benchmark and print its measurements", after_help = after_help())]
struct Args {
    /// Which benchmark (see the list below).
    name: String,
    /// Print one JSON object instead of a table.
    #[arg(long)]
    json: bool,
    /// Timed repetitions per measurement (best and median are reported).
    #[arg(long, default_value_t = 7, value_parser = clap::value_parser!(u32).range(1..=10_000))]
    reps: u32,
    /// Threads the core's kernels split their work over (default:
    /// `OVO_THREADS` or the machine's cores). Never changes a bit of a
    /// result, only the time.
    #[arg(long)]
    threads: Option<usize>,
}

fn after_help() -> String {
    let mut s = String::from("benchmarks:\n");
    for b in bench::BENCHES {
        s.push_str(&format!("  {:<8} {}\n", b.name, b.about));
    }
    s
}

/// Parses `args` (`args[0]` is `bench`), runs the bench, prints its report.
pub fn run(args: &[String]) -> anyhow::Result<()> {
    let Some(args) = super::parse_args::<Args>(args)? else { return Ok(()) };
    let threads = args.threads.unwrap_or_else(crate::pool::default_threads);
    if threads == 0 {
        anyhow::bail!("--threads must be at least 1");
    }
    let report = bench::run_named(&args.name, &Options { reps: args.reps as usize, threads })?;
    if args.json {
        println!("{}", serde_json::to_string(&report.json)?);
    } else {
        print!("{}", report.text);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn args(list: &[&str]) -> Vec<String> {
        list.iter().map(|s| s.to_string()).collect()
    }

    #[test]
    fn bench_cli_refuses_unknown_names_and_bad_reps() {
        let err = run(&args(&["bench", "nets2"])).unwrap_err().to_string();
        assert!(err.contains("known benches: gemm"), "{err}");
        assert!(run(&args(&["bench", "gemm", "--reps", "0"])).is_err());
        assert!(run(&args(&["bench", "gemm", "--reps", "many"])).is_err());
        assert!(run(&args(&["bench"])).is_err());
    }
}
