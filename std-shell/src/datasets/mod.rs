//! Datasets behind one `Sequence` interface: KITTI odometry, TUM RGB-D,
//! 7-Scenes, and `ovo-synth` output (which uses the KITTI and TUM layouts
//! unchanged, plus ground-truth depth and flow).
//!
//! Conventions: poses are `T_w_c` (camera-to-world, camera x right, y down,
//! z forward); depth in metres with 0 = invalid; flow from frame i to i+1.
//! Opening a sequence checks the listing (every frame's image exists, the
//! pose count matches) so that errors surface early with file and line;
//! reading a frame checks that its size matches the sequence's.

pub mod consistency;
pub mod kitti;
pub mod sevenscenes;
pub mod tum;

use std::path::{Path, PathBuf};

use anyhow::{bail, Result};
use serde::Serialize;

use crate::eval::se3::Pose;
use crate::imageio::{self, FlowField, Image};

/// Pinhole intrinsics in pixels (pixel centres at integer coordinates).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Intrinsics {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
}

impl Intrinsics {
    /// The intrinsics after resizing an image of `from` = (w, h) to `to`,
    /// with the same pixel-centre map as `imageio::resize_bilinear`:
    /// `c' = (c + 0.5) s - 0.5`, `f' = f s`.
    pub fn resized(&self, from: (usize, usize), to: (usize, usize)) -> Intrinsics {
        let sx = to.0 as f64 / from.0 as f64;
        let sy = to.1 as f64 / from.1 as f64;
        Intrinsics {
            fx: self.fx * sx,
            fy: self.fy * sy,
            cx: (self.cx + 0.5) * sx - 0.5,
            cy: (self.cy + 0.5) * sy - 0.5,
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ColorMode {
    Rgb,
    Gray,
}

/// One frame as the network sees it.
#[derive(Clone, Debug)]
pub struct Frame {
    /// Values in [0, 1]; 3 channels (RGB) or 1 (gray).
    pub image: Image<f32>,
    /// Intrinsics of `image` (scaled if it was resized).
    pub intrinsics: Intrinsics,
    pub timestamp: f64,
}

/// Ground-truth depth in metres, 0 where invalid, at native resolution.
pub type DepthMap = Image<f32>;

/// A sequence of frames with optional ground truth.
pub trait Sequence {
    /// A short name for reports.
    fn name(&self) -> String;
    fn len(&self) -> usize;
    fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// Native image size (width, height).
    fn native_size(&self) -> (usize, usize);
    /// Intrinsics at native size.
    fn intrinsics(&self) -> Intrinsics;
    /// Caveats a user must know (distortion, unregistered cameras).
    fn notes(&self) -> Vec<String> {
        Vec::new()
    }
    /// Seconds.
    fn timestamp(&self, i: usize) -> Result<f64>;
    fn image_path(&self, i: usize) -> Result<PathBuf>;
    /// `T_w_c`, `None` when the sequence has no ground truth for frame `i`.
    fn gt_pose(&self, i: usize) -> Result<Option<Pose>>;
    /// Metres, at native size; `None` without depth ground truth.
    fn gt_depth(&self, i: usize) -> Result<Option<DepthMap>>;
    /// Flow from frame `i` to `i + 1`; `None` without flow ground truth
    /// (and for the last frame).
    fn gt_flow(&self, i: usize) -> Result<Option<FlowField>>;
    /// Flow from frame `i` to `i - 1` (ovo-synth writes it); `None` without
    /// it (and for frame 0).
    fn gt_flow_back(&self, i: usize) -> Result<Option<FlowField>> {
        let _ = i;
        Ok(None)
    }

    /// The image at native size (`size = None`) or resized to `size` =
    /// (w, h), with matching intrinsics. Fails if the file is missing,
    /// truncated, or not of the sequence's size.
    fn frame(&self, i: usize, mode: ColorMode, size: Option<(usize, usize)>) -> Result<Frame> {
        let raw = self.image_u8(i, mode)?;
        let native = self.native_size();
        let img = imageio::to_f32(&raw);
        let k = self.intrinsics();
        let (image, intrinsics) = match size {
            Some(s) if s != native => {
                if s.0 == 0 || s.1 == 0 {
                    bail!("cannot resize to {}x{}", s.0, s.1);
                }
                (
                    imageio::resize_bilinear(&img, s.0, s.1),
                    k.resized(native, s),
                )
            }
            _ => (img, k),
        };
        Ok(Frame {
            image,
            intrinsics,
            timestamp: self.timestamp(i)?,
        })
    }

    /// The 8-bit image at native size (for display or u8 pipelines), with
    /// the same checks as `frame`.
    fn image_u8(&self, i: usize, mode: ColorMode) -> Result<Image<u8>> {
        let path = self.image_path(i)?;
        let raw = match mode {
            ColorMode::Rgb => imageio::read_rgb8(&path)?,
            ColorMode::Gray => imageio::read_gray8(&path)?,
        };
        let native = self.native_size();
        if (raw.width, raw.height) != native {
            bail!(
                "{}: image is {}x{}, the sequence's images are {}x{}",
                path.display(),
                raw.width,
                raw.height,
                native.0,
                native.1
            );
        }
        Ok(raw)
    }

    /// All ground-truth poses, or an error naming the first missing one.
    fn gt_trajectory(&self) -> Result<Vec<Pose>> {
        (0..self.len())
            .map(|i| {
                self.gt_pose(i)?.ok_or_else(|| {
                    anyhow::anyhow!("{}: no ground-truth pose for frame {}", self.name(), i)
                })
            })
            .collect()
    }
}

pub(crate) fn check_index(i: usize, len: usize, name: &str) -> Result<()> {
    if i >= len {
        bail!("{name}: frame {i} out of range (sequence has {len} frames)");
    }
    Ok(())
}

/// Reads a 16-bit depth PNG and converts it with `per_metre` (KITTI 256,
/// TUM 5000, 7-Scenes 1000); `invalid` raw values (besides 0) become 0.
pub fn read_depth_png(
    path: &Path,
    per_metre: f32,
    invalid: Option<u16>,
    expect: (usize, usize),
) -> Result<DepthMap> {
    let raw = imageio::read_u16(path)?;
    if (raw.width, raw.height) != expect {
        bail!(
            "{}: depth is {}x{}, the images are {}x{}",
            path.display(),
            raw.width,
            raw.height,
            expect.0,
            expect.1
        );
    }
    let data = raw
        .data
        .iter()
        .map(|&v| {
            if v == 0 || Some(v) == invalid {
                0.0
            } else {
                v as f32 / per_metre
            }
        })
        .collect();
    Ok(Image {
        width: raw.width,
        height: raw.height,
        channels: 1,
        data,
    })
}

/// Opens a dataset folder by its layout: `calib.txt` + `image_0|image_2`
/// (KITTI), `rgb.txt` (TUM), `frame-000000.pose.txt` (7-Scenes).
pub fn open(dir: &Path) -> Result<Box<dyn Sequence>> {
    if dir.join("calib.txt").is_file()
        && (dir.join("image_0").is_dir() || dir.join("image_2").is_dir())
    {
        Ok(Box::new(kitti::Kitti::open(
            dir,
            &kitti::KittiOptions::default(),
        )?))
    } else if dir.join("rgb.txt").is_file() {
        Ok(Box::new(tum::Tum::open(dir)?))
    } else if dir.join("frame-000000.pose.txt").is_file() {
        Ok(Box::new(sevenscenes::SevenScenes::open(dir)?))
    } else {
        bail!("{}: not a KITTI (calib.txt with image_0/ or image_2/), TUM (rgb.txt) or 7-Scenes (frame-000000.pose.txt) folder", dir.display())
    }
}
