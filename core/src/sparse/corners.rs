//! Shi-Tomasi corners on a grid (OpenCV's `goodFeaturesToTrack` idea with
//! the odometry's grid): the minimum eigenvalue of the structure tensor
//! summed over a `(2 r + 1)^2` window, 3x3 local maxima above `quality`
//! times the strongest response, the best `max_corners / grid^2` per cell
//! that keep `min_distance` from every corner accepted before them.
//! Corners are integer pixels: the odometry's depth filter indexes the
//! keyframe by them.

use heapless::Vec;

use super::{KltConfig, MAX_CELL_CANDIDATES, MAX_POINTS};

/// The minimum-eigenvalue response of every pixel into `resp`; pixels
/// closer than `margin` to the border get 0 (their tensor would read the
/// replicated border). The window sum runs rows then columns in order.
pub(crate) fn response(gx: &[f32], gy: &[f32], w: usize, h: usize, radius: usize, margin: usize, resp: &mut [f32]) {
    let r = radius as isize;
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            let inside = x >= margin && y >= margin && x + margin < w && y + margin < h;
            let mut v = 0.0f32;
            if inside {
                let (mut a, mut b, mut c) = (0.0f32, 0.0f32, 0.0f32);
                for dy in -r..=r {
                    for dx in -r..=r {
                        let k = (y as isize + dy) as usize * w + (x as isize + dx) as usize;
                        let (u, t) = (gx.get(k).copied().unwrap_or(f32::NAN), gy.get(k).copied().unwrap_or(f32::NAN));
                        a += u * u;
                        b += u * t;
                        c += t * t;
                    }
                }
                v = min_eigen(a, b, c);
            }
            if let Some(o) = resp.get_mut(i) {
                *o = v;
            }
        }
    }
}

/// The smaller eigenvalue of `[[a, b], [b, c]]`: `(a + c) / 2 - sqrt(((a -
/// c) / 2)^2 + b^2)`; NaN in gives NaN out.
pub(crate) fn min_eigen(a: f32, b: f32, c: f32) -> f32 {
    let (m, d) = ((a + c) * 0.5, (a - c) * 0.5);
    m - libm::sqrtf(d * d + b * b)
}

/// A candidate: response and row-major pixel index.
#[derive(Clone, Copy)]
struct Cand {
    score: f32,
    index: usize,
}

/// Strictly better: larger score (`total_cmp`), then smaller index.
fn better(a: &Cand, b: &Cand) -> bool {
    match a.score.total_cmp(&b.score) {
        core::cmp::Ordering::Greater => true,
        core::cmp::Ordering::Less => false,
        core::cmp::Ordering::Equal => a.index < b.index,
    }
}

/// Selects the corners into `out` (cleared first) from the response map;
/// `taken` (`w * h`) is scratch for the minimum-distance mask. Non-finite
/// responses are never candidates. Returns nothing: an image without
/// texture simply yields no corner.
pub(crate) fn select(cfg: &KltConfig, resp: &[f32], taken: &mut [f32], out: &mut Vec<[f32; 2], MAX_POINTS>) {
    out.clear();
    let (w, h) = (cfg.width, cfg.height);
    let mut max = 0.0f32;
    for &v in resp {
        if v.is_finite() && v > max {
            max = v;
        }
    }
    if !(max > 0.0) {
        return;
    }
    let threshold = cfg.quality * max;
    for t in taken.iter_mut() {
        *t = 0.0;
    }
    let at = |x: usize, y: usize| resp.get(y * w + x).copied().unwrap_or(f32::NAN);
    let cells = cfg.grid * cfg.grid;
    let per_cell = (cfg.max_corners / cells).min(MAX_CELL_CANDIDATES);
    let d = cfg.min_distance;
    let reach = libm::ceilf(d) as isize;
    for gy in 0..cfg.grid {
        let (ys, ye) = (gy * h / cfg.grid, (gy + 1) * h / cfg.grid);
        for gx in 0..cfg.grid {
            let (xs, xe) = (gx * w / cfg.grid, (gx + 1) * w / cfg.grid);
            // The strongest local maxima of the cell, best first.
            let mut best: Vec<Cand, MAX_CELL_CANDIDATES> = Vec::new();
            for y in ys..ye {
                for x in xs..xe {
                    let v = at(x, y);
                    if !(v.is_finite() && v >= threshold && v > 0.0) {
                        continue;
                    }
                    let mut peak = true;
                    for (nx, ny) in [(-1, -1), (0, -1), (1, -1), (-1, 0), (1, 0), (-1, 1), (0, 1), (1, 1)] {
                        let (xx, yy) = (x as isize + nx, y as isize + ny);
                        if xx < 0 || yy < 0 || xx as usize >= w || yy as usize >= h {
                            continue;
                        }
                        // A NaN neighbour is not comparable: no peak next to it.
                        if !(at(xx as usize, yy as usize) <= v) {
                            peak = false;
                            break;
                        }
                    }
                    if !peak {
                        continue;
                    }
                    let cand = Cand { score: v, index: y * w + x };
                    let pos = best.iter().position(|c| better(&cand, c)).unwrap_or(best.len());
                    if pos >= MAX_CELL_CANDIDATES {
                        continue;
                    }
                    if best.is_full() {
                        best.pop();
                    }
                    if best.insert(pos, cand).is_err() {
                        continue;
                    }
                }
            }
            let mut kept = 0usize;
            for c in &best {
                if kept >= per_cell {
                    break;
                }
                let (x, y) = (c.index % w, c.index / w);
                if taken.get(c.index).copied().unwrap_or(1.0) != 0.0 {
                    continue;
                }
                if out.push([x as f32, y as f32]).is_err() {
                    return;
                }
                kept += 1;
                // Mark every pixel closer than `min_distance`.
                for dy in -reach..=reach {
                    for dx in -reach..=reach {
                        let (xx, yy) = (x as isize + dx, y as isize + dy);
                        if xx < 0 || yy < 0 || xx as usize >= w || yy as usize >= h {
                            continue;
                        }
                        if ((dx * dx + dy * dy) as f32) < d * d {
                            if let Some(t) = taken.get_mut(yy as usize * w + xx as usize) {
                                *t = 1.0;
                            }
                        }
                    }
                }
            }
        }
    }
}
