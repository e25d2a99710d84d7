//! The fuzz targets of `ovo_tests::fuzz`, each for a bounded number of
//! executions (seed 1, deterministic): no panic, no hang, no broken
//! invariant. `docs/robustness.md` ("Fuzzing") has the numbers of these
//! runs and of a longer one; `ovo-fuzz` runs any target for longer.

use ovo_tests::fuzz::{self, Options};

/// Executions per target in CI: a few seconds each on one core.
fn ci_execs(name: &str) -> u64 {
    match name {
        "odometry" => 120,
        "weights-load" => 1500,
        "kitti-poses" | "tum-intrinsics" | "tum-depth" | "png" | "depth-png" => 6000,
        _ => 10000,
    }
}

fn fuzz_target(name: &str) {
    let target = fuzz::find_target(name).unwrap_or_else(|| panic!("no fuzz target `{name}`"));
    let crash_dir = std::path::PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("fuzz-crashes");
    let opts = Options::new(ci_execs(name), 1, crash_dir);
    let r = fuzz::run(&target, &opts).unwrap_or_else(|e| panic!("{name}: {e:#}"));
    eprintln!("{name}: {} executions in {:.1} s, corpus {}, {} outcomes", r.execs, r.seconds, r.corpus, r.outcomes);
    assert_eq!(r.execs, opts.execs, "{name}: stopped early");
    let crashes: Vec<String> = r.crashes.iter().map(|c| format!("{} ({} bytes): {}", c.input.display(), c.len, c.message)).collect();
    assert!(crashes.is_empty(), "{name}: {} crash(es):\n{}", crashes.len(), crashes.join("\n"));
    // The mutations reach past the first check: more than one outcome.
    assert!(r.outcomes > 3, "{name}: only {} distinct outcomes", r.outcomes);
}

macro_rules! fuzz_tests {
    ($($test:ident => $name:literal),* $(,)?) => {
        $(#[test] fn $test() { fuzz_target($name); })*
        const TESTED: &[&str] = &[$($name),*];
    };
}

fuzz_tests! {
    fuzz_png => "png",
    fuzz_jpeg => "jpeg",
    fuzz_depth_png => "depth-png",
    fuzz_flow_png => "flow-png",
    fuzz_npy => "npy",
    fuzz_kitti_calib => "kitti-calib",
    fuzz_kitti_times => "kitti-times",
    fuzz_kitti_poses => "kitti-poses",
    fuzz_tum_rgb => "tum-rgb",
    fuzz_tum_depth => "tum-depth",
    fuzz_tum_groundtruth => "tum-groundtruth",
    fuzz_tum_intrinsics => "tum-intrinsics",
    fuzz_7scenes_pose => "7scenes-pose",
    fuzz_matches => "matches",
    fuzz_points => "points",
    fuzz_intrinsics => "intrinsics",
    fuzz_weights_read => "weights-read",
    fuzz_weights_load => "weights-load",
    fuzz_eval_kitti => "eval-kitti",
    fuzz_eval_tum => "eval-tum",
    fuzz_sidecar => "sidecar",
    fuzz_odometry => "odometry",
}

#[test]
fn every_target_runs_in_ci() {
    let all: Vec<&str> = fuzz::all_targets().iter().map(|t| t.name).collect();
    assert_eq!(all, TESTED, "add the new target to fuzz_tests!");
}

#[test]
fn a_crash_is_found_minimised_and_saved() {
    // A target with a planted bug: the engine must find it from a seed
    // that does not crash, minimise the input and save it.
    let target = fuzz::Target {
        name: "planted",
        about: "panics on a NaN field",
        setup: |_| {
            Ok(fuzz::Harness {
                kind: fuzz::Kind::Text,
                seeds: vec![b"1 2 3\n4 5 6\n".to_vec()],
                max_len: 1024,
                exec: Box::new(|d| {
                    let text = String::from_utf8_lossy(d);
                    let v: Vec<f64> = text.split_whitespace().filter_map(|t| t.parse().ok()).collect();
                    assert!(!v.iter().any(|x| x.is_nan()), "NaN reached the parser's user");
                    Ok(format!("{} numbers", v.len()))
                }),
            })
        },
    };
    let dir = std::path::PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("fuzz-planted");
    let _ = std::fs::remove_dir_all(&dir);
    let r = fuzz::run(&target, &Options::new(5000, 1, dir.clone())).unwrap();
    assert_eq!(r.crashes.len(), 1, "{:?}", r.crashes);
    let c = &r.crashes[0];
    assert!(c.message.contains("NaN reached"), "{}", c.message);
    let saved = std::fs::read(&c.input).unwrap();
    assert_eq!(saved.len(), c.len);
    assert!(saved.len() <= 4, "not minimised: {:?}", String::from_utf8_lossy(&saved));
    assert!(fuzz::replay(&target, &saved).unwrap().is_err());
}
