//! The samples of self-supervised pretraining: what online adaptation
//! trains on, harvested from the odometry's own geometry on unlabeled
//! video, so that a user's own footage can pretrain both networks before
//! the method runs there.
//!
//! Harvest: the odometry runs over each sequence with the sparse tracker
//! (`ovo run --flow klt --adapt off`, DepthNet priors from the weights
//! given), and every frame it measures (essential or PnP) becomes a sample:
//! the keyframe image `I_k`, the frame `I_t`, the depth filter's MAP
//! inverse depth of the keyframe after that frame (`1 / D'_k`, the depth
//! target), and the rigid flow of that depth under the tracked pose
//! `T_t_k` (the flow target `F'`), masked exactly as
//! `NetFrontEnd::set_targets` masks them. No ground truth is read.
//!
//! The same samples can be written to a folder (`--export-targets`) and
//! read back (`--targets`), so that ovo and the PyTorch trainer
//! (`tools/pretrain_torch.py`) train on identical inputs:
//! `DIR/targets.json` lists every sample; images `[3, H, W]`, depth
//! targets and masks `[H, W]`, flows `[2, H, W]` planar, all float32
//! `.npy`.

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::{bail, Context, Result};
use ovo_core::learn::losses::rigid_flow;
use ovo_core::refine::photometric::Camera;
use serde_json::{json, Value};

use crate::cli::run::{run_net_on, FrontEnd, NetOptions, SceneArg};
use crate::datasets::{self, ColorMode};
use crate::imageio::{read_npy_f32_shape, write_npy_f32_nd};

pub const FORMAT: &str = "ovo self-supervised targets v1";

#[derive(Clone, Debug)]
pub struct TargetSample {
    pub sequence: String,
    pub keyframe: usize,
    pub frame: usize,
    /// Indices into [`TargetSet::images`].
    pub image_k: usize,
    pub image_t: usize,
    pub inv_depth: Vec<f32>,
    pub depth_mask: Vec<f32>,
    /// `[2, H, W]` planar.
    pub flow: Vec<f32>,
    pub flow_mask: Vec<f32>,
    pub pose: [f32; 12],
}

#[derive(Clone, Debug)]
pub struct TargetSet {
    pub height: usize,
    pub width: usize,
    /// The DepthNet range of the priors and the rigid flow's near plane.
    pub min_depth: f32,
    pub max_depth: f32,
    /// The first sequence's camera at the training size (informational:
    /// the flow targets are computed already).
    pub camera: [f32; 4],
    /// Planar `[3, H, W]` images in [0, 1], each frame once.
    pub images: Vec<Vec<f32>>,
    pub samples: Vec<TargetSample>,
}

fn planar(img: &crate::imageio::Image<f32>) -> Vec<f32> {
    let hw = img.width * img.height;
    let mut out = vec![0.0f32; 3 * hw];
    for (p, px) in img.data.chunks_exact(3).enumerate() {
        for c in 0..3 {
            out[c * hw + p] = px[c];
        }
    }
    out
}

/// Runs the odometry over every folder and keeps its measured frames.
/// `depth_weights`: DepthNet for the keyframe priors (its metric scale is
/// the targets' scale). Needs a large stack (the network front end).
#[allow(clippy::too_many_arguments)]
pub fn harvest(dirs: &[std::path::PathBuf], height: usize, width: usize, depth_width: f32, depth_weights: &Path, seed: u64, threads: usize, verbose: bool) -> Result<TargetSet> {
    if height % 32 != 0 || width % 32 != 0 {
        bail!("--size {height}x{width}: the odometry's DepthNet needs multiples of 32");
    }
    let mut set = TargetSet { height, width, min_depth: 0.0, max_depth: 0.0, camera: [0.0; 4], images: Vec::new(), samples: Vec::new() };
    for (si, dir) in dirs.iter().enumerate() {
        let seq = datasets::open(dir).with_context(|| format!("self-supervised data {}", dir.display()))?;
        let mut opts = NetOptions::new((height, width), 8);
        opts.threads = threads;
        opts.front_end = FrontEnd::Klt;
        opts.adapt_steps = 0;
        opts.harvest = true;
        opts.depth_width = depth_width;
        opts.depth_weights = Some(depth_weights.to_path_buf());
        opts.scene = SceneArg::Auto;
        opts.seed = seed;
        let out = run_net_on(seq.as_ref(), &opts, None, None).with_context(|| format!("running the odometry on {}", dir.display()))?;
        let range = out.run.range;
        if si == 0 {
            (set.min_depth, set.max_depth) = (range.min_depth, range.max_depth);
        } else if (set.min_depth, set.max_depth) != (range.min_depth, range.max_depth) {
            bail!("{}: depth range {}..{} m, the first sequence's is {}..{} m (one set holds one scene kind)", dir.display(), range.min_depth, range.max_depth, set.min_depth, set.max_depth);
        }
        let k = seq.intrinsics().resized(seq.native_size(), (width, height));
        let cam = Camera { fx: k.fx as f32, fy: k.fy as f32, cx: k.cx as f32, cy: k.cy as f32 };
        if si == 0 {
            set.camera = [cam.fx, cam.fy, cam.cx, cam.cy];
        }
        let mut image_of: BTreeMap<usize, usize> = BTreeMap::new();
        let mut image = |set: &mut TargetSet, i: usize| -> Result<usize> {
            if let Some(&j) = image_of.get(&i) {
                return Ok(j);
            }
            let f = seq.frame(i, ColorMode::Rgb, Some((width, height)))?;
            set.images.push(planar(&f.image));
            image_of.insert(i, set.images.len() - 1);
            Ok(set.images.len() - 1)
        };
        let hw = height * width;
        let before = set.samples.len();
        for t in &out.targets {
            let mut s = TargetSample {
                sequence: seq.name(),
                keyframe: t.keyframe,
                frame: t.frame,
                image_k: image(&mut set, t.keyframe)?,
                image_t: image(&mut set, t.frame)?,
                inv_depth: vec![0.0; hw],
                depth_mask: vec![0.0; hw],
                flow: vec![0.0; 2 * hw],
                flow_mask: vec![0.0; hw],
                pose: t.pose,
            };
            // As `NetFrontEnd::set_targets`: usable filter pixels are the
            // target, the others are masked out of both terms.
            for ((d, m), &r) in s.inv_depth.iter_mut().zip(s.depth_mask.iter_mut()).zip(&t.inv_depth) {
                let ok = r.is_finite() && r > 0.0;
                *d = if ok { r } else { 0.0 };
                *m = if ok { 1.0 } else { 0.0 };
            }
            rigid_flow(&cam, &t.pose, height, width, range.min_depth, &s.inv_depth, &mut s.flow, &mut s.flow_mask).map_err(|e| anyhow::anyhow!("{}: frame {}: rigid flow: {e:?}", dir.display(), t.frame))?;
            set.samples.push(s);
        }
        if verbose {
            eprintln!("ovo pretrain: {}: {} self-supervised samples from {} frames (the odometry measured them)", dir.display(), set.samples.len() - before, out.run.tracks.len());
        }
    }
    if set.samples.is_empty() {
        bail!("the odometry measured no frame on the given data: nothing to train on");
    }
    Ok(set)
}

impl TargetSet {
    /// Writes the set to `dir` (created): `targets.json` and the `.npy` files.
    pub fn write(&self, dir: &Path) -> Result<()> {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
        let (h, w) = (self.height, self.width);
        for (i, im) in self.images.iter().enumerate() {
            write_npy_f32_nd(&dir.join(format!("image-{i:05}.npy")), &[3, h, w], im)?;
        }
        let mut list = Vec::new();
        for (i, s) in self.samples.iter().enumerate() {
            let f = |what: &str| format!("s{i:05}.{what}.npy");
            write_npy_f32_nd(&dir.join(f("inv_depth")), &[h, w], &s.inv_depth)?;
            write_npy_f32_nd(&dir.join(f("depth_mask")), &[h, w], &s.depth_mask)?;
            write_npy_f32_nd(&dir.join(f("flow")), &[2, h, w], &s.flow)?;
            write_npy_f32_nd(&dir.join(f("flow_mask")), &[h, w], &s.flow_mask)?;
            list.push(json!({
                "sequence": s.sequence, "keyframe": s.keyframe, "frame": s.frame,
                "image_k": format!("image-{:05}.npy", s.image_k), "image_t": format!("image-{:05}.npy", s.image_t),
                "inv_depth": f("inv_depth"), "depth_mask": f("depth_mask"), "flow": f("flow"), "flow_mask": f("flow_mask"),
                "pose": s.pose,
            }));
        }
        // f32 values written as their shortest decimal (0.1, not 0.10000000149011612).
        let short = |x: f32| x.to_string().parse::<f64>().unwrap_or(x as f64);
        let index = json!({"format": FORMAT, "height": h, "width": w, "min_depth": short(self.min_depth), "max_depth": short(self.max_depth), "camera": self.camera.map(short), "samples": list});
        let path = dir.join("targets.json");
        std::fs::write(&path, serde_json::to_string_pretty(&index)? + "\n").with_context(|| format!("cannot write {}", path.display()))
    }

    /// Reads a folder [`TargetSet::write`] (or any tool keeping its
    /// format) wrote; every file is checked for its shape and finite values.
    pub fn read(dir: &Path) -> Result<TargetSet> {
        let path = dir.join("targets.json");
        let text = std::fs::read_to_string(&path).with_context(|| format!("cannot read {}", path.display()))?;
        let v: Value = serde_json::from_str(&text).with_context(|| format!("{}: not JSON", path.display()))?;
        if v.get("format").and_then(Value::as_str) != Some(FORMAT) {
            bail!("{}: not \"{FORMAT}\"", path.display());
        }
        let num = |k: &str| v.get(k).and_then(Value::as_f64).with_context(|| format!("{}: no number `{k}`", path.display()));
        let (h, w) = (num("height")? as usize, num("width")? as usize);
        if h == 0 || w == 0 {
            bail!("{}: size {h}x{w}", path.display());
        }
        let camera: Vec<f32> = v.get("camera").and_then(Value::as_array).map(|a| a.iter().filter_map(Value::as_f64).map(|x| x as f32).collect()).unwrap_or_default();
        let mut set = TargetSet { height: h, width: w, min_depth: num("min_depth")? as f32, max_depth: num("max_depth")? as f32, camera: camera.try_into().unwrap_or([0.0; 4]), images: Vec::new(), samples: Vec::new() };
        let mut image_of: BTreeMap<String, usize> = BTreeMap::new();
        let samples = v.get("samples").and_then(Value::as_array).with_context(|| format!("{}: no `samples` list", path.display()))?;
        for (i, s) in samples.iter().enumerate() {
            let what = || format!("{}: sample {i}", path.display());
            let file = |k: &str| -> Result<String> {
                let f = s.get(k).and_then(Value::as_str).with_context(|| format!("{}: no file `{k}`", what()))?;
                if f.contains("..") || Path::new(f).is_absolute() {
                    bail!("{}: `{k}` = {f}: files must lie inside the targets folder", what());
                }
                Ok(f.to_string())
            };
            let load = |k: &str, shape: &[usize]| -> Result<Vec<f32>> {
                let d = read_npy_f32_shape(&dir.join(file(k)?), shape).with_context(what)?;
                if let Some(j) = d.iter().position(|x| !x.is_finite()) {
                    bail!("{}: `{k}` value {j} is not finite", what());
                }
                Ok(d)
            };
            let mut image = |set: &mut TargetSet, k: &str| -> Result<usize> {
                let f = file(k)?;
                if let Some(&j) = image_of.get(&f) {
                    return Ok(j);
                }
                set.images.push(load(k, &[3, h, w])?);
                image_of.insert(f, set.images.len() - 1);
                Ok(set.images.len() - 1)
            };
            let pose: Vec<f32> = s.get("pose").and_then(Value::as_array).map(|a| a.iter().filter_map(Value::as_f64).map(|x| x as f32).collect()).unwrap_or_default();
            let pose: [f32; 12] = pose.try_into().map_err(|_| anyhow::anyhow!("{}: `pose` must be 12 numbers", what()))?;
            let idx = |k: &str| s.get(k).and_then(Value::as_u64).map(|x| x as usize).unwrap_or(0);
            let sample = TargetSample {
                sequence: s.get("sequence").and_then(Value::as_str).unwrap_or("").to_string(),
                keyframe: idx("keyframe"),
                frame: idx("frame"),
                image_k: image(&mut set, "image_k")?,
                image_t: image(&mut set, "image_t")?,
                inv_depth: load("inv_depth", &[h, w])?,
                depth_mask: load("depth_mask", &[h, w])?,
                flow: load("flow", &[2, h, w])?,
                flow_mask: load("flow_mask", &[h, w])?,
                pose,
            };
            set.samples.push(sample);
        }
        if set.samples.is_empty() {
            bail!("{}: no samples", path.display());
        }
        Ok(set)
    }
}
