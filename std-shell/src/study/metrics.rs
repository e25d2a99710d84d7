//! Every number of a study, computed by the code behind `ovo eval`
//! (`eval::report::evaluate`: association, sim3 alignment, ATE, RPE per
//! second, the KITTI metric) and `ovo eval-depth` (`eval::depth`), from
//! the files the runs wrote. What depends on the machine (time) is kept
//! apart in [`Timing`], so that the rest is the same bits on every rerun.

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::{bail, Context, Result};
use serde::Serialize;
use serde_json::Value;

use crate::datasets::Sequence;
use crate::eval::depth::{evaluate_image, Crop, DepthEvalOptions, DepthMetrics};
use crate::eval::report::{evaluate, EvalOptions};
use crate::eval::se3::Pose;
use crate::eval::trajectory::{associate, read_tum};
use crate::imageio::{read_npy_f32, resize_bilinear, Image};

#[derive(Clone, Debug, Serialize)]
pub struct RunMetrics {
    pub frames: usize,
    /// Frames after the first solved by the essential matrix or PnP.
    pub tracked: f64,
    pub solvers: BTreeMap<String, usize>,
    pub front_ends: BTreeMap<String, usize>,
    pub keyframes: Option<usize>,
    pub adapted_frames: Option<usize>,
    pub ate_rmse_m: Option<f64>,
    pub ate_scale: Option<f64>,
    pub rpe_second_trans_m: Option<f64>,
    pub rpe_second_rot_deg: Option<f64>,
    pub kitti_t_err_percent: Option<f64>,
    pub kitti_r_err_deg_per_100m: Option<f64>,
    pub kitti_note: Option<String>,
    /// Why there is no ATE (a degenerate estimate, too few poses).
    pub eval_error: Option<String>,
    pub depth: Vec<DepthRow>,
    /// Seconds since the first associated pose and position error (m)
    /// after alignment, for the error-over-time picture.
    #[serde(skip)]
    pub errors_over_time: Vec<(f64, f64)>,
    #[serde(skip)]
    pub aligned: Option<(Vec<Pose>, Vec<Pose>)>,
}

/// DepthNet's (or the filter's) depth of one keyframe against ground truth.
#[derive(Clone, Debug, Serialize)]
pub struct DepthRow {
    /// `first`, `last`, `first-final-weights`, `first-filter-map`.
    pub keyframe: &'static str,
    pub frame: usize,
    pub median_scaled: Option<DepthMetrics>,
    pub median_scale: Option<f64>,
    /// Without scaling (the shipped DepthNet is trained metric).
    pub unscaled: Option<DepthMetrics>,
    pub error: Option<String>,
}

#[derive(Clone, Debug, Serialize)]
pub struct Timing {
    /// What the program measured per frame (ovo: the sum of its stages).
    pub ms_per_frame: Option<f64>,
    pub wall_seconds: f64,
}

fn counts(v: Option<&Value>) -> BTreeMap<String, usize> {
    v.and_then(Value::as_object).map(|m| m.iter().filter_map(|(k, v)| v.as_u64().map(|n| (k.clone(), n as usize))).collect()).unwrap_or_default()
}

/// Metrics of one finished run in `dir` (its `trajectory.tum` and, for
/// ovo, `depth/`), scored against `gt_tum` (the export's ground truth).
pub fn run_metrics(json: &Value, dir: &Path, gt_tum: &Path, seq: Option<&dyn Sequence>, kitti_layout: bool, peer: bool) -> Result<RunMetrics> {
    let frames = json.get("frames").and_then(Value::as_u64).context("the run's JSON has no frame count")? as usize;
    let solvers = counts(json.get("solvers"));
    let front_ends = if peer { [("opencv-klt".to_string(), frames.saturating_sub(1))].into_iter().collect() } else { counts(json.get("front_ends")) };
    let measured = solvers.get("essential").copied().unwrap_or(0) + solvers.get("pnp").copied().unwrap_or(0);
    let mut m = RunMetrics {
        frames,
        tracked: measured as f64 / frames.saturating_sub(1).max(1) as f64,
        solvers,
        front_ends,
        keyframes: json.get("keyframes").and_then(Value::as_u64).map(|v| v as usize),
        adapted_frames: json.get("adapted_frames").and_then(Value::as_u64).map(|v| v as usize),
        ate_rmse_m: None,
        ate_scale: None,
        rpe_second_trans_m: None,
        rpe_second_rot_deg: None,
        kitti_t_err_percent: None,
        kitti_r_err_deg_per_100m: None,
        kitti_note: None,
        eval_error: None,
        depth: Vec::new(),
        errors_over_time: Vec::new(),
        aligned: None,
    };
    let gt = read_tum(gt_tum)?;
    let est = read_tum(&dir.join("trajectory.tum"))?;
    let opts = EvalOptions::default();
    match evaluate(&gt, &est, &opts) {
        Ok(r) => {
            m.ate_rmse_m = Some(r.ate.rmse);
            m.ate_scale = Some(r.scale);
            m.rpe_second_trans_m = r.rpe_second.as_ref().map(|x| x.trans.rmse);
            m.rpe_second_rot_deg = r.rpe_second.as_ref().map(|x| x.rot_deg.rmse);
            if kitti_layout {
                m.kitti_t_err_percent = r.kitti.as_ref().map(|k| k.t_err_percent);
                m.kitti_r_err_deg_per_100m = r.kitti.as_ref().map(|k| k.r_err_deg_per_100m);
                m.kitti_note = r.kitti_note.clone().or_else(|| r.kitti.as_ref().filter(|k| k.shortened).map(|k| format!("path {:.1} m: segments shortened proportionally", k.path_length_m)));
            }
            // The same association gives the stamps of the aligned poses.
            let (g, _) = associate(&gt, &est, opts.max_diff)?;
            let stamps = g.stamps.unwrap_or_default();
            let t0 = stamps.first().copied().unwrap_or(0.0);
            m.errors_over_time = r
                .gt_poses
                .iter()
                .zip(&r.est_aligned)
                .zip(&stamps)
                .map(|((a, b), t)| (t - t0, ((a.t[0] - b.t[0]).powi(2) + (a.t[1] - b.t[1]).powi(2) + (a.t[2] - b.t[2]).powi(2)).sqrt()))
                .collect();
            m.aligned = Some((r.gt_poses.clone(), r.est_aligned.clone()));
        }
        Err(e) => m.eval_error = Some(format!("{e:#}")),
    }
    if let (false, Some(seq)) = (peer, seq) {
        m.depth = depth_rows(seq, &dir.join("depth"))?;
    }
    Ok(m)
}

/// The keyframes a depth row scores, and the file behind each.
pub fn keyframe_files(index: &Value) -> Vec<(&'static str, usize, String)> {
    let first = index.get("first_keyframe").and_then(Value::as_u64).map(|v| v as usize);
    let last = index.get("keyframes").and_then(Value::as_array).and_then(|k| k.last()).and_then(Value::as_u64).map(|v| v as usize);
    let mut v = Vec::new();
    if let Some(f) = first {
        v.push(("first", f, format!("kf-{f:06}.depth.npy")));
    }
    if let Some(l) = last {
        v.push(("last", l, format!("kf-{l:06}.depth.npy")));
    }
    if let Some(f) = first {
        if index.get("after").and_then(Value::as_bool) == Some(true) {
            v.push(("first-final-weights", f, format!("kf-{f:06}.after.npy")));
        }
        if index.get("map_after_frame").is_some_and(|v| !v.is_null()) {
            v.push(("first-filter-map", f, format!("kf-{f:06}.map.npy")));
        }
    }
    v
}

/// Outdoor scenes are capped at 80 m (Monodepth2's KITTI cap), indoor at
/// 10 m; outdoor is what `ovo run --scene auto` calls outdoor (ground
/// truth beyond 20 m in frame 0).
pub fn depth_cap(seq: &dyn Sequence) -> Result<Option<f64>> {
    let Some(d) = seq.gt_depth(0)? else { return Ok(None) };
    let far = d.data.iter().copied().filter(|v| v.is_finite()).fold(0.0f32, f32::max);
    Ok(Some(if far > 20.0 { 80.0 } else { 10.0 }))
}

fn depth_rows(seq: &dyn Sequence, dir: &Path) -> Result<Vec<DepthRow>> {
    let index_path = dir.join("index.json");
    let Some(cap) = depth_cap(seq)? else { return Ok(Vec::new()) };
    let text = std::fs::read_to_string(&index_path).with_context(|| format!("cannot read {}", index_path.display()))?;
    let index: Value = serde_json::from_str(&text).with_context(|| format!("{}: not JSON", index_path.display()))?;
    let mut rows = Vec::new();
    for (which, frame, file) in keyframe_files(&index) {
        let mut row = DepthRow { keyframe: which, frame, median_scaled: None, median_scale: None, unscaled: None, error: None };
        match score(seq, frame, &dir.join(&file), cap) {
            Ok((scaled, scale, unscaled)) => {
                row.median_scaled = Some(scaled);
                row.median_scale = Some(scale);
                row.unscaled = Some(unscaled);
            }
            Err(e) => row.error = Some(format!("{e:#}")),
        }
        rows.push(row);
    }
    Ok(rows)
}

/// The prediction resized to the ground truth's size (as `ovo eval-depth`),
/// scored median-scaled and unscaled.
fn score(seq: &dyn Sequence, frame: usize, pred_path: &Path, cap: f64) -> Result<(DepthMetrics, f64, DepthMetrics)> {
    let Some(gt) = seq.gt_depth(frame)? else { bail!("frame {frame} has no ground-truth depth") };
    let (h, w, data) = read_npy_f32(pred_path)?;
    let pred = Image { width: w, height: h, channels: 1, data };
    let pred = if (w, h) != (gt.width, gt.height) { resize_bilinear(&pred, gt.width, gt.height) } else { pred };
    let mut opts = DepthEvalOptions { min_depth: 1e-3, max_depth: cap, crop: Crop::None, median_scaling: true };
    let scaled = evaluate_image(&gt.data, &pred.data, gt.height, gt.width, &opts)?;
    opts.median_scaling = false;
    let unscaled = evaluate_image(&gt.data, &pred.data, gt.height, gt.width, &opts)?;
    Ok((scaled.metrics, scaled.scale, unscaled.metrics))
}

pub fn timing(json: &Value, seconds: f64, peer: bool) -> Timing {
    let ms = if peer {
        json.get("ms_per_frame").and_then(Value::as_f64)
    } else {
        json.get("ms_mean").and_then(Value::as_object).map(|m| m.values().filter_map(Value::as_f64).sum())
    };
    Timing { ms_per_frame: ms, wall_seconds: seconds }
}
