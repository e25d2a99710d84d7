//! Refinement: what turns DepthNet's single-view guess into a depth that can
//! supervise the networks online (METHOD.md steps 9 to 12).
//!
//! - [`filter`]: the per-pixel Bayesian inverse-depth filter (Gaussian x Beta
//!   seeds, SVO / Vogiatzis-Hernandez), fed by 3x3-densified triangulated
//!   points.
//! - [`photometric`]: the keyframe warped into a frame by pose and inverse
//!   depth, Gamma-weighted residuals, their pose/depth Jacobians and the
//!   Laplacian NLL with its backward.

pub mod filter;
pub mod photometric;
