//! `ovo run` as a process: killed halfway (SIGKILL) it leaves every
//! finished frame on disk in files that parse, `ovo eval` reads what it
//! left, and `--resume` finishes the run with the same bits as a run that
//! was never interrupted (ORACLE mode, and network mode with adaptation off).

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use ovo::cli::run_log::{read_sidecar, sidecar_path};
use ovo::datasets;
use ovo::eval::trajectory::{read_tum, write_tum, Trajectory};

fn ovo() -> Command {
    Command::new(env!("CARGO_BIN_EXE_ovo"))
}

fn heldout() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../fixtures/sequences/street-heldout-901")
}

fn flow_weights() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../fixtures/weights/flownet-street.safetensors")
}

fn run_ok(args: &[&str]) -> String {
    let out = ovo().args(args).output().unwrap();
    assert!(out.status.success(), "ovo {args:?}: {}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8_lossy(&out.stdout).into_owned()
}

fn lines(p: &Path) -> usize {
    std::fs::read_to_string(p).map(|t| t.lines().count()).unwrap_or(0)
}

#[test]
fn oracle_run_resumed_from_its_last_keyframe_gives_the_uninterrupted_bits() {
    let dir = tempfile::tempdir().unwrap();
    let s = heldout();
    let seq = s.to_str().unwrap();
    let full = dir.path().join("full.txt");
    let part = dir.path().join("part.txt");
    let oracle = ["--flow", "gt", "--depth", "gt-noisy"];
    run_ok(&[&["run", "--sequence", seq, "--out", full.to_str().unwrap()][..], &oracle].concat());
    // An interrupted run: 25 of 30 frames, keyframes at 0, 9 and 19.
    run_ok(&[&["run", "--sequence", seq, "--out", part.to_str().unwrap(), "--frames", "25"][..], &oracle].concat());
    let (_, rows) = read_sidecar(&sidecar_path(&part)).unwrap();
    let keyframes: Vec<usize> = rows.iter().filter(|r| r.keyframe).map(|r| r.frame).collect();
    assert!(keyframes.len() >= 3 && *keyframes.last().unwrap() > 0, "keyframes {keyframes:?}");
    let text = run_ok(&[&["run", "--sequence", seq, "--out", part.to_str().unwrap(), "--resume"][..], &oracle].concat());
    assert!(text.contains(&format!("resumed    from keyframe {}", keyframes.last().unwrap())), "{text}");
    assert_eq!(std::fs::read(&full).unwrap(), std::fs::read(&part).unwrap(), "trajectory");
    assert_eq!(std::fs::read(sidecar_path(&full)).unwrap(), std::fs::read(sidecar_path(&part)).unwrap(), "per-frame file");
    // Resuming a different command is refused, naming both.
    let out = ovo().args([&["run", "--sequence", seq, "--out", part.to_str().unwrap(), "--resume", "--seed", "3"][..], &oracle].concat()).output().unwrap();
    let e = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && e.contains("different run") && e.contains("seed=3"), "{e}");
}

#[test]
fn sigkill_halfway_leaves_every_finished_frame_and_resume_completes_the_same_run() {
    let dir = tempfile::tempdir().unwrap();
    let s = heldout();
    let w = flow_weights();
    let (seq, weights) = (s.to_str().unwrap(), w.to_str().unwrap());
    let killed = dir.path().join("killed.tum");
    let full = dir.path().join("full.tum");
    let frames = "10";
    let net = |out: &Path| -> Vec<String> {
        // `--scale keyframe`: the chain (the default) is not saved, so only
        // the keyframe scale resumes bit for bit.
        ["run", "--sequence", seq, "--flow", "net", "--depth", "net", "--flow-weights", weights, "--untrained", "--adapt", "off", "--scale", "keyframe", "--frames", frames, "--format", "tum", "--out", out.to_str().unwrap()]
            .iter()
            .map(|s| s.to_string())
            .collect()
    };
    let mut child = ovo().args(net(&killed)).stdout(Stdio::null()).stderr(Stdio::null()).spawn().unwrap();
    // Kill it once a few frames are on disk (the network runs at ~1 s/frame).
    let t0 = Instant::now();
    while lines(&killed) < 4 {
        assert!(t0.elapsed() < Duration::from_secs(300), "no frame written in 300 s");
        assert!(child.try_wait().unwrap().is_none(), "the run ended before it could be killed");
        std::thread::sleep(Duration::from_millis(20));
    }
    child.kill().unwrap(); // SIGKILL on unix
    child.wait().unwrap();
    let est = read_tum(&killed).unwrap();
    let (_, rows) = read_sidecar(&sidecar_path(&killed)).unwrap();
    let done = est.poses.len();
    assert!((4..10).contains(&done), "{done} frames before the kill");
    assert!(rows.len() == done || rows.len() == done + 1, "sidecar {} rows, trajectory {done}", rows.len());
    // `ovo eval` reads what the killed run left.
    let sequence = datasets::open(&s).unwrap();
    let gt = Trajectory {
        stamps: Some((0..10).map(|i| sequence.timestamp(i).unwrap()).collect()),
        poses: (0..10).map(|i| sequence.gt_pose(i).unwrap().unwrap()).collect(),
    };
    let gt_path = dir.path().join("gt.tum");
    write_tum(&gt_path, &gt).unwrap();
    let text = run_ok(&["eval", "--gt", gt_path.to_str().unwrap(), "--est", killed.to_str().unwrap(), "--format", "tum"]);
    assert!(text.contains("ATE") || text.contains("degenerate"), "{text}");
    // Resume, and compare with a run that was never killed.
    let mut resume = net(&killed);
    resume.push("--resume".into());
    run_ok(&resume.iter().map(|s| s.as_str()).collect::<Vec<_>>());
    run_ok(&net(&full).iter().map(|s| s.as_str()).collect::<Vec<_>>());
    assert_eq!(read_tum(&killed).unwrap().poses.len(), 10);
    let (a, b) = (read_sidecar(&sidecar_path(&killed)).unwrap().1, read_sidecar(&sidecar_path(&full)).unwrap().1);
    assert_eq!(a, b, "resumed and uninterrupted runs differ");
    // Another network option makes another run: resuming with it is
    // refused, naming it (it used to continue silently).
    let mut other = net(&killed);
    other.extend(["--resume".into(), "--iters".into(), "4".into()]);
    let out = ovo().args(&other).output().unwrap();
    let e = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && e.contains("different run") && e.contains("iters=4"), "{e}");
    // The thread count is not part of the run: it changes no bit.
    let mut threads = net(&killed);
    threads.extend(["--resume".into(), "--threads".into(), "1".into()]);
    run_ok(&threads.iter().map(|s| s.as_str()).collect::<Vec<_>>());
    assert_eq!(read_sidecar(&sidecar_path(&killed)).unwrap().1, b, "a resume on 1 thread changed the run");
}
