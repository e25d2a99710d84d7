//! ovo's depth filter replays the measurement sequences of the SVO reference
//! port (`tools/reference/svo_filter.py`, float64 with float32 storage) and
//! must reproduce every seed state to 1e-6 relative.
//!
//! Regenerate the fixture with `venv/bin/python tools/reference/svo_filter.py`.

use ovo_core::refine::filter::{
    compute_tau, px_error_angle, DepthFilter, FilterConfig, FilterParams, Measurement, MeasurementError, Seed,
    SeedStatus, UpdateRejected,
};
use serde_json::Value;

const REL_TOL: f64 = 1e-6;

fn fixture() -> Value {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../fixtures/golden/filter/sequences.json");
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("cannot read {path}: {e}"));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{path} is not JSON: {e}"))
}

fn f32_hex(v: &Value) -> f32 {
    let s = v.as_str().unwrap_or_else(|| panic!("expected a hex string, got {v}"));
    f32::from_bits(u32::from_str_radix(s, 16).unwrap_or_else(|e| panic!("bad f32 hex {s}: {e}")))
}

fn f64_hex(v: &Value) -> f64 {
    let s = v.as_str().unwrap_or_else(|| panic!("expected a hex string, got {v}"));
    f64::from_bits(u64::from_str_radix(s, 16).unwrap_or_else(|e| panic!("bad f64 hex {s}: {e}")))
}

fn vec3(v: &Value) -> [f32; 3] {
    let a = v.as_array().expect("a 3-vector");
    assert_eq!(a.len(), 3);
    [f32_hex(&a[0]), f32_hex(&a[1]), f32_hex(&a[2])]
}

fn state(v: &Value) -> Seed {
    Seed {
        a: f32_hex(&v["a"]),
        b: f32_hex(&v["b"]),
        mu: f32_hex(&v["mu"]),
        sigma2: f32_hex(&v["sigma2"]),
        z_range: f32_hex(&v["z_range"]),
    }
}

/// Tracks the worst relative error and how many values were bit-identical.
#[derive(Default)]
struct Agreement {
    worst: f64,
    exact: usize,
    total: usize,
    /// Non-identical values other than the f64 `tau_range`.
    inexact_f32: usize,
}

impl Agreement {
    fn check(&mut self, what: &str, got: f64, want: f64) {
        let rel = if want == 0.0 { got.abs() } else { ((got - want) / want).abs() };
        assert!(rel <= REL_TOL, "{what}: ovo {got:e} vs reference {want:e} (relative {rel:e})");
        self.worst = self.worst.max(rel);
        self.total += 1;
        if got.to_bits() == want.to_bits() {
            self.exact += 1;
        } else if !what.ends_with("tau_range") && what != "px_error_angle" {
            self.inexact_f32 += 1;
        }
    }

    fn seed(&mut self, what: &str, got: &Seed, want: &Seed) {
        for (name, g, w) in [
            ("a", got.a, want.a),
            ("b", got.b, want.b),
            ("mu", got.mu, want.mu),
            ("sigma2", got.sigma2, want.sigma2),
            ("z_range", got.z_range, want.z_range),
        ] {
            self.check(&format!("{what} {name}"), g as f64, w as f64);
        }
    }
}

fn status_name(s: SeedStatus) -> &'static str {
    match s {
        SeedStatus::Updating => "updating",
        SeedStatus::Converged => "converged",
        SeedStatus::Diverged => "diverged",
    }
}

fn error_name(e: MeasurementError) -> &'static str {
    match e {
        MeasurementError::NonFinite => "non_finite",
        MeasurementError::BehindCamera => "behind_camera",
        MeasurementError::NoBaseline => "no_baseline",
        MeasurementError::Degenerate => "degenerate",
    }
}

#[test]
fn filter_defaults_match_the_reference_parameters() {
    let doc = fixture();
    let p = &doc["params"];
    let d = FilterParams::default();
    assert_eq!(p["prior_a"].as_f64(), Some(d.prior_a as f64));
    assert_eq!(p["prior_b"].as_f64(), Some(d.prior_b as f64));
    assert_eq!(p["convergence_ratio"].as_f64(), Some(d.convergence_ratio as f64));
    assert_eq!(p["eta_outlier"].as_f64().map(|v| v as f32), Some(d.eta_outlier));
}

#[test]
fn filter_replays_svo_reference_sequences_to_1e6() {
    let doc = fixture();
    let params = FilterParams::default();
    let focal = doc["focal_px"].as_f64().expect("focal_px") as f32;
    let angle = px_error_angle(focal);
    let mut agree = Agreement::default();
    agree.check("px_error_angle", angle, f64_hex(&doc["px_error_angle"]));

    let sequences = doc["sequences"].as_array().expect("sequences");
    assert!(sequences.len() >= 4, "fixture holds {} sequences", sequences.len());
    let mut outcomes = std::collections::BTreeMap::<String, usize>::new();
    let mut statuses = std::collections::BTreeMap::<String, usize>::new();
    for seq in sequences {
        let name = seq["name"].as_str().expect("name");
        let ray = vec3(&seq["ray"]);
        let mut seed = Seed::from_prior(f32_hex(&seq["prior_depth"]), f32_hex(&seq["prior_sigma"]), &params)
            .unwrap_or_else(|| panic!("{name}: prior refused"));
        agree.seed(&format!("{name} initial"), &seed, &state(&seq["initial_state"]));
        let config = FilterConfig { width: 1, height: 1, params };
        let mut memory = vec![0.0f32; DepthFilter::memory_len(&config).expect("len")];
        let mut image = DepthFilter::new(&config, &mut memory).expect("filter");
        image.init_from_prior(&[f32_hex(&seq["prior_depth"])], &[f32_hex(&seq["prior_sigma"])]).expect("prior");

        for (i, step) in seq["steps"].as_array().expect("steps").iter().enumerate() {
            let at = format!("{name} step {i}");
            let t = vec3(&step["t"]);
            let depth = f32_hex(&step["depth"]);
            let measured = Measurement::from_triangulation(ray, depth, t, angle);
            let outcome = step["outcome"].as_str().expect("outcome");
            *outcomes.entry(outcome.to_string()).or_default() += 1;
            match (&measured, step.get("measurement_error")) {
                (Err(e), Some(want)) => assert_eq!(error_name(*e), want.as_str().expect("error name"), "{at}"),
                (Err(e), None) => panic!("{at}: ovo refused the measurement ({e:?}), the reference did not"),
                (Ok(_), Some(want)) => panic!("{at}: the reference refused the measurement ({want}), ovo did not"),
                (Ok(m), None) => {
                    agree.check(&format!("{at} inv_depth"), m.inv_depth() as f64, f32_hex(&step["inv_depth"]) as f64);
                    agree.check(&format!("{at} tau2"), m.tau2() as f64, f32_hex(&step["tau2"]) as f64);
                    // computeTau itself, on the same unit bearing and range.
                    let v = [ray[0] as f64, ray[1] as f64, ray[2] as f64];
                    let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
                    let f = [v[0] / n, v[1] / n, v[2] / n];
                    let tt = [t[0] as f64, t[1] as f64, t[2] as f64];
                    let tau = compute_tau(tt, f, depth as f64 / f[2], angle);
                    agree.check(&format!("{at} tau_range"), tau, f64_hex(&step["tau_range"]));
                }
            }
            if outcome != "no_measurement" {
                // The update is fed the reference's measurement, so that it is
                // checked on its own; the state carries on from ovo's own.
                let m = Measurement::new(f32_hex(&step["inv_depth"]), f32_hex(&step["tau2"]))
                    .unwrap_or_else(|| panic!("{at}: fixture measurement refused"));
                let got = match seed.update(m, &params) {
                    Ok(()) => "updated",
                    Err(UpdateRejected::Settled) => "settled",
                    Err(UpdateRejected::Numerical) => "numerical",
                };
                assert_eq!(got, outcome, "{at}");
            }
            agree.seed(&at, &seed, &state(&step["state"]));
            if outcome != "no_measurement" {
                let m = Measurement::new(f32_hex(&step["inv_depth"]), f32_hex(&step["tau2"])).expect("measurement");
                // The same step through the keyframe filter's storage.
                let got = image.update_pixel(0, 0, m).expect("in image");
                assert_eq!(got.is_ok(), outcome == "updated", "{at} (filter)");
            }
            assert_eq!(image.seed(0), Some(seed), "{at}: the 1x1 filter and the seed disagree");
            let status = status_name(seed.status(&params));
            assert_eq!(status, step["status"].as_str().expect("status"), "{at}");
            *statuses.entry(status.to_string()).or_default() += 1;
        }
    }
    // The fixture must exercise every path it claims to.
    for key in ["updated", "settled", "no_measurement"] {
        assert!(outcomes.get(key).copied().unwrap_or(0) > 0, "fixture has no '{key}' step: {outcomes:?}");
    }
    assert!(statuses.get("converged").copied().unwrap_or(0) > 0, "no converged state: {statuses:?}");
    println!(
        "filter golden: {} values, worst relative error {:e}, {} bit-identical, {} f32 values not bit-identical; outcomes {outcomes:?}",
        agree.total, agree.worst, agree.exact, agree.inexact_f32
    );
}
