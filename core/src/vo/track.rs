//! What tracking one frame returns, and how it can fail.

use crate::geometry::se3::Se3;
use crate::geometry::GeometryError;
use crate::refine::filter::{FilterError, UpdateStats};

/// Which solver produced `Track::pose`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Solver {
    /// The first frame: identity (or the start pose), a keyframe.
    Initial,
    /// Essential matrix + triangulation scale.
    Essential,
    /// PnP on the keyframe points lifted with the keyframe depth.
    Pnp,
    /// The rotation of a rotation homography (GRIC chose it) with zero
    /// translation from the keyframe, when PnP failed too.
    RotationOnly,
    /// Nothing worked: constant velocity from the last two poses (the last
    /// pose when there is no history). Flagged, never NaN.
    Fallback,
}

impl Solver {
    pub fn name(self) -> &'static str {
        match self {
            Solver::Initial => "initial",
            Solver::Essential => "essential",
            Solver::Pnp => "pnp",
            Solver::RotationOnly => "rotation-only",
            Solver::Fallback => "fallback",
        }
    }
}

/// Why a stage did not give the pose.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Failure {
    /// Correspondence selection failed (too few points or cells).
    Selection(GeometryError),
    /// The essential matrix failed (no model, cheirality, degenerate).
    Essential(GeometryError),
    /// GRIC chose a rotation homography: translation is not observable.
    RotationOnly,
    /// Scale alignment failed.
    Scale(GeometryError),
    /// PnP failed, or kept fewer inliers than `pnp_min_inliers`.
    Pnp(GeometryError),
    /// `force_pnp` skipped the 2D-2D solver.
    Disabled,
    /// A solver returned a pose with a non-finite entry.
    NonFinitePose,
    /// The caller had no inputs for this frame (unreadable or missing
    /// image, see [`crate::vo::Odometry::skip`]): nothing was measured.
    NoInput,
}

/// The result of one frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Track {
    /// Frame counter (0 for the frame given to `start`).
    pub frame: u64,
    /// Camera-to-world `T_w_c`: `X_w = R X_c + t`. Always finite.
    pub pose: Se3,
    /// This frame is the new keyframe (its depth prior is now the filter's).
    pub keyframe: bool,
    /// The frame counter of the keyframe this frame was tracked against.
    pub reference_keyframe: u64,
    pub solver: Solver,
    /// GRIC preferred a rotation homography over the essential matrix.
    pub rotation_only: bool,
    /// Why 2D-2D did not give the pose (`None` when it did).
    pub two_view_failure: Option<Failure>,
    /// Why PnP did not give the pose, when it was tried and failed.
    pub pnp_failure: Option<Failure>,
    /// Robust correspondences used (after selection).
    pub correspondences: usize,
    /// Inliers of the solver that produced the pose.
    pub inliers: usize,
    /// Mean flow of the robust correspondences, pixels.
    pub mean_flow_px: f32,
    /// Length of the keyframe-to-frame translation (metric units of the
    /// depth prior); for `Essential` the triangulation scale factor.
    pub scale: f64,
    /// Depth ratios that agreed with the scale (0 unless `Essential`).
    pub scale_inliers: usize,
    /// The scale continued the last measured frame's triangulations (the
    /// chain) instead of coming from the keyframe's depth (for PnP: its
    /// points were the chain's).
    pub scale_chained: bool,
    /// GRIC scores (infinite when not computed).
    pub gric_essential: f64,
    pub gric_homography: f64,
    /// What the depth filter did with this frame's triangulated points.
    pub filter: UpdateStats,
}

/// Errors of the odometry's API: wrong use or wrong input sizes. Bad input
/// *values* (NaN flow, degenerate motion) are not errors: they give a
/// flagged fallback pose.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum VoError {
    /// A configuration value is out of range.
    BadConfig,
    /// The memory handed to `new` is too short.
    MemoryTooSmall { needed: usize, got: usize },
    /// A flow or prior slice does not have the size of the image.
    LengthMismatch { expected: usize, got: usize },
    /// The depth prior is unusable at pixel `index` (not finite and positive).
    BadPrior { index: usize },
    /// `track` before `start`.
    NotStarted,
    /// The previous frame became a keyframe without a depth prior; call
    /// `set_keyframe_prior` first.
    KeyframePriorMissing,
    /// `set_keyframe_prior` without a pending keyframe.
    NoPendingKeyframe,
    /// The depth filter refused its setup or an update.
    Filter(FilterError),
}

impl core::fmt::Display for VoError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            VoError::BadConfig => f.write_str("odometry configuration value out of range"),
            VoError::MemoryTooSmall { needed, got } => write!(f, "odometry memory too small: needs {needed} f32, got {got}"),
            VoError::LengthMismatch { expected, got } => write!(f, "input has {got} values, expected {expected}"),
            VoError::BadPrior { index } => write!(f, "depth prior unusable at pixel {index} (depth and sigma must be finite and positive)"),
            VoError::NotStarted => f.write_str("track called before start"),
            VoError::KeyframePriorMissing => f.write_str("the previous frame became a keyframe but no depth prior was given"),
            VoError::NoPendingKeyframe => f.write_str("no keyframe is waiting for a depth prior"),
            VoError::Filter(e) => write!(f, "depth filter: {e:?}"),
        }
    }
}

pub(crate) fn finite_pose(p: &Se3) -> bool {
    p.t.iter().all(|v| v.is_finite()) && p.r.iter().flatten().all(|v| v.is_finite())
}
