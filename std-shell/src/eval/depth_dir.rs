//! Depth evaluation of a folder of predictions against a folder of
//! ground-truth PNGs (what `ovo eval-depth` runs).
//!
//! Prediction format: for each ground-truth `NAME.png`, the prediction is
//! `NAME.npy` (float32 metres, shape HxW, C order) or else `NAME.png`
//! (uint16, `pred_per_metre` units per metre). A prediction of another size
//! is resized bilinearly to the ground truth's.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use serde::Serialize;

use super::depth::{evaluate_image, mean_metrics, Crop, DepthEvalOptions, DepthMetrics};
use crate::imageio::{self, Image};

/// Dataset conventions of the ground-truth PNGs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DepthFormat {
    /// metres * 256; Garg crop, 80 m cap.
    Kitti,
    /// metres * 5000; no crop, 10 m cap.
    Tum,
    /// millimetres, 65535 invalid, files `*.depth.png`; no crop, 10 m cap.
    SevenScenes,
    /// millimetres; Eigen crop, 10 m cap.
    Nyu,
}

impl DepthFormat {
    pub fn per_metre(self) -> f32 {
        match self {
            DepthFormat::Kitti => 256.0,
            DepthFormat::Tum => 5000.0,
            DepthFormat::SevenScenes | DepthFormat::Nyu => 1000.0,
        }
    }
    pub fn invalid(self) -> Option<u16> {
        if self == DepthFormat::SevenScenes {
            Some(65535)
        } else {
            None
        }
    }
    pub fn default_crop(self) -> Crop {
        match self {
            DepthFormat::Kitti => Crop::Garg,
            DepthFormat::Nyu => Crop::Eigen,
            _ => Crop::None,
        }
    }
    pub fn default_max_depth(self) -> f64 {
        if self == DepthFormat::Kitti {
            80.0
        } else {
            10.0
        }
    }
}

#[derive(Clone, Debug, Serialize)]
pub struct DepthReport {
    pub images: usize,
    pub metrics: DepthMetrics,
    /// Median of the per-image median-scaling factors (1 without scaling).
    pub median_scale: f64,
    pub files: Vec<PathBuf>,
}

fn load_pred(dir: &Path, gt_file: &Path, per_metre: f32) -> Result<Image<f32>> {
    let stem = gt_file
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    let npy = dir.join(format!("{stem}.npy"));
    let png = dir.join(format!("{stem}.png"));
    if npy.is_file() {
        let (h, w, data) = imageio::read_npy_f32(&npy)?;
        Ok(Image {
            width: w,
            height: h,
            channels: 1,
            data,
        })
    } else if png.is_file() {
        let raw = imageio::read_u16(&png)?;
        Ok(Image {
            width: raw.width,
            height: raw.height,
            channels: 1,
            data: raw.data.iter().map(|&v| v as f32 / per_metre).collect(),
        })
    } else {
        bail!(
            "no prediction for {}: expected {} or {}",
            gt_file.display(),
            npy.display(),
            png.display()
        )
    }
}

/// Evaluates every ground-truth PNG of `gt_dir` (sorted by name).
pub fn evaluate_dirs(
    gt_dir: &Path,
    pred_dir: &Path,
    format: DepthFormat,
    pred_per_metre: Option<f32>,
    opts: &DepthEvalOptions,
) -> Result<DepthReport> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(gt_dir)
        .with_context(|| format!("cannot list {}", gt_dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            let name = p
                .file_name()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_default();
            name.ends_with(".png")
                && (format != DepthFormat::SevenScenes || name.ends_with(".depth.png"))
        })
        .collect();
    files.sort();
    if files.is_empty() {
        bail!("{}: no ground-truth depth PNGs", gt_dir.display());
    }
    let per_metre = format.per_metre();
    let mut results = Vec::new();
    for f in &files {
        let raw = imageio::read_u16(f)?;
        let gt: Vec<f32> = raw
            .data
            .iter()
            .map(|&v| {
                if v == 0 || Some(v) == format.invalid() {
                    0.0
                } else {
                    v as f32 / per_metre
                }
            })
            .collect();
        let mut pred = load_pred(pred_dir, f, pred_per_metre.unwrap_or(per_metre))?;
        if (pred.width, pred.height) != (raw.width, raw.height) {
            pred = imageio::resize_bilinear(&pred, raw.width, raw.height);
        }
        results.push(
            evaluate_image(&gt, &pred.data, raw.height, raw.width, opts)
                .with_context(|| format!("{}", f.display()))?,
        );
    }
    let mut scales: Vec<f64> = results.iter().map(|r| r.scale).collect();
    scales.sort_by(f64::total_cmp);
    Ok(DepthReport {
        images: results.len(),
        metrics: mean_metrics(&results),
        median_scale: scales[scales.len() / 2],
        files,
    })
}
