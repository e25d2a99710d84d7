//! `ovo-fuzz`: runs the fuzz targets of `ovo_tests::fuzz` (see
//! `docs/robustness.md`, "Fuzzing").
//!
//! ```text
//! ovo-fuzz --list
//! ovo-fuzz [--target NAME]... [--execs N] [--secs T] [--seed S] [--crashes DIR] [--timeout SECS]
//! ovo-fuzz --target NAME --replay FILE
//! ```
//!
//! Without `--target`, every target runs in turn. `--secs` bounds each
//! target's time (with `--execs` unbounded unless given). Exit status 1
//! when any target crashed, 70 on a hang.

use std::path::PathBuf;
use std::time::Duration;

use anyhow::{bail, Context, Result};
use ovo_tests::fuzz::{self, Options};

fn main() {
    match run() {
        Ok(true) => {}
        Ok(false) => std::process::exit(1),
        Err(e) => {
            eprintln!("ovo-fuzz: {e:#}");
            std::process::exit(2);
        }
    }
}

fn run() -> Result<bool> {
    let mut args = std::env::args().skip(1);
    let mut names = Vec::new();
    let (mut execs, mut secs, mut seed) = (None, None, 1u64);
    let mut crash_dir = PathBuf::from("fuzz-crashes");
    let mut timeout = 30.0f64;
    let mut replay = None;
    while let Some(a) = args.next() {
        let mut value = || args.next().with_context(|| format!("{a} needs a value"));
        match a.as_str() {
            "--list" => {
                for t in fuzz::all_targets() {
                    println!("{:<16} {}", t.name, t.about);
                }
                return Ok(true);
            }
            "--target" => names.push(value()?),
            "--execs" => execs = Some(value()?.parse::<u64>().context("--execs")?),
            "--secs" => secs = Some(value()?.parse::<f64>().context("--secs")?),
            "--seed" => seed = value()?.parse().context("--seed")?,
            "--crashes" => crash_dir = PathBuf::from(value()?),
            "--timeout" => timeout = value()?.parse().context("--timeout")?,
            "--replay" => replay = Some(PathBuf::from(value()?)),
            "-h" | "--help" => {
                println!("usage: ovo-fuzz --list | [--target NAME]... [--execs N] [--secs T] [--seed S] [--crashes DIR] [--timeout SECS] | --target NAME --replay FILE");
                return Ok(true);
            }
            other => bail!("unknown argument `{other}` (see --help)"),
        }
    }
    let targets = if names.is_empty() {
        fuzz::all_targets()
    } else {
        names.iter().map(|n| fuzz::find_target(n).with_context(|| format!("no target `{n}` (see --list)"))).collect::<Result<_>>()?
    };
    if let Some(file) = replay {
        let [t] = targets.as_slice() else { bail!("--replay needs exactly one --target") };
        let input = std::fs::read(&file).with_context(|| format!("cannot read {}", file.display()))?;
        return match fuzz::replay(t, &input)? {
            Ok(o) => {
                println!("{}: no crash: {o}", t.name);
                Ok(true)
            }
            Err(m) => {
                println!("{}: CRASH: {m}", t.name);
                Ok(false)
            }
        };
    }
    let mut opts = Options::new(execs.unwrap_or(if secs.is_some() { u64::MAX } else { 1000 }), seed, crash_dir);
    opts.secs = secs;
    opts.timeout = Duration::from_secs_f64(timeout);
    let mut clean = true;
    let (mut total_execs, mut total_secs) = (0u64, 0.0f64);
    println!("{:<16} {:>10} {:>8} {:>9} {:>7} {:>8} crashes", "target", "execs", "seconds", "execs/s", "corpus", "outcomes");
    for t in &targets {
        let r = fuzz::run(t, &opts)?;
        println!(
            "{:<16} {:>10} {:>8.1} {:>9.0} {:>7} {:>8} {}",
            r.target,
            r.execs,
            r.seconds,
            r.execs_per_second(),
            r.corpus,
            r.outcomes,
            r.crashes.len()
        );
        for c in &r.crashes {
            println!("  CRASH {} ({} bytes): {}", c.input.display(), c.len, c.message);
        }
        clean &= r.crashes.is_empty();
        total_execs += r.execs;
        total_secs += r.seconds;
    }
    println!("total: {total_execs} executions in {total_secs:.1} s (seed {seed})");
    Ok(clean)
}
