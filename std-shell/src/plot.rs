//! Trajectory top view as a PNG, drawn by a small rasteriser (no plotting
//! crate): ground truth in black, estimate in green, a square at the start,
//! a light grid at a round spacing, equal scale on both axes.
//!
//! "Top view" is a world plane chosen by the caller (x-z for KITTI, whose
//! world is the first camera's frame with y pointing down), or the plane
//! spanned by the two axes along which the ground truth extends most
//! (usually x-y for TUM's motion-capture frame).

// `!(x > 0.0)` is deliberate throughout: NaN must fail these checks.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use std::path::Path;

use anyhow::{bail, Result};

use crate::eval::se3::Pose;
use crate::imageio::{write_rgb8, Image};

/// What was drawn, for the caller's report.
#[derive(Clone, Copy, Debug)]
pub struct PlotInfo {
    /// World axes on the horizontal and vertical image axes (0 = x, 1 = y, 2 = z).
    pub axes: (usize, usize),
    /// Grid spacing in metres.
    pub grid_m: f64,
}

const GT_COLOR: [u8; 3] = [0, 0, 0];
const EST_COLOR: [u8; 3] = [0, 170, 60];
const GRID_COLOR: [u8; 3] = [225, 225, 225];

struct Canvas {
    img: Image<u8>,
    /// Pixels drawn along dashed lines so far, so that dashes run on across
    /// the many short segments of a trajectory.
    dash_phase: usize,
}

impl Canvas {
    fn new(size: usize) -> Canvas {
        Canvas {
            img: Image {
                width: size,
                height: size,
                channels: 3,
                data: vec![255; size * size * 3],
            },
            dash_phase: 0,
        }
    }

    fn dot(&mut self, x: i64, y: i64, radius: i64, c: [u8; 3]) {
        for dy in -radius..=radius {
            for dx in -radius..=radius {
                let (px, py) = (x + dx, y + dy);
                if px >= 0
                    && py >= 0
                    && (px as usize) < self.img.width
                    && (py as usize) < self.img.height
                {
                    let i = (py as usize * self.img.width + px as usize) * 3;
                    self.img.data[i..i + 3].copy_from_slice(&c);
                }
            }
        }
    }

    fn line(&mut self, a: (f64, f64), b: (f64, f64), radius: i64, c: [u8; 3], dash: Option<usize>) {
        let steps = ((b.0 - a.0).abs().max((b.1 - a.1).abs()).ceil() as usize).max(1);
        for s in 0..steps {
            if let Some(d) = dash {
                self.dash_phase += 1;
                if (self.dash_phase / d) % 2 == 1 {
                    continue;
                }
            }
            let t = s as f64 / steps as f64;
            let (x, y) = (a.0 + (b.0 - a.0) * t, a.1 + (b.1 - a.1) * t);
            self.dot(x.round() as i64, y.round() as i64, radius, c);
        }
    }
}

/// A round grid spacing (1, 2 or 5 times a power of ten) giving about 5-10
/// lines over `extent`.
fn nice_step(extent: f64) -> f64 {
    let raw = extent / 8.0;
    let p = 10f64.powf(raw.log10().floor());
    [1.0, 2.0, 5.0, 10.0]
        .iter()
        .map(|m| m * p)
        .find(|&s| s >= raw)
        .unwrap_or(10.0 * p)
}

/// Draws `gt` and `est` (already aligned) to a `size` x `size` PNG, on the
/// world `plane` (horizontal, vertical axis indices) or, with `None`, the
/// plane of the ground truth's two largest extents.
pub fn plot_top_view(
    path: &Path,
    gt: &[Pose],
    est: &[Pose],
    size: usize,
    plane: Option<(usize, usize)>,
) -> Result<PlotInfo> {
    if gt.is_empty() {
        bail!("nothing to plot");
    }
    if size < 64 {
        bail!("plot size {size} is too small (at least 64)");
    }
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for p in gt {
        for k in 0..3 {
            lo[k] = lo[k].min(p.t[k]);
            hi[k] = hi[k].max(p.t[k]);
        }
    }
    let ext = [0, 1, 2].map(|k| hi[k] - lo[k]);
    let drop = (0..3)
        .min_by(|&a, &b| ext[a].total_cmp(&ext[b]).then(a.cmp(&b)))
        .unwrap_or(1);
    let (ax, ay) = match (plane, drop) {
        (Some((h, v)), _) if h < 3 && v < 3 && h != v => (h, v),
        (Some(p), _) => bail!("plot plane {p:?} is not two different axes of x, y, z"),
        (None, 0) => (1, 2),
        (None, 1) => (0, 2),
        (None, _) => (0, 1),
    };
    // Fit both trajectories.
    for p in est {
        if p.is_finite() {
            for k in [ax, ay] {
                lo[k] = lo[k].min(p.t[k]);
                hi[k] = hi[k].max(p.t[k]);
            }
        }
    }
    let span = (hi[ax] - lo[ax]).max(hi[ay] - lo[ay]).max(1e-6);
    let margin = size as f64 * 0.06;
    let scale = (size as f64 - 2.0 * margin) / span;
    let cx = 0.5 * (lo[ax] + hi[ax]);
    let cy = 0.5 * (lo[ay] + hi[ay]);
    let half = size as f64 / 2.0;
    // Image y grows downwards; world vertical axis grows upwards.
    let to_px = |p: &Pose| (half + (p.t[ax] - cx) * scale, half - (p.t[ay] - cy) * scale);
    let mut c = Canvas::new(size);
    let grid = nice_step(span);
    let world_half = half / scale;
    let mut g = ((cx - world_half) / grid).floor() * grid;
    while g <= cx + world_half {
        let x = half + (g - cx) * scale;
        c.line((x, 0.0), (x, size as f64 - 1.0), 0, GRID_COLOR, None);
        g += grid;
    }
    let mut g = ((cy - world_half) / grid).floor() * grid;
    while g <= cy + world_half {
        let y = half - (g - cy) * scale;
        c.line((0.0, y), (size as f64 - 1.0, y), 0, GRID_COLOR, None);
        g += grid;
    }
    for w in gt.windows(2) {
        c.line(to_px(&w[0]), to_px(&w[1]), 1, GT_COLOR, Some(6));
    }
    for w in est.windows(2) {
        if w[0].is_finite() && w[1].is_finite() {
            c.line(to_px(&w[0]), to_px(&w[1]), 1, EST_COLOR, None);
        }
    }
    let s = to_px(&gt[0]);
    for d in [-5.0, 5.0] {
        c.line(
            (s.0 - 5.0, s.1 + d),
            (s.0 + 5.0, s.1 + d),
            0,
            GT_COLOR,
            None,
        );
        c.line(
            (s.0 + d, s.1 - 5.0),
            (s.0 + d, s.1 + 5.0),
            0,
            GT_COLOR,
            None,
        );
    }
    write_rgb8(path, &c.img)?;
    Ok(PlotInfo {
        axes: (ax, ay),
        grid_m: grid,
    })
}
