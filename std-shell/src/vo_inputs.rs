//! The shell-side sources of the odometry's per-frame inputs
//! (`ovo_core::vo::FrameInputs`): flow between keyframe and frame, and the
//! keyframe's depth prior with its uncertainty.
//!
//! ORACLE sources, built from a sequence's ground truth, test the geometric
//! back end on its own. The `net` sources (FlowNet, DepthNet, online
//! adaptation) live in `ovo_core::vo::adapt::NetFrontEnd`; this module
//! gives them their inputs ([`planar_rgb`], [`relative_pose_f32`]).
//!
//! Flow (`gt`): the *rigid* flow of the static scene, computed from the
//! ground-truth depth of the source frame and the ground-truth poses:
//! `F(a, b)(p) = pi(T_b_a D_a(p) K^-1 p~) - p`. Both directions are rigid
//! flows from their own frame's depth (F(k,t) from D_k, F(t,k) from D_t), so
//! the forward-backward check rejects exactly what it should: occluded and
//! out-of-view pixels. We chose this over chaining the dataset's
//! consecutive-frame flows because chaining (bilinear composition,
//! [`chain_flows`]) accumulates interpolation error at every hop and has no
//! backward counterpart in the datasets; `tests/tests/vo_inputs.rs` checks
//! that the rigid flow equals the dataset's flow for consecutive frames and
//! the chained flow over gaps of several frames. Pixels without valid depth,
//! or whose point falls behind the other camera, get NaN flow (never
//! selected).
//!
//! Depth (`gt`, `gt-noisy`): ground truth clamped to `[min_depth,
//! max_depth]` with invalid pixels (0, e.g. sky) set to `max_depth`, as a
//! network whose output range is bounded would give. `gt-noisy` multiplies
//! by a global scale and a smooth seeded random field `1 + a f(x, y)`
//! (`|f| <= 1`, a sum of low-frequency sinusoids, a new field per frame).
//! Sigma (the inverse-depth standard deviation DepthNet will predict) is
//! `rel / D`: for `gt` 0.05, for `gt-noisy` twice the field amplitude, and 1
//! / max_depth where depth was invalid.

// `!(x > 0.0)` is deliberate: it also rejects NaN.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use anyhow::{bail, Result};
use ovo_core::rng::Pcg32;

use crate::datasets::{DepthMap, Intrinsics};
use crate::eval::se3::Pose;
use crate::imageio::FlowField;

/// Where the depth prior comes from.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum DepthSource {
    /// Ground truth (ORACLE).
    Gt,
    /// Ground truth times `global_scale` times a smooth random field of
    /// relative amplitude `amplitude`, seeded per frame (ORACLE with noise).
    GtNoisy { amplitude: f32, global_scale: f32, seed: u64 },
}

/// Clamping range of the prior (DepthNet's output range).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DepthRange {
    pub min_depth: f32,
    pub max_depth: f32,
}

/// Interleaved `[u, v]` flow of `width * height` pixels.
pub fn interleave(f: &FlowField) -> Vec<f32> {
    let mut out = vec![f32::NAN; 2 * f.width * f.height];
    for i in 0..f.width * f.height {
        if f.valid[i] {
            out[2 * i] = f.u[i];
            out[2 * i + 1] = f.v[i];
        }
    }
    out
}

/// Rigid flow from frame a to frame b: `depth_a` is frame a's z-depth
/// (0 = invalid), `t_b_a` maps frame a's camera coordinates into frame b's.
pub fn rigid_flow(depth_a: &DepthMap, k: &Intrinsics, t_b_a: &Pose) -> Result<Vec<f32>> {
    if depth_a.channels != 1 || depth_a.data.len() != depth_a.width * depth_a.height {
        bail!("depth map must have one channel and width*height values");
    }
    let (w, h) = (depth_a.width, depth_a.height);
    let mut out = vec![f32::NAN; 2 * w * h];
    for y in 0..h {
        for x in 0..w {
            let d = depth_a.data[y * w + x] as f64;
            if !(d > 0.0 && d.is_finite()) {
                continue;
            }
            let xa = [(x as f64 - k.cx) / k.fx * d, (y as f64 - k.cy) / k.fy * d, d];
            let xb = t_b_a.apply(&xa);
            if !(xb[2] > 1e-9) {
                continue;
            }
            let u = k.fx * xb[0] / xb[2] + k.cx - x as f64;
            let v = k.fy * xb[1] / xb[2] + k.cy - y as f64;
            if u.is_finite() && v.is_finite() {
                out[2 * (y * w + x)] = u as f32;
                out[2 * (y * w + x) + 1] = v as f32;
            }
        }
    }
    Ok(out)
}

/// Bilinear sample of an interleaved flow at (x, y); `None` outside or NaN.
fn sample(flow: &[f32], w: usize, h: usize, x: f32, y: f32) -> Option<[f32; 2]> {
    if !(x >= 0.0 && y >= 0.0 && x <= (w - 1) as f32 && y <= (h - 1) as f32) {
        return None;
    }
    let x0 = (x.floor() as usize).min(w.saturating_sub(2));
    let y0 = (y.floor() as usize).min(h.saturating_sub(2));
    let (ax, ay) = (x - x0 as f32, y - y0 as f32);
    let mut out = [0.0f32; 2];
    for (c, o) in out.iter_mut().enumerate() {
        let at = |xx: usize, yy: usize| flow[2 * (yy * w + xx) + c];
        let top = at(x0, y0) + ax * (at(x0 + 1, y0) - at(x0, y0));
        let bot = at(x0, y0 + 1) + ax * (at(x0 + 1, y0 + 1) - at(x0, y0 + 1));
        *o = top + ay * (bot - top);
    }
    if out[0].is_finite() && out[1].is_finite() {
        Some(out)
    } else {
        None
    }
}

/// Composes F(a,b) and F(b,c) into F(a,c) by bilinear lookup:
/// `F(a,c)(p) = F(a,b)(p) + F(b,c)(p + F(a,b)(p))`; NaN where either is
/// missing.
pub fn chain_flows(ab: &[f32], bc: &[f32], w: usize, h: usize) -> Result<Vec<f32>> {
    if w < 2 || h < 2 || ab.len() != 2 * w * h || bc.len() != ab.len() {
        bail!("chain_flows: both flows must have 2*{w}*{h} values");
    }
    let mut out = vec![f32::NAN; ab.len()];
    for y in 0..h {
        for x in 0..w {
            let i = 2 * (y * w + x);
            let (u, v) = (ab[i], ab[i + 1]);
            if !(u.is_finite() && v.is_finite()) {
                continue;
            }
            if let Some(b) = sample(bc, w, h, x as f32 + u, y as f32 + v) {
                out[i] = u + b[0];
                out[i + 1] = v + b[1];
            }
        }
    }
    Ok(out)
}

/// A smooth field in [-1, 1]: the mean of four sinusoids of 0.5 to 2
/// periods across the image, random directions and phases.
fn smooth_field(w: usize, h: usize, seed: u64) -> Vec<f32> {
    let mut rng = Pcg32::new(seed, 0xf1e1d);
    let waves: Vec<(f32, f32, f32)> = (0..4)
        .map(|_| {
            let periods = 0.5 + 1.5 * rng.next_f32();
            let angle = std::f32::consts::TAU * rng.next_f32();
            let phase = std::f32::consts::TAU * rng.next_f32();
            (periods * angle.cos() / w as f32, periods * angle.sin() / h as f32, phase)
        })
        .collect();
    let mut out = Vec::with_capacity(w * h);
    for y in 0..h {
        for x in 0..w {
            let s: f32 = waves
                .iter()
                .map(|(fx, fy, ph)| (std::f32::consts::TAU * (fx * x as f32 + fy * y as f32) + ph).sin())
                .sum();
            out.push(s / waves.len() as f32);
        }
    }
    out
}

/// The depth prior (depth, inverse-depth sigma) of frame `frame` from its
/// ground-truth depth, as described in the module docs.
/// The parameters of a depth source and range, checked once (bad values
/// are the caller's mistake, not a frame's fault).
pub fn check_depth_source(source: DepthSource, range: DepthRange) -> Result<()> {
    if !(range.min_depth > 0.0 && range.max_depth > range.min_depth && range.max_depth.is_finite()) {
        bail!("depth range must satisfy 0 < min < max");
    }
    if let DepthSource::GtNoisy { amplitude, global_scale, .. } = source {
        if !((0.0..1.0).contains(&amplitude) && global_scale > 0.0 && global_scale.is_finite()) {
            bail!("gt-noisy needs 0 <= amplitude < 1 and a positive global scale");
        }
    }
    Ok(())
}

pub fn depth_prior(gt: &DepthMap, source: DepthSource, range: DepthRange, frame: usize) -> Result<(Vec<f32>, Vec<f32>)> {
    check_depth_source(source, range)?;
    let n = gt.width * gt.height;
    if gt.channels != 1 || gt.data.len() != n {
        bail!("depth map must have one channel and width*height values");
    }
    let (field, amp, scale, rel) = match source {
        DepthSource::Gt => (None, 0.0, 1.0, 0.05),
        DepthSource::GtNoisy { amplitude, global_scale, seed } => {
            if !((0.0..1.0).contains(&amplitude) && global_scale > 0.0 && global_scale.is_finite()) {
                bail!("gt-noisy needs 0 <= amplitude < 1 and a positive global scale");
            }
            let field = smooth_field(gt.width, gt.height, seed.wrapping_add(frame as u64 * 7919));
            (Some(field), amplitude, global_scale, (2.0 * amplitude).max(0.05))
        }
    };
    let mut depth = Vec::with_capacity(n);
    let mut sigma = Vec::with_capacity(n);
    for i in 0..n {
        let g = gt.data[i];
        if g > 0.0 && g.is_finite() {
            let f = field.as_ref().map_or(1.0, |f| 1.0 + amp * f[i]);
            let d = (g * scale * f).clamp(range.min_depth, range.max_depth);
            depth.push(d);
            sigma.push(rel / d);
        } else {
            depth.push(range.max_depth);
            sigma.push(1.0 / range.max_depth);
        }
    }
    Ok((depth, sigma))
}

/// A frame's image (interleaved HWC in [0, 1], 1 or 3 channels) as the
/// networks take it: planar `[3, H, W]`, gray replicated to three
/// channels, written into `out` (`3 W H` values, reused every frame).
pub fn planar_rgb(img: &crate::imageio::Image<f32>, out: &mut [f32]) -> Result<()> {
    let hw = img.width * img.height;
    if out.len() != 3 * hw || img.data.len() != hw * img.channels || !(img.channels == 1 || img.channels == 3) {
        bail!("image of {}x{}x{} does not fit a planar RGB buffer of {} values", img.width, img.height, img.channels, out.len());
    }
    for c in 0..3 {
        let src = c.min(img.channels - 1);
        for (k, o) in out[c * hw..(c + 1) * hw].iter_mut().enumerate() {
            *o = img.data[k * img.channels + src];
        }
    }
    if let Some(i) = out.iter().position(|v| !v.is_finite()) {
        bail!("image has a non-finite value at element {i}");
    }
    Ok(())
}

/// `T_t_k` (keyframe to frame, `X_t = R X_k + t`) from the world poses
/// `T_w_t` and `T_w_k`, as the row-major `[R | t]` f32 array of
/// `ovo_core::refine::photometric::Pose`.
pub fn relative_pose_f32(t_w_t: &ovo_core::geometry::se3::Se3, t_w_k: &ovo_core::geometry::se3::Se3) -> [f32; 12] {
    let rel = t_w_t.inverse().compose(t_w_k);
    let mut out = [0.0f32; 12];
    for i in 0..3 {
        for j in 0..3 {
            out[4 * i + j] = rel.r[i][j] as f32;
        }
        out[4 * i + 3] = rel.t[i] as f32;
    }
    out
}

/// A depth map resized to `width x height` by nearest sampling on pixel
/// centres (depth must not be interpolated across edges; 0 stays invalid).
pub fn resize_depth_nearest(d: &DepthMap, width: usize, height: usize) -> Result<DepthMap> {
    if d.channels != 1 || d.data.len() != d.width * d.height || d.width == 0 || d.height == 0 || width == 0 || height == 0 {
        bail!("depth map must have one channel and width*height values, and the target size must be positive");
    }
    let mut data = Vec::with_capacity(width * height);
    for y in 0..height {
        let sy = (((y as f64 + 0.5) * d.height as f64 / height as f64) as usize).min(d.height - 1);
        for x in 0..width {
            let sx = (((x as f64 + 0.5) * d.width as f64 / width as f64) as usize).min(d.width - 1);
            data.push(d.data[sy * d.width + sx]);
        }
    }
    Ok(crate::imageio::Image { width, height, channels: 1, data })
}

/// Core SE(3) from a shell pose.
pub fn to_core(p: &Pose) -> ovo_core::geometry::se3::Se3 {
    ovo_core::geometry::se3::Se3 { r: p.r, t: p.t }
}

/// Shell pose from a core SE(3).
pub fn from_core(p: &ovo_core::geometry::se3::Se3) -> Pose {
    Pose { r: p.r, t: p.t }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::imageio::Image;

    #[test]
    fn identity_motion_gives_zero_rigid_flow_and_nan_without_depth() {
        let mut d = Image { width: 4, height: 3, channels: 1, data: vec![2.0f32; 12] };
        d.data[5] = 0.0;
        let k = Intrinsics { fx: 10.0, fy: 10.0, cx: 1.5, cy: 1.0 };
        let f = rigid_flow(&d, &k, &Pose::IDENTITY).unwrap();
        assert!(f[10].is_nan() && f[11].is_nan());
        assert!(f.iter().enumerate().filter(|(i, _)| i / 2 != 5).all(|(_, v)| v.abs() < 1e-6));
    }

    #[test]
    fn noisy_prior_stays_within_its_amplitude_and_fills_invalid_pixels() {
        let mut d = Image { width: 16, height: 8, channels: 1, data: vec![5.0f32; 128] };
        d.data[3] = 0.0;
        let range = DepthRange { min_depth: 0.1, max_depth: 100.0 };
        let (depth, sigma) = depth_prior(&d, DepthSource::GtNoisy { amplitude: 0.1, global_scale: 2.0, seed: 3 }, range, 4).unwrap();
        assert_eq!(depth[3], 100.0);
        for (i, (v, s)) in depth.iter().zip(&sigma).enumerate() {
            if i != 3 {
                assert!((*v / 10.0 - 1.0).abs() <= 0.1 + 1e-6, "{v}");
                assert!((s * v - 0.2).abs() < 1e-6);
            }
        }
        assert!(depth.iter().any(|v| (*v - 10.0).abs() > 0.01), "the field is not constant");
    }
}
