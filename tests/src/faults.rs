//! A [`Sequence`] that replays another one with faults injected, frame by
//! frame: what an onboard camera and depth sensor deliver on a bad day.
//!
//! Each frame of the faulty sequence names the base frame it shows and the
//! fault applied to it. Ground truth follows the fault where the fault is
//! physical (a static camera repeats a pose, a camera turning in place has
//! the rotated pose and the depth it would see), and stays the base frame's
//! where the fault is in the data (an unreadable file, NaN in a depth map,
//! a black image): the ground truth says what really happened.

use std::path::PathBuf;

use anyhow::{bail, Result};
use ovo::datasets::{ColorMode, DepthMap, Intrinsics, Sequence};
use ovo::eval::se3::Pose;
use ovo::imageio::{FlowField, Image};

/// What is wrong with one frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Fault {
    None,
    /// The frame's files cannot be read (a dropped or corrupt frame).
    Unreadable,
    /// Every depth value replaced by this one (NaN, +inf, 0, negative).
    DepthValue(f32),
    /// The left half of the depth map replaced by this value.
    DepthHalf(f32),
    /// The camera turned in place about its own y axis by this many
    /// degrees from the base frame (pose and depth follow; the image is
    /// the base frame's, which only the networks would read).
    Yaw(f64),
    /// A black image (all 0).
    Black,
    /// A saturated image (all 255).
    Saturated,
    /// The image's exposure scaled by this gain (clipped to 0..255).
    Gain(f32),
}

/// One frame of a faulty sequence.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FrameSpec {
    /// The base frame shown.
    pub source: usize,
    pub fault: Fault,
    /// Seconds.
    pub stamp: f64,
}

pub struct Faulty {
    base: Box<dyn Sequence>,
    frames: Vec<FrameSpec>,
    label: String,
}

impl Faulty {
    /// `sources[i]` is the base frame of frame i, with `faults` applied
    /// (by frame index of the faulty sequence); stamps are `i * dt`, dt the
    /// base's frame spacing.
    pub fn new(base: Box<dyn Sequence>, label: &str, sources: &[usize], faults: &[(usize, Fault)]) -> Result<Faulty> {
        let dt = base.timestamp(1)? - base.timestamp(0)?;
        let mut frames: Vec<FrameSpec> = sources.iter().enumerate().map(|(i, &s)| FrameSpec { source: s, fault: Fault::None, stamp: i as f64 * dt }).collect();
        for &(i, f) in faults {
            match frames.get_mut(i) {
                Some(fr) => fr.fault = f,
                None => bail!("fault at frame {i}, sequence has {}", frames.len()),
            }
        }
        for f in &frames {
            if f.source >= base.len() {
                bail!("base frame {} out of range", f.source);
            }
        }
        Ok(Faulty { base, frames, label: label.to_string() })
    }

    /// The same sequence with two frames' stamps swapped.
    pub fn swap_stamps(mut self, a: usize, b: usize) -> Faulty {
        let (sa, sb) = (self.frames[a].stamp, self.frames[b].stamp);
        self.frames[a].stamp = sb;
        self.frames[b].stamp = sa;
        self
    }

    pub fn specs(&self) -> &[FrameSpec] {
        &self.frames
    }

    fn spec(&self, i: usize) -> Result<FrameSpec> {
        match self.frames.get(i) {
            Some(s) => Ok(*s),
            None => bail!("{}: frame {i} out of range", self.name()),
        }
    }
}

/// `R_y(deg)`, the camera turning right about its y (down) axis.
fn yaw(deg: f64) -> [[f64; 3]; 3] {
    let (s, c) = deg.to_radians().sin_cos();
    [[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]]
}

fn mat_vec(r: &[[f64; 3]; 3], v: [f64; 3]) -> [f64; 3] {
    [0, 1, 2].map(|i| r[i][0] * v[0] + r[i][1] * v[1] + r[i][2] * v[2])
}

/// The depth a camera rotated in place by `r` (`X_a = r X_t`) sees, from
/// the base view's depth: pure rotation maps pixels independently of depth,
/// so each pixel's ray is looked up in the base view (nearest pixel) and
/// its z re-expressed in the rotated frame. Rays that leave the base view
/// get 0 (no depth).
fn rotated_depth(d: &DepthMap, k: &Intrinsics, r: &[[f64; 3]; 3]) -> DepthMap {
    let mut out = Image { width: d.width, height: d.height, channels: 1, data: vec![0.0f32; d.width * d.height] };
    for v in 0..d.height {
        for u in 0..d.width {
            let ray = [(u as f64 - k.cx) / k.fx, (v as f64 - k.cy) / k.fy, 1.0];
            let ra = mat_vec(r, ray);
            if ra[2] <= 1e-6 {
                continue;
            }
            let (qu, qv) = (k.fx * ra[0] / ra[2] + k.cx, k.fy * ra[1] / ra[2] + k.cy);
            let (iu, iv) = (qu.round(), qv.round());
            if iu < 0.0 || iv < 0.0 || iu >= d.width as f64 || iv >= d.height as f64 {
                continue;
            }
            let za = d.data[iv as usize * d.width + iu as usize] as f64;
            if za > 0.0 && za.is_finite() {
                out.data[v * d.width + u] = (za / ra[2]) as f32;
            }
        }
    }
    out
}

impl Sequence for Faulty {
    fn name(&self) -> String {
        format!("faulty({}):{}", self.label, self.base.name())
    }
    fn len(&self) -> usize {
        self.frames.len()
    }
    fn native_size(&self) -> (usize, usize) {
        self.base.native_size()
    }
    fn intrinsics(&self) -> Intrinsics {
        self.base.intrinsics()
    }
    fn timestamp(&self, i: usize) -> Result<f64> {
        Ok(self.spec(i)?.stamp)
    }
    fn image_path(&self, i: usize) -> Result<PathBuf> {
        let s = self.spec(i)?;
        if s.fault == Fault::Unreadable {
            return Ok(PathBuf::from(format!("injected-fault/unreadable-frame-{i}.png")));
        }
        self.base.image_path(s.source)
    }
    fn gt_pose(&self, i: usize) -> Result<Option<Pose>> {
        let s = self.spec(i)?;
        let p = self.base.gt_pose(s.source)?;
        Ok(match (p, s.fault) {
            (Some(p), Fault::Yaw(deg)) => Some(p.compose(&Pose { r: yaw(deg), t: [0.0; 3] })),
            (p, _) => p,
        })
    }
    fn gt_depth(&self, i: usize) -> Result<Option<DepthMap>> {
        let s = self.spec(i)?;
        if s.fault == Fault::Unreadable {
            bail!("{}: frame {i}: cannot read injected-fault/unreadable-frame-{i} (injected fault)", self.name());
        }
        let Some(mut d) = self.base.gt_depth(s.source)? else { return Ok(None) };
        match s.fault {
            Fault::DepthValue(v) => d.data.iter_mut().for_each(|x| *x = v),
            Fault::DepthHalf(v) => {
                let w = d.width;
                for (j, x) in d.data.iter_mut().enumerate() {
                    if j % w < w / 2 {
                        *x = v;
                    }
                }
            }
            Fault::Yaw(deg) => d = rotated_depth(&d, &self.base.intrinsics(), &yaw(deg)),
            _ => {}
        }
        Ok(Some(d))
    }
    fn gt_flow(&self, _i: usize) -> Result<Option<FlowField>> {
        Ok(None)
    }
    fn image_u8(&self, i: usize, mode: ColorMode) -> Result<Image<u8>> {
        let s = self.spec(i)?;
        if s.fault == Fault::Unreadable {
            bail!("{}: cannot decode image injected-fault/unreadable-frame-{i}.png (injected fault)", self.name());
        }
        let mut img = self.base.image_u8(s.source, mode)?;
        match s.fault {
            Fault::Black => img.data.iter_mut().for_each(|x| *x = 0),
            Fault::Saturated => img.data.iter_mut().for_each(|x| *x = 255),
            Fault::Gain(g) => img.data.iter_mut().for_each(|x| *x = (*x as f32 * g).round().clamp(0.0, 255.0) as u8),
            _ => {}
        }
        Ok(img)
    }
}
