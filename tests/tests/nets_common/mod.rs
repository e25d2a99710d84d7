//! Shared by the `nets_*` tests: running the fixture cases of
//! `fixtures/golden/nets/` (written by `tools/reference/models.py`).
#![allow(dead_code)]

use std::collections::BTreeMap;
use std::path::PathBuf;

use ovo::weights::{self, Tensor};

pub fn nets_dir() -> PathBuf {
    ovo_tests::fixtures().join("golden").join("nets")
}

/// The io file of a case: inputs, float64 outputs, loss weights, gradients.
pub fn io(case: &str) -> BTreeMap<String, Tensor<f64>> {
    weights::read_f64(&nets_dir().join(format!("{case}_io.safetensors"))).expect("fixture io file")
}

pub fn f32s(t: &Tensor<f64>) -> Vec<f32> {
    t.data.iter().map(|&v| v as f32).collect()
}

/// `max |got - want| / max |want|` over the elements.
pub fn rel_err(got: &[f32], want: &[f64]) -> f64 {
    assert_eq!(got.len(), want.len(), "length");
    let scale = want.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    let err = got.iter().zip(want).fold(0.0f64, |m, (&g, &w)| m.max((g as f64 - w).abs()));
    if scale == 0.0 {
        err
    } else {
        err / scale
    }
}
