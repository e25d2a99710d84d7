//! `ovo study`: a list of sequences under a list of configurations (the
//! classic peer, ovo without adaptation, the paper's ablations, full ovo),
//! run, scored and written up as one report, so that the paper's kind of
//! evidence is one command on the data a user has.
//!
//! Flow: [`config`] reads and checks the study file (every user mistake
//! fails here, before anything runs), [`runner`] prepares the sequences
//! and runs every (sequence, configuration) as a process of its own,
//! [`metrics`] scores what the runs wrote with `ovo eval`'s and `ovo
//! eval-depth`'s code, [`report`] and [`svg`] write the Markdown, the JSON
//! and the pictures.

pub mod config;
mod figure;
pub mod metrics;
pub mod report;
pub mod runner;
pub mod svg;

use std::path::{Path, PathBuf};

use anyhow::Result;

use config::ConfigKind;
use report::{Row, SequenceInfo};
pub use runner::Programs;

pub struct StudyOptions {
    /// Working folder: rendered sequences, exports, every run's files.
    pub work: PathBuf,
    /// The Markdown report; its pictures and JSON go to the folder of the
    /// same name without `.md`.
    pub report: PathBuf,
    /// Overrides the study file's `jobs`.
    pub jobs: Option<usize>,
    pub reuse: runner::Reuse,
    /// The command line, as the report should show it.
    pub command: String,
}

/// What the caller prints at the end.
pub struct Summary {
    pub runs: usize,
    pub failed: usize,
    pub reused: usize,
    pub seconds: f64,
}

pub fn run(config_path: &Path, opts: &StudyOptions, progs: &Programs) -> Result<Summary> {
    let plan = config::read(config_path)?;
    plan.check_inputs(&progs.synth)?;
    let jobs = opts.jobs.unwrap_or(plan.jobs).max(1);
    eprintln!("study: {} sequences x {} configurations = {} runs, {jobs} at a time; working files in {}", plan.sequences.len(), plan.configs.len(), plan.sequences.len() * plan.configs.len(), opts.work.display());
    let outcome = runner::execute(&plan, &opts.work, progs, jobs, opts.reuse)?;
    let pictures = report::pictures_dir(&opts.report);
    std::fs::create_dir_all(&pictures)?;

    let mut failures: Vec<(String, String)> = Vec::new();
    let mut infos = Vec::new();
    let mut rows: Vec<Row> = Vec::new();
    let mut seqs: Vec<Option<Box<dyn crate::datasets::Sequence>>> = Vec::new();
    for (si, s) in plan.sequences.iter().enumerate() {
        let (seq, kitti_layout, mut description, error) = match &outcome.prepared[si] {
            Ok(p) => match crate::datasets::open(&p.dir) {
                Ok(seq) => {
                    let (w, h) = seq.native_size();
                    let n = s.frames.unwrap_or(seq.len()).min(seq.len());
                    let d = format!("`{}`: {n} frames, native {w}x{h}.", s.given);
                    (Some(seq), p.dir.join("calib.txt").is_file(), d, None)
                }
                Err(e) => (None, false, format!("`{}`", s.given), Some(format!("{e:#}"))),
            },
            Err(e) => (None, false, format!("`{}`", s.given), Some(e.clone())),
        };
        if let Some(seq) = &seq {
            for n in seq.notes() {
                description.push_str(&format!(" {n}"));
            }
        }
        if let Some(e) = &error {
            failures.push((s.name.clone(), e.clone()));
        }
        infos.push(SequenceInfo { description, kitti_layout, figures: Vec::new(), error });
        seqs.push(seq);
    }
    for rec in &outcome.runs {
        let (si, ci) = (rec.sequence, rec.config);
        let peer = plan.configs[ci].kind == ConfigKind::Peer;
        let what = format!("{} / {}", plan.sequences[si].name, plan.configs[ci].name);
        let (metrics, timing) = match (&rec.result, &outcome.prepared[si]) {
            (Ok(v), Ok(p)) => {
                let m = metrics::run_metrics(v, &rec.dir, &p.export.join("groundtruth.tum"), seqs[si].as_deref(), infos[si].kitti_layout, peer).map_err(|e| format!("scoring the run: {e:#}"));
                (m, Some(metrics::timing(v, rec.seconds, peer)))
            }
            (Err(e), _) => (Err(e.clone()), None),
            (_, Err(e)) => (Err(e.clone()), None),
        };
        if let Err(e) = &metrics {
            failures.push((what, e.clone()));
        }
        rows.push(Row { sequence: si, config: ci, metrics, timing });
    }

    // Pictures.
    for (si, s) in plan.sequences.iter().enumerate() {
        if let Some((top, err)) = report::sequence_plots(&plan, si, &rows, infos[si].kitti_layout) {
            report::write_file(&pictures.join(format!("{}-trajectory.svg", s.name)), &top)?;
            report::write_file(&pictures.join(format!("{}-error.svg", s.name)), &err)?;
            infos[si].figures.push((format!("{}-trajectory.svg", s.name), format!("{}: trajectories, top view", s.name)));
            infos[si].figures.push((format!("{}-error.svg", s.name), format!("{}: position error over time", s.name)));
        }
        let (Some(fig), Some(seq), Ok(prep)) = (&plan.figure, &seqs[si], &outcome.prepared[si]) else { continue };
        let Some(ci) = plan.configs.iter().position(|c| &c.name == fig) else { continue };
        if !matches!(rows.iter().find(|r| r.sequence == si && r.config == ci).map(|r| &r.metrics), Some(Ok(_))) {
            continue;
        }
        let dir = opts.work.join(&s.name).join(fig).join("depth");
        match figure::keyframe_figure(seq.as_ref(), &prep.export, &dir, &format!("{}: first keyframe, {fig} (depths as inverse depth; each panel its own range)", s.name)) {
            Ok(Some(svg)) => {
                let file = format!("{}-keyframe.svg", s.name);
                report::write_file(&pictures.join(&file), &svg)?;
                infos[si].figures.push((file, format!("{}: the first keyframe's image, ground truth, DepthNet before and after adaptation, the filter's MAP depth, Gamma and Sigma ({fig})", s.name)));
            }
            Ok(None) => {}
            Err(e) => failures.push((format!("{} / keyframe figure", s.name), format!("{e:#}"))),
        }
    }
    report::write(&opts.report, &pictures, &opts.command, &plan, &infos, &rows, &failures)?;
    let failed = outcome.runs.iter().filter(|r| r.result.is_err()).count();
    let reused = outcome.runs.iter().filter(|r| r.reused).count();
    Ok(Summary { runs: outcome.runs.len(), failed, reused, seconds: outcome.seconds })
}
