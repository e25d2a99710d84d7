//! Renders one frame: supersampled colour, z-depth of the pixel centre, and
//! the ground-truth optical flow to the next and to the previous frame
//! (with occlusion test). The backward flow is there because a flow network
//! is asked for both directions (forward-backward consistency), and one
//! trained on forward pairs alone fails on the reversed motion.

use rayon::prelude::*;

use super::geometry::Ray;
use super::math::v3;
use super::noise::{hash3, unit};
use super::scene::Scene;

/// Flow of one pixel to the next frame; `valid` is false where the surface
/// point is not visible in the next frame (occluded, behind the camera,
/// outside the image) or where there is no surface (sky).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FlowPx {
    pub u: f32,
    pub v: f32,
    pub valid: bool,
}

pub struct FrameOut {
    pub width: usize,
    pub height: usize,
    /// 8-bit RGB, row-major.
    pub rgb: Vec<u8>,
    /// Z-depth in metres per pixel, 0 where no surface.
    pub depth: Vec<f32>,
    /// Flow to frame + 1 (None for the last frame).
    pub flow: Option<Vec<FlowPx>>,
    /// Flow to frame - 1 (None for frame 0).
    pub flow_back: Option<Vec<FlowPx>>,
}

/// Ray of camera `frame` through pixel coordinates `(px, py)`; its direction
/// has camera-frame z = 1, so the hit parameter is the z-depth.
pub fn camera_ray(scene: &Scene, frame: usize, px: f64, py: f64) -> Ray {
    let k = &scene.intrinsics;
    let pose = scene.camera[frame];
    let d = v3((px - k.cx) / k.fx, (py - k.cy) / k.fy, 1.0);
    Ray { o: pose.t, d: pose.rotate(d) }
}

struct PixelOut {
    rgb: [u8; 3],
    depth: f32,
    flow: FlowPx,
    flow_back: FlowPx,
}

const NO_FLOW: FlowPx = FlowPx { u: 0.0, v: 0.0, valid: false };

/// Flow of the surface point `hit` (seen at `(px, py)` in `frame`) to frame `next`.
fn flow_at(scene: &Scene, next: usize, px: f64, py: f64, hit: &super::scene::SceneHit) -> FlowPx {
    let k = &scene.intrinsics;
    let world = scene.object_pose(hit.object, next).apply(hit.p_object);
    let pc = scene.camera[next].inverse().apply(world);
    if pc.z <= 1e-6 {
        return NO_FLOW;
    }
    let (u1, v1) = (k.fx * pc.x / pc.z + k.cx, k.fy * pc.y / pc.z + k.cy);
    if !(u1 >= 0.0 && v1 >= 0.0 && u1 <= (k.width - 1) as f64 && v1 <= (k.height - 1) as f64) {
        return NO_FLOW;
    }
    let fu = u1 - px;
    let fv = v1 - py;
    if fu.abs() >= 511.0 || fv.abs() >= 511.0 {
        return NO_FLOW;
    }
    let seen = scene.trace(next, &camera_ray(scene, next, u1, v1));
    let visible = matches!(seen, Some(h) if h.object == hit.object && (h.t - pc.z).abs() <= 1e-4 * pc.z.max(1.0));
    FlowPx { u: fu as f32, v: fv as f32, valid: visible }
}

fn pixel(scene: &Scene, frame: usize, x: usize, y: usize, ss: usize, seed: u64) -> PixelOut {
    let (px, py) = (x as f64, y as f64);
    let centre_ray = camera_ray(scene, frame, px, py);
    let centre = scene.trace(frame, &centre_ray);
    let depth = centre.map(|h| h.t as f32).unwrap_or(0.0);
    let flow = match (&centre, frame + 1 < scene.frames()) {
        (Some(h), true) => flow_at(scene, frame + 1, px, py, h),
        _ => NO_FLOW,
    };
    let flow_back = match (&centre, frame > 0) {
        (Some(h), true) => flow_at(scene, frame - 1, px, py, h),
        _ => NO_FLOW,
    };
    // Stratified, seeded jitter: ss x ss cells over the pixel footprint; for
    // odd ss the middle cell's sample is the pixel centre, traced above.
    let mut sum = [0.0f64; 3];
    for j in 0..ss {
        for i in 0..ss {
            if ss % 2 == 1 && i == ss / 2 && j == ss / 2 {
                let c = scene.shade(&centre_ray, centre);
                for k in 0..3 {
                    sum[k] += c[k];
                }
                continue;
            }
            let h = hash3(x as i64, y as i64, (frame * ss * ss + j * ss + i) as i64, seed);
            let ox = (i as f64 + unit(h)) / ss as f64 - 0.5;
            let oy = (j as f64 + unit(h.rotate_left(32))) / ss as f64 - 0.5;
            let c = scene.radiance(frame, &camera_ray(scene, frame, px + ox, py + oy));
            for k in 0..3 {
                sum[k] += c[k];
            }
        }
    }
    let gain = scene.exposure.get(frame).copied().unwrap_or(1.0) / (ss * ss) as f64;
    let rgb = [0, 1, 2].map(|c| {
        let lin = (sum[c] * gain * scene.white_balance[c]).clamp(0.0, 1.0);
        (libm::pow(lin, 1.0 / 2.2) * 255.0).round() as u8
    });
    PixelOut { rgb, depth, flow, flow_back }
}

/// Renders frame `frame` with `ss x ss` samples per pixel; rows run in
/// parallel but every pixel is a pure function of its inputs, so the result
/// does not depend on the thread count.
pub fn render_frame(scene: &Scene, frame: usize, ss: usize, seed: u64) -> FrameOut {
    let (w, h) = (scene.intrinsics.width, scene.intrinsics.height);
    let rows: Vec<Vec<PixelOut>> =
        (0..h).into_par_iter().map(|y| (0..w).map(|x| pixel(scene, frame, x, y, ss, seed)).collect()).collect();
    let mut rgb = Vec::with_capacity(w * h * 3);
    let mut depth = Vec::with_capacity(w * h);
    let mut flow = Vec::with_capacity(w * h);
    let mut flow_back = Vec::with_capacity(w * h);
    for p in rows.iter().flatten() {
        rgb.extend_from_slice(&p.rgb);
        depth.push(p.depth);
        flow.push(p.flow);
        flow_back.push(p.flow_back);
    }
    let has_flow = frame + 1 < scene.frames();
    FrameOut { width: w, height: h, rgb, depth, flow: has_flow.then_some(flow), flow_back: (frame > 0).then_some(flow_back) }
}
