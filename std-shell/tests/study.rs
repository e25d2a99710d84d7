//! `ovo study` as a user runs it: a bad study file fails before anything
//! runs, a sequence or a run that fails is reported with its error while
//! the others finish, the report's numbers are the same bytes on a rerun
//! from scratch, and a rerun reuses what is already done.

use std::path::{Path, PathBuf};
use std::process::Command;

fn ovo() -> Command {
    Command::new(env!("CARGO_BIN_EXE_ovo"))
}

fn heldout() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../fixtures/sequences/street-heldout-901")
}

struct Out {
    ok: bool,
    stdout: String,
    stderr: String,
}

fn study(config: &Path, work: &Path, extra: &[&str]) -> Out {
    let o = ovo().args(["study", "--config", config.to_str().unwrap(), "--work", work.to_str().unwrap()]).args(extra).output().unwrap();
    Out { ok: o.status.success(), stdout: String::from_utf8_lossy(&o.stdout).into_owned(), stderr: String::from_utf8_lossy(&o.stderr).into_owned() }
}

fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

#[test]
fn unknown_configuration_or_sequence_folder_fails_before_anything_runs() {
    let dir = tempfile::tempdir().unwrap();
    let seq = heldout();
    let cases = [
        (format!("configurations = [\"full\", \"w/o-pu\"]\n[[sequence]]\npath = \"{}\"\n", seq.display()), "unknown configuration `w/o-pu`"),
        ("configurations = [\"full\"]\n[[sequence]]\npath = \"no/such/sequence\"\n".to_string(), "does not exist"),
        (format!("configurations = [\"full\"]\n[[sequence]]\npath = \"{}\"\nframe = 3\n", seq.display()), "unknown field `frame`"),
        (format!("configurations = [\"peer\"]\npython = \"/no/such/python\"\n[[sequence]]\npath = \"{}\"\n", seq.display()), "does not run"),
        // A folder that is not a sequence at all.
        (format!("configurations = [\"full\"]\n[[sequence]]\npath = \"{}\"\n", dir.path().display()), "not a KITTI"),
    ];
    for (i, (text, expected)) in cases.iter().enumerate() {
        let cfg = write(dir.path(), &format!("bad{i}.toml"), text);
        let work = dir.path().join(format!("work{i}"));
        let o = study(&cfg, &work, &[]);
        assert!(!o.ok, "case {i} should fail");
        assert!(o.stderr.contains(expected), "case {i}: expected `{expected}` in: {}", o.stderr);
        assert!(!work.exists(), "case {i}: the study created {} before failing", work.display());
    }
}

/// A copy of the held-out sequence whose images after the first are not
/// images: it opens (calib, poses, times and frame 0 are fine, so the
/// study's checks pass) and fails once its other frames are read.
fn broken_copy(to: &Path) {
    let from = heldout();
    std::fs::create_dir_all(to.join("image_2")).unwrap();
    for f in ["calib.txt", "poses.txt", "times.txt"] {
        std::fs::copy(from.join(f), to.join(f)).unwrap();
    }
    for e in std::fs::read_dir(from.join("image_2")).unwrap() {
        let e = e.unwrap();
        if e.file_name() == "000000.png" {
            std::fs::copy(e.path(), to.join("image_2").join(e.file_name())).unwrap();
        } else {
            std::fs::write(to.join("image_2").join(e.file_name()), b"not a png").unwrap();
        }
    }
}

#[test]
fn a_failing_sequence_and_a_failing_run_are_reported_and_the_others_still_run() {
    let dir = tempfile::tempdir().unwrap();
    let broken = dir.path().join("broken");
    broken_copy(&broken);
    let text = format!(
        "configurations = [\"no-adaptation\", \"bad-size\"]\n\
         [[configuration]]\nname = \"bad-size\"\nargs = [\"--size\", \"100x100\"]\n\
         [[sequence]]\npath = \"{}\"\nframes = 3\n\
         [[sequence]]\npath = \"{}\"\nframes = 3\n",
        broken.display(),
        heldout().display()
    );
    let cfg = write(dir.path(), "study.toml", &text);
    let work = dir.path().join("work");
    let o = study(&cfg, &work, &["--jobs", "2"]);
    assert!(o.ok, "{}", o.stderr);
    assert!(o.stdout.contains("4 runs (0 reused, 3 failed)"), "{}", o.stdout);
    let report = std::fs::read_to_string(work.join("report.md")).unwrap();
    assert!(report.contains("## Failed"), "{report}");
    assert!(report.contains("broken") && report.contains("Invalid PNG signature"), "the broken sequence's error is missing:\n{report}");
    assert!(report.contains("multiples of 32"), "the failing run's error is missing:\n{report}");
    let results: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(work.join("report/results.json")).unwrap()).unwrap();
    let good = results["runs"].as_array().unwrap().iter().find(|r| r["sequence"] == "street-heldout-901" && r["configuration"] == "no-adaptation").unwrap();
    let ate = good["metrics"]["ate_rmse_m"].as_f64().unwrap();
    assert!(ate.is_finite() && ate < 1.0, "ATE {ate}");
}

#[test]
fn a_study_rerun_from_scratch_gives_the_same_bytes_and_a_rerun_reuses_finished_runs() {
    let dir = tempfile::tempdir().unwrap();
    let text = format!("configurations = [\"no-adaptation\", \"full\"]\n[[sequence]]\npath = \"{}\"\nframes = 4\n", heldout().display());
    let cfg = write(dir.path(), "study.toml", &text);
    let (a, b) = (dir.path().join("a"), dir.path().join("b"));
    let oa = study(&cfg, &a, &["--jobs", "2"]);
    assert!(oa.ok, "{}", oa.stderr);
    let ob = study(&cfg, &b, &["--jobs", "1"]);
    assert!(ob.ok, "{}", ob.stderr);
    let files = ["results.json", "street-heldout-901-trajectory.svg", "street-heldout-901-error.svg", "street-heldout-901-keyframe.svg"];
    for f in files {
        let (x, y) = (std::fs::read(a.join("report").join(f)).unwrap(), std::fs::read(b.join("report").join(f)).unwrap());
        assert!(x == y, "{f} differs between two runs of the same study (jobs 2 and 1)");
    }
    let results = std::fs::read_to_string(a.join("report/results.json")).unwrap();
    assert!(results.contains("\"first-final-weights\""), "no depth rows: {results}");
    assert!(!results.contains("ms_per_frame"), "timings leaked into results.json");
    // Adaptation changed the first keyframe's depth; no adaptation did not.
    let v: serde_json::Value = serde_json::from_str(&results).unwrap();
    let abs_rel = |config: &str, which: &str| -> f64 {
        let run = v["runs"].as_array().unwrap().iter().find(|r| r["configuration"] == config).unwrap();
        run["metrics"]["depth"].as_array().unwrap().iter().find(|d| d["keyframe"] == which).unwrap()["median_scaled"]["abs_rel"].as_f64().unwrap()
    };
    assert_eq!(abs_rel("no-adaptation", "first"), abs_rel("no-adaptation", "first-final-weights"));
    assert_ne!(abs_rel("full", "first"), abs_rel("full", "first-final-weights"));
    // The same study again: nothing runs, the results are the same bytes.
    let oc = study(&cfg, &a, &[]);
    assert!(oc.ok, "{}", oc.stderr);
    assert!(oc.stdout.contains("2 runs (2 reused, 0 failed)"), "{}", oc.stdout);
    assert_eq!(std::fs::read_to_string(a.join("report/results.json")).unwrap(), results);
}
