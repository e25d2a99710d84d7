//! Robust correspondences from dense forward and backward flow (METHOD.md
//! step 3, DF-VO's `kp_selection`): forward-backward consistency and a
//! minimum flow magnitude, then the best-consistency N within a G x G grid
//! (N / G^2 per cell), as a fixed-capacity collection.
//!
//! Flow fields are row-major `[u, v]` pairs of `width * height` pixels, f32
//! as the networks produce them.

use super::GeometryError;
use heapless::Vec;

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SelectionConfig {
    /// Maximum forward-backward inconsistency in pixels (DF-VO: 0.1).
    pub max_inconsistency: f32,
    /// Minimum flow magnitude in pixels (3).
    pub min_flow: f32,
    /// Grid cells per side (10).
    pub grid: usize,
    /// Points kept in total (2000): `total / grid^2` per cell.
    pub total: usize,
    /// Failure below this many points (200) ...
    pub min_points: usize,
    /// ... or when fewer than this fraction of cells yield one (0.1).
    pub min_cell_fraction: f32,
}

impl Default for SelectionConfig {
    fn default() -> Self {
        SelectionConfig { max_inconsistency: 0.1, min_flow: 3.0, grid: 10, total: 2000, min_points: 200, min_cell_fraction: 0.1 }
    }
}

/// Most points a grid cell may keep (the per-cell candidate list is a
/// fixed array of this size).
pub const MAX_PER_CELL: usize = 64;

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Correspondence {
    /// Pixel in the first image (integer pixel centre).
    pub p0: [f32; 2],
    /// Where the forward flow takes it in the second image.
    pub p1: [f32; 2],
    /// Forward-backward inconsistency in pixels.
    pub inconsistency: f32,
}

/// Bilinear sample of a 2-channel field, `None` outside.
fn sample(flow: &[f32], width: usize, height: usize, x: f32, y: f32) -> Option<[f32; 2]> {
    if !(x >= 0.0 && y >= 0.0 && x <= (width - 1) as f32 && y <= (height - 1) as f32) {
        return None;
    }
    let x0 = (libm::floorf(x) as usize).min(width.saturating_sub(2));
    let y0 = (libm::floorf(y) as usize).min(height.saturating_sub(2));
    let (ax, ay) = (x - x0 as f32, y - y0 as f32);
    let at = |xx: usize, yy: usize, c: usize| flow.get(2 * (yy * width + xx) + c).copied();
    let mut out = [0.0f32; 2];
    for (c, o) in out.iter_mut().enumerate() {
        let v00 = at(x0, y0, c)?;
        let v10 = at(x0 + 1, y0, c)?;
        let v01 = at(x0, y0 + 1, c)?;
        let v11 = at(x0 + 1, y0 + 1, c)?;
        let top = v00 + ax * (v10 - v00);
        let bot = v01 + ax * (v11 - v01);
        *o = top + ay * (bot - top);
    }
    Some(out)
}

/// The best `per_cell` candidates of one grid cell, by inconsistency,
/// ties by offer order (kept sorted; a new candidate goes after equal
/// ones). Both selection paths fill cells through this one type, so the
/// dense and the sparse path apply the same grid rule.
pub struct CellBest {
    best: Vec<Correspondence, MAX_PER_CELL>,
    per_cell: usize,
}

impl CellBest {
    /// Offers one candidate that passed the filters.
    pub fn offer(&mut self, cand: Correspondence) -> Result<(), GeometryError> {
        let inc = cand.inconsistency;
        let pos = self.best.iter().position(|c| inc.total_cmp(&c.inconsistency).is_lt()).unwrap_or(self.best.len());
        if pos >= self.per_cell {
            return Ok(());
        }
        if self.best.len() == self.per_cell {
            self.best.pop();
        }
        self.best.insert(pos, cand).map_err(|_| GeometryError::Capacity)
    }
}

/// The flow-magnitude rule: `|(u, v)|^2 > min_flow^2` (so NaN, and with
/// `min_flow = 0` exactly zero flow, never pass).
#[inline]
pub fn passes_magnitude(u: f32, v: f32, cfg: &SelectionConfig) -> bool {
    let min2 = cfg.min_flow * cfg.min_flow;
    u * u + v * v > min2
}

/// The consistency rule: `inconsistency < max_inconsistency` (NaN never passes).
#[inline]
pub fn passes_consistency(inconsistency: f32, cfg: &SelectionConfig) -> bool {
    inconsistency < cfg.max_inconsistency
}

/// The grid part of every selection: checks the configuration against the
/// image and `CAP`, runs `fill(xs, xe, ys, ye, cell)` for each cell of the
/// `grid x grid` partition of `width x height` pixels (row-major cells,
/// `[xs, xe) x [ys, ye)`), appends each cell's best to `out` (cleared
/// first) and applies `min_points` and `min_cell_fraction`. Errors as
/// [`select`].
pub fn select_cells<const CAP: usize, F>(width: usize, height: usize, cfg: &SelectionConfig, out: &mut Vec<Correspondence, CAP>, mut fill: F) -> Result<(), GeometryError>
where
    F: FnMut(usize, usize, usize, usize, &mut CellBest) -> Result<(), GeometryError>,
{
    out.clear();
    let cells = cfg.grid.saturating_mul(cfg.grid);
    if cfg.grid == 0 || cells > width.saturating_mul(height) {
        return Err(GeometryError::BadConfig);
    }
    let per_cell = cfg.total / cells;
    if per_cell == 0 || per_cell > MAX_PER_CELL {
        return Err(GeometryError::BadConfig);
    }
    if CAP < per_cell * cells {
        return Err(GeometryError::Capacity);
    }
    let mut filled = 0usize;
    for gy in 0..cfg.grid {
        let (ys, ye) = (gy * height / cfg.grid, (gy + 1) * height / cfg.grid);
        for gx in 0..cfg.grid {
            let (xs, xe) = (gx * width / cfg.grid, (gx + 1) * width / cfg.grid);
            let mut cell = CellBest { best: Vec::new(), per_cell };
            fill(xs, xe, ys, ye, &mut cell)?;
            if !cell.best.is_empty() {
                filled += 1;
            }
            for c in cell.best {
                out.push(c).map_err(|_| GeometryError::Capacity)?;
            }
        }
    }
    if out.len() < cfg.min_points || (filled as f32) < cfg.min_cell_fraction * cells as f32 {
        return Err(GeometryError::TooFewPoints);
    }
    Ok(())
}

/// Selects correspondences into `out` (cleared first). Errors: field sizes
/// wrong or images smaller than 2x2 (`LengthMismatch`), per-cell quota above
/// `MAX_PER_CELL` or capacity `CAP` below `total` (`BadConfig`/`Capacity`),
/// too few points or cells (`TooFewPoints`). NaN flow is simply not selected.
pub fn select<const CAP: usize>(
    fwd: &[f32],
    bwd: &[f32],
    width: usize,
    height: usize,
    cfg: &SelectionConfig,
    out: &mut Vec<Correspondence, CAP>,
) -> Result<(), GeometryError> {
    out.clear();
    let expected = width.checked_mul(height).and_then(|n| n.checked_mul(2));
    if width < 2 || height < 2 || expected != Some(fwd.len()) || bwd.len() != fwd.len() {
        return Err(GeometryError::LengthMismatch);
    }
    select_cells(width, height, cfg, out, |xs, xe, ys, ye, cell| {
        for y in ys..ye {
            for x in xs..xe {
                let i = 2 * (y * width + x);
                let (Some(&u), Some(&v)) = (fwd.get(i), fwd.get(i + 1)) else { continue };
                if !passes_magnitude(u, v, cfg) {
                    continue;
                }
                let (qx, qy) = (x as f32 + u, y as f32 + v);
                let Some(b) = sample(bwd, width, height, qx, qy) else { continue };
                let (du, dv) = (u + b[0], v + b[1]);
                let inc = libm::sqrtf(du * du + dv * dv);
                if !passes_consistency(inc, cfg) {
                    continue;
                }
                cell.offer(Correspondence { p0: [x as f32, y as f32], p1: [qx, qy], inconsistency: inc })?;
            }
        }
        Ok(())
    })
}

/// Selects from given correspondences (a sparse tracker's matches) with the
/// rules of [`select`]: `p0` must be an integer pixel of the first image
/// (the depth filter indexes the keyframe by it) and `p1` a finite point
/// inside the second (as the dense path needs the backward flow there);
/// then the same consistency, magnitude (on `p1 - p0`) and grid rules, the
/// grid cell chosen by `p0`, ties by list order. Errors as [`select`]
/// (`LengthMismatch` only for images smaller than 2x2).
pub fn select_from_candidates<const CAP: usize>(
    candidates: &[Correspondence],
    width: usize,
    height: usize,
    cfg: &SelectionConfig,
    out: &mut Vec<Correspondence, CAP>,
) -> Result<(), GeometryError> {
    out.clear();
    if width < 2 || height < 2 {
        return Err(GeometryError::LengthMismatch);
    }
    let (wf, hf) = (width as f32, height as f32);
    select_cells(width, height, cfg, out, |xs, xe, ys, ye, cell| {
        let (xs, xe, ys, ye) = (xs as f32, xe as f32, ys as f32, ye as f32);
        for c in candidates {
            let [x, y] = c.p0;
            if !(x >= xs && x < xe && y >= ys && y < ye && x == libm::floorf(x) && y == libm::floorf(y)) {
                continue;
            }
            let [qx, qy] = c.p1;
            if !(qx >= 0.0 && qy >= 0.0 && qx <= wf - 1.0 && qy <= hf - 1.0) {
                continue;
            }
            if !passes_magnitude(qx - x, qy - y, cfg) || !passes_consistency(c.inconsistency, cfg) {
                continue;
            }
            cell.offer(*c)?;
        }
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    const W: usize = 80;
    const H: usize = 60;

    fn fields(shift: [f32; 2]) -> ([f32; 2 * W * H], [f32; 2 * W * H]) {
        let mut f = [0.0; 2 * W * H];
        let mut b = [0.0; 2 * W * H];
        for i in 0..W * H {
            f[2 * i] = shift[0];
            f[2 * i + 1] = shift[1];
            b[2 * i] = -shift[0];
            b[2 * i + 1] = -shift[1];
        }
        (f, b)
    }

    #[test]
    fn keeps_the_quota_per_cell_and_rejects_small_motion() {
        let (mut f, b) = fields([4.0, 0.0]);
        // One inconsistent pixel must not be selected.
        f[2 * (5 * W + 5)] = 4.5;
        let cfg = SelectionConfig { grid: 4, total: 160, min_points: 10, ..Default::default() };
        let mut out: Vec<Correspondence, 256> = Vec::new();
        select(&f, &b, W, H, &cfg, &mut out).unwrap();
        assert!(out.len() > 100 && out.len() <= 160);
        assert!(out.iter().all(|c| !(c.p0 == [5.0, 5.0])));
        let (f, b) = fields([1.0, 1.0]);
        assert_eq!(select(&f, &b, W, H, &cfg, &mut out).err(), Some(GeometryError::TooFewPoints));
    }

    #[test]
    fn bad_sizes_and_capacity_are_errors() {
        let (f, b) = fields([4.0, 0.0]);
        let mut out: Vec<Correspondence, 8> = Vec::new();
        assert_eq!(select(&f, &b[..10], W, H, &SelectionConfig::default(), &mut out).err(), Some(GeometryError::LengthMismatch));
        let cfg = SelectionConfig { grid: 4, total: 160, min_points: 10, ..Default::default() };
        assert_eq!(select(&f, &b, W, H, &cfg, &mut out).err(), Some(GeometryError::Capacity));
    }

    #[test]
    fn candidates_follow_the_dense_rules() {
        // The dense selection of a uniform 4 px shift, offered as a list,
        // selects exactly the same points.
        let (f, b) = fields([4.0, 0.0]);
        let cfg = SelectionConfig { grid: 4, total: 160, min_points: 10, ..Default::default() };
        let mut dense: Vec<Correspondence, 256> = Vec::new();
        select(&f, &b, W, H, &cfg, &mut dense).unwrap();
        // Every pixel whose shifted partner stays inside, row-major (a fixed
        // array: the core's tests use no allocating collection either).
        let mut all = [Correspondence { p0: [0.0; 2], p1: [0.0; 2], inconsistency: 0.0 }; H * (W - 4)];
        for (i, c) in all.iter_mut().enumerate() {
            let (x, y) = ((i % (W - 4)) as f32, (i / (W - 4)) as f32);
            *c = Correspondence { p0: [x, y], p1: [x + 4.0, y], inconsistency: 0.0 };
        }
        let mut sparse: Vec<Correspondence, 256> = Vec::new();
        select_from_candidates(&all, W, H, &cfg, &mut sparse).unwrap();
        assert_eq!(&dense[..], &sparse[..]);
        // Rejected: non-integer or outside p0, non-finite or outside p1,
        // too inconsistent, too small a flow.
        let bad = [
            Correspondence { p0: [3.5, 2.0], p1: [9.0, 2.0], inconsistency: 0.0 },
            Correspondence { p0: [-1.0, 2.0], p1: [9.0, 2.0], inconsistency: 0.0 },
            Correspondence { p0: [3.0, 2.0], p1: [f32::INFINITY, 2.0], inconsistency: 0.0 },
            Correspondence { p0: [3.0, 2.0], p1: [f32::NAN, 2.0], inconsistency: 0.0 },
            Correspondence { p0: [3.0, 2.0], p1: [W as f32, 2.0], inconsistency: 0.0 },
            Correspondence { p0: [3.0, 2.0], p1: [9.0, 2.0], inconsistency: 0.2 },
            Correspondence { p0: [3.0, 2.0], p1: [9.0, 2.0], inconsistency: f32::NAN },
            Correspondence { p0: [3.0, 2.0], p1: [4.0, 3.0], inconsistency: 0.0 },
        ];
        let one = SelectionConfig { grid: 1, total: 10, min_points: 1, min_cell_fraction: 0.0, ..Default::default() };
        assert_eq!(select_from_candidates(&bad, W, H, &one, &mut sparse).err(), Some(GeometryError::TooFewPoints));
        assert!(sparse.is_empty());
        let good = Correspondence { p0: [3.0, 2.0], p1: [9.0, 2.0], inconsistency: 0.05 };
        let mut list = bad.to_vec();
        list.push(good);
        select_from_candidates(&list, W, H, &one, &mut sparse).unwrap();
        assert_eq!(&sparse[..], &[good]);
    }
}
