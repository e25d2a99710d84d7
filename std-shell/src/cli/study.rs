//! `ovo study`: the command line of [`crate::study`].

use std::path::PathBuf;

use anyhow::{bail, Result};
use clap::Parser;

use crate::study::runner::Reuse;
use crate::study::{Programs, StudyOptions};

/// Runs a list of sequences under a list of configurations (the classic
/// OpenCV peer, ovo without adaptation, w/o RDS, w/o PU, full ovo, full
/// ovo with Gauss-Newton targets, or ovo run options of your own) and
/// writes one report: Markdown tables (ATE, RPE, KITTI t_err/r_err,
/// solvers, front ends, time per frame, keyframe depth metrics before and
/// after adaptation), results.json and SVG pictures (trajectories, error
/// over time, the first keyframe's depths, Gamma and Sigma).
///
/// The study file (TOML) is checked before anything runs. Each run is a
/// process of its own: one that fails is reported with its error and the
/// others go on. Finished runs are reused when the programs, weights and
/// options behind them are unchanged (--fresh reruns everything).
#[derive(Parser, Debug)]
#[command(name = "study", bin_name = "ovo study")]
struct StudyArgs {
    /// The study file (TOML: title, configurations, [[sequence]] with path
    /// or synth, [[configuration]] name + args; see docs/results.toml)
    #[arg(long)]
    config: PathBuf,
    /// Working folder: rendered sequences, exports, every run's files
    #[arg(long)]
    work: PathBuf,
    /// The Markdown report (default WORK/report.md); pictures, results.json
    /// and timings.json go to the folder of the same name without .md
    #[arg(long)]
    report: Option<PathBuf>,
    /// Runs at a time (default: the study file's `jobs`, else 1)
    #[arg(long)]
    jobs: Option<usize>,
    /// Rerun every run, even those whose programs and inputs are unchanged
    #[arg(long, conflicts_with = "rescore")]
    fresh: bool,
    /// Run nothing: score the finished runs in WORK and write the report
    /// again (after the report's code changed; the runs are as they were)
    #[arg(long)]
    rescore: bool,
}

pub fn run(args: &[String]) -> Result<()> {
    let Some(a) = super::parse_args::<StudyArgs>(args)? else { return Ok(()) };
    if a.jobs == Some(0) {
        bail!("--jobs 0: at least 1");
    }
    let report = a.report.clone().unwrap_or_else(|| a.work.join("report.md"));
    if report.extension().and_then(|e| e.to_str()) != Some("md") {
        bail!("--report {}: a Markdown file name ending in .md", report.display());
    }
    let exe = std::env::current_exe()?;
    let dir = exe.parent().map(PathBuf::from).unwrap_or_default();
    let progs = Programs { ovo: exe.clone(), synth: dir.join("ovo-synth") };
    // The command as the report shows it: the study file and report as
    // given, the working folder left out (it is this machine's).
    let mut command = format!("ovo study --config {} --work WORK", a.config.display());
    if let Some(r) = &a.report {
        command.push_str(&format!(" --report {}", r.display()));
    }
    if let Some(j) = a.jobs {
        command.push_str(&format!(" --jobs {j}"));
    }
    let opts = StudyOptions { work: a.work.clone(), report: report.clone(), jobs: a.jobs, reuse: if a.rescore { Reuse::Only } else if a.fresh { Reuse::Never } else { Reuse::Matching }, command };
    let s = crate::study::run(&a.config, &opts, &progs)?;
    println!("study: {} runs ({} reused, {} failed) in {:.0} s; report {}", s.runs, s.reused, s.failed, s.seconds, report.display());
    if s.failed > 0 {
        println!("study: {} runs failed; the report lists each with its error", s.failed);
    }
    Ok(())
}
