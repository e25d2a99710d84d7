//! `ovo eval` and `ovo eval-depth` end to end through their `run_*`
//! entry points: reports, plots, aligned-trajectory output and clear
//! errors for bad input.

use ovo::cli::eval::{run_eval, run_eval_depth};
use ovo::eval::trajectory::{read_kitti, read_tum};

fn args(v: &[&str]) -> Vec<String> {
    v.iter().map(|s| s.to_string()).collect()
}

fn scratch(name: &str) -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("ovo-cli-{}-{}", name, std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

#[test]
fn eval_writes_a_plot_and_the_aligned_estimate() {
    let f = ovo_tests::fixtures().join("golden/eval");
    let out = scratch("eval");
    let plot = out.join("plot.png");
    let aligned = out.join("aligned.txt");
    run_eval(&args(&[
        "eval",
        "--gt",
        f.join("kitti06_gt.txt").to_str().unwrap(),
        "--est",
        f.join("kitti06_drift_est.txt").to_str().unwrap(),
        "--format",
        "kitti",
        "--json",
        "--plot",
        plot.to_str().unwrap(),
        "--plot-size",
        "200",
        "--write-aligned",
        aligned.to_str().unwrap(),
    ]))
    .unwrap();
    let img = ovo::imageio::read_rgb8(&plot).unwrap();
    assert_eq!((img.width, img.height), (200, 200));
    let green = img.data.chunks(3).filter(|p| p == &[0, 170, 60]).count();
    let black = img.data.chunks(3).filter(|p| p == &[0, 0, 0]).count();
    assert!(green > 100 && black > 30, "both trajectories drawn (the dashed ground truth partly under the estimate) ({green} green, {black} black pixels)");
    // The aligned estimate lies close to the ground truth (ATE ~0.24 m on a 60 m drive).
    let gt = read_kitti(&f.join("kitti06_gt.txt")).unwrap();
    let al = read_kitti(&aligned).unwrap();
    assert_eq!(al.len(), gt.len());
    let worst = gt
        .poses
        .iter()
        .zip(&al.poses)
        .map(|(g, a)| ovo::eval::trajectory::dist(&g.t, &a.t))
        .fold(0.0, f64::max);
    assert!(worst < 1.0, "aligned estimate is {worst} m off at worst");
    std::fs::remove_dir_all(&out).ok();
}

#[test]
fn eval_tum_round_trips_through_the_tum_writer() {
    let f = ovo_tests::fixtures().join("golden/eval");
    let out = scratch("eval-tum");
    let aligned = out.join("aligned.txt");
    run_eval(&args(&[
        "eval",
        "--gt",
        f.join("7scenes_gt.txt").to_str().unwrap(),
        "--est",
        f.join("7scenes_noise_est.txt").to_str().unwrap(),
        "--format",
        "tum",
        "--align",
        "se3",
        "--write-aligned",
        aligned.to_str().unwrap(),
    ]))
    .unwrap();
    let t = read_tum(&aligned).unwrap();
    assert_eq!(t.len(), 100, "every other frame was estimated");
    std::fs::remove_dir_all(&out).ok();
}

#[test]
fn eval_reports_bad_input_clearly() {
    let f = ovo_tests::fixtures().join("golden/eval");
    let out = scratch("eval-bad");
    let bad = out.join("bad.txt");
    std::fs::write(&bad, "1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 0 0 1 0 0 0 0 1 nan\n").unwrap();
    let e = run_eval(&args(&[
        "eval",
        "--gt",
        f.join("kitti06_gt.txt").to_str().unwrap(),
        "--est",
        bad.to_str().unwrap(),
        "--format",
        "kitti",
    ]))
    .err()
    .unwrap();
    assert!(format!("{e:#}").contains("bad.txt:2"), "{e:#}");
    std::fs::write(&bad, "1 0 0 0 0 1 0 0 0 0 1 0\n").unwrap();
    let e = run_eval(&args(&[
        "eval",
        "--gt",
        f.join("kitti06_gt.txt").to_str().unwrap(),
        "--est",
        bad.to_str().unwrap(),
        "--format",
        "kitti",
    ]))
    .err()
    .unwrap();
    assert!(
        format!("{e:#}").contains("51 poses, the estimate 1"),
        "{e:#}"
    );
    let e = run_eval(&args(&[
        "eval", "--gt", "x", "--est", "y", "--format", "euroc",
    ]))
    .err()
    .unwrap();
    assert!(format!("{e}").contains("euroc"), "{e}");
    std::fs::remove_dir_all(&out).ok();
}

#[test]
fn eval_depth_runs_on_the_reference_folders() {
    let d = ovo_tests::fixtures().join("golden/eval/depth/kitti");
    run_eval_depth(&args(&[
        "eval-depth",
        "--gt",
        d.join("gt").to_str().unwrap(),
        "--pred",
        d.join("pred").to_str().unwrap(),
        "--format",
        "kitti",
        "--json",
    ]))
    .unwrap();
    let e = run_eval_depth(&args(&[
        "eval-depth",
        "--gt",
        d.join("gt").to_str().unwrap(),
        "--pred",
        d.join("pred").to_str().unwrap(),
        "--min-depth",
        "5",
        "--max-depth",
        "2",
    ]))
    .err()
    .unwrap();
    assert!(format!("{e:#}").contains("--min-depth"), "{e:#}");
}

/// A collapsed `ovo run` of KITTI 06 once printed a KITTI scale of
/// 1.6e-104: an estimate that does not move, or whose extent is a millionth
/// or a million times the ground truth's, is now an error that says so.
#[test]
fn eval_of_a_degenerate_estimate_says_degenerate_instead_of_a_number() {
    use ovo::eval::se3::Pose;
    use ovo::eval::trajectory::{write_kitti, Trajectory};
    let f = ovo_tests::fixtures().join("golden/eval");
    let gt_path = f.join("kitti06_gt.txt");
    let gt = read_kitti(&gt_path).unwrap();
    let out = scratch("degenerate");
    let scaled = |s: f64| Trajectory { stamps: None, poses: gt.poses.iter().map(|p| Pose { r: p.r, t: p.t.map(|v| v * s) }).collect() };
    let cases = [
        ("static", Trajectory { stamps: None, poses: vec![Pose::IDENTITY; gt.poses.len()] }, "does not move"),
        ("collapsed", scaled(1e-104), "collapsed"),
        ("diverged", scaled(1e9), "diverged"),
    ];
    for (name, est, want) in cases {
        let p = out.join(format!("{name}.txt"));
        write_kitti(&p, &est).unwrap();
        for align in ["sim3", "se3", "scale"] {
            let e = run_eval(&args(&["eval", "--gt", gt_path.to_str().unwrap(), "--est", p.to_str().unwrap(), "--format", "kitti", "--align", align]))
                .expect_err("a degenerate estimate must not be scored");
            let e = format!("{e:#}");
            assert!(e.contains("degenerate estimate") && e.contains(want), "{name} ({align}): {e}");
        }
    }
    // A poor but real estimate (a tenth of the scale) is still scored.
    let p = out.join("small.txt");
    write_kitti(&p, &scaled(0.1)).unwrap();
    run_eval(&args(&["eval", "--gt", gt_path.to_str().unwrap(), "--est", p.to_str().unwrap(), "--format", "kitti"])).unwrap();
}
