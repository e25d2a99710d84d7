//! ovo-synth: deterministic renderer of two visibly different domains with
//! exact ground truth (pose, z-depth, optical flow), written in the KITTI
//! odometry or TUM RGB-D layout.
//!
//! Invariants: the output is a pure function of the arguments (pixels are
//! independent, seeded by hashes, so threads do not change bytes); ground-
//! truth flow is the motion of the surface point seen at each pixel centre,
//! including moving objects, and is marked invalid where that point is not
//! visible in the next frame.

pub mod geometry;
pub mod indoor;
pub mod math;
pub mod noise;
pub mod output;
pub mod path;
pub mod render;
pub mod scene;
pub mod street;
pub mod texture;

use std::path::Path;

use anyhow::{bail, Result};
use rayon::prelude::*;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Domain {
    Street,
    Indoor,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Format {
    Kitti,
    Tum,
}

#[derive(Clone, Debug)]
pub struct Config {
    pub domain: Domain,
    pub frames: usize,
    pub seed: u64,
    pub height: usize,
    pub width: usize,
    pub moving_objects: bool,
    /// Samples per pixel along each axis (ss x ss jittered samples).
    pub supersampling: usize,
}

impl Domain {
    /// Default size (height, width) of each domain.
    pub fn default_size(self) -> (usize, usize) {
        match self {
            Domain::Street => (128, 416),
            Domain::Indoor => (192, 256),
        }
    }
    pub fn name(self) -> &'static str {
        match self {
            Domain::Street => "street",
            Domain::Indoor => "indoor",
        }
    }
}

/// Builds the scene of a configuration (geometry, trajectory, lights).
pub fn build_scene(c: &Config) -> Result<scene::Scene> {
    if c.frames == 0 {
        bail!("--frames must be at least 1");
    }
    if c.height < 8 || c.width < 8 || c.height > 4096 || c.width > 4096 {
        bail!("image size {}x{} out of range (8..4096 each)", c.height, c.width);
    }
    if c.supersampling == 0 || c.supersampling > 8 {
        bail!("supersampling {} out of range (1..8)", c.supersampling);
    }
    Ok(match c.domain {
        Domain::Street => street::build(c.frames, c.seed, c.height, c.width, c.moving_objects),
        Domain::Indoor => indoor::build(c.frames, c.seed, c.height, c.width, c.moving_objects),
    })
}

/// Renders the whole sequence into `out` in `format`; returns the number of
/// frames written.
pub fn generate(c: &Config, format: Format, out: &Path) -> Result<usize> {
    let scene = build_scene(c)?;
    let label = format!("ovo-synth {} seed {}", c.domain.name(), c.seed);
    match format {
        Format::Kitti => {
            output::KittiWriter::prepare(out)?;
            output::KittiWriter::write_meta(out, &scene.intrinsics, &scene.camera, scene.dt)?;
        }
        Format::Tum => {
            output::TumWriter::prepare(out)?;
            output::TumWriter::write_meta(out, &scene.intrinsics, &scene.camera, scene.dt, &label)?;
        }
    }
    // Frames render and encode in parallel; each writes only its own files,
    // so the bytes do not depend on the schedule.
    (0..scene.frames()).into_par_iter().try_for_each(|i| {
        let f = render::render_frame(&scene, i, c.supersampling, c.seed);
        match format {
            Format::Kitti => output::KittiWriter::write_frame(out, i, &f),
            Format::Tum => output::TumWriter::write_frame(out, i, scene.dt, &f),
        }
    })?;
    Ok(scene.frames())
}
