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
/// the pair `frame -> frame + gap` (FlowNet), or with `backward` the
/// reversed pair `frame -> frame - gap`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Sample {
    pub sequence: usize,
    pub frame: usize,
    pub backward: bool,
    /// Frames between the two images of a flow pair (1: consecutive).
    pub gap: usize,
}

impl Sample {
    /// The frame of the pair's second image.
    pub fn other_frame(&self) -> usize {
        if self.backward {
            self.frame - self.gap
        } else {
            self.frame + self.gap
        }
    }
}

/// Largest `--max-gap` accepted.
pub const MAX_GAP: usize = 8;

/// The ground-truth flow of a FlowNet sample into `flow` (`[2, H, W]`) and
/// `valid` (`[H, W]`, 1/0). Gap 1 is the stored one-frame flow. A longer gap
/// chains the one-frame flows along each pixel's path, `f(p) = f_1(p) +
/// f_2(p + f_1(p)) + ...`, every later hop sampled bilinearly; a pixel stays
/// valid only where every hop is valid at all four bilinear corners and
/// those corners agree within 1 px, so a chain never blends the flows of two
/// surfaces across a depth edge. Allocates nothing.
pub fn sample_flow(seq: &SequenceData, s: &Sample, w: usize, h: usize, flow: &mut [f32], valid: &mut [f32]) {
    let hw = w * h;
    let hop = |j: usize| -> (&[f32], &[f32]) {
        let f = &seq.frames[j];
        if s.backward {
            (&f.flow_back, &f.flow_back_valid)
        } else {
            (&f.flow, &f.flow_valid)
        }
    };
    let (f0, v0) = hop(s.frame);
    flow.copy_from_slice(f0);
    valid.copy_from_slice(v0);
    for k in 1..s.gap {
        let j = if s.backward { s.frame - k } else { s.frame + k };
        let (fk, vk) = hop(j);
        for p in 0..hw {
            if valid[p] == 0.0 {
                continue;
            }
            let (x, y) = ((p % w) as f32 + flow[p], (p / w) as f32 + flow[hw + p]);
            match bilinear_flow(fk, vk, w, h, x, y) {
                Some((du, dv)) => {
                    flow[p] += du;
                    flow[hw + p] += dv;
                }
                None => {
                    valid[p] = 0.0;
                    flow[p] = 0.0;
                    flow[hw + p] = 0.0;
                }
            }
        }
    }
}

/// The flow at `(x, y)` by bilinear interpolation of its four corners, or
/// `None` outside the image, at an invalid corner, or where the corners
/// differ by more than 1 px (a motion boundary).
fn bilinear_flow(f: &[f32], v: &[f32], w: usize, h: usize, x: f32, y: f32) -> Option<(f32, f32)> {
    if !(x >= 0.0 && y >= 0.0 && x <= (w - 1) as f32 && y <= (h - 1) as f32) {
        return None;
    }
    let (x0, y0) = ((x as usize).min(w.saturating_sub(2)), (y as usize).min(h.saturating_sub(2)));
    let (ax, ay) = (x - x0 as f32, y - y0 as f32);
    let hw = w * h;
    let idx = [y0 * w + x0, y0 * w + x0 + 1, (y0 + 1) * w + x0, (y0 + 1) * w + x0 + 1];
    if idx.iter().any(|&i| i >= hw || v[i] == 0.0) {
        return None;
    }
    let (mut lo_u, mut hi_u, mut lo_v, mut hi_v) = (f32::INFINITY, f32::NEG_INFINITY, f32::INFINITY, f32::NEG_INFINITY);
    for &i in &idx {
        lo_u = lo_u.min(f[i]);
        hi_u = hi_u.max(f[i]);
        lo_v = lo_v.min(f[hw + i]);
        hi_v = hi_v.max(f[hw + i]);
    }
    if hi_u - lo_u > 1.0 || hi_v - lo_v > 1.0 {
        return None;
    }
    let wts = [(1.0 - ax) * (1.0 - ay), ax * (1.0 - ay), (1.0 - ax) * ay, ax * ay];
    let (mut u, mut vv) = (0.0f32, 0.0f32);
    for (&i, &wt) in idx.iter().zip(&wts) {
        u += wt * f[i];
        vv += wt * f[hw + i];
    }
    Some((u, vv))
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
    load_set_gaps(dirs, need, w, h, backward, 1)
}

/// `load_set_with`, with FlowNet pairs at every gap `1..=max_gap` (frames
/// apart): the keyframe pairs the odometry asks the network for are several
/// frames apart (its keyframe rule is a mean flow of 30 px), so a network
/// trained on consecutive frames only (median flow 7 px on the street
/// domain) fails there. A sequence lists its gap-1 pairs first (forward,
/// then backward), then gap 2, and so on. Longer gaps chain the one-frame
/// ground truth ([`sample_flow`]); nothing more is stored.
pub fn load_set_gaps(dirs: &[PathBuf], need: Need, w: usize, h: usize, backward: bool, max_gap: usize) -> Result<SampleSet> {
    if dirs.is_empty() {
        bail!("no data folder given");
    }
    if max_gap == 0 || max_gap > MAX_GAP {
        bail!("the frame gap must be 1..={MAX_GAP}, got {max_gap}");
    }
    let mut sequences = Vec::with_capacity(dirs.len());
    let mut samples = Vec::new();
    for (s, dir) in dirs.iter().enumerate() {
        let seq = load_sequence_with(dir, need, w, h, backward)?;
        let n = seq.frames.len();
        let sample = |frame, backward, gap| Sample { sequence: s, frame, backward, gap };
        match need {
            Need::Flow => {
                for gap in (1..=max_gap).filter(|&g| g < n) {
                    samples.extend((0..n - gap).map(|i| sample(i, false, gap)));
                    if backward {
                        samples.extend((gap..n).map(|i| sample(i, true, gap)));
                    }
                }
            }
            Need::Depth => samples.extend((0..n).map(|i| sample(i, false, 1))),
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
