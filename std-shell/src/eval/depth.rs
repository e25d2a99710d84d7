//! Depth metrics as Monodepth2 (and Eigen et al.) define them: per image,
//! valid ground truth in (min, max) inside the chosen crop, optional median
//! scaling of the prediction (`median(gt) / median(pred)` over the valid
//! pixels), the prediction clamped to [min, max], then abs_rel, sq_rel,
//! rmse, rmse_log, log10 and delta < 1.25^n; the dataset score is the mean
//! of the per-image metrics.

// `!(x > 0.0)` is deliberate throughout: NaN must fail these checks.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use anyhow::{bail, Result};
use serde::Serialize;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Crop {
    None,
    /// Garg et al. (KITTI): rows 40.8 %..99.2 %, columns 3.6 %..96.4 %.
    Garg,
    /// Eigen et al. (NYU): rows 45..471, columns 41..601 of 480x640, scaled
    /// proportionally for other sizes.
    Eigen,
}

#[derive(Clone, Copy, Debug)]
pub struct DepthEvalOptions {
    pub min_depth: f64,
    pub max_depth: f64,
    pub crop: Crop,
    pub median_scaling: bool,
}

#[derive(Clone, Copy, Debug, Default, Serialize)]
pub struct DepthMetrics {
    pub abs_rel: f64,
    pub sq_rel: f64,
    pub rmse: f64,
    pub rmse_log: f64,
    pub log10: f64,
    pub a1: f64,
    pub a2: f64,
    pub a3: f64,
}

/// Per-image result: the metrics, the scale applied and the pixel count.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct ImageDepthResult {
    pub metrics: DepthMetrics,
    pub scale: f64,
    pub pixels: usize,
}

/// Row and column ranges `[r0, r1) x [c0, c1)` of the crop.
pub fn crop_window(crop: Crop, height: usize, width: usize) -> (usize, usize, usize, usize) {
    let (h, w) = (height as f64, width as f64);
    match crop {
        Crop::None => (0, height, 0, width),
        Crop::Garg => (
            (0.40810811 * h) as usize,
            (0.99189189 * h) as usize,
            (0.03594771 * w) as usize,
            (0.96405229 * w) as usize,
        ),
        Crop::Eigen => (
            (45.0 / 480.0 * h) as usize,
            (471.0 / 480.0 * h) as usize,
            (41.0 / 640.0 * w) as usize,
            (601.0 / 640.0 * w) as usize,
        ),
    }
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

/// Metrics for one image (row-major, metres; gt 0 or non-finite = invalid).
/// Fails on mismatched sizes, no valid pixel, or a non-finite or
/// non-positive prediction on a valid pixel.
pub fn evaluate_image(
    gt: &[f32],
    pred: &[f32],
    height: usize,
    width: usize,
    opts: &DepthEvalOptions,
) -> Result<ImageDepthResult> {
    if gt.len() != height * width || pred.len() != gt.len() {
        bail!(
            "depth sizes differ: gt {} values, prediction {}, image {}x{}",
            gt.len(),
            pred.len(),
            width,
            height
        );
    }
    let (r0, r1, c0, c1) = crop_window(opts.crop, height, width);
    let mut g = Vec::new();
    let mut p = Vec::new();
    for r in r0..r1 {
        for c in c0..c1 {
            let i = r * width + c;
            let gv = gt[i] as f64;
            if gv.is_finite() && gv > opts.min_depth && gv < opts.max_depth {
                let pv = pred[i] as f64;
                if !(pv.is_finite() && pv > 0.0) {
                    bail!(
                        "prediction {} at pixel ({}, {}) is not a positive depth",
                        pv,
                        c,
                        r
                    );
                }
                g.push(gv);
                p.push(pv);
            }
        }
    }
    if g.is_empty() {
        bail!(
            "no valid ground-truth depth in ({}, {}) m inside the crop",
            opts.min_depth,
            opts.max_depth
        );
    }
    let scale = if opts.median_scaling {
        median(&mut g.clone()) / median(&mut p.clone())
    } else {
        1.0
    };
    let n = g.len() as f64;
    let mut m = DepthMetrics::default();
    let (mut se, mut sel) = (0.0, 0.0);
    for (&gv, &pv) in g.iter().zip(&p) {
        let pv = (pv * scale).clamp(opts.min_depth, opts.max_depth);
        let thresh = (gv / pv).max(pv / gv);
        m.a1 += (thresh < 1.25) as u8 as f64;
        m.a2 += (thresh < 1.25 * 1.25) as u8 as f64;
        m.a3 += (thresh < 1.25 * 1.25 * 1.25) as u8 as f64;
        let d = gv - pv;
        se += d * d;
        let dl = gv.ln() - pv.ln();
        sel += dl * dl;
        m.abs_rel += d.abs() / gv;
        m.sq_rel += d * d / gv;
        m.log10 += (gv.log10() - pv.log10()).abs();
    }
    m.a1 /= n;
    m.a2 /= n;
    m.a3 /= n;
    m.abs_rel /= n;
    m.sq_rel /= n;
    m.log10 /= n;
    m.rmse = (se / n).sqrt();
    m.rmse_log = (sel / n).sqrt();
    Ok(ImageDepthResult {
        metrics: m,
        scale,
        pixels: g.len(),
    })
}

/// Mean of per-image metrics.
pub fn mean_metrics(results: &[ImageDepthResult]) -> DepthMetrics {
    let n = results.len().max(1) as f64;
    let mut m = DepthMetrics::default();
    for r in results {
        let x = &r.metrics;
        m.abs_rel += x.abs_rel / n;
        m.sq_rel += x.sq_rel / n;
        m.rmse += x.rmse / n;
        m.rmse_log += x.rmse_log / n;
        m.log10 += x.log10 / n;
        m.a1 += x.a1 / n;
        m.a2 += x.a2 / n;
        m.a3 += x.a3 / n;
    }
    m
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn median_scaling_removes_a_global_scale() {
        let gt: Vec<f32> = (0..100).map(|i| 1.0 + i as f32 * 0.05).collect();
        let pred: Vec<f32> = gt.iter().map(|v| v * 0.2).collect();
        let opts = DepthEvalOptions {
            min_depth: 1e-3,
            max_depth: 80.0,
            crop: Crop::None,
            median_scaling: true,
        };
        let r = evaluate_image(&gt, &pred, 10, 10, &opts).unwrap();
        assert!((r.scale - 5.0).abs() < 1e-5);
        assert!(r.metrics.abs_rel < 1e-6 && r.metrics.a1 == 1.0);
        let bad: Vec<f32> = gt.iter().map(|_| f32::NAN).collect();
        assert!(evaluate_image(&gt, &bad, 10, 10, &opts).is_err());
    }

    #[test]
    fn crops_match_their_papers_at_native_size() {
        assert_eq!(crop_window(Crop::Garg, 375, 1242), (153, 371, 44, 1197));
        assert_eq!(crop_window(Crop::Eigen, 480, 640), (45, 471, 41, 601));
    }
}
