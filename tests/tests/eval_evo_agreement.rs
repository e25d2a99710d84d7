//! ovo's trajectory metrics against evo and the ported TUM / KITTI devkit
//! definitions, on the pairs of fixtures/golden/eval (written by
//! tools/reference/evo_check.py from real ground truth with perturbed
//! estimates). Agreement to 1e-6 relative.

use std::path::Path;

use ovo::eval::report::{evaluate, EvalOptions};
use ovo::eval::trajectory::{read_kitti, read_tum, Trajectory};
use ovo::eval::umeyama::Alignment;
use serde_json::Value;

const REL_TOL: f64 = 1e-6;

fn close(name: &str, got: f64, want: f64) {
    let rel = (got - want).abs() / want.abs().max(1e-12);
    assert!(
        rel <= REL_TOL,
        "{name}: ovo {got:.12e}, reference {want:.12e} (relative {rel:.2e})"
    );
}

fn num(v: &Value, key: &str) -> f64 {
    v[key]
        .as_f64()
        .unwrap_or_else(|| panic!("expected.json: missing number `{key}`"))
}

fn load(dir: &Path, file: &str, format: &str) -> Trajectory {
    let p = dir.join(file);
    match format {
        "kitti" => read_kitti(&p),
        _ => read_tum(&p),
    }
    .unwrap_or_else(|e| panic!("{e:#}"))
}

fn cases() -> (std::path::PathBuf, Vec<Value>) {
    let dir = ovo_tests::fixtures().join("golden/eval");
    let text = std::fs::read_to_string(dir.join("expected.json"))
        .expect("fixtures/golden/eval/expected.json");
    let v: Value = serde_json::from_str(&text).expect("expected.json is JSON");
    let cases = v["cases"].as_array().expect("cases").clone();
    assert!(
        cases.len() >= 6,
        "expected.json should hold the 6 reference pairs"
    );
    (dir, cases)
}

#[test]
fn ate_and_rpe_match_evo_for_every_alignment() {
    let (dir, cases) = cases();
    for case in &cases {
        let name = case["name"].as_str().unwrap();
        let format = case["format"].as_str().unwrap();
        let gt = load(&dir, case["gt"].as_str().unwrap(), format);
        let est = load(&dir, case["est"].as_str().unwrap(), format);
        for (align_name, align) in [
            ("sim3", Alignment::Sim3),
            ("se3", Alignment::Se3),
            ("scale", Alignment::Scale),
        ] {
            let want = &case["align"][align_name];
            let delta = case["rpe_seconds_delta"].as_f64().unwrap_or(1.0);
            let opts = EvalOptions {
                align,
                rpe_delta_s: delta,
                ..EvalOptions::default()
            };
            let r = evaluate(&gt, &est, &opts).unwrap_or_else(|e| panic!("{name}: {e:#}"));
            let tag = |m: &str| format!("{name}/{align_name}/{m}");
            if let Some(n) = case["associated"].as_u64() {
                assert_eq!(r.poses as u64, n, "{}", tag("associated poses"));
            }
            close(&tag("ate_rmse"), r.ate.rmse, num(want, "ate_rmse"));
            close(&tag("ate_mean"), r.ate.mean, num(want, "ate_mean"));
            close(&tag("ate_median"), r.ate.median, num(want, "ate_median"));
            close(&tag("ate_max"), r.ate.max, num(want, "ate_max"));
            close(
                &tag("rpe_frame_trans"),
                r.rpe_frame.trans.rmse,
                num(want, "rpe_frame_trans_rmse"),
            );
            close(
                &tag("rpe_frame_rot"),
                r.rpe_frame.rot_deg.rmse,
                num(want, "rpe_frame_rot_rmse_deg"),
            );
            if let Some(sec) = want.get("rpe_second") {
                let got = r
                    .rpe_second
                    .as_ref()
                    .unwrap_or_else(|| panic!("{}: {:?}", tag("rpe_second"), r.rpe_second_note));
                assert_eq!(
                    got.trans.count as u64,
                    sec["pairs"].as_u64().unwrap(),
                    "{}",
                    tag("rpe_second pairs")
                );
                close(
                    &tag("rpe_second_trans"),
                    got.trans.rmse,
                    num(sec, "trans_rmse"),
                );
                close(
                    &tag("rpe_second_rot"),
                    got.rot_deg.rmse,
                    num(sec, "rot_rmse_deg"),
                );
            }
        }
    }
}

#[test]
fn kitti_devkit_metric_matches_the_dfvo_port() {
    let (dir, cases) = cases();
    let mut saw_shortened = false;
    let mut saw_standard = false;
    for case in &cases {
        let name = case["name"].as_str().unwrap();
        let format = case["format"].as_str().unwrap();
        let gt = load(&dir, case["gt"].as_str().unwrap(), format);
        let est = load(&dir, case["est"].as_str().unwrap(), format);
        let r = evaluate(&gt, &est, &EvalOptions::default()).unwrap();
        let k = r
            .kitti
            .unwrap_or_else(|| panic!("{name}: {:?}", r.kitti_note));
        let want = &case["kitti"];
        assert_eq!(
            k.segments as u64,
            want["segments"].as_u64().unwrap(),
            "{name}: segments"
        );
        assert_eq!(
            k.shortened,
            want["shortened"].as_bool().unwrap(),
            "{name}: shortened"
        );
        saw_shortened |= k.shortened;
        saw_standard |= !k.shortened;
        close(
            &format!("{name}/t_err"),
            k.t_err_percent,
            num(want, "t_err_percent"),
        );
        close(
            &format!("{name}/r_err"),
            k.r_err_deg_per_100m,
            num(want, "r_err_deg_per_100m"),
        );
        close(
            &format!("{name}/path_length"),
            k.path_length_m,
            num(want, "path_length_m"),
        );
        close(&format!("{name}/scale"), k.scale, num(want, "scale"));
    }
    assert!(
        saw_shortened && saw_standard,
        "fixtures must cover both standard and shortened segments"
    );
}
