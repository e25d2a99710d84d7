//! The pretraining samples, read once through `datasets::open` and kept in
//! memory at the training size: images planar `[3, H, W]` in [0, 1], the
//! ground-truth flow `i -> i+1` planar `[2, H, W]` with its validity (and,
//! when backward pairs are asked for, the flow `i -> i-1`), the
//! ground-truth depth `[H, W]` in metres (0 = invalid).
//!
//! Resizing ground truth: images go through `Sequence::frame` (bilinear on
//! pixel centres); flow and depth are sampled at the NEAREST source pixel
//! of the same pixel-centre map (a bilinear blend would mix valid and
//! invalid pixels and smear motion boundaries), and flow vectors are scaled
//! by the size ratio of their axis (`u * W'/W`, `v * H'/H`).
//!
//! Errors (all name the sequence): a folder that is not a dataset, a
//! sequence with fewer than two frames, without ground-truth flow (FlowNet)
//! or depth (DepthNet) for a frame it would use, ground truth that is not
//! finite where it is marked valid.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};

use crate::datasets::{self, ColorMode, Sequence};
use crate::imageio::FlowField;

/// What a sample set is for: which ground truth it must hold.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Need {
    /// Pairs (i, i + 1) with ground-truth flow.
    Flow,
    /// Single frames with ground-truth depth.
    Depth,
}

/// One frame at the training size.
#[derive(Clone, Debug)]
pub struct FrameData {
    /// `[3, H, W]` planar RGB in [0, 1].
    pub image: Vec<f32>,
    /// `[2, H, W]` planar flow to the next frame (pixels), 0 where invalid;
    /// empty for the last frame or when not loaded.
    pub flow: Vec<f32>,
    /// `[H, W]`, 1 where the flow is valid, 0 elsewhere (empty like `flow`).
    pub flow_valid: Vec<f32>,
    /// `[2, H, W]` flow to the previous frame and its validity; empty for
    /// frame 0 or unless backward pairs are loaded.
    pub flow_back: Vec<f32>,
    pub flow_back_valid: Vec<f32>,
    /// `[H, W]` z-depth in metres, 0 invalid (empty when not loaded).
    pub depth: Vec<f32>,
}

/// One sequence's frames.
#[derive(Clone, Debug)]
pub struct SequenceData {
    pub name: String,
    pub frames: Vec<FrameData>,
}

/// One training or validation sample: a frame of a sequence (DepthNet), or
/// the pair `frame -> frame + 1` (FlowNet), or with `backward` the reversed
/// pair `frame -> frame - 1`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Sample {
    pub sequence: usize,
    pub frame: usize,
    pub backward: bool,
}

/// Every sequence of a set, and the list of samples.
#[derive(Clone, Debug)]
pub struct SampleSet {
    pub height: usize,
    pub width: usize,
    pub sequences: Vec<SequenceData>,
    pub samples: Vec<Sample>,
}

/// Nearest source index of output index `i` under the pixel-centre map.
fn nearest(i: usize, from: usize, to: usize) -> usize {
    let s = from as f64 / to as f64;
    let x = ((i as f64 + 0.5) * s - 0.5).round();
    (x.max(0.0) as usize).min(from - 1)
}

/// The ground-truth flow at `(w, h)`, planar, plus its validity.
fn resize_flow(f: &FlowField, w: usize, h: usize, name: &str, i: usize) -> Result<(Vec<f32>, Vec<f32>)> {
    if f.u.len() != f.width * f.height || f.v.len() != f.u.len() || f.valid.len() != f.u.len() {
        bail!("{name}: flow of frame {i} has inconsistent plane sizes");
    }
    let (sx, sy) = (w as f32 / f.width as f32, h as f32 / f.height as f32);
    let mut flow = vec![0.0f32; 2 * w * h];
    let mut valid = vec![0.0f32; w * h];
    for y in 0..h {
        let ys = nearest(y, f.height, h);
        for x in 0..w {
            let xs = nearest(x, f.width, w);
            let k = ys * f.width + xs;
            if !f.valid[k] {
                continue;
            }
            let (u, v) = (f.u[k], f.v[k]);
            if !(u.is_finite() && v.is_finite()) {
                bail!("{name}: flow of frame {i} is not finite at valid pixel ({xs}, {ys})");
            }
            flow[y * w + x] = u * sx;
            flow[w * h + y * w + x] = v * sy;
            valid[y * w + x] = 1.0;
        }
    }
    Ok((flow, valid))
}

/// The ground-truth depth at `(w, h)` (nearest), 0 invalid.
fn resize_depth(d: &datasets::DepthMap, w: usize, h: usize, name: &str, i: usize) -> Result<Vec<f32>> {
    if d.channels != 1 || d.data.len() != d.width * d.height {
        bail!("{name}: depth of frame {i} is not a single-channel map");
    }
    let mut out = vec![0.0f32; w * h];
    for y in 0..h {
        let ys = nearest(y, d.height, h);
        for x in 0..w {
            let v = d.data[ys * d.width + nearest(x, d.width, w)];
            out[y * w + x] = if v.is_finite() && v > 0.0 { v } else { 0.0 };
        }
    }
    Ok(out)
}

/// Planar `[3, H, W]` from an interleaved RGB image.
fn planar(img: &crate::imageio::Image<f32>) -> Result<Vec<f32>> {
    if img.channels != 3 {
        bail!("expected an RGB image, got {} channels", img.channels);
    }
    let hw = img.width * img.height;
    let mut out = vec![0.0f32; 3 * hw];
    for (p, px) in img.data.chunks_exact(3).enumerate() {
        for c in 0..3 {
            out[c * hw + p] = px[c];
        }
    }
    Ok(out)
}

/// Reads one sequence folder at `(w, h)` with the ground truth `need` asks for.
pub fn load_sequence(dir: &Path, need: Need, w: usize, h: usize) -> Result<SequenceData> {
    load_sequence_with(dir, need, w, h, false)
}

/// `load_sequence`, with `backward` also the flow `i -> i-1` of every frame
/// but the first (an error when the sequence has none: FlowNet only).
pub fn load_sequence_with(dir: &Path, need: Need, w: usize, h: usize, backward: bool) -> Result<SequenceData> {
    if !dir.is_dir() {
        bail!("{}: no such data folder", dir.display());
    }
    let seq: Box<dyn Sequence> = datasets::open(dir).with_context(|| format!("cannot open data folder {}", dir.display()))?;
    let name = dir.display().to_string();
    let n = seq.len();
    if need == Need::Flow && n < 2 {
        bail!("{name}: {n} frame(s); FlowNet pretraining needs at least two");
    }
    if n == 0 {
        bail!("{name}: no frames");
    }
    let mut frames = Vec::with_capacity(n);
    for i in 0..n {
        let f = seq.frame(i, ColorMode::Rgb, Some((w, h)))?;
        let image = planar(&f.image).with_context(|| format!("{name}: frame {i}"))?;
        let (mut flow, mut flow_valid, mut depth) = (Vec::new(), Vec::new(), Vec::new());
        let (mut flow_back, mut flow_back_valid) = (Vec::new(), Vec::new());
        if need == Need::Flow && backward && i > 0 {
            let gt = seq.gt_flow_back(i)?.with_context(|| format!("{name}: no ground-truth backward flow for frame {i} -> {} (backward pairs need ovo-synth output with flow_2_back/ or flow_back/)", i - 1))?;
            (flow_back, flow_back_valid) = resize_flow(&gt, w, h, &name, i)?;
            if !flow_back_valid.iter().any(|&v| v != 0.0) {
                bail!("{name}: ground-truth backward flow of frame {i} has no valid pixel");
            }
        }
        match need {
            Need::Flow if i + 1 < n => {
                let gt = seq.gt_flow(i)?.with_context(|| format!("{name}: no ground-truth flow for frame {i} -> {} (FlowNet pretraining needs ovo-synth output with flow_2/ or flow/)", i + 1))?;
                (flow, flow_valid) = resize_flow(&gt, w, h, &name, i)?;
                if !flow_valid.iter().any(|&v| v != 0.0) {
                    bail!("{name}: ground-truth flow of frame {i} has no valid pixel");
                }
            }
            Need::Depth => {
                let gt = seq.gt_depth(i)?.with_context(|| format!("{name}: no ground-truth depth for frame {i} (DepthNet pretraining needs ovo-synth output with depth)"))?;
                depth = resize_depth(&gt, w, h, &name, i)?;
                if !depth.iter().any(|&v| v > 0.0) {
                    bail!("{name}: ground-truth depth of frame {i} has no valid pixel");
                }
            }
            Need::Flow => {}
        }
        frames.push(FrameData { image, flow, flow_valid, flow_back, flow_back_valid, depth });
    }
    Ok(SequenceData { name, frames })
}

/// Reads every folder; the samples are listed sequence by sequence, in order.
pub fn load_set(dirs: &[PathBuf], need: Need, w: usize, h: usize) -> Result<SampleSet> {
    load_set_with(dirs, need, w, h, false)
}

/// `load_set`; with `backward` (FlowNet), every pair also reversed: a
/// sequence's forward pairs `i -> i+1` are followed by its backward pairs
/// `i -> i-1`. A flow network is run both ways for the forward-backward
/// check, and one that saw only forward-in-time pairs of a forward-driving
/// camera fails on the reversed motion (measured: EPE 13 px backward
/// against 2.6 px forward).
pub fn load_set_with(dirs: &[PathBuf], need: Need, w: usize, h: usize, backward: bool) -> Result<SampleSet> {
    if dirs.is_empty() {
        bail!("no data folder given");
    }
    let mut sequences = Vec::with_capacity(dirs.len());
    let mut samples = Vec::new();
    for (s, dir) in dirs.iter().enumerate() {
        let seq = load_sequence_with(dir, need, w, h, backward)?;
        let n = seq.frames.len();
        let sample = |frame, backward| Sample { sequence: s, frame, backward };
        match need {
            Need::Flow => {
                samples.extend((0..n - 1).map(|i| sample(i, false)));
                if backward {
                    samples.extend((1..n).map(|i| sample(i, true)));
                }
            }
            Need::Depth => samples.extend((0..n).map(|i| sample(i, false))),
        }
        sequences.push(seq);
    }
    Ok(SampleSet { height: h, width: w, sequences, samples })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nearest_maps_pixel_centres() {
        // Halving: output pixel 0 covers source 0..2, centre 0.5 -> round to 1 (ties away).
        assert_eq!(nearest(0, 4, 2), 1);
        assert_eq!(nearest(1, 4, 2), 3);
        // Identity.
        for i in 0..7 {
            assert_eq!(nearest(i, 7, 7), i);
        }
    }

    #[test]
    fn flow_vectors_scale_with_their_axis() {
        let f = FlowField { width: 4, height: 2, u: vec![4.0; 8], v: vec![2.0; 8], valid: vec![true; 8] };
        let (flow, valid) = resize_flow(&f, 2, 1, "t", 0).unwrap();
        assert_eq!(flow, vec![2.0, 2.0, 1.0, 1.0]);
        assert_eq!(valid, vec![1.0, 1.0]);
    }
}
