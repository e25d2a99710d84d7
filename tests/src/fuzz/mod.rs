//! `ovo-fuzz`: a deterministic, seeded mutational fuzzer for every parser
//! of outside input and for `Odometry::track`, on stable Rust with no
//! extra install (see `docs/robustness.md`, "Fuzzing").
//!
//! A [`Target`] gives seed inputs (the real files in `fixtures/`, or small
//! files derived from them) and an `exec` that feeds one input to the code
//! under test and checks what comes back. The engine ([`run`]) draws every
//! decision from `ovo_core::rng::Pcg32(seed)`: it picks an input of the
//! corpus, stacks 1 to 4 mutations of the target's [`Kind`], and runs
//! `exec` under `catch_unwind`. A crash is a panic, a hang (an execution
//! longer than the timeout: the input is saved and the process exits), or
//! an `exec` that reports a broken invariant (a non-finite pose, a buffer
//! whose length disagrees with its shape, ...). Each crash is minimised
//! (chunks and lines deleted while the same crash persists) and saved.
//!
//! Feedback without coverage instrumentation: an input whose outcome (the
//! error message with digits and paths stripped, or "ok") has not been
//! seen before joins the corpus, so inputs that get past one check are
//! mutated further to reach the next.

pub mod mutate;
pub mod odometry;
pub mod targets;

use std::cell::{Cell, RefCell};
use std::collections::HashSet;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, Once};
use std::time::{Duration, Instant};

use ovo_core::rng::Pcg32;

pub use mutate::Kind;

/// What one execution found: `Ok(outcome)` (a short description of the
/// result, e.g. "ok" or the error message) or `Err(violation)`, a broken
/// invariant, which is a crash.
pub type ExecResult = Result<String, String>;

/// Runs one input (see [`Harness::exec`]).
pub type Exec = Box<dyn FnMut(&[u8]) -> ExecResult>;

/// A fuzz target, set up for one run.
pub struct Harness {
    pub kind: Kind,
    pub seeds: Vec<Vec<u8>>,
    /// Inputs longer than this are cut (mutations can grow them).
    pub max_len: usize,
    pub exec: Exec,
}

/// A named fuzz target.
pub struct Target {
    pub name: &'static str,
    /// What is fuzzed, for `ovo-fuzz --list` and the docs.
    pub about: &'static str,
    /// Builds the harness; `scratch` is an empty folder of its own (for
    /// parsers that take a path).
    pub setup: fn(scratch: &Path) -> anyhow::Result<Harness>,
}

#[derive(Clone, Debug)]
pub struct Options {
    /// Executions (mutated inputs; the seeds run first and are not counted).
    pub execs: u64,
    /// Stop after this many seconds even if `execs` is not reached.
    pub secs: Option<f64>,
    pub seed: u64,
    /// Where crashing inputs are written.
    pub crash_dir: PathBuf,
    /// An execution longer than this is a hang.
    pub timeout: Duration,
    /// Stop after this many distinct crashes.
    pub max_crashes: usize,
}

impl Options {
    pub fn new(execs: u64, seed: u64, crash_dir: PathBuf) -> Options {
        Options { execs, secs: None, seed, crash_dir, timeout: Duration::from_secs(30), max_crashes: 5 }
    }
}

/// A crash: what broke, and the minimised input that shows it.
#[derive(Clone, Debug)]
pub struct Crash {
    pub message: String,
    pub input: PathBuf,
    pub len: usize,
}

#[derive(Clone, Debug)]
pub struct Report {
    pub target: &'static str,
    pub execs: u64,
    pub seconds: f64,
    pub corpus: usize,
    /// Distinct outcomes seen (a measure of how many code paths were hit).
    pub outcomes: usize,
    pub crashes: Vec<Crash>,
}

impl Report {
    pub fn execs_per_second(&self) -> f64 {
        self.execs as f64 / self.seconds.max(1e-9)
    }
}

/// Every target, in a fixed order.
pub fn all_targets() -> Vec<Target> {
    let mut t = targets::parsers();
    t.push(odometry::target());
    t
}

pub fn find_target(name: &str) -> Option<Target> {
    all_targets().into_iter().find(|t| t.name == name)
}

thread_local! {
    static IN_EXEC: Cell<bool> = const { Cell::new(false) };
    static LAST_PANIC: RefCell<Option<String>> = const { RefCell::new(None) };
}

/// Panics inside an execution are recorded, not printed; any other panic
/// goes to the previous hook (test failures stay readable).
fn install_panic_hook() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        let previous = std::panic::take_hook();
        std::panic::set_hook(Box::new(move |info| {
            if IN_EXEC.with(|c| c.get()) {
                let loc = info.location().map(|l| format!("{}:{}", l.file(), l.line())).unwrap_or_default();
                let msg = if let Some(s) = info.payload().downcast_ref::<&str>() {
                    (*s).to_string()
                } else if let Some(s) = info.payload().downcast_ref::<String>() {
                    s.clone()
                } else {
                    String::from("(non-string panic payload)")
                };
                LAST_PANIC.with(|p| *p.borrow_mut() = Some(format!("panic at {loc}: {msg}")));
            } else {
                previous(info)
            }
        }));
    });
}

/// Runs `exec` on `input`: `Err(crash message)` on a panic or violation.
fn exec_once(exec: &mut dyn FnMut(&[u8]) -> ExecResult, input: &[u8]) -> Result<String, String> {
    IN_EXEC.with(|c| c.set(true));
    let r = catch_unwind(AssertUnwindSafe(|| exec(input)));
    IN_EXEC.with(|c| c.set(false));
    match r {
        Ok(Ok(outcome)) => Ok(outcome),
        Ok(Err(violation)) => Err(format!("invariant: {violation}")),
        Err(_) => Err(LAST_PANIC.with(|p| p.borrow_mut().take()).unwrap_or_else(|| "panic".into())),
    }
}

/// The outcome with digits, hex and paths stripped: inputs that fail the
/// same check with other numbers count as one outcome.
fn signature(outcome: &str, scratch: &str) -> String {
    let s = outcome.replace(scratch, "");
    let mut out = String::with_capacity(s.len().min(160));
    let mut last_digit = false;
    for c in s.chars().take(160) {
        let d = c.is_ascii_digit();
        if d && last_digit {
            continue;
        }
        out.push(if d { '#' } else { c });
        last_digit = d;
    }
    out
}

/// The crash's identity for de-duplication: the panic location, or the
/// violation without its numbers.
fn crash_key(message: &str) -> String {
    signature(message.split(": ").take(2).collect::<Vec<_>>().join(": ").as_str(), "")
}

fn fnv64(data: &[u8]) -> u64 {
    data.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, &b| (h ^ u64::from(b)).wrapping_mul(0x100_0000_01b3))
}

/// Deletes chunks (halving sizes) and then single bytes while the same
/// crash persists; at most `budget` executions.
fn minimise(exec: &mut dyn FnMut(&[u8]) -> ExecResult, input: &[u8], key: &str, budget: usize) -> Vec<u8> {
    let mut best = input.to_vec();
    let mut tries = 0;
    let mut chunk = (best.len() / 2).max(1);
    while chunk >= 1 && tries < budget {
        let mut i = 0;
        let mut changed = false;
        while i < best.len() && tries < budget {
            let end = (i + chunk).min(best.len());
            let mut cand = best[..i].to_vec();
            cand.extend_from_slice(&best[end..]);
            tries += 1;
            match exec_once(exec, &cand) {
                Err(m) if crash_key(&m) == key => {
                    best = cand;
                    changed = true;
                }
                _ => i += chunk,
            }
        }
        if chunk == 1 && !changed {
            break;
        }
        if !changed || chunk > 1 {
            chunk /= 2;
        }
        if chunk == 0 {
            break;
        }
    }
    best
}

/// A thread that ends the process when one execution takes longer than the
/// timeout, after saving the input: a hang is a crash too.
struct Watchdog {
    started_ms: Arc<AtomicU64>,
    current: Arc<Mutex<Arc<Vec<u8>>>>,
    stop: Arc<AtomicBool>,
    handle: Option<std::thread::JoinHandle<()>>,
    epoch: Instant,
}

impl Watchdog {
    fn new(target: &'static str, timeout: Duration, crash_dir: PathBuf) -> Watchdog {
        let started_ms = Arc::new(AtomicU64::new(0));
        let current: Arc<Mutex<Arc<Vec<u8>>>> = Arc::new(Mutex::new(Arc::new(Vec::new())));
        let stop = Arc::new(AtomicBool::new(false));
        let epoch = Instant::now();
        let (s, c, st) = (started_ms.clone(), current.clone(), stop.clone());
        let handle = std::thread::spawn(move || {
            while !st.load(Ordering::Relaxed) {
                std::thread::sleep(Duration::from_millis(50));
                let t0 = s.load(Ordering::Relaxed);
                if t0 != 0 && epoch.elapsed().as_millis() as u64 > t0 + timeout.as_millis() as u64 {
                    let input = c.lock().map(|g| g.as_ref().clone()).unwrap_or_default();
                    let _ = std::fs::create_dir_all(&crash_dir);
                    let p = crash_dir.join(format!("{target}-hang-{:016x}.bin", fnv64(&input)));
                    let _ = std::fs::write(&p, &input);
                    eprintln!("ovo-fuzz: {target}: an execution ran longer than {timeout:?} (hang); input saved to {}", p.display());
                    std::process::exit(70);
                }
            }
        });
        Watchdog { started_ms, current, stop, handle: Some(handle), epoch }
    }

    fn begin(&self, input: &Arc<Vec<u8>>) {
        if let Ok(mut g) = self.current.lock() {
            *g = input.clone();
        }
        self.started_ms.store(self.epoch.elapsed().as_millis() as u64 + 1, Ordering::Relaxed);
    }

    fn end(&self) {
        self.started_ms.store(0, Ordering::Relaxed);
    }
}

impl Drop for Watchdog {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
    }
}

/// The scratch folder of one run: on tmpfs (`/dev/shm`) when there is one,
/// else the system temp folder; removed afterwards.
fn scratch_dir(target: &str) -> anyhow::Result<PathBuf> {
    static N: AtomicU64 = AtomicU64::new(0);
    let shm = Path::new("/dev/shm");
    let base = if shm.is_dir() { shm.to_path_buf() } else { std::env::temp_dir() };
    let dir = base.join(format!("ovo-fuzz-{}-{}-{target}", std::process::id(), N.fetch_add(1, Ordering::Relaxed)));
    std::fs::create_dir_all(&dir)?;
    Ok(dir)
}

const CORPUS_CAP: usize = 512;

/// Fuzzes one target. Errors only when the target cannot be set up or a
/// seed input already crashes.
pub fn run(target: &Target, opts: &Options) -> anyhow::Result<Report> {
    install_panic_hook();
    let scratch = scratch_dir(target.name)?;
    let result = run_in(target, opts, &scratch);
    let _ = std::fs::remove_dir_all(&scratch);
    result
}

fn run_in(target: &Target, opts: &Options, scratch: &Path) -> anyhow::Result<Report> {
    let mut h = (target.setup)(scratch)?;
    anyhow::ensure!(!h.seeds.is_empty(), "{}: no seed inputs", target.name);
    let scratch_s = scratch.display().to_string();
    let watchdog = Watchdog::new(target.name, opts.timeout, opts.crash_dir.clone());
    let mut rng = Pcg32::new(opts.seed, fnv64(target.name.as_bytes()));
    let mut corpus: Vec<Arc<Vec<u8>>> = Vec::new();
    let mut seen = HashSet::new();
    for s in &h.seeds {
        let input = Arc::new(s.clone());
        watchdog.begin(&input);
        let r = exec_once(&mut *h.exec, s);
        watchdog.end();
        match r {
            Ok(o) => {
                seen.insert(signature(&o, &scratch_s));
            }
            Err(m) => anyhow::bail!("{}: a seed input crashes: {m}", target.name),
        }
        corpus.push(input);
    }
    let n_seeds = corpus.len();
    let mut crashes: Vec<Crash> = Vec::new();
    let mut keys = HashSet::new();
    let t0 = Instant::now();
    let mut execs = 0u64;
    while execs < opts.execs && crashes.len() < opts.max_crashes {
        if opts.secs.is_some_and(|s| t0.elapsed().as_secs_f64() >= s) {
            break;
        }
        let base = &corpus[mutate::below(&mut rng, corpus.len())];
        let mut data = base.as_ref().clone();
        let others: Vec<&[u8]> = (0..2).map(|_| corpus[mutate::below(&mut rng, corpus.len())].as_slice()).collect();
        mutate::mutate(h.kind, &mut data, &mut rng, &others, h.max_len);
        let input = Arc::new(data);
        watchdog.begin(&input);
        let r = exec_once(&mut *h.exec, &input);
        watchdog.end();
        execs += 1;
        match r {
            Ok(o) => {
                if seen.insert(signature(&o, &scratch_s)) {
                    if corpus.len() < CORPUS_CAP {
                        corpus.push(input);
                    } else {
                        let i = n_seeds + mutate::below(&mut rng, CORPUS_CAP - n_seeds);
                        corpus[i] = input;
                    }
                }
            }
            Err(m) => {
                let key = crash_key(&m);
                if keys.insert(key.clone()) {
                    let small = minimise(&mut *h.exec, &input, &key, 4000);
                    std::fs::create_dir_all(&opts.crash_dir)?;
                    let p = opts.crash_dir.join(format!("{}-{:016x}.bin", target.name, fnv64(&small)));
                    std::fs::write(&p, &small)?;
                    crashes.push(Crash { message: m, input: p, len: small.len() });
                }
            }
        }
    }
    Ok(Report {
        target: target.name,
        execs,
        seconds: t0.elapsed().as_secs_f64(),
        corpus: corpus.len(),
        outcomes: seen.len(),
        crashes,
    })
}

/// Runs one input through a target (to reproduce a saved crash):
/// `Ok(outcome)` or `Err(crash message)`.
pub fn replay(target: &Target, input: &[u8]) -> anyhow::Result<Result<String, String>> {
    install_panic_hook();
    let scratch = scratch_dir(target.name)?;
    let r = (target.setup)(&scratch).map(|mut h| exec_once(&mut *h.exec, input));
    let _ = std::fs::remove_dir_all(&scratch);
    r
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn signature_strips_numbers_and_the_scratch_folder() {
        assert_eq!(signature("/x/y/calib.txt:12: `1e9` is not a number", "/x/y"), "/calib.txt:#: `#e#` is not a number");
    }

    #[test]
    fn panics_and_violations_are_crashes_and_are_minimised() {
        install_panic_hook();
        let mut exec = |d: &[u8]| -> ExecResult {
            if d.contains(&b'!') {
                panic!("bang");
            }
            if d.len() > 100 {
                return Err("too long".into());
            }
            Ok("ok".into())
        };
        assert_eq!(exec_once(&mut exec, b"abc"), Ok("ok".into()));
        let m = exec_once(&mut exec, b"ab!c").unwrap_err();
        assert!(m.contains("bang") && m.contains("mod.rs"), "{m}");
        assert_eq!(exec_once(&mut exec, &[0u8; 101]).unwrap_err(), "invariant: too long");
        let key = crash_key(&m);
        assert_eq!(minimise(&mut exec, b"hello ! world", &key, 1000), b"!");
    }
}
