//! Pyramidal Lucas-Kanade for one point (Bouguet's formulation, as
//! `calcOpticalFlowPyrLK`): coarse to fine, at each level a few
//! Gauss-Newton steps on the window's brightness difference with the
//! template's gradients, the result doubled into the next level's initial
//! guess. Window pixels whose sample falls outside either image are left
//! out of the sums (the replicated border is not the scene, and near the
//! border it would bias the estimate by tenths of a pixel), so the system
//! is summed again each iteration over the pixels inside both; a window
//! less than half inside the template image is not trusted.

use super::image::{Level, WindowSampler, MAX_WINDOW};
use super::KltConfig;

/// Why one point was lost.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Lost {
    /// The estimate left the image at level 0 (or a level started outside).
    LeftImage,
    /// The window's minimum eigenvalue is below `min_eigen` at level 0.
    IllConditioned,
    /// A window touched a non-finite pixel, or a step was not finite.
    NonFinite,
}

/// One image pyramid and its gradients, with the level table.
#[derive(Clone, Copy)]
pub(crate) struct Pyramid<'a> {
    pub img: &'a [f32],
    pub gx: &'a [f32],
    pub gy: &'a [f32],
    pub levels: &'a [Level],
}

/// One level: its size, image, x and y gradients.
type LevelView<'a> = (Level, &'a [f32], &'a [f32], &'a [f32]);

impl<'a> Pyramid<'a> {
    fn level(&self, l: usize) -> Option<LevelView<'a>> {
        let lv = *self.levels.get(l)?;
        let r = lv.offset..lv.offset + lv.width * lv.height;
        Some((lv, self.img.get(r.clone())?, self.gx.get(r.clone())?, self.gy.get(r)?))
    }
}

/// The template of one level: brightness and gradients of the window.
pub(crate) struct Template {
    t: [f32; MAX_WINDOW],
    gx: [f32; MAX_WINDOW],
    gy: [f32; MAX_WINDOW],
    valid: [bool; MAX_WINDOW],
}

impl Template {
    pub fn new() -> Self {
        Template { t: [0.0; MAX_WINDOW], gx: [0.0; MAX_WINDOW], gy: [0.0; MAX_WINDOW], valid: [false; MAX_WINDOW] }
    }
}

fn inside(p: [f32; 2], lv: &Level) -> bool {
    p[0] >= 0.0 && p[1] >= 0.0 && p[0] <= (lv.width - 1) as f32 && p[1] <= (lv.height - 1) as f32
}

/// Tracks the level-0 point `from` of `tmpl` into `target`, starting at the
/// level-0 guess `guess`. Returns the level-0 position in `target`.
pub(crate) fn track_point(cfg: &KltConfig, tmpl: &Pyramid<'_>, target: &Pyramid<'_>, from: [f32; 2], guess: [f32; 2], win: &mut Template) -> Result<[f32; 2], Lost> {
    let top = cfg.levels;
    let r = cfg.window_radius;
    let area = (2 * r + 1) * (2 * r + 1);
    let top_scale = 1.0 / (1u32 << top) as f32;
    let mut g = [guess[0] * top_scale, guess[1] * top_scale];
    for level in (0..=top).rev() {
        if level < top {
            g = [g[0] * 2.0, g[1] * 2.0];
        }
        let scale = 1.0 / (1u32 << level) as f32;
        let c = [from[0] * scale, from[1] * scale];
        let (Some((lv, ti, tgx, tgy)), Some((lt, ji, _, _))) = (tmpl.level(level), target.level(level)) else { return Err(Lost::NonFinite) };
        if level == 0 {
            if !inside(c, &lv) || !inside(g, &lt) {
                return Err(Lost::LeftImage);
            }
        } else {
            // The last level-0 pixel scales to just beyond the last coarse
            // pixel ((w - 1) / 2 > (w + 1) / 2 - 1 for even w): keep the
            // guess on the coarse grid rather than losing border points.
            g = [g[0].clamp(0.0, (lt.width - 1) as f32), g[1].clamp(0.0, (lt.height - 1) as f32)];
        }
        // Template window (pixels whose sample lies outside the image are
        // marked and left out of every sum) and its 2x2 system, summed in
        // window order.
        let Some(ts) = WindowSampler::new(c[0], c[1], r, lv.width, lv.height) else { return Err(Lost::NonFinite) };
        let side = ts.side();
        let (mut a11, mut a12, mut a22, mut count) = (0.0f32, 0.0f32, 0.0f32, 0usize);
        for j in 0..side {
            for i in 0..side {
                let k = j * side + i;
                let ok = ts.inside(i, j);
                let (t, x, y) = if ok { (ts.at(ti, i, j), ts.at(tgx, i, j), ts.at(tgy, i, j)) } else { (0.0, 0.0, 0.0) };
                if let (Some(a), Some(b), Some(d), Some(v)) = (win.t.get_mut(k), win.gx.get_mut(k), win.gy.get_mut(k), win.valid.get_mut(k)) {
                    *a = t;
                    *b = x;
                    *d = y;
                    *v = ok;
                }
                if ok {
                    a11 += x * x;
                    a12 += x * y;
                    a22 += y * y;
                    count += 1;
                    if !t.is_finite() {
                        a11 = f32::NAN;
                    }
                }
            }
        }
        if !(a11.is_finite() && a12.is_finite() && a22.is_finite()) {
            return Err(Lost::NonFinite);
        }
        let eig = super::corners::min_eigen(a11, a12, a22) / (count.max(1) as f32);
        if !(eig >= cfg.min_eigen) || count * 2 < area {
            if level == 0 {
                return Err(Lost::IllConditioned);
            }
            continue; // too flat (or mostly outside) at this level: keep the guess, refine finer
        }
        for _ in 0..cfg.max_iterations {
            let Some(js) = WindowSampler::new(g[0], g[1], r, lt.width, lt.height) else { return Err(Lost::NonFinite) };
            // The system over the pixels inside both images (the set
            // changes as the window moves near a border).
            let (mut h11, mut h12, mut h22, mut b1, mut b2) = (0.0f32, 0.0f32, 0.0f32, 0.0f32, 0.0f32);
            for j in 0..side {
                for i in 0..side {
                    let k = j * side + i;
                    let (Some(t), Some(x), Some(y), Some(ok)) = (win.t.get(k), win.gx.get(k), win.gy.get(k), win.valid.get(k)) else { return Err(Lost::NonFinite) };
                    if !(*ok && js.inside(i, j)) {
                        continue;
                    }
                    let e = js.at(ji, i, j) - *t;
                    h11 += *x * *x;
                    h12 += *x * *y;
                    h22 += *y * *y;
                    b1 += e * *x;
                    b2 += e * *y;
                }
            }
            let det = h11 * h22 - h12 * h12;
            if !(det > f32::EPSILON * (h11 + h22) * (h11 + h22)) {
                if level == 0 {
                    return Err(Lost::IllConditioned);
                }
                break;
            }
            // delta = -H^-1 b
            let inv_det = 1.0 / det;
            let dx = (h12 * b2 - h22 * b1) * inv_det;
            let dy = (h12 * b1 - h11 * b2) * inv_det;
            if !(dx.is_finite() && dy.is_finite()) {
                return Err(Lost::NonFinite);
            }
            let next = [g[0] + dx, g[1] + dy];
            if !inside(next, &lt) {
                // At a coarse level the window is most of the image and a
                // step out is no verdict yet (as OpenCV): stop refining
                // there; at level 0 the point has left the image.
                if level == 0 {
                    return Err(Lost::LeftImage);
                }
                break;
            }
            g = next;
            if dx * dx + dy * dy < cfg.epsilon * cfg.epsilon {
                break;
            }
        }
    }
    Ok(g)
}
