//! Depth metrics against the Monodepth2-definition port in
//! tools/reference/evo_check.py, on real ground-truth depth (TUM fr1,
//! 7-Scenes, subsampled) with perturbed predictions in both prediction
//! formats (.npy float32 and 16-bit PNG) and all three crops.

use ovo::eval::depth::{Crop, DepthEvalOptions};
use ovo::eval::depth_dir::{evaluate_dirs, DepthFormat};
use serde_json::Value;

#[test]
fn depth_metrics_match_the_monodepth2_definition() {
    let dir = ovo_tests::fixtures().join("golden/eval/depth");
    let v: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("expected.json")).unwrap()).unwrap();
    let cases = v["cases"].as_array().unwrap();
    assert_eq!(cases.len(), 3);
    for case in cases {
        let name = case["name"].as_str().unwrap();
        let format = match case["format"].as_str().unwrap() {
            "kitti" => DepthFormat::Kitti,
            "tum" => DepthFormat::Tum,
            "nyu" => DepthFormat::Nyu,
            f => panic!("unknown format {f}"),
        };
        let crop = match case["crop"].as_str().unwrap() {
            "garg" => Crop::Garg,
            "eigen" => Crop::Eigen,
            _ => Crop::None,
        };
        assert_eq!(
            crop,
            format.default_crop(),
            "{name}: the format's default crop"
        );
        for (key, median_scaling) in [("median_scaling", true), ("no_scaling", false)] {
            let opts = DepthEvalOptions {
                min_depth: case["min_depth"].as_f64().unwrap(),
                max_depth: case["max_depth"].as_f64().unwrap(),
                crop,
                median_scaling,
            };
            let r = evaluate_dirs(
                &dir.join(name).join("gt"),
                &dir.join(name).join("pred"),
                format,
                None,
                &opts,
            )
            .unwrap_or_else(|e| panic!("{name}: {e:#}"));
            assert_eq!(r.images as u64, case["images"].as_u64().unwrap());
            let want = &case[key];
            let m = serde_json::to_value(r.metrics).unwrap();
            for k in [
                "abs_rel", "sq_rel", "rmse", "rmse_log", "log10", "a1", "a2", "a3",
            ] {
                let (got, exp) = (m[k].as_f64().unwrap(), want[k].as_f64().unwrap());
                let rel = (got - exp).abs() / exp.abs().max(1e-12);
                assert!(
                    rel < 1e-6,
                    "{name}/{key}/{k}: ovo {got:.10e}, reference {exp:.10e}"
                );
            }
        }
    }
}

#[test]
fn depth_evaluation_rejects_missing_and_bad_predictions() {
    let dir = ovo_tests::fixtures().join("golden/eval/depth");
    let opts = DepthEvalOptions {
        min_depth: 1e-3,
        max_depth: 10.0,
        crop: Crop::None,
        median_scaling: true,
    };
    // Predictions looked up by the ground truth's names: the TUM names are
    // not in the NYU prediction folder.
    let err = evaluate_dirs(
        &dir.join("tum/gt"),
        &dir.join("nyu/pred"),
        DepthFormat::Tum,
        None,
        &opts,
    )
    .err()
    .unwrap();
    assert!(format!("{err:#}").contains("no prediction for"), "{err:#}");
    let err = evaluate_dirs(
        &dir.join("tum/pred"),
        &dir.join("tum/pred"),
        DepthFormat::Tum,
        None,
        &opts,
    )
    .err()
    .unwrap();
    assert!(
        format!("{err:#}").contains("no ground-truth depth PNGs"),
        "{err:#}"
    );
}
