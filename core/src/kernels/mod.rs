//! Plain slice kernels: slices in, slices out, no tape, no allocation.
//!
//! Every op of the tape has its forward (and backward) arithmetic here, so it
//! can be used, tested and audited without the autodiff machinery.

pub mod gemm;
pub mod im2col;
pub mod conv;
pub mod pool;
pub mod resize;
pub mod norm;
pub mod sample;
pub mod corr;
