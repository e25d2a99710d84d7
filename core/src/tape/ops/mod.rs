//! The tape wrappers of the ops, one family per file: shape checks and
//! recording on the way forward, gradient contributions on the way back.
//! The arithmetic itself is in `crate::kernels`.

pub mod conv;
pub mod corr;
pub mod diff;
pub mod elementwise;
pub mod leaf;
pub mod linalg;
pub mod maxpool;
pub mod norm;
pub mod pool;
pub mod reduce;
pub mod sample;
pub mod schur;
pub mod se3;
pub mod select;
pub mod shape;
pub mod transpose;

use super::arena::Span;
use super::node::{Op, Shape};
use super::{Tape, TapeError};

/// What backward knows of the node being differentiated.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Out {
    pub value: Span,
    pub grad: Span,
    pub saved: Span,
    pub shape: Shape,
}

/// Passes `out`'s gradient back to the inputs of `op`.
pub(crate) fn backward<const N: usize>(tape: &mut Tape<'_, N>, op: Op, out: Out) -> Result<(), TapeError> {
    match op {
        Op::Leaf => Ok(()),
        Op::Binary { .. } | Op::Unary { .. } => elementwise::backward(tape, op, out),
        Op::Concat { .. } | Op::SliceChannels { .. } | Op::Reshape { .. } => shape::backward(tape, op, out),
        Op::Sum { .. } | Op::Mean { .. } | Op::WeightedSum { .. } => reduce::backward(tape, op, out),
        Op::MatMul { .. } | Op::Solve { .. } => linalg::backward(tape, op, out),
        Op::Conv2d { .. } | Op::Conv2dOnto { .. } => conv::backward(tape, op, out),
        Op::GridSample { .. } => sample::backward(tape, op, out),
        Op::CorrVolume { .. } | Op::CorrPyramid { .. } | Op::CorrLookup { .. } => corr::backward(tape, op, out),
        Op::InstanceNorm { .. } => norm::backward(tape, op, out),
        Op::MaxPool2d { .. } => maxpool::backward(tape, op, out),
        Op::AvgPool2 { .. } | Op::UpsampleNearest2 { .. } | Op::ResizeBilinear { .. } => pool::backward(tape, op, out),
        Op::Transpose { .. } => transpose::backward(tape, op, out),
        Op::Diff { .. } => diff::backward(tape, op, out),
        Op::Select { .. } => select::backward(tape, op, out),
        Op::Se3LeftUpdate { .. } => se3::backward(tape, op, out),
        Op::SchurReduce { .. } | Op::BackSubstitute { .. } => schur::backward(tape, op, out),
    }
}
