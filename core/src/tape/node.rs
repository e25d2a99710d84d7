//! What the tape records: shapes, tensor ids, the closed set of ops and the
//! nodes that hold them.

use super::arena::Span;
use super::TapeError;
use crate::kernels::conv::Conv2dParams;
use crate::kernels::corr::{CorrLookup, CorrShape};
use crate::kernels::diff::DiffAxis;
use crate::kernels::elementwise::{BinaryKind, Broadcast, UnaryKind};
use crate::kernels::maxpool::MaxPoolParams;
use crate::kernels::sample::GridSampleParams;
use crate::kernels::schur::SchurShape;

/// Up to rank 4, row-major; images are NCHW.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Shape {
    dims: [usize; 4],
    rank: u8,
}

impl Shape {
    pub const MAX_RANK: usize = 4;

    /// Fails with `RankTooHigh` above rank 4.
    pub fn new(dims: &[usize]) -> Result<Shape, TapeError> {
        if dims.len() > Self::MAX_RANK {
            return Err(TapeError::RankTooHigh);
        }
        let mut d = [1usize; 4];
        d[..dims.len()].copy_from_slice(dims);
        Ok(Shape { dims: d, rank: dims.len() as u8 })
    }
    pub fn scalar() -> Shape {
        Shape { dims: [1; 4], rank: 0 }
    }
    pub fn vector(n: usize) -> Shape {
        Shape { dims: [n, 1, 1, 1], rank: 1 }
    }
    pub fn matrix(rows: usize, cols: usize) -> Shape {
        Shape { dims: [rows, cols, 1, 1], rank: 2 }
    }
    pub fn nchw(n: usize, c: usize, h: usize, w: usize) -> Shape {
        Shape { dims: [n, c, h, w], rank: 4 }
    }
    pub fn dims(&self) -> &[usize] {
        &self.dims[..self.rank as usize]
    }
    pub fn rank(&self) -> usize {
        self.rank as usize
    }
    /// Product of the dims, saturating (an absurd shape then fails the
    /// memory check instead of wrapping).
    pub fn numel(&self) -> usize {
        self.dims().iter().fold(1usize, |a, &d| a.saturating_mul(d))
    }
    /// `[n, c, h, w]` of a rank-4 shape.
    pub fn as_nchw(&self) -> Result<[usize; 4], TapeError> {
        if self.rank == 4 {
            Ok(self.dims)
        } else {
            Err(TapeError::ShapeMismatch)
        }
    }
    /// `[rows, cols]` of a rank-2 shape.
    pub fn as_matrix(&self) -> Result<[usize; 2], TapeError> {
        if self.rank == 2 {
            Ok([self.dims[0], self.dims[1]])
        } else {
            Err(TapeError::ShapeMismatch)
        }
    }
}

/// A handle to a tensor on a tape: small and `Copy`. Ids of activations
/// carry the step they were made in, so using one after `reset` is an
/// error (`StaleId`) instead of silently reading another tensor.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct TensorId {
    pub(crate) index: u32,
    pub(crate) generation: u32,
}

impl TensorId {
    /// Position on the tape (creation order).
    pub fn index(&self) -> usize {
        self.index as usize
    }
}

/// What a node is.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Role {
    /// Persistent, survives `reset`; its gradient lives beside it.
    Param { trainable: bool },
    /// Data handed in for this step (input or constant).
    Input,
    /// Computed by an op this step.
    Activation,
}

/// Most inputs of one concat.
pub const MAX_CONCAT: usize = 4;

/// The closed set of ops. Each variant names its inputs; everything else
/// backward needs is either recomputed from the inputs and the output or
/// kept in the node's `saved` span.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Op {
    Leaf,
    Binary { kind: BinaryKind, a: TensorId, b: TensorId, bc: Broadcast },
    Unary { kind: UnaryKind, x: TensorId },
    Concat { inputs: [TensorId; MAX_CONCAT], count: u8 },
    SliceChannels { x: TensorId, start: usize, len: usize },
    Reshape { x: TensorId },
    Sum { x: TensorId },
    Mean { x: TensorId },
    WeightedSum { x: TensorId, w: TensorId },
    MatMul { a: TensorId, b: TensorId },
    Solve { a: TensorId, b: TensorId },
    /// `first`: the weight's first input channel read (`Tape::conv2d_part`);
    /// a `u32` so that the node stays as small as before it existed.
    Conv2d { x: TensorId, w: TensorId, b: Option<TensorId>, p: Conv2dParams, first: u32 },
    Conv2dOnto { acc: TensorId, x: TensorId, w: TensorId, p: Conv2dParams, first: u32 },
    InstanceNorm { x: TensorId, eps: f32 },
    AvgPool2 { x: TensorId },
    MaxPool2d { x: TensorId, p: MaxPoolParams },
    UpsampleNearest2 { x: TensorId },
    ResizeBilinear { x: TensorId, out_h: usize, out_w: usize, align_corners: bool },
    GridSample { x: TensorId, coords: TensorId, p: GridSampleParams },
    CorrVolume { f1: TensorId, f2: TensorId, s: CorrShape },
    CorrPyramid { f1: TensorId, f2: TensorId, s: CorrShape, levels: usize },
    CorrLookup { pyramid: TensorId, coords: TensorId, lk: CorrLookup },
    Transpose { x: TensorId },
    Diff { x: TensorId, axis: DiffAxis },
    Select { x: TensorId, mask: TensorId, fill: f32 },
    Se3LeftUpdate { xi: TensorId, pose: TensorId },
    SchurReduce { jac: TensorId, hdd: TensorId, gd: TensorId, s: SchurShape, lambda: f32, epsilon: f32 },
    BackSubstitute { jac: TensorId, hdd: TensorId, gd: TensorId, dx: TensorId, s: SchurShape },
}

/// The inputs of an op, in order.
#[derive(Clone, Copy, Debug)]
pub struct Inputs {
    ids: [Option<TensorId>; MAX_CONCAT],
}

impl Inputs {
    fn of(list: &[TensorId]) -> Inputs {
        let mut ids = [None; MAX_CONCAT];
        for (slot, &id) in ids.iter_mut().zip(list) {
            *slot = Some(id);
        }
        Inputs { ids }
    }
    pub fn iter(&self) -> impl Iterator<Item = TensorId> + '_ {
        self.ids.iter().flatten().copied()
    }
}

impl Op {
    /// OPSPEC name of the op (used by the audit records).
    pub fn name(&self) -> &'static str {
        match self {
            Op::Leaf => "leaf",
            Op::Binary { kind, .. } => match kind {
                BinaryKind::Add => "add",
                BinaryKind::Sub => "sub",
                BinaryKind::Mul => "mul",
                BinaryKind::Div => "div",
            },
            Op::Unary { kind, .. } => match kind {
                UnaryKind::Relu => "relu",
                UnaryKind::Elu => "elu",
                UnaryKind::Sigmoid => "sigmoid",
                UnaryKind::Tanh => "tanh",
                UnaryKind::Softplus => "softplus",
                UnaryKind::Exp => "exp",
                UnaryKind::Log => "log",
                UnaryKind::Abs => "abs",
                UnaryKind::Sqrt => "sqrt",
                UnaryKind::Square => "square",
                UnaryKind::AddScalar(_) => "add_scalar",
                UnaryKind::MulScalar(_) => "mul_scalar",
            },
            Op::Concat { .. } => "concat",
            Op::SliceChannels { .. } => "slice_channels",
            Op::Reshape { .. } => "reshape",
            Op::Sum { .. } => "sum",
            Op::Mean { .. } => "mean",
            Op::WeightedSum { .. } => "weighted_sum",
            Op::MatMul { .. } => "matmul",
            Op::Solve { .. } => "solve",
            Op::Conv2d { .. } => "conv2d",
            Op::Conv2dOnto { .. } => "conv2d_onto",
            Op::InstanceNorm { .. } => "instance_norm",
            Op::AvgPool2 { .. } => "avg_pool2",
            Op::MaxPool2d { .. } => "max_pool2d",
            Op::UpsampleNearest2 { .. } => "upsample_nearest2",
            Op::ResizeBilinear { .. } => "resize_bilinear",
            Op::GridSample { .. } => "grid_sample",
            Op::CorrVolume { .. } => "corr_volume",
            Op::CorrPyramid { .. } => "corr_pyramid",
            Op::CorrLookup { .. } => "corr_lookup",
            Op::Transpose { .. } => "transpose",
            Op::Diff { axis: DiffAxis::X, .. } => "diff_x",
            Op::Diff { axis: DiffAxis::Y, .. } => "diff_y",
            Op::Select { .. } => "select",
            Op::Se3LeftUpdate { .. } => "se3_left_update",
            Op::SchurReduce { .. } => "schur_reduce",
            Op::BackSubstitute { .. } => "back_substitute",
        }
    }

    pub fn inputs(&self) -> Inputs {
        match *self {
            Op::Leaf => Inputs::of(&[]),
            Op::Binary { a, b, .. } | Op::MatMul { a, b } | Op::Solve { a, b } => Inputs::of(&[a, b]),
            Op::WeightedSum { x, w } => Inputs::of(&[x, w]),
            Op::GridSample { x, coords, .. } => Inputs::of(&[x, coords]),
            Op::CorrVolume { f1, f2, .. } | Op::CorrPyramid { f1, f2, .. } => Inputs::of(&[f1, f2]),
            Op::CorrLookup { pyramid, coords, .. } => Inputs::of(&[pyramid, coords]),
            Op::Select { x, mask, .. } => Inputs::of(&[x, mask]),
            Op::Se3LeftUpdate { xi, pose } => Inputs::of(&[xi, pose]),
            Op::SchurReduce { jac, hdd, gd, .. } => Inputs::of(&[jac, hdd, gd]),
            Op::BackSubstitute { jac, hdd, gd, dx, .. } => Inputs::of(&[jac, hdd, gd, dx]),
            Op::Unary { x, .. }
            | Op::SliceChannels { x, .. }
            | Op::Reshape { x }
            | Op::Sum { x }
            | Op::Mean { x }
            | Op::InstanceNorm { x, .. }
            | Op::AvgPool2 { x }
            | Op::MaxPool2d { x, .. }
            | Op::UpsampleNearest2 { x }
            | Op::ResizeBilinear { x, .. }
            | Op::Transpose { x }
            | Op::Diff { x, .. } => Inputs::of(&[x]),
            Op::Conv2d { x, w, b: Some(b), .. } => Inputs::of(&[x, w, b]),
            Op::Conv2d { x, w, b: None, .. } => Inputs::of(&[x, w]),
            Op::Conv2dOnto { acc, x, w, .. } => Inputs::of(&[acc, x, w]),
            Op::Concat { inputs, count } => Inputs::of(inputs.get(..count as usize).unwrap_or(&[])),
        }
    }
}

/// One entry of the tape.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Node {
    pub op: Op,
    pub shape: Shape,
    pub role: Role,
    pub value: Span,
    /// What the forward kept for backward (empty under `no_grad`).
    pub saved: Span,
    /// Allocated by `backward` (params: at creation, in the persistent region).
    pub grad: Option<Span>,
    pub requires_grad: bool,
    pub generation: u32,
}
