//! Plain slice kernels: slices in, slices out, no tape, no allocation.
//!
//! Every op of the tape has its forward (and backward) arithmetic here, so it
//! can be used, tested and audited without the autodiff machinery.

pub mod conv;
pub mod corr;
pub mod diff;
pub mod elementwise;
pub mod gemm;
pub mod im2col;
pub mod linalg;
pub mod norm;
pub mod maxpool;
pub mod pool;
pub mod reduce;
pub mod resize;
pub mod sample;
pub mod schur;
pub mod se3;
pub mod splat;

/// Why a slice kernel refused to run (it then wrote nothing meaningful).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum KernelError {
    /// Slice lengths do not agree with the shape they were called with.
    LengthMismatch,
    /// A matrix to factorise is singular (or not finite).
    Singular,
    /// A size is outside what the kernel supports (e.g. a solve above 24x24).
    TooLarge,
}
