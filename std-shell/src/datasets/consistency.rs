//! Physical checks of ground truth: warping one frame into another with
//! ground-truth depth and pose (or flow) must explain the second image far
//! better than no warp. These catch wrong pose conventions (inverted,
//! transposed, wrong intrinsics) that counting frames cannot.

// `!(x > 0.0)` is deliberate throughout: NaN must fail these checks.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use anyhow::{bail, Result};

use super::{DepthMap, Intrinsics};
use crate::eval::se3::Pose;
use crate::imageio::{FlowField, Image};

/// Mean absolute photometric errors over the pixels that land inside the
/// second image: after the warp, and without it (same pixels).
#[derive(Clone, Copy, Debug)]
pub struct WarpError {
    pub warped: f64,
    pub identity: f64,
    pub pixels: usize,
}

fn bilinear(img: &Image<f32>, x: f64, y: f64) -> Option<f32> {
    if img.width == 0 || img.height == 0 {
        return None;
    }
    if !(x >= 0.0 && y >= 0.0 && x <= (img.width - 1) as f64 && y <= (img.height - 1) as f64) {
        return None;
    }
    let (x0, y0) = (x.floor() as usize, y.floor() as usize);
    let (x1, y1) = ((x0 + 1).min(img.width - 1), (y0 + 1).min(img.height - 1));
    let (wx, wy) = ((x - x0 as f64) as f32, (y - y0 as f64) as f32);
    let a = img.at(x0, y0, 0) * (1.0 - wx) + img.at(x1, y0, 0) * wx;
    let b = img.at(x0, y1, 0) * (1.0 - wx) + img.at(x1, y1, 0) * wx;
    Some(a * (1.0 - wy) + b * wy)
}

fn finish(warped: f64, identity: f64, pixels: usize) -> Result<WarpError> {
    if pixels == 0 {
        bail!("no pixel warps inside the second image");
    }
    Ok(WarpError {
        warped: warped / pixels as f64,
        identity: identity / pixels as f64,
        pixels,
    })
}

/// Warps gray image `a` into `b` with depth of `a` (back-projected with
/// `k_depth`), the motion `t_b_a` (frame-a coordinates to frame-b
/// coordinates, i.e. `T_w_b^-1 T_w_a`) and `k_b` for the projection; images
/// must be single-channel and of the depth's size.
pub fn depth_pose_warp_error(
    a: &Image<f32>,
    b: &Image<f32>,
    depth_a: &DepthMap,
    k_depth: &Intrinsics,
    k_image: &Intrinsics,
    t_b_a: &Pose,
) -> Result<WarpError> {
    if a.channels != 1
        || b.channels != 1
        || (a.width, a.height) != (depth_a.width, depth_a.height)
        || (b.width, b.height) != (a.width, a.height)
    {
        bail!("warp check needs gray images of the depth's size");
    }
    let (mut we, mut ie, mut n) = (0.0, 0.0, 0usize);
    for v in 0..a.height {
        for u in 0..a.width {
            let d = depth_a.at(u, v, 0) as f64;
            if !(d > 0.0) {
                continue;
            }
            // Depth pixel -> 3D in camera a, and the matching pixel of the
            // image of camera a (identical when both intrinsics agree).
            let p = [
                (u as f64 - k_depth.cx) / k_depth.fx * d,
                (v as f64 - k_depth.cy) / k_depth.fy * d,
                d,
            ];
            let ua = k_image.fx * p[0] / p[2] + k_image.cx;
            let va = k_image.fy * p[1] / p[2] + k_image.cy;
            let q = t_b_a.apply(&p);
            if !(q[2] > 1e-6) {
                continue;
            }
            let ub = k_image.fx * q[0] / q[2] + k_image.cx;
            let vb = k_image.fy * q[1] / q[2] + k_image.cy;
            let (Some(ia), Some(ib), Some(ib0)) = (
                bilinear(a, ua, va),
                bilinear(b, ub, vb),
                bilinear(b, ua, va),
            ) else {
                continue;
            };
            we += (ia - ib).abs() as f64;
            ie += (ia - ib0).abs() as f64;
            n += 1;
        }
    }
    finish(we, ie, n)
}

/// Warps gray image `a` into `b` with the flow from `a` to `b` (valid
/// pixels only).
pub fn flow_warp_error(a: &Image<f32>, b: &Image<f32>, flow: &FlowField) -> Result<WarpError> {
    if a.channels != 1
        || b.channels != 1
        || (a.width, a.height) != (flow.width, flow.height)
        || (b.width, b.height) != (a.width, a.height)
    {
        bail!("flow check needs gray images of the flow's size");
    }
    let (mut we, mut ie, mut n) = (0.0, 0.0, 0usize);
    for v in 0..a.height {
        for u in 0..a.width {
            let i = v * a.width + u;
            if !flow.valid[i] {
                continue;
            }
            let Some(ib) = bilinear(b, u as f64 + flow.u[i] as f64, v as f64 + flow.v[i] as f64)
            else {
                continue;
            };
            let ia = a.at(u, v, 0);
            we += (ia - ib).abs() as f64;
            ie += (ia - b.at(u, v, 0)).abs() as f64;
            n += 1;
        }
    }
    finish(we, ie, n)
}
