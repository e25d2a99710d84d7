//! Two-view geometry: the analytic half of ovo (METHOD.md steps 3 and 5-8).
//!
//! Pose comes from flow correspondences by classical geometry, not from a
//! network: a five-point essential matrix in RANSAC with a local
//! refinement, cheirality to pick [R | t], a homography + GRIC check for
//! rotation-only / low-parallax pairs, PnP as fallback, mid-point
//! triangulation (with its analytic backward) and robust scale alignment.
//!
//! Everything is `no_std`, allocation-free (caller-owned masks, fixed-capacity
//! `heapless` collections) and seeded: the same input gives the same bits.
//! Geometry computes in f64 (as OpenCV does); see `linalg`.

// `!(x > 0.0)` is deliberate throughout: it also rejects NaN, which
// `x <= 0.0` would let through. Index loops mirror the formulas' subscripts.
#![allow(clippy::neg_cmp_op_on_partial_ord, clippy::nonminimal_bool, clippy::needless_range_loop)]

pub mod camera;
pub mod correspondences;
pub mod essential;
pub mod five_point;
pub mod gric;
pub mod homography;
pub mod linalg;
pub mod pnp;
pub mod poly;
pub mod scale;
pub mod se3;
pub mod triangulation;
pub mod two_view;

/// Why a geometry step produced no answer. Every failure is a value.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum GeometryError {
    /// Focal lengths not positive or intrinsics not finite.
    BadIntrinsics,
    /// Input slices (points, masks) of different lengths.
    LengthMismatch,
    /// Fewer correspondences than the minimal sample (or than required).
    TooFewPoints,
    /// A coordinate is NaN or infinite.
    NonFinite,
    /// The points do not constrain the model (identical, collinear, ...).
    Degenerate,
    /// RANSAC found no model with enough inliers.
    NoModel,
    /// No decomposition puts enough points in front of both cameras.
    Cheirality,
    /// A configuration value is out of range (threshold <= 0, capacity, ...).
    BadConfig,
    /// A fixed-capacity collection would overflow.
    Capacity,
}

impl core::fmt::Display for GeometryError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        let s = match self {
            GeometryError::BadIntrinsics => "intrinsics must be finite with positive focal lengths",
            GeometryError::LengthMismatch => "input arrays have different lengths",
            GeometryError::TooFewPoints => "too few correspondences",
            GeometryError::NonFinite => "a coordinate is NaN or infinite",
            GeometryError::Degenerate => "degenerate configuration (identical or collinear points)",
            GeometryError::NoModel => "RANSAC found no model with enough inliers",
            GeometryError::Cheirality => "no pose puts the points in front of both cameras",
            GeometryError::BadConfig => "configuration value out of range",
            GeometryError::Capacity => "fixed capacity exceeded",
        };
        f.write_str(s)
    }
}

/// Checks that 2-D points are finite and spread in two dimensions: not all
/// identical and not all on one line (relative smallest/largest covariance
/// eigenvalue above 1e-10). Shared by every estimator's input check.
pub fn check_spread(points: &[[f64; 2]]) -> Result<(), GeometryError> {
    let n = points.len();
    if n == 0 {
        return Err(GeometryError::TooFewPoints);
    }
    let (mut mx, mut my) = (0.0, 0.0);
    for p in points {
        if !(p[0].is_finite() && p[1].is_finite()) {
            return Err(GeometryError::NonFinite);
        }
        mx += p[0];
        my += p[1];
    }
    mx /= n as f64;
    my /= n as f64;
    let (mut sxx, mut sxy, mut syy) = (0.0, 0.0, 0.0);
    for p in points {
        let (dx, dy) = (p[0] - mx, p[1] - my);
        sxx += dx * dx;
        sxy += dx * dy;
        syy += dy * dy;
    }
    let tr = sxx + syy;
    let det = sxx * syy - sxy * sxy;
    let disc = libm::sqrt((0.25 * tr * tr - det).max(0.0));
    let lmax = 0.5 * tr + disc;
    let lmin = (0.5 * tr - disc).max(det / lmax.max(1e-300));
    if !(lmax > 1e-24 * n as f64) || lmin <= 1e-10 * lmax {
        return Err(GeometryError::Degenerate);
    }
    Ok(())
}
