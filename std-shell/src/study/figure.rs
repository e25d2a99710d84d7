//! The paper's Fig. 3 for one keyframe of one run: the image, the
//! ground-truth depth, DepthNet's depth before and after online
//! adaptation, the depth filter's MAP depth, FlowNet's Gamma and
//! DepthNet's Sigma, from what `ovo run --keyframe-depths` wrote.

use std::path::Path;

use anyhow::{bail, Context, Result};
use serde_json::Value;

use super::svg::{panel_figure, percentile_range, ColorMap, Panel, PanelData};
use crate::datasets::Sequence;
use crate::imageio::{read_npy_f32, read_rgb8};
use crate::vo_inputs::resize_depth_nearest;

fn npy(dir: &Path, file: &str, h: usize, w: usize) -> Result<Vec<f32>> {
    let (hh, ww, d) = read_npy_f32(&dir.join(file))?;
    if (hh, ww) != (h, w) {
        bail!("{file}: {hh}x{ww}, the run's size is {h}x{w}");
    }
    Ok(d)
}

/// The figure as SVG, or `None` when the sequence has no ground-truth
/// depth for the keyframe.
pub fn keyframe_figure(seq: &dyn Sequence, export: &Path, depth_dir: &Path, title: &str) -> Result<Option<String>> {
    let index_path = depth_dir.join("index.json");
    let index: Value = serde_json::from_str(&std::fs::read_to_string(&index_path).with_context(|| format!("cannot read {}", index_path.display()))?)?;
    let size = index.get("size").and_then(Value::as_array).context("index.json has no size")?;
    let dim = |i: usize| size.get(i).and_then(Value::as_u64).unwrap_or(0) as usize;
    let (h, w) = (dim(0), dim(1));
    if h == 0 || w == 0 {
        bail!("{}: size {h}x{w}", index_path.display());
    }
    let Some(k) = index.get("first_keyframe").and_then(Value::as_u64).map(|v| v as usize) else { return Ok(None) };
    let Some(gt) = seq.gt_depth(k)? else { return Ok(None) };
    let gt = resize_depth_nearest(&gt, w, h)?;
    let gt: Vec<f32> = gt.data.iter().map(|&v| if v > 0.0 && v.is_finite() { v } else { f32::NAN }).collect();
    let image = read_rgb8(&export.join("frames").join(format!("{k:06}.png")))?;
    if (image.width, image.height) != (w, h) {
        bail!("the exported frame {k} is {}x{}, the run's size {w}x{h}", image.width, image.height);
    }
    // Shown as inverse depth (as Monodepth2 shows its predictions): in
    // depth the near half of a street scene would be one colour.
    let inv = |d: Vec<f32>| -> Vec<f32> { d.into_iter().map(|v| if v > 0.0 && v.is_finite() { 1.0 / v } else { f32::NAN }).collect() };
    // Each panel has its own colour range (its bar says which): a
    // network with the wrong metric scale would be one colour on the
    // ground truth's range.
    let scalar = |data: Vec<f32>, map: ColorMap, unit: &str| {
        let (lo, hi) = percentile_range(&data, 0.02, 0.98).unwrap_or((0.0, 1.0));
        PanelData::Scalar { width: w, height: h, data, map, lo, hi, unit: unit.into() }
    };
    let depth_panel = |title: &str, data: Vec<f32>| Panel { title: title.into(), data: scalar(inv(data), ColorMap::Magma, "1/m") };
    let mut panels = vec![
        Panel { title: format!("keyframe (frame {k})"), data: PanelData::Rgb { width: w, height: h, data: image.data } },
        depth_panel("ground truth", gt),
        depth_panel("DepthNet, before", npy(depth_dir, &format!("kf-{k:06}.depth.npy"), h, w)?),
    ];
    if depth_dir.join(format!("kf-{k:06}.after.npy")).is_file() {
        panels.push(depth_panel("DepthNet, after (final weights)", npy(depth_dir, &format!("kf-{k:06}.after.npy"), h, w)?));
    }
    if depth_dir.join(format!("kf-{k:06}.map.npy")).is_file() {
        panels.push(depth_panel("depth filter MAP", npy(depth_dir, &format!("kf-{k:06}.map.npy"), h, w)?));
    }
    for (file, name) in [("gamma", "Gamma (FlowNet)"), ("sigma", "Sigma (DepthNet)")] {
        if depth_dir.join(format!("kf-{k:06}.{file}.npy")).is_file() {
            let data = npy(depth_dir, &format!("kf-{k:06}.{file}.npy"), h, w)?;
            panels.push(Panel { title: name.into(), data: scalar(data, ColorMap::Viridis, "") });
        }
    }
    let columns = if w > h { 2 } else { 4 };
    Ok(Some(panel_figure(title, &panels, columns)?))
}
