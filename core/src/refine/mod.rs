//! Refinement: what turns DepthNet's single-view guess into a depth that can
//! supervise the networks online (METHOD.md steps 9 to 12).
//!
//! - [`filter`]: the per-pixel Bayesian inverse-depth filter (Gaussian x Beta
//!   seeds, SVO / Vogiatzis-Hernandez), fed by 3x3-densified triangulated
//!   points.
//! - [`photometric`]: the keyframe warped into a frame by pose and inverse
//!   depth, Gamma-weighted residuals, their pose/depth Jacobians and the
//!   Laplacian NLL with its backward.
//! - [`gauss_newton`]: the differentiable Gauss-Newton layer over the poses
//!   of the frames between two keyframes and the keyframe inverse depths
//!   (block-arrow normal equations, Schur complement, unrolled on the tape).

pub mod filter;
pub mod gauss_newton;
pub mod photometric;
