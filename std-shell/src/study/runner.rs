//! Runs a [`Plan`]: renders the synthetic sequences, exports every
//! sequence at the network size (the peer's input and the ground truth
//! every run is scored against), then runs each (sequence, configuration)
//! as its own process, `jobs` at a time.
//!
//! Why processes: a run that fails (or panics, or is killed for memory)
//! takes only itself down; its error is kept and the others go on. Each
//! run is deterministic on its own, so the order and the number of jobs
//! change no result. A finished run leaves `done.json` with the command
//! and the hashes of the programs and weights behind it; a rerun of the
//! study reuses it when all of them are the same (`--fresh` never does;
//! `--rescore` runs nothing and scores what is there, for a report whose
//! code changed after a long study).

use std::collections::VecDeque;
use std::io::{IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::Mutex;
use std::time::Instant;

use anyhow::{bail, Context, Result};
use serde_json::{json, Value};

use super::config::{ConfigKind, Plan, Source};

/// Where the programs a study calls live.
#[derive(Clone, Debug)]
pub struct Programs {
    pub ovo: PathBuf,
    pub synth: PathBuf,
}

/// A sequence ready to run on.
#[derive(Clone, Debug)]
pub struct Prepared {
    /// The folder `ovo run` reads.
    pub dir: PathBuf,
    /// `ovo export`'s folder (frames, intrinsics, times, groundtruth.tum).
    pub export: PathBuf,
}

/// One run's outcome. `Ok` holds what the program printed as JSON.
#[derive(Clone, Debug)]
pub struct RunRecord {
    pub sequence: usize,
    pub config: usize,
    pub dir: PathBuf,
    pub result: std::result::Result<Value, String>,
    /// Wall-clock seconds (0 when reused).
    pub seconds: f64,
    pub reused: bool,
}

/// FNV-1a 64 of a file's bytes, to tell whether a finished run is still
/// what the current programs and weights would compute.
fn file_hash(path: &Path) -> Result<String> {
    let bytes = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
    let mut h: u64 = 0xcbf29ce484222325;
    for b in bytes {
        h ^= b as u64;
        h = h.wrapping_mul(0x100000001b3);
    }
    Ok(format!("{h:016x}"))
}

/// Threads each run may use (`OVO_THREADS` of its process): the machine's
/// cores shared by the `jobs` that run side by side. Set once by `execute`;
/// a thread count never changes a result, so it is not part of a run's
/// command (nor of what decides whether a finished run is reused).
static THREADS_PER_JOB: std::sync::OnceLock<usize> = std::sync::OnceLock::new();

fn run_process(cmd: &[String], stdout_to: &Path, log: &Path) -> std::result::Result<String, String> {
    let mut command = Command::new(&cmd[0]);
    command.args(&cmd[1..]);
    if std::env::var_os("OVO_THREADS").is_none() {
        if let Some(n) = THREADS_PER_JOB.get() {
            command.env("OVO_THREADS", n.to_string());
        }
    }
    let out = command.output().map_err(|e| format!("cannot start {}: {e}", cmd[0]))?;
    let _ = std::fs::write(log, &out.stderr);
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    let _ = std::fs::write(stdout_to, &stdout);
    if !out.status.success() {
        let err = String::from_utf8_lossy(&out.stderr);
        let last: Vec<&str> = err.lines().filter(|l| !l.trim().is_empty()).collect();
        let tail = last[last.len().saturating_sub(3)..].join(" | ");
        return Err(format!("{} exited with {}: {}", Path::new(&cmd[0]).file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default(), out.status, if tail.is_empty() { "no message".into() } else { tail }));
    }
    Ok(stdout)
}

/// `done.json` of a finished step: the command and the input hashes.
fn stamp(cmd: &[String], hashes: &[String]) -> Value {
    json!({"command": cmd, "hashes": hashes})
}

fn reusable(dir: &Path, stamp: &Value) -> bool {
    std::fs::read_to_string(dir.join("done.json")).ok().and_then(|s| serde_json::from_str::<Value>(&s).ok()).is_some_and(|v| &v == stamp)
}

fn mark_done(dir: &Path, stamp: &Value) -> Result<()> {
    std::fs::write(dir.join("done.json"), serde_json::to_string_pretty(stamp)? + "\n").with_context(|| format!("cannot write {}", dir.join("done.json").display()))
}

/// What to do with finished steps.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Reuse {
    /// Reuse a finished step when its command and input hashes match.
    Matching,
    /// Rerun everything.
    Never,
    /// Run nothing: take every finished step as it is.
    Only,
}

/// Renders (if needed) and exports sequence `i`.
fn prepare(plan: &Plan, i: usize, out: &Path, progs: &Programs, reuse: Reuse) -> Result<Prepared> {
    let s = &plan.sequences[i];
    let root = out.join(&s.name);
    if reuse == Reuse::Only {
        let dir = match &s.source {
            Source::Folder(d) => d.clone(),
            Source::Synth(_) => root.join("data"),
        };
        let export = root.join("export");
        if !root.join("export-done").join("done.json").is_file() || !dir.is_dir() {
            bail!("{}: not prepared in {} (--rescore runs nothing)", s.name, root.display());
        }
        return Ok(Prepared { dir, export });
    }
    let fresh = reuse == Reuse::Never;
    std::fs::create_dir_all(&root).with_context(|| format!("cannot create {}", root.display()))?;
    let dir = match &s.source {
        Source::Folder(d) => d.clone(),
        Source::Synth(sy) => {
            let data = root.join("data");
            let mut cmd = vec![progs.synth.display().to_string()];
            cmd.extend(sy.args());
            let st = stamp(&cmd, &[file_hash(&progs.synth)?]);
            if fresh || !reusable(&root.join("data-done"), &st) {
                let tmp = root.join("data.partial");
                let _ = std::fs::remove_dir_all(&tmp);
                let _ = std::fs::remove_dir_all(&data);
                let mut full = cmd.clone();
                full.extend(["--out".to_string(), tmp.display().to_string()]);
                run_process(&full, &root.join("synth.out"), &root.join("synth.log")).map_err(|e| anyhow::anyhow!("rendering {}: {e}", s.name))?;
                std::fs::rename(&tmp, &data).with_context(|| format!("cannot move {} to {}", tmp.display(), data.display()))?;
                std::fs::create_dir_all(root.join("data-done"))?;
                mark_done(&root.join("data-done"), &st)?;
            }
            data
        }
    };
    let export = root.join("export");
    let mut cmd = vec![progs.ovo.display().to_string(), "export".into(), "--sequence".into(), dir.display().to_string()];
    if let Some(f) = s.frames {
        cmd.extend(["--frames".into(), f.to_string()]);
    }
    let st = stamp(&cmd, &[file_hash(&progs.ovo)?]);
    let export_done = root.join("export-done");
    if fresh || !reusable(&export_done, &st) {
        let _ = std::fs::remove_dir_all(&export);
        let mut full = cmd.clone();
        full.extend(["--out".into(), export.display().to_string()]);
        run_process(&full, &root.join("export.out"), &root.join("export.log")).map_err(|e| anyhow::anyhow!("exporting {}: {e}", s.name))?;
        std::fs::create_dir_all(&export_done)?;
        mark_done(&export_done, &st)?;
    }
    Ok(Prepared { dir, export })
}

/// Relative cost of a frame, for the time-left estimate: adaptation is
/// about four times the inference, the peer a few percent of it.
fn cost(kind: &ConfigKind) -> f64 {
    match kind {
        ConfigKind::Peer => 0.03,
        ConfigKind::Ovo(args) if args.windows(2).any(|w| w[0] == "--adapt" && w[1] == "off") => 1.0,
        ConfigKind::Ovo(args) if args.iter().any(|a| a == "--gn-iters") => 5.0,
        ConfigKind::Ovo(_) => 4.0,
    }
}

/// The progress line: a bar, runs done, the last run and the time left
/// (from the work done so far, weighted by [`cost`] and frames).
struct Progress {
    started: Instant,
    total: f64,
    done: f64,
    runs: usize,
    finished: usize,
    failed: usize,
    terminal: bool,
}

impl Progress {
    fn report(&mut self, weight: f64, what: &str, measured: bool) {
        self.finished += 1;
        if measured {
            self.done += weight;
        } else {
            self.total -= weight;
        }
        let frac = if self.total > 0.0 { (self.done / self.total).clamp(0.0, 1.0) } else { 1.0 };
        let filled = (frac * 24.0).round() as usize;
        let bar: String = "#".repeat(filled) + &"-".repeat(24 - filled);
        let secs = self.started.elapsed().as_secs_f64();
        let left = if self.done > 0.0 && self.finished < self.runs { format!("about {} left", clock((self.total - self.done).max(0.0) * secs / self.done)) } else if self.finished < self.runs { "estimating the time left".into() } else { format!("done in {}", clock(secs)) };
        let line = format!("study [{bar}] {}/{} runs{}  {what}  {left}", self.finished, self.runs, if self.failed > 0 { format!(" ({} failed)", self.failed) } else { String::new() });
        let mut e = std::io::stderr();
        if self.terminal {
            let _ = write!(e, "\r\x1b[2K{line}");
            if self.finished >= self.runs {
                let _ = writeln!(e);
            }
        } else {
            let _ = writeln!(e, "{line}");
        }
        let _ = e.flush();
    }
}

fn clock(s: f64) -> String {
    let s = s.max(0.0) as u64;
    if s >= 3600 {
        format!("{}h{:02}m", s / 3600, (s % 3600) / 60)
    } else {
        format!("{}m{:02}s", s / 60, s % 60)
    }
}

/// The command of one run and the files whose contents decide its result.
fn command(plan: &Plan, si: usize, ci: usize, prep: &Prepared, dir: &Path, progs: &Programs) -> Result<(Vec<String>, Vec<String>)> {
    let s = &plan.sequences[si];
    let c = &plan.configs[ci];
    let traj = dir.join("trajectory.tum");
    match &c.kind {
        ConfigKind::Peer => {
            let (python, script) = plan.peer.as_ref().context("the peer's Python is not set")?;
            let cmd = vec![python.display().to_string(), script.display().to_string(), prep.export.display().to_string(), "--out".into(), traj.display().to_string()];
            Ok((cmd, vec![file_hash(script)?]))
        }
        ConfigKind::Ovo(args) => {
            let mut cmd = vec![progs.ovo.display().to_string(), "run".into(), "--sequence".into(), prep.dir.display().to_string(), "--json".into(), "--format".into(), "tum".into(), "--out".into(), traj.display().to_string(), "--keyframe-depths".into(), dir.join("depth").display().to_string()];
            if let Some(f) = s.frames {
                cmd.extend(["--frames".into(), f.to_string()]);
            }
            cmd.extend(args.iter().cloned());
            let mut hashes = vec![file_hash(&progs.ovo)?];
            for w in ["flownet-street.safetensors", "depthnet-street.safetensors"] {
                if let Ok(p) = crate::cli::run::shipped_weights(w) {
                    hashes.push(file_hash(&p)?);
                }
            }
            Ok((cmd, hashes))
        }
    }
}

fn run_one(plan: &Plan, si: usize, ci: usize, prep: &Prepared, out: &Path, progs: &Programs, reuse: Reuse) -> RunRecord {
    let dir = out.join(&plan.sequences[si].name).join(&plan.configs[ci].name);
    let t0 = Instant::now();
    let fresh = reuse == Reuse::Never;
    let result = (|| -> std::result::Result<(Value, bool), String> {
        if reuse == Reuse::Only {
            if !dir.join("done.json").is_file() {
                return Err(format!("not run (--rescore runs nothing; {} holds no finished run)", dir.display()));
            }
            let text = std::fs::read_to_string(dir.join("run.json")).map_err(|e| format!("{}: {e}", dir.join("run.json").display()))?;
            return serde_json::from_str(&text).map(|v| (v, true)).map_err(|e| format!("{}: {e}", dir.join("run.json").display()));
        }
        let (cmd, hashes) = command(plan, si, ci, prep, &dir, progs).map_err(|e| format!("{e:#}"))?;
        let st = stamp(&cmd, &hashes);
        let json_path = dir.join("run.json");
        if !fresh && reusable(&dir, &st) {
            if let Some(v) = std::fs::read_to_string(&json_path).ok().and_then(|s| serde_json::from_str(&s).ok()) {
                return Ok((v, true));
            }
        }
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).map_err(|e| format!("cannot create {}: {e}", dir.display()))?;
        let stdout = run_process(&cmd, &dir.join("stdout.txt"), &dir.join("stderr.txt"))?;
        // The peer prints one JSON line last; ovo run --json one document.
        let v: Value = serde_json::from_str(stdout.trim())
            .or_else(|_| serde_json::from_str(stdout.trim().lines().last().unwrap_or("")))
            .map_err(|e| format!("its output is not JSON ({e}); see {}", dir.join("stdout.txt").display()))?;
        std::fs::write(&json_path, serde_json::to_string_pretty(&v).unwrap_or_default() + "\n").map_err(|e| format!("cannot write {}: {e}", json_path.display()))?;
        mark_done(&dir, &st).map_err(|e| format!("{e:#}"))?;
        Ok((v, false))
    })();
    let seconds = t0.elapsed().as_secs_f64();
    match result {
        Ok((v, reused)) => RunRecord { sequence: si, config: ci, dir, result: Ok(v), seconds: if reused { 0.0 } else { seconds }, reused },
        Err(e) => {
            let _ = std::fs::create_dir_all(&dir);
            let _ = std::fs::write(dir.join("failed.txt"), format!("{e}\n"));
            RunRecord { sequence: si, config: ci, dir, result: Err(e), seconds, reused: false }
        }
    }
}

/// Runs `items` on `jobs` threads; results in the items' order.
fn pool<T: Send, R: Send>(jobs: usize, items: Vec<T>, f: impl Fn(T) -> R + Sync) -> Vec<R> {
    let n = items.len();
    let queue = Mutex::new(items.into_iter().enumerate().collect::<VecDeque<_>>());
    let results: Mutex<Vec<Option<R>>> = Mutex::new((0..n).map(|_| None).collect());
    std::thread::scope(|sc| {
        for _ in 0..jobs.clamp(1, n.max(1)) {
            sc.spawn(|| loop {
                let Some((i, item)) = queue.lock().unwrap_or_else(|p| p.into_inner()).pop_front() else { break };
                let r = f(item);
                results.lock().unwrap_or_else(|p| p.into_inner())[i] = Some(r);
            });
        }
    });
    results.into_inner().unwrap_or_else(|p| p.into_inner()).into_iter().map(|r| r.expect("every item ran")).collect()
}

/// Everything a report needs: per sequence its preparation, and every run.
pub struct Outcome {
    pub prepared: Vec<std::result::Result<Prepared, String>>,
    pub runs: Vec<RunRecord>,
    pub seconds: f64,
}

pub fn execute(plan: &Plan, out: &Path, progs: &Programs, jobs: usize, reuse: Reuse) -> Result<Outcome> {
    let t0 = Instant::now();
    let _ = THREADS_PER_JOB.set((crate::pool::default_threads() / jobs.max(1)).max(1));
    std::fs::create_dir_all(out).with_context(|| format!("cannot create the study folder {}", out.display()))?;
    if !progs.ovo.is_file() {
        bail!("ovo executable {} not found", progs.ovo.display());
    }
    let prepared: Vec<std::result::Result<Prepared, String>> = pool(jobs, (0..plan.sequences.len()).collect(), |i| prepare(plan, i, out, progs, reuse).map_err(|e| format!("{e:#}")));
    for (s, p) in plan.sequences.iter().zip(&prepared) {
        if let Err(e) = p {
            eprintln!("study: sequence {} could not be prepared, its runs fail: {e}", s.name);
        }
    }
    // Longest runs first, so that the last job is a short one.
    let mut items: Vec<(usize, usize, f64)> = Vec::new();
    for (si, s) in plan.sequences.iter().enumerate() {
        let frames = s.frames.unwrap_or(match &s.source {
            Source::Synth(sy) => sy.frames,
            Source::Folder(_) => 100,
        }) as f64;
        for (ci, c) in plan.configs.iter().enumerate() {
            items.push((si, ci, frames * cost(&c.kind)));
        }
    }
    let order: Vec<usize> = {
        let mut o: Vec<usize> = (0..items.len()).collect();
        o.sort_by(|&a, &b| items[b].2.total_cmp(&items[a].2).then(a.cmp(&b)));
        o
    };
    let progress = Mutex::new(Progress { started: Instant::now(), total: items.iter().map(|i| i.2).sum(), done: 0.0, runs: items.len(), finished: 0, failed: 0, terminal: std::io::stderr().is_terminal() });
    let records = pool(jobs, order.clone(), |k| {
        let (si, ci, weight) = items[k];
        let rec = match &prepared[si] {
            Ok(p) => run_one(plan, si, ci, p, out, progs, reuse),
            Err(e) => RunRecord { sequence: si, config: ci, dir: out.join(&plan.sequences[si].name).join(&plan.configs[ci].name), result: Err(format!("sequence not prepared: {e}")), seconds: 0.0, reused: false },
        };
        let what = format!(
            "{}/{}: {}",
            plan.sequences[si].name,
            plan.configs[ci].name,
            match (&rec.result, rec.reused) {
                (Ok(_), true) => "reused".to_string(),
                (Ok(_), false) => format!("ok in {}", clock(rec.seconds)),
                (Err(e), _) => format!("FAILED: {}", e.chars().take(120).collect::<String>()),
            }
        );
        let mut p = progress.lock().unwrap_or_else(|p| p.into_inner());
        if rec.result.is_err() {
            p.failed += 1;
        }
        p.report(weight, &what, !rec.reused && rec.result.is_ok());
        rec
    });
    // Back to (sequence, configuration) order.
    let mut runs: Vec<RunRecord> = records;
    runs.sort_by_key(|r| (r.sequence, r.config));
    Ok(Outcome { prepared, runs, seconds: t0.elapsed().as_secs_f64() })
}
