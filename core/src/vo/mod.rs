//! The odometry: keyframes, tracking and the depth filter's bookkeeping
//! (METHOD.md steps 3 to 8 and 10, the geometric back end).
//!
//! [`Odometry::track`] is the per-frame entry point. For now its inputs are
//! what the networks will produce ([`FrameInputs`]: forward and backward
//! flow between the keyframe and the frame, and a depth prior with its
//! uncertainty for frames that become keyframes); the caller passes them as
//! slices. When FlowNet and DepthNet land in this crate, a front end that
//! turns images into [`FrameInputs`] sits in front of the same call, and
//! nothing here changes.
//!
//! Per frame t against keyframe k:
//! 1. robust correspondences from F(k,t) and F(t,k) (forward-backward
//!    consistency, flow magnitude, grid top-N: `geometry::correspondences`);
//! 2. 2D-2D: essential matrix RANSAC (best of several seeded runs) with
//!    cheirality, GRIC against a homography to detect rotation-only motion,
//!    scale by triangulating the inliers and aligning their depth with the
//!    keyframe's filtered depth (RANSAC over ratios);
//! 3. if 2D-2D fails (too few points, rotation-only, cheirality, scale):
//!    PnP on the keyframe points lifted with the keyframe's filtered depth;
//! 4. if both fail: a flagged fallback pose ([`Solver`]) — never NaN;
//! 5. the keyframe's depth filter fuses the triangulated inliers;
//! 6. the frame becomes the next keyframe when the mean robust flow exceeds
//!    the threshold (30 px), and its filter is re-initialised from the new
//!    depth prior.
//!
//! "Keyframe depth" (scale reference and PnP lifting) is the filter's MAP
//! depth `1 / mu`: the prior right after a keyframe starts, then refined by
//! each frame's triangulations. Points with less than one pixel of parallax
//! give no filter measurement (SVO's `computeTau` is undefined there), and
//! rotation-only frames update nothing.
//!
//! Memory: the depth filter lives in the caller's f32 slice
//! ([`Odometry::memory_len`]); the per-frame point buffers (about 290 KB at
//! [`MAX_POINTS`] = 2000) are fixed arrays inside the [`Odometry`] value, so
//! callers with small stacks should place it in a static or a box. Nothing
//! allocates after [`Odometry::new`].

// `!(x > 0.0)` is deliberate: it also rejects NaN, which `x <= 0.0` would
// let through.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

pub mod adapt;
mod config;
mod odometry;
mod pose;
mod track;

pub use config::{OdometryConfig, MAX_POINTS};
pub use odometry::{DepthPrior, FrameInputs, KeyframeStart, Odometry};
pub use track::{Failure, Solver, Track, VoError};
