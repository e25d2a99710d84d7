//! The odometry's configuration: image size, camera and every threshold of
//! METHOD.md, with the published values as defaults.

use crate::geometry::camera::Pinhole;
use crate::geometry::correspondences::SelectionConfig;
use crate::refine::filter::FilterParams;

/// Capacity of the per-frame correspondence buffers (METHOD.md: N = 2000).
/// `selection.total` may not exceed it.
pub const MAX_POINTS: usize = 2000;

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OdometryConfig {
    pub width: usize,
    pub height: usize,
    pub camera: Pinhole,
    /// Forward-backward 0.1 px, magnitude 3 px, 2000 points in a 10x10 grid,
    /// failure below 200 points or 10% of the cells.
    pub selection: SelectionConfig,
    /// A frame becomes the new keyframe when the mean flow of its robust
    /// correspondences exceeds this (30 px).
    pub keyframe_mean_flow_px: f32,
    /// The forward-backward threshold for matches given to
    /// `Odometry::track_matches` (a sparse tracker's), in place of
    /// `selection.max_inconsistency`, which is set for dense network flow
    /// (0.1 px). Default infinite: the tracker has applied its own check
    /// (`KltConfig::fb_threshold`, 1 px); the grid still keeps the most
    /// consistent matches first.
    pub match_max_inconsistency: f32,
    /// A tracked frame with fewer selected correspondences than this becomes
    /// the keyframe (0: never, the paper's rule only). For a sparse tracker,
    /// whose points are lost frame by frame, this re-keys before tracking
    /// fails (`ovo run` sets it on the sparse path).
    pub keyframe_min_correspondences: usize,
    /// Essential RANSAC inlier threshold on the Sampson distance, pixels
    /// (DF-VO: 0.2 px, i.e. 0.2 / focal in normalised coordinates).
    pub essential_threshold_px: f64,
    /// RANSAC confidence (DF-VO: 0.99).
    pub essential_confidence: f64,
    pub essential_max_iterations: u32,
    /// Independent seeded RANSAC runs; the one with most inliers wins (DF-VO: 5).
    pub essential_runs: u32,
    /// Cheirality: fewer inliers in front of both cameras than this fraction
    /// is a failure (DF-VO: 0.1).
    pub min_front_fraction: f64,
    /// GRIC noise level, pixels (DF-VO: 0.8).
    pub gric_sigma_px: f64,
    /// Relative spread of the homography's singular values accepted as a rotation.
    pub rotation_tolerance: f64,
    /// Scale RANSAC: relative threshold on depth ratios (0.1) and trials (100).
    pub scale_threshold: f64,
    pub scale_trials: u32,
    /// Scale as the median of the depth ratios instead of their RANSAC mode.
    pub scale_median: bool,
    /// Within a keyframe, a frame's scale (and PnP's points) from the depth
    /// the last measured frame triangulated, where at least
    /// `chain_min_points` of its inliers have one, instead of the
    /// keyframe's depth.
    pub chain_scale: bool,
    pub chain_min_points: usize,
    /// At a keyframe change, the new keyframe's depth prior is multiplied by
    /// the median ratio of the chain's points (moved into it) to the
    /// prior's depth where they land, so that the scale carries on.
    pub chain_across_keyframes: bool,
    /// Fewest valid depth ratios for a scale.
    pub scale_min_points: usize,
    /// PnP RANSAC reprojection threshold in pixels (1 px) and iterations (100).
    pub pnp_threshold_px: f64,
    pub pnp_iterations: u32,
    /// A PnP pose with fewer inliers than this is a failure.
    pub pnp_min_inliers: usize,
    /// The depth filter's constants (a = b = 10, convergence 1/200).
    pub filter: FilterParams,
    /// After this many consecutive fallback frames the current frame is made
    /// a keyframe anyway (flagged by `Track::solver == Fallback`), so that
    /// tracking can restart instead of staying lost against an old keyframe.
    pub rekey_after_failures: u32,
    /// Skips the 2D-2D solver, so every frame goes through PnP: an ablation,
    /// and the way tests inject a 2D-2D failure.
    pub force_pnp: bool,
    /// Seed of every RANSAC (combined with the frame index).
    pub seed: u64,
}

impl OdometryConfig {
    /// METHOD.md's values for an image of `width` x `height` seen by `camera`.
    pub fn new(width: usize, height: usize, camera: Pinhole) -> Self {
        OdometryConfig {
            width,
            height,
            camera,
            selection: SelectionConfig::default(),
            keyframe_mean_flow_px: 30.0,
            essential_threshold_px: 0.2,
            essential_confidence: 0.99,
            essential_max_iterations: 1000,
            essential_runs: 5,
            min_front_fraction: 0.1,
            gric_sigma_px: 0.8,
            rotation_tolerance: 0.02,
            scale_threshold: 0.1,
            scale_trials: 100,
            scale_median: false,
            chain_scale: false,
            chain_min_points: 30,
            chain_across_keyframes: false,
            scale_min_points: 10,
            pnp_threshold_px: 1.0,
            pnp_iterations: 100,
            pnp_min_inliers: 30,
            filter: FilterParams::default(),
            rekey_after_failures: 3,
            match_max_inconsistency: f32::INFINITY,
            keyframe_min_correspondences: 0,
            force_pnp: false,
            seed: 0,
        }
    }

    pub(crate) fn is_valid(&self) -> bool {
        let pos = |x: f64| x > 0.0 && x.is_finite();
        let s = &self.selection;
        self.width >= 2
            && self.height >= 2
            && s.total <= MAX_POINTS
            && s.total > 0
            && self.keyframe_mean_flow_px >= 0.0
            && !(self.match_max_inconsistency <= 0.0)
            && !self.match_max_inconsistency.is_nan()
            && pos(self.essential_threshold_px)
            && self.essential_confidence > 0.0
            && self.essential_confidence < 1.0
            && self.essential_max_iterations > 0
            && self.essential_runs > 0
            && (0.0..=1.0).contains(&self.min_front_fraction)
            && pos(self.gric_sigma_px)
            && pos(self.rotation_tolerance)
            && pos(self.scale_threshold)
            && self.scale_trials > 0
            && pos(self.pnp_threshold_px)
            && self.pnp_iterations > 0
            && self.pnp_min_inliers >= 4
    }
}
