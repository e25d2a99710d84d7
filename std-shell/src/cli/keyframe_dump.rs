//! `ovo run --keyframe-depths DIR`: what DepthNet said about each keyframe,
//! kept as `.npy` so depth can be scored against ground truth after the
//! run (`ovo study` does) and shown as the paper's Fig. 3.
//!
//! Written at network size, float32 metres (NaN where a value does not
//! exist):
//!
//! - `kf-NNNNNN.depth.npy` for every keyframe: DepthNet's depth when the
//!   keyframe was made, i.e. with the weights adapted up to that frame
//!   (the first keyframe's is the pretrained network's).
//! - for the first keyframe also `.sigma.npy` (DepthNet's inverse-depth
//!   uncertainty), `.gamma.npy` (FlowNet's photometric uncertainty of the
//!   last frame tracked against it), `.map.npy` (the depth filter's MAP
//!   depth when the keyframe was replaced, or at the end), and
//!   `.after.npy` (DepthNet on the same image with the final weights:
//!   the same keyframe before and after online adaptation).
//! - `index.json`: size, keyframe frames, which frames the Gamma and MAP
//!   come from.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use serde_json::json;

use crate::imageio::write_npy_f32;

pub struct KeyframeDump {
    dir: PathBuf,
    height: usize,
    width: usize,
    keyframes: Vec<usize>,
    /// The first keyframe's frame and planar RGB image (for `.after`).
    first: Option<(usize, Vec<f32>)>,
    /// Whether the first keyframe is still the odometry's keyframe.
    first_open: bool,
    /// Latest Gamma against the first keyframe and its frame.
    gamma: Option<(usize, Vec<f32>)>,
    map_frame: Option<usize>,
}

impl KeyframeDump {
    pub fn create(dir: &Path, height: usize, width: usize) -> Result<KeyframeDump> {
        std::fs::create_dir_all(dir).with_context(|| format!("--keyframe-depths: cannot create {}", dir.display()))?;
        Ok(KeyframeDump { dir: dir.to_path_buf(), height, width, keyframes: Vec::new(), first: None, first_open: false, gamma: None, map_frame: None })
    }

    fn write(&self, frame: usize, what: &str, data: &[f32]) -> Result<()> {
        write_npy_f32(&self.dir.join(format!("kf-{frame:06}.{what}.npy")), self.height, self.width, data)
    }

    /// A new keyframe at `frame` with DepthNet's `depth` and `sigma`.
    pub fn keyframe(&mut self, frame: usize, image: &[f32], depth: &[f32], sigma: &[f32]) -> Result<()> {
        self.write(frame, "depth", depth)?;
        if self.first.is_none() {
            self.write(frame, "sigma", sigma)?;
            self.first = Some((frame, image.to_vec()));
            self.first_open = true;
        }
        self.keyframes.push(frame);
        Ok(())
    }

    /// FlowNet's Gamma of `frame` (against the current keyframe).
    pub fn gamma(&mut self, frame: usize, gamma: &[f32]) {
        if self.first_open {
            match &mut self.gamma {
                Some((f, g)) => {
                    *f = frame;
                    g.copy_from_slice(gamma);
                }
                None => self.gamma = Some((frame, gamma.to_vec())),
            }
        }
    }

    /// The current keyframe is about to be replaced (or the run ends):
    /// `inv_depth` is the filter's MAP inverse depth after `frame`.
    pub fn closing(&mut self, frame: usize, inv_depth: &[f32]) -> Result<()> {
        if !self.first_open {
            return Ok(());
        }
        self.first_open = false;
        let Some((first, _)) = &self.first else { return Ok(()) };
        let depth: Vec<f32> = inv_depth.iter().map(|&v| if v.is_finite() && v > 0.0 { 1.0 / v } else { f32::NAN }).collect();
        self.write(*first, "map", &depth)?;
        if let Some((_, g)) = &self.gamma {
            self.write(*first, "gamma", g)?;
        }
        self.map_frame = Some(frame);
        Ok(())
    }

    /// The first keyframe's image, to run DepthNet on with the final weights.
    pub fn first_image(&self) -> Option<&[f32]> {
        self.first.as_ref().map(|(_, im)| im.as_slice())
    }

    /// DepthNet's depth of the first keyframe's image with the final
    /// weights (`None` if it could not run), then the index.
    pub fn finish(&self, after: Option<&[f32]>) -> Result<()> {
        let first = self.first.as_ref().map(|(f, _)| *f);
        if let (Some(f), Some(d)) = (first, after) {
            self.write(f, "after", d)?;
        }
        let index = json!({
            "size": [self.height, self.width],
            "units": "metres, float32, NaN where undefined",
            "keyframes": self.keyframes,
            "first_keyframe": first,
            "gamma_frame": self.gamma.as_ref().map(|(f, _)| *f),
            "map_after_frame": self.map_frame,
            "after": after.is_some(),
        });
        let path = self.dir.join("index.json");
        std::fs::write(&path, serde_json::to_string_pretty(&index)? + "\n").with_context(|| format!("cannot write {}", path.display()))
    }
}
