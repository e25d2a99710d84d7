//! `ovo run` end to end through its `run` entry point: trajectory files in
//! both formats that read back with as many finite poses as frames, a plot,
//! and clear errors for bad arguments and folders.

use ovo::cli::run::run;
use ovo::eval::trajectory::{read_kitti, read_tum};

fn args(v: &[&str]) -> Vec<String> {
    v.iter().map(|s| s.to_string()).collect()
}

fn scratch(name: &str) -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("ovo-run-{}-{}", name, std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

#[test]
fn run_writes_kitti_and_tum_trajectories_and_a_plot() {
    let seq = ovo_tests::fixtures().join("sequences/indoor-tum");
    let out = scratch("formats");
    let (kitti, tum, plot) = (out.join("t.kitti"), out.join("t.tum"), out.join("p.png"));
    let s = seq.to_str().unwrap();
    run(&args(&["run", "--sequence", s, "--flow", "gt", "--depth", "gt-noisy", "--frames", "12", "--out", kitti.to_str().unwrap(), "--format", "kitti"])).unwrap();
    run(&args(&["run", "--sequence", s, "--flow", "gt", "--depth", "gt-noisy", "--frames", "12", "--out", tum.to_str().unwrap(), "--format", "tum", "--eval", "--plot", plot.to_str().unwrap(), "--json"])).unwrap();
    let k = read_kitti(&kitti).unwrap();
    let t = read_tum(&tum).unwrap();
    assert_eq!((k.len(), t.len()), (12, 12));
    assert!(k.poses.iter().chain(&t.poses).all(|p| p.is_finite()));
    // Same run, same poses, whichever the format (TUM keeps 7 digits).
    for (a, b) in k.poses.iter().zip(&t.poses) {
        assert!(ovo::eval::trajectory::dist(&a.t, &b.t) < 1e-5);
    }
    assert!(std::fs::metadata(&plot).unwrap().len() > 100);
}

#[test]
fn run_rejects_bad_arguments_and_folders_with_clear_errors() {
    let seq = ovo_tests::fixtures().join("sequences/street-kitti");
    let s = seq.to_str().unwrap();
    let e = run(&args(&["run", "--sequence", s, "--flow", "gt", "--depth", "gt-noisy", "--frames", "1"])).unwrap_err().to_string();
    assert!(e.contains("at least 2 frames"), "{e}");
    let e = run(&args(&["run", "--sequence", s, "--flow", "gt", "--depth", "gt-noisy", "--plot", "x.png"])).unwrap_err().to_string();
    assert!(e.contains("--plot needs --eval"), "{e}");
    let e = run(&args(&["run", "--sequence", "/nonexistent/ovo-seq"])).unwrap_err().to_string();
    assert!(e.contains("/nonexistent/ovo-seq"), "{e}");
    let e = run(&args(&["run", "--sequence", s, "--flow", "net", "--depth", "gt"])).unwrap_err().to_string();
    assert!(e.contains("net"), "{e}");
    let e = run(&args(&["run", "--sequence", s, "--flow", "gt", "--depth", "gt-noisy", "--noise", "2"])).unwrap_err().to_string();
    assert!(e.contains("amplitude"), "{e}");
    // Network-mode options refused where they would mean nothing.
    let e = run(&args(&["run", "--sequence", s, "--flow", "gt", "--depth", "gt-noisy", "--keyframe-depths", "kd"])).unwrap_err().to_string();
    assert!(e.contains("--keyframe-depths needs network depth"), "{e}");
    let e = run(&args(&["run", "--sequence", s, "--flow", "gt", "--depth", "gt-noisy", "--prior-sigma-scale", "4"])).unwrap_err().to_string();
    assert!(e.contains("--prior-sigma-scale needs network depth"), "{e}");
    // The filter's patch is both modes' (ORACLE's exact runs use 0).
    for mode in [&["--flow", "gt", "--depth", "gt-noisy"][..], &[][..]] {
        let mut v = vec!["run", "--sequence", s, "--filter-patch-radius", "9"];
        v.extend_from_slice(mode);
        let e = run(&args(&v)).unwrap_err().to_string();
        assert!(e.contains("at most 8"), "{mode:?}: {e}");
    }
    for bad in ["0", "-1", "NaN", "inf"] {
        let flag = format!("--prior-sigma-scale={bad}");
        let e = run(&args(&["run", "--sequence", s, &flag])).unwrap_err().to_string();
        assert!(e.contains("--prior-sigma-scale must be a positive number"), "{bad}: {e}");
    }
}
