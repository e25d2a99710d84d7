//! [`Odometry`]: the state carried from frame to frame (keyframe, its depth
//! filter, the last poses) and the per-frame loop described in the module
//! docs of `vo`.

use super::config::OdometryConfig;
use super::pose::{self, Chain, Scratch};
use super::track::{finite_pose, Failure, Solver, Track, VoError};
use super::config::MAX_POINTS;
use crate::exec::{Executor, SEQUENTIAL};
use crate::geometry::correspondences::{self, Correspondence, SelectionConfig};
use crate::geometry::GeometryError;
use crate::geometry::se3::Se3;
use crate::geometry::triangulation::triangulate_pair;
use crate::refine::filter::{self, DepthFilter, FilterConfig, Measurement, PatchPoint, Seed, UpdateStats};

/// DepthNet's output for a keyframe: depth (z, metres or the network's
/// units) and the inverse-depth standard deviation `Sigma`, one value per
/// pixel, row-major.
#[derive(Clone, Copy, Debug)]
pub struct DepthPrior<'a> {
    pub depth: &'a [f32],
    pub sigma: &'a [f32],
}

/// What one frame brings: FlowNet's output between the current keyframe k
/// and this frame t, full resolution, row-major `[u, v]` per pixel.
#[derive(Clone, Copy, Debug)]
pub struct FrameInputs<'a> {
    /// F(k, t): keyframe pixel p moves to p + F(k, t)(p) in frame t.
    pub flow_fwd: &'a [f32],
    /// F(t, k): the backward flow, for the forward-backward check.
    pub flow_bwd: &'a [f32],
    /// The depth prior of *this* frame, used only if it becomes a keyframe.
    /// Callers that compute depth lazily pass `None` and, when the returned
    /// track says `keyframe`, call [`Odometry::set_keyframe_prior`].
    pub depth_prior: Option<DepthPrior<'a>>,
}

/// Where [`Odometry::start_at`] (re)starts: a keyframe's frame index and
/// pose `T_w_k`, and the pose of the frame before it (`None` at the start
/// of a sequence), which the constant-velocity fallback extrapolates from.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct KeyframeStart {
    pub frame: u64,
    pub pose: Se3,
    pub previous_pose: Option<Se3>,
}

/// The geometric odometry. See the `vo` module docs.
pub struct Odometry<'m> {
    cfg: OdometryConfig,
    filter: DepthFilter<'m>,
    scratch: Scratch,
    /// The last measured frame's triangulated keyframe depths (empty after
    /// a keyframe change): see `OdometryConfig::chain_scale`.
    chain: Chain,
    /// The chain moved into the new keyframe (pixel there, depth there),
    /// waiting for its prior: see `OdometryConfig::chain_across_keyframes`.
    transfer: Chain,
    started: bool,
    pending_prior: bool,
    frame: u64,
    keyframe_frame: u64,
    /// `T_w_k` of the current keyframe.
    keyframe_pose: Se3,
    /// `T_w_c` of the last frame and of the one before it.
    last_pose: Se3,
    prev_pose: Option<Se3>,
    consecutive_failures: u32,
    /// Runs the 2D-2D solver's RANSAC runs side by side (default:
    /// [`SEQUENTIAL`]; no result depends on it).
    exec: &'m dyn Executor,
}

impl<'m> Odometry<'m> {
    /// f32 the odometry needs from the caller (the keyframe's depth filter).
    pub fn memory_len(cfg: &OdometryConfig) -> Result<usize, VoError> {
        if !cfg.is_valid() {
            return Err(VoError::BadConfig);
        }
        DepthFilter::memory_len(&filter_config(cfg)).map_err(VoError::Filter)
    }

    /// Checks the configuration and carves the filter out of `memory`.
    pub fn new(cfg: &OdometryConfig, memory: &'m mut [f32]) -> Result<Self, VoError> {
        let needed = Self::memory_len(cfg)?;
        if memory.len() < needed {
            return Err(VoError::MemoryTooSmall { needed, got: memory.len() });
        }
        let cells = cfg.selection.grid.saturating_mul(cfg.selection.grid);
        if cfg.selection.grid == 0 || cells > cfg.width * cfg.height || cfg.selection.total / cells.max(1) == 0 {
            return Err(VoError::BadConfig);
        }
        let filter = DepthFilter::new(&filter_config(cfg), memory).map_err(VoError::Filter)?;
        Ok(Odometry {
            cfg: *cfg,
            filter,
            scratch: Scratch::new(),
            chain: Chain::new(),
            transfer: Chain::new(),
            started: false,
            pending_prior: false,
            frame: 0,
            keyframe_frame: 0,
            keyframe_pose: Se3::IDENTITY,
            last_pose: Se3::IDENTITY,
            prev_pose: None,
            consecutive_failures: 0,
            exec: &SEQUENTIAL,
        })
    }

    /// Runs the essential RANSAC runs and the homography of each frame's
    /// 2D-2D solver as tasks on `exec` from now on. The best run is picked
    /// in run order, so no result changes a bit ([`crate::exec`]).
    pub fn set_executor(&mut self, exec: &'m dyn Executor) {
        self.exec = exec;
    }

    pub fn config(&self) -> &OdometryConfig {
        &self.cfg
    }

    /// The current keyframe's filtered inverse depth (row-major), once started.
    pub fn keyframe_inv_depth(&self) -> Result<&[f32], VoError> {
        self.filter.inv_depth().map_err(VoError::Filter)
    }

    /// The first frame: it is the first keyframe, at pose `start_pose`
    /// (`T_w_c`, e.g. identity). Restarts the odometry if called again.
    pub fn start(&mut self, prior: DepthPrior<'_>, start_pose: Se3) -> Result<Track, VoError> {
        self.start_at(prior, &KeyframeStart { frame: 0, pose: start_pose, previous_pose: None })
    }

    /// Starts (or restarts) the odometry at a keyframe taken at frame
    /// `at.frame`: what the state was right after that keyframe received its
    /// depth prior. The filter is re-initialised from `prior` exactly as a
    /// keyframe's is, the frame counter (which seeds the RANSACs) continues
    /// from `at.frame`, and `at.previous_pose` restores the constant-velocity
    /// history, so a run resumed from one of its own keyframes computes the
    /// same bits as the uninterrupted run (given the same prior). Errors
    /// (nothing changes): a non-finite pose, a prior of the wrong size or
    /// with unusable values.
    pub fn start_at(&mut self, prior: DepthPrior<'_>, at: &KeyframeStart) -> Result<Track, VoError> {
        if !finite_pose(&at.pose) || at.previous_pose.is_some_and(|p| !finite_pose(&p)) {
            return Err(VoError::BadConfig);
        }
        self.check_prior(&prior)?;
        self.filter.init_from_prior(prior.depth, prior.sigma).map_err(VoError::Filter)?;
        self.chain.clear();
        self.transfer.clear();
        self.started = true;
        self.pending_prior = false;
        self.frame = at.frame;
        self.keyframe_frame = at.frame;
        self.keyframe_pose = at.pose;
        self.last_pose = at.pose;
        self.prev_pose = at.previous_pose;
        self.consecutive_failures = 0;
        let mut track = self.empty_track(at.frame, Solver::Initial);
        track.keyframe = true;
        Ok(track)
    }

    /// A frame without inputs: the caller could not read its image (or its
    /// sensor data). The frame gets the constant-velocity pose, flagged as
    /// [`Solver::Fallback`] with [`Failure::NoInput`]; the keyframe and its
    /// filter are kept, so tracking resumes against them when inputs return.
    /// The frame counts as a failure for re-keying, but a skipped frame
    /// never becomes a keyframe itself (it has no depth prior). Errors
    /// (nothing changes): not started, a keyframe still waiting for its prior.
    pub fn skip(&mut self) -> Result<Track, VoError> {
        if !self.started {
            return Err(VoError::NotStarted);
        }
        if self.pending_prior {
            return Err(VoError::KeyframePriorMissing);
        }
        let frame = self.frame + 1;
        let mut track = self.empty_track(frame, Solver::Fallback);
        track.two_view_failure = Some(Failure::NoInput);
        track.pnp_failure = Some(Failure::NoInput);
        track.pose = self.constant_velocity();
        self.consecutive_failures = self.consecutive_failures.saturating_add(1);
        self.prev_pose = Some(self.last_pose);
        self.last_pose = track.pose;
        self.frame = frame;
        Ok(track)
    }

    /// A track at the current pose that measured nothing.
    fn empty_track(&self, frame: u64, solver: Solver) -> Track {
        Track {
            frame,
            pose: self.last_pose,
            keyframe: false,
            reference_keyframe: self.keyframe_frame,
            solver,
            rotation_only: false,
            two_view_failure: None,
            pnp_failure: None,
            correspondences: 0,
            inliers: 0,
            mean_flow_px: 0.0,
            scale: 0.0,
            scale_inliers: 0,
            scale_chained: false,
            gric_essential: f64::INFINITY,
            gric_homography: f64::INFINITY,
            filter: UpdateStats::default(),
        }
    }

    /// The depth prior of the frame the last track made a keyframe, when it
    /// was not passed with that frame's inputs.
    pub fn set_keyframe_prior(&mut self, prior: DepthPrior<'_>) -> Result<(), VoError> {
        if !self.pending_prior {
            return Err(VoError::NoPendingKeyframe);
        }
        self.check_prior(&prior)?;
        self.init_keyframe_prior(&prior)?;
        self.pending_prior = false;
        Ok(())
    }

    /// Tracks one frame against the current keyframe. Errors (nothing
    /// changes): not started, a keyframe still waiting for its prior, flow or
    /// prior of the wrong size, a prior with unusable values. Everything else
    /// — NaN or empty flow, degenerate motion, failing solvers — gives a
    /// finite pose with `solver` and the failure fields saying what happened.
    pub fn track(&mut self, inputs: &FrameInputs<'_>) -> Result<Track, VoError> {
        self.check_ready()?;
        let expected = 2 * self.cfg.width * self.cfg.height;
        for len in [inputs.flow_fwd.len(), inputs.flow_bwd.len()] {
            if len != expected {
                return Err(VoError::LengthMismatch { expected, got: len });
            }
        }
        if let Some(p) = &inputs.depth_prior {
            self.check_prior(p)?;
        }
        self.solve(Source::Dense { fwd: inputs.flow_fwd, bwd: inputs.flow_bwd }, inputs.depth_prior.as_ref())
    }

    /// Tracks one frame from given correspondences instead of dense flow:
    /// `p0` an integer keyframe pixel, `p1` where it is in this frame,
    /// `inconsistency` its forward-backward error (a sparse tracker's
    /// matches, e.g. [`crate::sparse::KltTracker::matches`]). The list goes
    /// through the same selection rules as the dense flow
    /// (`correspondences::select_from_candidates`: `selection`'s
    /// consistency threshold, magnitude filter for 2D-2D and none for PnP,
    /// grid best-N, minimum points and cells) and then the very solver path
    /// of [`track`](Self::track): essential with GRIC and scale, PnP,
    /// rotation-only, constant velocity, the filter update and the keyframe
    /// decision. Matches that break the rules (non-integer or outside `p0`,
    /// non-finite or outside `p1`, NaN inconsistency) are simply not
    /// selected. The consistency threshold is `match_max_inconsistency`
    /// (default: none beyond the tracker's own check), not the dense
    /// flow's `selection.max_inconsistency`.
    /// `depth_prior` is this frame's, used if it becomes a keyframe (as
    /// `FrameInputs::depth_prior`). Errors (nothing changes): not started, a
    /// keyframe still waiting for its prior, a prior of the wrong size or
    /// with unusable values.
    pub fn track_matches(&mut self, matches: &[Correspondence], depth_prior: Option<DepthPrior<'_>>) -> Result<Track, VoError> {
        self.check_ready()?;
        if let Some(p) = &depth_prior {
            self.check_prior(p)?;
        }
        self.solve(Source::Matches(matches), depth_prior.as_ref())
    }

    fn check_ready(&self) -> Result<(), VoError> {
        if !self.started {
            return Err(VoError::NotStarted);
        }
        if self.pending_prior {
            return Err(VoError::KeyframePriorMissing);
        }
        Ok(())
    }

    /// The per-frame path shared by [`track`](Self::track) and
    /// [`track_matches`](Self::track_matches), after their input checks:
    /// only where the correspondences come from differs.
    fn solve(&mut self, source: Source<'_>, depth_prior: Option<&DepthPrior<'_>>) -> Result<Track, VoError> {
        let frame = self.frame + 1;
        let seed = self.cfg.seed ^ frame.wrapping_mul(0x2545_f491_4f6c_dd1d);
        let mut track = self.empty_track(frame, Solver::Fallback);
        let inv_depth = self.filter.inv_depth().map_err(VoError::Filter)?;
        let cfg = self.cfg;
        let s = &mut self.scratch;

        // 1. Correspondences for 2D-2D (with the magnitude filter).
        let selection = match source {
            Source::Dense { .. } => cfg.selection,
            Source::Matches(_) => SelectionConfig { max_inconsistency: cfg.match_max_inconsistency, ..cfg.selection },
        };
        let first = source.select(&cfg, &selection, &mut s.corr);
        let mut relative: Option<Se3> = None; // T_t_k
        let mut rotation = None;
        let mut pnp_inliers_len = None;
        let mut n = s.normalise(&cfg);
        match first {
            Ok(()) if cfg.force_pnp => track.two_view_failure = Some(Failure::Disabled),
            Ok(()) => {
                let tv = pose::two_view(&cfg, self.exec, s, n, inv_depth, &self.chain, seed);
                track.gric_essential = tv.gric_essential;
                track.gric_homography = tv.gric_homography;
                track.rotation_only = tv.rotation.is_some();
                rotation = tv.rotation;
                match tv.pose {
                    Ok(p) => {
                        relative = Some(p);
                        track.solver = Solver::Essential;
                        track.inliers = tv.inliers;
                        track.scale = tv.scale;
                        track.scale_inliers = tv.scale_inliers;
                        track.scale_chained = tv.scale_chained;
                    }
                    Err(f) => track.two_view_failure = Some(f),
                }
            }
            Err(e) => {
                track.two_view_failure = Some(Failure::Selection(e));
            }
        }
        track.correspondences = n;
        track.mean_flow_px = mean_flow(s);

        // 2. PnP when 2D-2D did not give the pose. Small motion fails the
        // magnitude filter, so PnP selects again without it.
        if relative.is_none() {
            let mut have_points = first.is_ok();
            if !have_points {
                let no_magnitude = SelectionConfig { min_flow: 0.0, ..selection };
                match source.select(&cfg, &no_magnitude, &mut s.corr) {
                    Ok(()) => {
                        have_points = true;
                        n = s.normalise(&cfg);
                        track.correspondences = n;
                        track.mean_flow_px = mean_flow(s);
                    }
                    Err(e) => track.pnp_failure = Some(Failure::Selection(e)),
                }
            }
            if have_points {
                match pose::pnp(&cfg, s, n, inv_depth, &self.chain, seed) {
                    Ok((p, inliers, m, chained)) => {
                        track.scale_chained = chained;
                        relative = Some(p);
                        pnp_inliers_len = Some(m);
                        track.solver = Solver::Pnp;
                        track.inliers = inliers;
                        track.scale = crate::geometry::linalg::norm(&p.t);
                    }
                    Err(f) => track.pnp_failure = Some(f),
                }
            }
            if relative.is_none() {
                if let Some(r) = rotation {
                    relative = Some(Se3 { r, t: [0.0; 3] });
                    track.solver = Solver::RotationOnly;
                }
            }
        }

        // 3. The world pose, or the flagged fallback.
        let candidate = relative.map(|rel| self.keyframe_pose.compose(&rel.inverse()));
        match candidate {
            Some(p) if finite_pose(&p) => track.pose = p,
            other => {
                if other.is_some() {
                    track.pnp_failure = Some(Failure::NonFinitePose);
                }
                track.solver = Solver::Fallback;
                relative = None;
                track.pose = self.constant_velocity();
            }
        }

        // 4. Depth filter: triangulated inliers of the pose that was used.
        if let (Some(rel), false) = (relative, track.rotation_only) {
            let source = match track.solver {
                Solver::Essential => Some(None),
                Solver::Pnp => Some(pnp_inliers_len),
                _ => None,
            };
            if let Some(packed) = source {
                track.filter = self.update_filter(&rel, n, packed)?;
            }
        }

        // 5. Keyframe decision.
        if track.solver == Solver::Fallback {
            self.consecutive_failures += 1;
        } else {
            self.consecutive_failures = 0;
        }
        let moved_enough = track.solver != Solver::Fallback && track.mean_flow_px > cfg.keyframe_mean_flow_px;
        let lost = self.consecutive_failures >= cfg.rekey_after_failures;
        // A measured frame whose correspondences are thinning out becomes
        // the keyframe while it can still be measured (a sparse tracker
        // loses points every frame; dense flow keeps its count).
        let thinning = matches!(track.solver, Solver::Essential | Solver::Pnp) && track.correspondences < cfg.keyframe_min_correspondences;
        if moved_enough || lost || thinning {
            // The chain moves by the measured pose, or by the fallback's
            // constant-velocity one when the odometry re-keys lost: that
            // pose continues the chain's scale, where the new keyframe's
            // DepthNet depth would start another.
            let moved_by = relative.unwrap_or_else(|| track.pose.inverse().compose(&self.keyframe_pose));
            track.keyframe = true;
            self.keyframe_frame = frame;
            self.keyframe_pose = track.pose;
            self.consecutive_failures = 0;
            self.transfer_chain(&moved_by);
            match depth_prior {
                Some(p) => self.init_keyframe_prior(p)?,
                None => self.pending_prior = true,
            }
        }
        self.prev_pose = Some(self.last_pose);
        self.last_pose = track.pose;
        self.frame = frame;
        Ok(track)
    }

    /// Moves the chain (keyframe k's points as this frame triangulated them)
    /// into this frame, the new keyframe, by its metric pose `rel`
    /// (`X_t = R X_k + t`), keyed by the pixel each lands on; clears the chain.
    fn transfer_chain(&mut self, rel: &Se3) {
        self.transfer.clear();
        if self.cfg.chain_across_keyframes && self.cfg.chain_scale {
            let (w, h) = (self.cfg.width, self.cfg.height);
            for &(index, z) in self.chain.iter() {
                let i = index as usize;
                let x = self.cfg.camera.backproject([(i % w) as f64, (i / w) as f64], z);
                let moved = rel.transform(&x);
                let Some(q) = self.cfg.camera.project(&moved) else { continue };
                let (col, row) = (libm::round(q[0]), libm::round(q[1]));
                if !(col >= 0.0 && row >= 0.0 && col < w as f64 && row < h as f64) {
                    continue;
                }
                let z_new = moved[2];
                if let Ok(key) = u32::try_from(row as usize * w + col as usize) {
                    let _ = self.transfer.push((key, z_new));
                }
            }
            self.transfer.sort_unstable_by_key(|e| e.0);
        }
        self.chain.clear();
        if self.cfg.chain_across_keyframes {
            self.chain.clone_from(&self.transfer);
        }
    }

    /// The new keyframe's filter from `prior`, brought to the chain's scale
    /// when enough transferred points land on usable prior depths.
    fn init_keyframe_prior(&mut self, prior: &DepthPrior<'_>) -> Result<(), VoError> {
        let s = &mut self.scratch;
        let mut m = 0usize;
        for &(index, z) in self.transfer.iter() {
            let Some(&d) = prior.depth.get(index as usize) else { continue };
            if let (Some(t), Some(r)) = (s.tri.get_mut(m), s.reference.get_mut(m)) {
                *t = d as f64;
                *r = z;
                m += 1;
            }
        }
        self.transfer.clear();
        let scale = match (s.tri.get(..m), s.reference.get(..m)) {
            (Some(d), Some(z)) if m >= self.cfg.chain_min_points => crate::geometry::scale::median_scale(d, z, self.cfg.chain_min_points, &mut s.ratios).map(|e| e.scale as f32).unwrap_or(1.0),
            _ => 1.0,
        };
        let scale = if scale > 0.0 && scale.is_finite() { scale } else { 1.0 };
        self.filter.init_from_prior_scaled(prior.depth, prior.sigma, scale).map_err(VoError::Filter)
    }

    /// Constant velocity: the last inter-frame motion applied once more; the
    /// last pose when there is no history or the result is not finite.
    fn constant_velocity(&self) -> Se3 {
        let Some(prev) = self.prev_pose else { return self.last_pose };
        let delta = prev.inverse().compose(&self.last_pose);
        let p = self.last_pose.compose(&delta);
        if finite_pose(&p) {
            p
        } else {
            self.last_pose
        }
    }

    /// Triangulates the solver's inliers with the metric pose `rel`
    /// (`X_t = R X_k + t`) and fuses them into the keyframe's seeds, each
    /// densified to its 3x3 patch. `packed` is `None` for the 2D-2D inliers
    /// (`best[..n]`), `Some(m)` for PnP's (`mask[..m]` over `src`).
    fn update_filter(&mut self, rel: &Se3, n: usize, packed: Option<usize>) -> Result<UpdateStats, VoError> {
        let t_ref_cur = rel.inverse().t;
        if !(crate::geometry::linalg::norm(&t_ref_cur) > 0.0) {
            return Ok(UpdateStats::default());
        }
        let t32 = [t_ref_cur[0] as f32, t_ref_cur[1] as f32, t_ref_cur[2] as f32];
        let angle = filter::px_error_angle(libm::fabs(self.cfg.camera.fx) as f32);
        let s = &mut self.scratch;
        s.patch.clear();
        self.chain.clear();
        let width = self.cfg.width;
        let count = packed.unwrap_or(n);
        for j in 0..count {
            let (inlier, k) = match packed {
                None => (s.best.get(j).copied().unwrap_or(false), j),
                Some(_) => (s.mask.get(j).copied().unwrap_or(false), s.src.get(j).copied().unwrap_or(usize::MAX)),
            };
            if !inlier {
                continue;
            }
            let (Some(a), Some(b), Some(c)) = (s.x0.get(k), s.x1.get(k), s.corr.get(k)) else { continue };
            let Ok(x) = triangulate_pair(*a, *b, rel) else { continue };
            if !(x[2] > 0.0) {
                continue;
            }
            let Ok(m) = Measurement::from_point([x[0] as f32, x[1] as f32, x[2] as f32], t32, angle) else { continue };
            let point = PatchPoint { col: c.p0[0] as usize, row: c.p0[1] as usize, measurement: m };
            if let Ok(index) = u32::try_from(point.row * width + point.col) {
                // Cannot overflow: one entry per correspondence, at most MAX_POINTS.
                let _ = self.chain.push((index, x[2]));
            }
            if s.patch.push(point).is_err() {
                break;
            }
        }
        self.chain.sort_unstable_by_key(|e| e.0);
        self.filter.update_from_points(&s.patch).map_err(VoError::Filter)
    }

    fn check_prior(&self, prior: &DepthPrior<'_>) -> Result<(), VoError> {
        let expected = self.cfg.width * self.cfg.height;
        for len in [prior.depth.len(), prior.sigma.len()] {
            if len != expected {
                return Err(VoError::LengthMismatch { expected, got: len });
            }
        }
        for (index, (d, sg)) in prior.depth.iter().zip(prior.sigma).enumerate() {
            if Seed::from_prior(*d, *sg, &self.cfg.filter).is_none() {
                return Err(VoError::BadPrior { index });
            }
        }
        Ok(())
    }
}

/// Where a frame's correspondences come from: FlowNet's dense flow both
/// ways, or a sparse tracker's matches.
#[derive(Clone, Copy)]
enum Source<'a> {
    Dense { fwd: &'a [f32], bwd: &'a [f32] },
    Matches(&'a [Correspondence]),
}

impl Source<'_> {
    /// Selects into `out` with `sel` (the dense or the list version of the
    /// same rules).
    fn select(&self, cfg: &OdometryConfig, sel: &SelectionConfig, out: &mut heapless::Vec<Correspondence, MAX_POINTS>) -> Result<(), GeometryError> {
        match *self {
            Source::Dense { fwd, bwd } => correspondences::select(fwd, bwd, cfg.width, cfg.height, sel, out),
            Source::Matches(m) => correspondences::select_from_candidates(m, cfg.width, cfg.height, sel, out),
        }
    }
}

fn filter_config(cfg: &OdometryConfig) -> FilterConfig {
    FilterConfig { width: cfg.width, height: cfg.height, params: cfg.filter }
}

fn mean_flow(s: &Scratch) -> f32 {
    if s.corr.is_empty() {
        return 0.0;
    }
    let mut sum = 0.0f64;
    for c in &s.corr {
        let (du, dv) = ((c.p1[0] - c.p0[0]) as f64, (c.p1[1] - c.p0[1]) as f64);
        sum += libm::sqrt(du * du + dv * dv);
    }
    (sum / s.corr.len() as f64) as f32
}

