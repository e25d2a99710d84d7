//! [`KltTracker`]: the keyframe's corners and pyramid, the current frame's
//! pyramid, and the per-corner state between frames.

use heapless::Vec;

use super::corners;
use super::image::{self, Level};
use super::lk::{self, Lost, Pyramid, Template};
use super::{KltConfig, KltError, MAX_CELL_CANDIDATES, MAX_CORNER_RADIUS, MAX_LEVELS, MAX_POINTS, MAX_WINDOW_RADIUS};
use crate::exec::{for_each_part, split_count, Executor, SEQUENTIAL};
use crate::geometry::correspondences::Correspondence;

/// One corner's outcome in a frame, before the matches are assembled.
#[derive(Clone, Copy, Debug)]
enum PointResult {
    /// Lost in an earlier frame: not tracked.
    Dead,
    /// Found at `p1` with forward-backward error `fb` (not yet checked).
    Found { p1: [f32; 2], fb: f32 },
    Lost(Lost),
}

/// Multiply-adds of tracking one point both ways, roughly (what a task is
/// worth to [`split_count`]): a 21x21 window, a few iterations on each of
/// 4 levels, twice.
const POINT_WORK: usize = 21 * 21 * 4 * 4 * 2;

/// Parts of the corner list per worker in [`KltTracker::track_on`].
const PARTS_PER_WORKER: usize = 8;

/// What one [`KltTracker::track`] call did.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct KltStats {
    /// Corners still alive before this frame (lost corners stay lost until
    /// the next keyframe: their last position is no guess any more).
    pub active: usize,
    /// Tracked both ways within `fb_threshold`: the matches.
    pub tracked: usize,
    /// Lost because the estimate left the image.
    pub lost_left_image: usize,
    /// Lost because the LK system was ill-conditioned (too little texture).
    pub lost_ill_conditioned: usize,
    /// Lost because a window touched a non-finite pixel.
    pub lost_non_finite: usize,
    /// Lost because the forward-backward error exceeded `fb_threshold`.
    pub lost_fb: usize,
    /// Median forward-backward error of the tracked points (the lower of
    /// the two middle values for an even count), `None` when none tracked.
    pub median_fb: Option<f32>,
}

/// Shi-Tomasi corners on the keyframe tracked into each frame by pyramidal
/// LK with a forward-backward check. See the module docs for conventions.
pub struct KltTracker<'m> {
    cfg: KltConfig,
    levels: [Level; MAX_LEVELS + 1],
    key_img: &'m mut [f32],
    key_gx: &'m mut [f32],
    key_gy: &'m mut [f32],
    cur_img: &'m mut [f32],
    cur_gx: &'m mut [f32],
    cur_gy: &'m mut [f32],
    tmp: &'m mut [f32],
    resp: &'m mut [f32],
    taken: &'m mut [f32],
    has_keyframe: bool,
    corners: Vec<[f32; 2], MAX_POINTS>,
    guess: [[f32; 2]; MAX_POINTS],
    alive: [bool; MAX_POINTS],
    fb: [f32; MAX_POINTS],
    matches: Vec<Correspondence, MAX_POINTS>,
    window: Template,
    results: [PointResult; MAX_POINTS],
}

/// The level table and the lengths of one pyramid, the downsampling
/// scratch and one full image.
fn plan(cfg: &KltConfig) -> Result<([Level; MAX_LEVELS + 1], usize, usize, usize), KltError> {
    let ok = cfg.width >= 2
        && cfg.height >= 2
        && cfg.levels <= MAX_LEVELS
        && (1..=MAX_WINDOW_RADIUS).contains(&cfg.window_radius)
        && cfg.max_iterations > 0
        && cfg.epsilon > 0.0
        && cfg.epsilon.is_finite()
        && cfg.min_eigen >= 0.0
        && cfg.min_eigen.is_finite()
        && cfg.fb_threshold > 0.0
        && cfg.max_corners <= MAX_POINTS
        && cfg.grid > 0
        && cfg.quality > 0.0
        && cfg.quality <= 1.0
        && cfg.min_distance >= 0.0
        && cfg.min_distance.is_finite()
        && cfg.min_distance <= 64.0
        && (1..=MAX_CORNER_RADIUS).contains(&cfg.corner_radius);
    if !ok {
        return Err(KltError::BadConfig);
    }
    let n = cfg.width.checked_mul(cfg.height).ok_or(KltError::BadConfig)?;
    let cells = cfg.grid.checked_mul(cfg.grid).ok_or(KltError::BadConfig)?;
    let per_cell = cfg.max_corners / cells;
    if cells > n || per_cell == 0 || per_cell > MAX_CELL_CANDIDATES {
        return Err(KltError::BadConfig);
    }
    let (levels, pyr) = image::plan_levels(cfg.width, cfg.height, cfg.levels).ok_or(KltError::BadConfig)?;
    let coarsest = levels.get(cfg.levels).copied().unwrap_or_default();
    if coarsest.width < 4 || coarsest.height < 4 {
        return Err(KltError::BadConfig);
    }
    let tmp = cfg.width.div_ceil(2).checked_mul(cfg.height).ok_or(KltError::BadConfig)?;
    Ok((levels, pyr, tmp, n))
}

impl<'m> KltTracker<'m> {
    /// f32 the tracker needs from the caller: two pyramids with their
    /// gradients, the downsampling scratch, the corner response and the
    /// minimum-distance mask.
    pub fn memory_len(cfg: &KltConfig) -> Result<usize, KltError> {
        let (_, pyr, tmp, n) = plan(cfg)?;
        pyr.checked_mul(6).and_then(|p| p.checked_add(tmp)).and_then(|p| p.checked_add(2 * n)).ok_or(KltError::BadConfig)
    }

    /// Checks the configuration and carves every buffer out of `memory`.
    pub fn new(cfg: &KltConfig, memory: &'m mut [f32]) -> Result<Self, KltError> {
        let (levels, pyr, tmp, n) = plan(cfg)?;
        let needed = Self::memory_len(cfg)?;
        if memory.len() < needed {
            return Err(KltError::MemoryTooSmall { needed, got: memory.len() });
        }
        let (key_img, rest) = memory.split_at_mut(pyr);
        let (key_gx, rest) = rest.split_at_mut(pyr);
        let (key_gy, rest) = rest.split_at_mut(pyr);
        let (cur_img, rest) = rest.split_at_mut(pyr);
        let (cur_gx, rest) = rest.split_at_mut(pyr);
        let (cur_gy, rest) = rest.split_at_mut(pyr);
        let (tmp, rest) = rest.split_at_mut(tmp);
        let (resp, rest) = rest.split_at_mut(n);
        let (taken, _) = rest.split_at_mut(n);
        Ok(KltTracker {
            cfg: *cfg,
            levels,
            key_img,
            key_gx,
            key_gy,
            cur_img,
            cur_gx,
            cur_gy,
            tmp,
            resp,
            taken,
            has_keyframe: false,
            corners: Vec::new(),
            guess: [[0.0; 2]; MAX_POINTS],
            alive: [false; MAX_POINTS],
            fb: [0.0; MAX_POINTS],
            matches: Vec::new(),
            window: Template::new(),
            results: [PointResult::Dead; MAX_POINTS],
        })
    }

    pub fn config(&self) -> &KltConfig {
        &self.cfg
    }

    fn check_len(&self, gray: &[f32]) -> Result<(), KltError> {
        let expected = self.cfg.width * self.cfg.height;
        if gray.len() != expected {
            return Err(KltError::LengthMismatch { expected, got: gray.len() });
        }
        Ok(())
    }

    /// Makes `gray` the keyframe: builds and keeps its pyramid and
    /// gradients, detects its corners (Shi-Tomasi on the grid) and resets
    /// every corner's guess to its keyframe position. Returns the corner
    /// count; an image without texture gives 0 (then `track` matches
    /// nothing). Errors (nothing changes): `gray` of the wrong length.
    pub fn set_keyframe(&mut self, gray: &[f32]) -> Result<usize, KltError> {
        self.check_len(gray)?;
        let nlev = self.cfg.levels + 1;
        let levels = self.levels.get(..nlev).unwrap_or(&[]);
        image::build_pyramid(gray, levels, self.key_img, self.tmp);
        image::pyramid_gradients(self.key_img, levels, self.key_gx, self.key_gy);
        let n0 = self.cfg.width * self.cfg.height;
        let (gx, gy) = (self.key_gx.get(..n0).unwrap_or(&[]), self.key_gy.get(..n0).unwrap_or(&[]));
        let r = self.cfg.corner_radius;
        corners::response(gx, gy, self.cfg.width, self.cfg.height, r, r + 1, self.resp);
        corners::select(&self.cfg, self.resp, self.taken, &mut self.corners);
        for (k, c) in self.corners.iter().enumerate() {
            if let (Some(g), Some(a)) = (self.guess.get_mut(k), self.alive.get_mut(k)) {
                *g = *c;
                *a = true;
            }
        }
        self.matches.clear();
        self.has_keyframe = true;
        Ok(self.corners.len())
    }

    /// The keyframe's corners (integer pixels), in grid-cell order.
    pub fn corners(&self) -> &[[f32; 2]] {
        &self.corners
    }

    /// Tracks every live keyframe corner into `gray`: forward from the
    /// keyframe (initial guess: its position in the previous frame, the
    /// keyframe position after `set_keyframe`), then back from the found
    /// position to the keyframe (initial guess: that same position, as
    /// OpenCV's reverse call without `OPTFLOW_USE_INITIAL_FLOW`), keeping the
    /// points whose forward-backward error is within `fb_threshold`. The
    /// survivors replace [`matches`](Self::matches). Errors (nothing
    /// changes): no keyframe yet, `gray` of the wrong length. Non-finite
    /// pixels never panic: the points whose windows touch them are lost.
    pub fn track(&mut self, gray: &[f32]) -> Result<KltStats, KltError> {
        self.track_on(&SEQUENTIAL, gray)
    }

    /// [`track`](Self::track) with the corners split over `exec`'s workers:
    /// each corner is tracked on its own (its own window, the same code),
    /// and the matches are then assembled in corner order, so the result is
    /// the same bits for any executor.
    pub fn track_on(&mut self, exec: &dyn Executor, gray: &[f32]) -> Result<KltStats, KltError> {
        if !self.has_keyframe {
            return Err(KltError::NoKeyframe);
        }
        self.check_len(gray)?;
        let nlev = self.cfg.levels + 1;
        let levels = self.levels.get(..nlev).unwrap_or(&[]);
        image::build_pyramid(gray, levels, self.cur_img, self.tmp);
        image::pyramid_gradients(self.cur_img, levels, self.cur_gx, self.cur_gy);
        let key = Pyramid { img: self.key_img, gx: self.key_gx, gy: self.key_gy, levels };
        let cur = Pyramid { img: self.cur_img, gx: self.cur_gx, gy: self.cur_gy, levels };
        let cfg = self.cfg;
        let mut stats = KltStats::default();
        self.matches.clear();
        let n = self.corners.len();
        let (corners, guesses, alive) = (&self.corners, &self.guess, &self.alive);
        let one = |k: usize, window: &mut Template| -> PointResult {
            match (corners.get(k), guesses.get(k), alive.get(k)) {
                (Some(p0), Some(guess), Some(true)) => match track_both_ways(&cfg, &key, &cur, *p0, *guess, window) {
                    Ok((p1, fb)) => PointResult::Found { p1, fb },
                    Err(why) => PointResult::Lost(why),
                },
                _ => PointResult::Dead,
            }
        };
        let results = self.results.get_mut(..n).unwrap_or(&mut []);
        let tasks = split_count(exec, n.saturating_mul(POINT_WORK)).min(n);
        if tasks < 2 {
            for (k, r) in results.iter_mut().enumerate() {
                *r = one(k, &mut self.window);
            }
        } else {
            // Corners cost very different amounts (a lost one stops early,
            // a slow one runs every iteration on every level): several parts
            // per worker, handed out as workers free up, keep one worker
            // from finishing its half long before the other.
            let per = n.div_ceil(tasks.saturating_mul(PARTS_PER_WORKER).min(n));
            for_each_part(exec, results, per, &|t, part, _| {
                let mut window = Template::new();
                for (q, r) in part.iter_mut().enumerate() {
                    *r = one(t * per + q, &mut window);
                }
            });
        }
        let mut nfb = 0usize;
        for (k, p0) in self.corners.iter().enumerate() {
            let (Some(alive), Some(guess), Some(result)) = (self.alive.get_mut(k), self.guess.get_mut(k), self.results.get(k)) else { break };
            let result = match *result {
                PointResult::Dead => continue,
                PointResult::Found { p1, fb } => Ok((p1, fb)),
                PointResult::Lost(why) => Err(why),
            };
            stats.active += 1;
            match result {
                Ok((p1, fb)) if fb <= cfg.fb_threshold => {
                    *guess = p1;
                    if self.matches.push(Correspondence { p0: *p0, p1, inconsistency: fb }).is_ok() {
                        if let Some(slot) = self.fb.get_mut(nfb) {
                            *slot = fb;
                            nfb += 1;
                        }
                    }
                }
                Ok(_) => {
                    *alive = false;
                    stats.lost_fb += 1;
                }
                Err(why) => {
                    *alive = false;
                    match why {
                        Lost::LeftImage => stats.lost_left_image += 1,
                        Lost::IllConditioned => stats.lost_ill_conditioned += 1,
                        Lost::NonFinite => stats.lost_non_finite += 1,
                    }
                }
            }
        }
        stats.tracked = self.matches.len();
        if let Some(fb) = self.fb.get_mut(..nfb) {
            fb.sort_unstable_by(|a, b| a.total_cmp(b));
            stats.median_fb = fb.get(nfb.saturating_sub(1) / 2).copied();
        }
        Ok(stats)
    }

    /// The last frame's matches: `p0` the integer keyframe corner, `p1` its
    /// tracked position, `inconsistency` the forward-backward error (px).
    pub fn matches(&self) -> &[Correspondence] {
        &self.matches
    }
}

/// Tracks `p0` forward from `guess`, then back from where it was found;
/// the point and its forward-backward error.
fn track_both_ways(cfg: &KltConfig, key: &Pyramid<'_>, cur: &Pyramid<'_>, p0: [f32; 2], guess: [f32; 2], window: &mut Template) -> Result<([f32; 2], f32), Lost> {
    let p1 = lk::track_point(cfg, key, cur, p0, guess, window)?;
    // The way back starts where the point was found, not at the corner:
    // started at the corner, a wrong local minimum found forward is one
    // backward too, and the check passes.
    let back = lk::track_point(cfg, cur, key, p1, p1, window)?;
    let (dx, dy) = (back[0] - p0[0], back[1] - p0[1]);
    Ok((p1, libm::sqrtf(dx * dx + dy * dy)))
}
