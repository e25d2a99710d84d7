//! A classical sparse tracker: Shi-Tomasi corners on the keyframe and
//! pyramidal Lucas-Kanade with a forward-backward check, in the style of
//! OpenCV's `goodFeaturesToTrack` + `calcOpticalFlowPyrLK` (Bouguet's
//! pyramidal formulation). It exists so the odometry has correspondences
//! (and so poses, triangulations and a converging depth filter) on frames
//! where the networks' dense flow does not pass the selection: online
//! adaptation needs a measured pose to start from. Its matches go to
//! [`crate::vo::Odometry::track_matches`].
//!
//! Conventions, chosen once and documented here:
//! - images are gray f32, row-major `width * height`, nominally in [0, 1]
//!   ([`rgb_planar_to_gray`] converts the networks' planar RGB);
//! - pixel centres are at integer coordinates, at every pyramid level: the
//!   level-l coordinate of a level-0 point is exactly `x / 2^l`;
//! - pyramid: `levels` downsamplings (3 by default, so 4 images), each the
//!   separable 5-tap binomial `[1 4 6 4 1] / 16` blur sampled at even
//!   pixels (OpenCV's `pyrDown` kernel), borders replicated (clamped), the
//!   level size `(w + 1) / 2` x `(h + 1) / 2`;
//! - gradients: the 3x3 Scharr operator divided by 32, so a ramp of slope
//!   s per pixel has gradient s; borders replicated;
//! - every sum runs in a fixed order and nothing is fused (no FMA), so the
//!   tracker gives the same bits on every target.
//!
//! Memory: all pyramids, gradients and scratch images live in the caller's
//! f32 slice ([`KltTracker::memory_len`]); the corner, position and match
//! lists are fixed arrays of [`MAX_POINTS`] inside the tracker (about
//! 80 KB), so small-stack callers should box it or place it in a static.
//! Nothing allocates after [`KltTracker::new`].

// `!(x > 0.0)` is deliberate: it also rejects NaN, which `x <= 0.0` would
// let through.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

mod corners;
mod image;
mod lk;
mod tracker;

#[cfg(test)]
mod tests;

pub use crate::vo::MAX_POINTS;
pub use image::rgb_planar_to_gray;
pub use tracker::{KltStats, KltTracker};

/// Most pyramid downsamplings ([`KltConfig::levels`]).
pub const MAX_LEVELS: usize = 6;
/// Largest LK half-window ([`KltConfig::window_radius`]): 31 x 31 pixels.
pub const MAX_WINDOW_RADIUS: usize = 15;
/// Most corner candidates a grid cell keeps before the minimum-distance
/// test (and so the largest per-cell quota).
pub const MAX_CELL_CANDIDATES: usize = 64;
/// Largest structure-tensor half-window for corner detection.
pub const MAX_CORNER_RADIUS: usize = 4;

/// The tracker's parameters. Defaults follow OpenCV's usual settings
/// (21x21 window, 3 levels, 30 iterations or 0.01 px) and the odometry's
/// grid (2000 points in 10 x 10 cells).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct KltConfig {
    pub width: usize,
    pub height: usize,
    /// Pyramid downsamplings: `levels + 1` images (3: 4 images, enough for
    /// about 2^3 * 10 = 80 px of motion with a 21x21 window).
    pub levels: usize,
    /// LK half-window: the window is `2 r + 1` square (10: 21x21).
    pub window_radius: usize,
    /// Gauss-Newton iterations per level at most (30) ...
    pub max_iterations: u32,
    /// ... or until a step is shorter than this, in pixels of that level (0.01).
    pub epsilon: f32,
    /// A point is lost when the minimum eigenvalue of its LK system, divided
    /// by the window's pixel count, is below this (gradients per pixel of a
    /// [0, 1] image). 1.6e-6 is OpenCV's `minEigThreshold` 1e-4 converted
    /// from its units (8-bit images, unnormalised Scharr, 2^-20 scale): a
    /// weakest-direction gradient of about 0.3 grey levels per pixel.
    pub min_eigen: f32,
    /// Forward-backward error above which a point is lost, pixels (1): LK
    /// converged on a well-textured point returns within a few hundredths
    /// of a pixel, an occluded or mismatched one typically pixels away, and
    /// 1 px is where triangulation still gives a usable depth measurement
    /// (the filter's own pixel-error angle is one pixel).
    pub fb_threshold: f32,
    /// Corners kept in total (at most [`MAX_POINTS`]): `max_corners / grid^2`
    /// per cell, best first.
    pub max_corners: usize,
    /// Grid cells per side (10), as `SelectionConfig::grid`, so corners
    /// cover the whole image instead of clustering on the strongest texture.
    pub grid: usize,
    /// Corners weaker than `quality` times the strongest response are not
    /// candidates (OpenCV's `qualityLevel`, 0.01).
    pub quality: f32,
    /// Smallest distance between two corners, pixels (3).
    pub min_distance: f32,
    /// Structure-tensor half-window of the corner response (2: 5x5).
    pub corner_radius: usize,
}

impl KltConfig {
    /// The defaults for a `width` x `height` image.
    pub fn new(width: usize, height: usize) -> Self {
        KltConfig {
            width,
            height,
            levels: 3,
            window_radius: 10,
            max_iterations: 30,
            epsilon: 0.01,
            min_eigen: 1.6e-6,
            fb_threshold: 1.0,
            max_corners: MAX_POINTS,
            grid: 10,
            quality: 0.01,
            min_distance: 3.0,
            corner_radius: 2,
        }
    }
}

/// Why the tracker refused a call. Setup problems come from `memory_len`
/// and `new`; per-call ones change no state.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum KltError {
    /// A parameter is out of range (see [`KltConfig`]), or the coarsest
    /// pyramid level would be smaller than 4 x 4.
    BadConfig,
    /// The caller's slice is shorter than [`KltTracker::memory_len`].
    MemoryTooSmall { needed: usize, got: usize },
    /// An image (or buffer) does not have the configured number of values.
    LengthMismatch { expected: usize, got: usize },
    /// `track` before the first `set_keyframe`.
    NoKeyframe,
}

impl core::fmt::Display for KltError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            KltError::BadConfig => write!(f, "bad KLT configuration"),
            KltError::MemoryTooSmall { needed, got } => write!(f, "KLT memory too small: need {needed} f32, got {got}"),
            KltError::LengthMismatch { expected, got } => write!(f, "KLT input has {got} values, expected {expected}"),
            KltError::NoKeyframe => write!(f, "KLT tracking before the first keyframe"),
        }
    }
}
