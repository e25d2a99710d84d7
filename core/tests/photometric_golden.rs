//! ovo's photometric kernels against the PyTorch float64 reference
//! (`tools/reference/photometric.py`, fixture `fixtures/golden/photometric/cases.json`).
//!
//! Tolerances (f32 kernels vs float64 autograd of the same computation; the
//! reference only accepts draws where every discrete decision is at least
//! 1e-4 from its threshold, so f32 and f64 must agree on them exactly):
//! status: identical; residuals and loss: 1e-5 absolute + 1e-5 relative;
//! Jacobians: 1e-4 of the row's largest entry + 1e-3 relative; gradients to
//! image t, image k and Gamma: 1e-6 absolute + 1e-4 relative; gradients to
//! rho and the pose increment: 1e-4 of the largest entry + 1e-3 relative.
//! (The pose-increment and rho entries go through the image gradient, a
//! difference of f32 pixel values times f32 warp derivatives, whence the
//! looser bound.)

use ovo_core::refine::photometric::*;
use serde_json::Value;

fn floats(v: &Value, key: &str) -> Vec<f32> {
    v[key].as_array().unwrap_or_else(|| panic!("missing {key}")).iter().map(|x| x.as_f64().unwrap() as f32).collect()
}

fn wide(v: &Value, key: &str) -> Vec<f64> {
    v[key].as_array().unwrap_or_else(|| panic!("missing {key}")).iter().map(|x| x.as_f64().unwrap()).collect()
}

/// Asserts `|got - want| <= atol + rtol |want|`, naming the first failure; returns the worst error.
fn close(what: &str, got: &[f32], want: &[f64], atol: f64, rtol: f64) -> f64 {
    assert_eq!(got.len(), want.len(), "{what}: length");
    let mut worst = 0.0f64;
    for (i, (g, w)) in got.iter().zip(want).enumerate() {
        let err = (*g as f64 - w).abs();
        assert!(err <= atol + rtol * w.abs(), "{what}[{i}]: got {g}, want {w} (err {err:e})");
        worst = worst.max(err);
    }
    worst
}

fn max_abs(x: &[f64]) -> f64 {
    x.iter().fold(0.0, |m, v| m.max(v.abs()))
}

#[test]
fn photometric_kernels_match_pytorch_float64() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../fixtures/golden/photometric/cases.json");
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{path}: {e} (regenerate: venv/bin/python tools/reference/photometric.py)"));
    let doc: Value = serde_json::from_str(&text).unwrap();
    assert_eq!(doc["edge_slack"].as_f64().unwrap() as f32, EDGE_SLACK, "fixture made with another EDGE_SLACK");
    let cases = doc["cases"].as_array().unwrap();
    assert!(cases.len() >= 3);
    for case in cases {
        let name = case["name"].as_str().unwrap();
        let e = &case["expected"];
        let u = |k: &str| case[k].as_u64().unwrap() as usize;
        let params = PhotometricParams {
            channels: u("channels"),
            height: u("height"),
            width: u("width"),
            gamma: match case["gamma_layout"].as_str().unwrap() {
                "shared" => GammaLayout::Shared,
                "per_channel" => GammaLayout::PerChannel,
                other => panic!("{name}: unknown gamma layout {other}"),
            },
            min_depth: case["min_depth"].as_f64().unwrap() as f32,
        };
        let l = params.lengths().unwrap();
        let c = floats(case, "camera");
        let cam = Camera { fx: c[0], fy: c[1], cx: c[2], cy: c[3] };
        let pose: Pose = floats(case, "pose").try_into().unwrap();
        let (ik, it, rho, gamma) = (floats(case, "image_k"), floats(case, "image_t"), floats(case, "inv_depth"), floats(case, "gamma"));
        let inp = PhotometricInputs { image_k: &ik, image_t: &it, inv_depth: &rho, gamma: &gamma };

        let (mut res, mut st, mut jac) = (vec![0.0; l.image], vec![PixelStatus::Valid; l.pixels], vec![0.0; l.jacobian]);
        let valid = photometric_residuals(&params, &cam, &pose, &inp, &mut res, &mut st, Some(&mut jac)).unwrap();
        let want_status: Vec<u8> = e["status"].as_array().unwrap().iter().map(|v| v.as_u64().unwrap() as u8).collect();
        let got_status: Vec<u8> = st.iter().map(|s| *s as u8).collect();
        assert_eq!(got_status, want_status, "{name}: status");
        assert_eq!(valid, e["valid_pixels"].as_u64().unwrap() as usize, "{name}: valid pixels");
        for code in 1..=3u8 {
            assert!(want_status.contains(&code), "{name}: the fixture should exercise status {code}");
        }
        let r_err = close(&format!("{name} residuals"), &res, &wide(e, "residuals"), 1e-5, 1e-5);
        let want_j = wide(e, "jacobians");
        let mut j_err = 0.0f64;
        for (i, (g, w)) in jac.chunks_exact(JACOBIAN_LEN).zip(want_j.chunks_exact(JACOBIAN_LEN)).enumerate() {
            let err = close(&format!("{name} jacobian row {i}"), g, w, 1e-4 * max_abs(w), 1e-3);
            j_err = j_err.max(err / max_abs(w).max(1e-30));
        }

        let v = laplacian_nll(&params, &cam, &pose, &inp).unwrap();
        close(&format!("{name} loss"), &[v.mean], &[e["loss"].as_f64().unwrap()], 1e-5, 1e-5);
        let (mut dit, mut dik, mut drho, mut dg, mut dxi) = (vec![0.0; l.image], vec![0.0; l.image], vec![0.0; l.pixels], vec![0.0; l.gamma], [0.0f32; 6]);
        let grads = NllGradients { image_t: Some(&mut dit), image_k: Some(&mut dik), inv_depth: Some(&mut drho), gamma: Some(&mut dg), pose: Some(&mut dxi) };
        laplacian_nll_backward(&params, &cam, &pose, &inp, 1.0, grads).unwrap();
        close(&format!("{name} d image_t"), &dit, &wide(e, "d_image_t"), 1e-6, 1e-4);
        close(&format!("{name} d image_k"), &dik, &wide(e, "d_image_k"), 1e-6, 1e-4);
        close(&format!("{name} d gamma"), &dg, &wide(e, "d_gamma"), 1e-6, 1e-4);
        let want_rho = wide(e, "d_inv_depth");
        close(&format!("{name} d rho"), &drho, &want_rho, 1e-4 * max_abs(&want_rho), 1e-3);
        let want_xi = wide(e, "d_pose");
        let xi_err = close(&format!("{name} d xi"), &dxi, &want_xi, 1e-4 * max_abs(&want_xi), 1e-3);
        eprintln!(
            "{name}: {valid} valid, worst residual error {r_err:e}, worst jacobian error {j_err:e} (of the row max), worst d xi error {xi_err:e}, loss {} vs {}",
            v.mean,
            e["loss"]
        );
    }
}
