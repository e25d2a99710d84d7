//! The ops the networks are written in, as a trait with two builders: the
//! [`Tape`] (which computes) and the [`Planner`] (which only follows shapes
//! and counts memory the way the tape would spend it).
//!
//! Writing each network once against [`Graph`] is what lets
//! `memory_len(&config)` be exact instead of guessed: the planner walks the
//! very same graph a step records, adds up outputs, saved values and
//! gradients, and tracks the transient kernel workspace (im2col columns,
//! GEMM packing) on top, as `Tape::push_op`, `Tape::accumulate` and
//! `Tape::backward` do. The result is an upper bound of the tape's
//! high-water mark; for a step whose gradients are planned by liveness
//! (`Planner::training`) it is the mark itself, as tests measure for both
//! networks' training steps and the front end's adaptation step (networks
//! and online loss, `learn::losses` being written against this trait too).
//! Code that reads values to build a constant (a mask, a count of valid
//! pixels) asks [`Graph::COMPUTES`] and records only the constant's shape
//! when planning.
//!
//! [`Planner::inference`] also records, per node, its output and workspace
//! length and the last node that reads it (outputs the caller reads are
//! marked by [`Graph::output`]) into a [`LivePlan`] in caller memory;
//! [`Planner::finish`] places the buffers, and a tape following that plan
//! (`Tape::set_plan`) needs the peak of live tensors, not their sum.

use crate::kernels::conv::{conv2d_forward_pack_len, conv2d_forward_scratch_len, conv2d_scratch_len, Columns, Conv2dParams};
use crate::kernels::corr::{corr_volume_scratch_len, CorrLookup, CorrShape};
use crate::kernels::diff::{diff_shape, DiffAxis};
use crate::kernels::elementwise::UnaryKind;
use crate::kernels::gemm::PACK_LEN;
use crate::kernels::im2col::ConvGeom;
use crate::kernels::maxpool::MaxPoolParams;
use crate::kernels::pool::Planes;
use crate::kernels::sample::{GridSampleParams, SamplePadding};
use crate::tape::ops::conv::ConvOptions;
use crate::tape::liveness::{GradPlan, LivePlan};
use crate::tape::{Shape, Tape, TapeError, TensorId};

/// What a network builder can do. `Id` is a tensor handle.
pub trait Graph {
    type Id: Copy;
    /// Whether the builder computes values ([`Tape`]) or only follows
    /// shapes ([`Planner`]): code that reads values to build a constant
    /// (a mask, a count) skips that work when planning.
    const COMPUTES: bool;

    /// A tensor's values (`NoValues` on a planner, see [`Graph::COMPUTES`]).
    fn values(&self, x: Self::Id) -> Result<&[f32], TapeError>;

    /// A trainable parameter (zero-filled on a tape).
    fn param(&mut self, shape: Shape) -> Result<Self::Id, TapeError>;
    /// Makes a parameter a frozen buffer (no gradient, Adam skips it) and
    /// returns the handle to use from then on.
    fn freeze(&mut self, p: Self::Id) -> Result<Self::Id, TapeError>;
    /// The shape of a tensor.
    fn shape_of(&self, x: Self::Id) -> Result<Shape, TapeError>;
    /// An input copied from `data` (`data.len() == shape.numel()`).
    fn input(&mut self, shape: Shape, data: &[f32]) -> Result<Self::Id, TapeError>;
    /// A constant input written in place by `fill`.
    fn input_with(&mut self, shape: Shape, fill: impl FnOnce(&mut [f32])) -> Result<Self::Id, TapeError>;
    /// A copy of `x` without a gradient path.
    fn detach(&mut self, x: Self::Id) -> Result<Self::Id, TapeError>;
    fn conv2d(&mut self, x: Self::Id, w: Self::Id, b: Option<Self::Id>, opt: ConvOptions) -> Result<Self::Id, TapeError>;
    /// `conv2d` over channels `first..` of a wider weight (`Tape::conv2d_part`).
    fn conv2d_part(&mut self, x: Self::Id, w: Self::Id, first: usize, b: Option<Self::Id>, opt: ConvOptions) -> Result<Self::Id, TapeError>;
    /// `acc + conv2d(x, w's channels first..)`, summed onto `acc` (`Tape::conv2d_onto`).
    fn conv2d_onto(&mut self, acc: Self::Id, x: Self::Id, w: Self::Id, first: usize, opt: ConvOptions) -> Result<Self::Id, TapeError>;
    fn unary(&mut self, kind: UnaryKind, x: Self::Id) -> Result<Self::Id, TapeError>;
    fn add(&mut self, a: Self::Id, b: Self::Id) -> Result<Self::Id, TapeError>;
    fn sub(&mut self, a: Self::Id, b: Self::Id) -> Result<Self::Id, TapeError>;
    fn mul(&mut self, a: Self::Id, b: Self::Id) -> Result<Self::Id, TapeError>;
    fn div(&mut self, a: Self::Id, b: Self::Id) -> Result<Self::Id, TapeError>;
    fn instance_norm(&mut self, x: Self::Id, eps: f32) -> Result<Self::Id, TapeError>;
    fn max_pool2d(&mut self, x: Self::Id, k: usize, stride: usize, pad: usize) -> Result<Self::Id, TapeError>;
    fn upsample_nearest2(&mut self, x: Self::Id) -> Result<Self::Id, TapeError>;
    fn resize_bilinear(&mut self, x: Self::Id, out_h: usize, out_w: usize, align_corners: bool) -> Result<Self::Id, TapeError>;
    fn concat(&mut self, parts: &[Self::Id]) -> Result<Self::Id, TapeError>;
    fn slice_channels(&mut self, x: Self::Id, start: usize, len: usize) -> Result<Self::Id, TapeError>;
    /// The same elements under a new shape (a copy).
    fn reshape(&mut self, x: Self::Id, shape: Shape) -> Result<Self::Id, TapeError>;
    fn corr_pyramid(&mut self, f1: Self::Id, f2: Self::Id, levels: usize) -> Result<Self::Id, TapeError>;
    fn corr_lookup(&mut self, pyramid: Self::Id, coords: Self::Id, radius: usize) -> Result<Self::Id, TapeError>;
    /// `sum(x * w)`, a scalar.
    fn weighted_sum(&mut self, x: Self::Id, w: Self::Id) -> Result<Self::Id, TapeError>;
    /// `mean(x)`, a scalar.
    fn mean(&mut self, x: Self::Id) -> Result<Self::Id, TapeError>;
    /// `sum(x)`, a scalar.
    fn sum(&mut self, x: Self::Id) -> Result<Self::Id, TapeError>;
    /// `x` where `mask != 0`, else `fill` (`Tape::select`).
    fn select(&mut self, x: Self::Id, mask: Self::Id, fill: f32) -> Result<Self::Id, TapeError>;
    /// Forward differences along `axis` (`Tape::diff`).
    fn diff(&mut self, x: Self::Id, axis: DiffAxis) -> Result<Self::Id, TapeError>;
    /// `a [m, k] @ b [k, n]`.
    fn matmul(&mut self, a: Self::Id, b: Self::Id) -> Result<Self::Id, TapeError>;
    /// Bilinear sampling of `x` at pixel coordinates (`Tape::grid_sample`).
    fn grid_sample(&mut self, x: Self::Id, coords: Self::Id, padding: SamplePadding) -> Result<Self::Id, TapeError>;
    /// Reverse pass from a scalar.
    fn backward(&mut self, loss: Self::Id) -> Result<(), TapeError>;
    /// Marks `x` as an output the caller reads after the step: a liveness
    /// plan keeps its span to the end (a tape under a plan checks it does).
    fn output(&mut self, x: Self::Id) -> Result<(), TapeError>;

    fn relu(&mut self, x: Self::Id) -> Result<Self::Id, TapeError> {
        self.unary(UnaryKind::Relu, x)
    }
    fn sigmoid(&mut self, x: Self::Id) -> Result<Self::Id, TapeError> {
        self.unary(UnaryKind::Sigmoid, x)
    }
    fn tanh(&mut self, x: Self::Id) -> Result<Self::Id, TapeError> {
        self.unary(UnaryKind::Tanh, x)
    }
    fn elu(&mut self, x: Self::Id) -> Result<Self::Id, TapeError> {
        self.unary(UnaryKind::Elu, x)
    }
    fn softplus(&mut self, x: Self::Id) -> Result<Self::Id, TapeError> {
        self.unary(UnaryKind::Softplus, x)
    }
    fn sqrt(&mut self, x: Self::Id) -> Result<Self::Id, TapeError> {
        self.unary(UnaryKind::Sqrt, x)
    }
    fn abs(&mut self, x: Self::Id) -> Result<Self::Id, TapeError> {
        self.unary(UnaryKind::Abs, x)
    }
    fn log(&mut self, x: Self::Id) -> Result<Self::Id, TapeError> {
        self.unary(UnaryKind::Log, x)
    }
    fn exp(&mut self, x: Self::Id) -> Result<Self::Id, TapeError> {
        self.unary(UnaryKind::Exp, x)
    }
    fn mul_scalar(&mut self, x: Self::Id, s: f32) -> Result<Self::Id, TapeError> {
        self.unary(UnaryKind::MulScalar(s), x)
    }
    fn add_scalar(&mut self, x: Self::Id, s: f32) -> Result<Self::Id, TapeError> {
        self.unary(UnaryKind::AddScalar(s), x)
    }
}

impl<'a, const N: usize> Graph for Tape<'a, N> {
    type Id = TensorId;
    const COMPUTES: bool = true;

    fn values(&self, x: TensorId) -> Result<&[f32], TapeError> {
        self.value(x)
    }

    fn param(&mut self, shape: Shape) -> Result<TensorId, TapeError> {
        Tape::param(self, shape)
    }
    fn freeze(&mut self, p: TensorId) -> Result<TensorId, TapeError> {
        self.set_trainable(p, false)?;
        Ok(p)
    }
    fn shape_of(&self, x: TensorId) -> Result<Shape, TapeError> {
        self.shape(x)
    }
    fn input(&mut self, shape: Shape, data: &[f32]) -> Result<TensorId, TapeError> {
        Tape::input(self, shape, data)
    }
    fn input_with(&mut self, shape: Shape, fill: impl FnOnce(&mut [f32])) -> Result<TensorId, TapeError> {
        Tape::input_with(self, shape, fill)
    }
    fn detach(&mut self, x: TensorId) -> Result<TensorId, TapeError> {
        Tape::detach(self, x)
    }
    fn conv2d(&mut self, x: TensorId, w: TensorId, b: Option<TensorId>, opt: ConvOptions) -> Result<TensorId, TapeError> {
        Tape::conv2d(self, x, w, b, opt)
    }
    fn conv2d_part(&mut self, x: TensorId, w: TensorId, first: usize, b: Option<TensorId>, opt: ConvOptions) -> Result<TensorId, TapeError> {
        Tape::conv2d_part(self, x, w, first, b, opt)
    }
    fn conv2d_onto(&mut self, acc: TensorId, x: TensorId, w: TensorId, first: usize, opt: ConvOptions) -> Result<TensorId, TapeError> {
        Tape::conv2d_onto(self, acc, x, w, first, opt)
    }
    fn unary(&mut self, kind: UnaryKind, x: TensorId) -> Result<TensorId, TapeError> {
        Tape::unary(self, kind, x)
    }
    fn add(&mut self, a: TensorId, b: TensorId) -> Result<TensorId, TapeError> {
        Tape::add(self, a, b)
    }
    fn sub(&mut self, a: TensorId, b: TensorId) -> Result<TensorId, TapeError> {
        Tape::sub(self, a, b)
    }
    fn mul(&mut self, a: TensorId, b: TensorId) -> Result<TensorId, TapeError> {
        Tape::mul(self, a, b)
    }
    fn div(&mut self, a: TensorId, b: TensorId) -> Result<TensorId, TapeError> {
        Tape::div(self, a, b)
    }
    fn instance_norm(&mut self, x: TensorId, eps: f32) -> Result<TensorId, TapeError> {
        Tape::instance_norm(self, x, eps)
    }
    fn max_pool2d(&mut self, x: TensorId, k: usize, stride: usize, pad: usize) -> Result<TensorId, TapeError> {
        Tape::max_pool2d(self, x, k, stride, pad)
    }
    fn upsample_nearest2(&mut self, x: TensorId) -> Result<TensorId, TapeError> {
        Tape::upsample_nearest2(self, x)
    }
    fn resize_bilinear(&mut self, x: TensorId, out_h: usize, out_w: usize, align_corners: bool) -> Result<TensorId, TapeError> {
        Tape::resize_bilinear(self, x, out_h, out_w, align_corners)
    }
    fn concat(&mut self, parts: &[TensorId]) -> Result<TensorId, TapeError> {
        Tape::concat(self, parts)
    }
    fn slice_channels(&mut self, x: TensorId, start: usize, len: usize) -> Result<TensorId, TapeError> {
        Tape::slice_channels(self, x, start, len)
    }
    fn corr_pyramid(&mut self, f1: TensorId, f2: TensorId, levels: usize) -> Result<TensorId, TapeError> {
        Tape::corr_pyramid(self, f1, f2, levels)
    }
    fn reshape(&mut self, x: TensorId, shape: Shape) -> Result<TensorId, TapeError> {
        Tape::reshape(self, x, shape)
    }
    fn corr_lookup(&mut self, pyramid: TensorId, coords: TensorId, radius: usize) -> Result<TensorId, TapeError> {
        Tape::corr_lookup(self, pyramid, coords, radius)
    }
    fn weighted_sum(&mut self, x: TensorId, w: TensorId) -> Result<TensorId, TapeError> {
        Tape::weighted_sum(self, x, w)
    }
    fn mean(&mut self, x: TensorId) -> Result<TensorId, TapeError> {
        Tape::mean(self, x)
    }
    fn sum(&mut self, x: TensorId) -> Result<TensorId, TapeError> {
        Tape::sum(self, x)
    }
    fn select(&mut self, x: TensorId, mask: TensorId, fill: f32) -> Result<TensorId, TapeError> {
        Tape::select(self, x, mask, fill)
    }
    fn diff(&mut self, x: TensorId, axis: DiffAxis) -> Result<TensorId, TapeError> {
        Tape::diff(self, x, axis)
    }
    fn matmul(&mut self, a: TensorId, b: TensorId) -> Result<TensorId, TapeError> {
        Tape::matmul(self, a, b)
    }
    fn grid_sample(&mut self, x: TensorId, coords: TensorId, padding: SamplePadding) -> Result<TensorId, TapeError> {
        Tape::grid_sample(self, x, coords, padding)
    }
    fn backward(&mut self, loss: TensorId) -> Result<(), TapeError> {
        Tape::backward(self, loss)
    }
    fn output(&mut self, x: TensorId) -> Result<(), TapeError> {
        Tape::output(self, x)
    }
}

/// A tensor as the planner knows it.
#[derive(Clone, Copy, Debug)]
pub struct PlanId {
    /// Node index (creation order, parameters included).
    index: usize,
    shape: Shape,
    requires_grad: bool,
    param: bool,
    /// Set on a correlation pyramid: its shape and level count.
    corr: Option<(CorrShape, usize)>,
}

/// Follows a graph's shapes and adds up the memory a [`Tape`] would use.
#[derive(Debug)]
pub struct Planner<'p> {
    grad_enabled: bool,
    /// Set by [`Planner::inference`]: the liveness plan being recorded.
    live: Option<LivePlan<'p>>,
    /// Set by [`Planner::training`]: the gradients' liveness plan, as
    /// `Tape::backward` makes it under `Tape::set_grad_plan`.
    grad_plan: Option<GradPlan<'p>>,
    /// Parameter f32 elements.
    param_elems: usize,
    /// Persistent f32 (parameters and their gradients).
    persistent: usize,
    /// Scratch f32 held by recorded tensors (and saved values).
    top: usize,
    /// Most scratch f32 in use at once, workspace included.
    high: usize,
    /// Gradient buffers `backward` will allocate (activations and inputs).
    grads: usize,
    /// Largest backward workspace of any recorded op.
    back_work: usize,
    nodes: usize,
    params: usize,
    /// Forward multiply-adds x 2 of the convolutions and the correlation volume.
    flops: u64,
    /// What the next recorded op's backward reads: bit `k` its input `k`,
    /// [`OWN`] its own output (and saved values). Set by an op that reads
    /// less than everything, consumed (back to [`ALL`]) by `push_with`.
    back_reads: u8,
}

/// Backward-read mask bit of an op's own output (`Planner::back_reads`).
const OWN: u8 = 0x80;
/// The conservative mask: every input and the output.
const ALL: u8 = 0xff;

impl<'p> Planner<'p> {
    /// Plans a step for a tape from `Tape::new`: with gradients (training)
    /// or without (inference on a bump-allocated scratch).
    pub fn new(grad_enabled: bool) -> Planner<'p> {
        Planner { grad_enabled, live: None, grad_plan: None, param_elems: 0, persistent: 0, top: 0, high: 0, grads: 0, back_work: 0, nodes: 0, params: 0, flops: 0, back_reads: ALL }
    }
    /// Plans an inference step for a tape from `Tape::new_inference`
    /// (parameters without gradients) and records its liveness into `plan`.
    pub fn inference(plan: LivePlan<'p>) -> Planner<'p> {
        Planner { live: Some(plan), ..Planner::new(false) }
    }
    /// Plans a training step for a tape whose gradients are planned by
    /// liveness (`Tape::set_grad_plan`): `backward` then needs the peak of
    /// live gradients, recorded into `grads` (one entry per node), instead
    /// of their sum.
    pub fn training(grads: GradPlan<'p>) -> Planner<'p> {
        Planner { grad_plan: Some(grads), ..Planner::new(true) }
    }
    /// Plans a training step whose gradients (`grads`) and forward values
    /// (`values`, a [`LivePlan::training`] plan) are both placed by
    /// liveness: a value lives until its last reader, forward or backward
    /// (each op declares what its backward reads), so an output that only
    /// the forward pass reads (a convolution's output under a norm or an
    /// activation that differentiates from its own output, the operands of
    /// an addition) does not hold memory through the reverse pass. The
    /// tape follows both (`Tape::set_plan`, `Tape::set_grad_plan`).
    pub fn training_live(grads: GradPlan<'p>, values: LivePlan<'p>) -> Result<Planner<'p>, TapeError> {
        if !values.is_training() {
            return Err(TapeError::PlanMismatch);
        }
        Ok(Planner { live: Some(values), grad_plan: Some(grads), ..Planner::new(true) })
    }
    /// [`Planner::training_live`] without the gradient plan: places the
    /// same values (a caller that knows the step's scratch already and
    /// needs the placement only); its scratch length counts one gradient
    /// per node.
    pub fn training_values(values: LivePlan<'p>) -> Result<Planner<'p>, TapeError> {
        if !values.is_training() {
            return Err(TapeError::PlanMismatch);
        }
        Ok(Planner { live: Some(values), ..Planner::new(true) })
    }
    /// The gradient plan of a [`Planner::training`] planner (placed once
    /// `backward` has been recorded).
    pub fn grad_plan(&self) -> Option<&GradPlan<'p>> {
        self.grad_plan.as_ref()
    }
    /// Places the recorded liveness plan and hands it back (`PlanMismatch`
    /// for a planner made with `new`).
    pub fn finish(self) -> Result<LivePlan<'p>, TapeError> {
        let mut plan = self.live.ok_or(TapeError::PlanMismatch)?;
        plan.assign()?;
        Ok(plan)
    }
    /// Persistent f32 the parameters take (values, and gradients unless
    /// this is an inference planner).
    pub fn persistent_len(&self) -> usize {
        self.persistent
    }
    /// Scratch f32 the recorded step needs at its peak on a bump-allocated
    /// tape (every tensor kept to the end of the step; with a liveness plan
    /// the tape needs `LivePlan::peak` instead).
    pub fn scratch_len(&self) -> usize {
        self.high
    }
    /// Nodes the step records, parameters included.
    pub fn nodes(&self) -> usize {
        self.nodes
    }
    /// Parameter f32 elements (what Adam's moments cover).
    pub fn param_len(&self) -> usize {
        self.param_elems
    }
    /// Forward FLOP recorded so far: 2 x the multiply-adds of every
    /// convolution and of the all-pairs correlation (the usual count; the
    /// elementwise ops are not counted).
    pub fn forward_flops(&self) -> u64 {
        self.flops
    }
    /// Number of parameter tensors.
    pub fn param_count(&self) -> usize {
        self.params
    }

    fn rg(&self, inputs: &[PlanId]) -> bool {
        self.grad_enabled && inputs.iter().any(|i| i.requires_grad)
    }

    /// Mirrors `Tape::push_op`; `back_work` is the op's largest backward
    /// workspace, `inputs` what the op reads (for the liveness plan).
    fn push(&mut self, shape: Shape, rg: bool, saved: usize, work: usize, back_work: usize, inputs: &[PlanId]) -> Result<PlanId, TapeError> {
        self.push_with(shape, rg, saved, work, work, back_work, inputs)
    }

    /// [`Self::push`] with the workspace the op takes under a liveness plan
    /// (`live_work`: a convolution cuts its columns leaner there) apart
    /// from the one it takes on a bump-allocated tape (`work`).
    #[allow(clippy::too_many_arguments)]
    fn push_with(&mut self, shape: Shape, rg: bool, saved: usize, work: usize, live_work: usize, back_work: usize, inputs: &[PlanId]) -> Result<PlanId, TapeError> {
        let numel = shape.numel();
        let index = self.nodes;
        let back = core::mem::replace(&mut self.back_reads, ALL);
        if let Some(plan) = self.live.as_mut() {
            // Plan nodes count from the first non-parameter node.
            let act = index - self.params;
            if plan.is_training() {
                // What backward reads stays with the output (as on a bump tape).
                let (out, temp) = if rg { (numel.checked_add(saved), Some(live_work)) } else { (Some(numel), live_work.checked_add(saved)) };
                plan.record(act, out.ok_or(TapeError::ScratchFull)?, temp.ok_or(TapeError::ScratchFull)?)?;
            } else {
                plan.record(act, numel, live_work.checked_add(saved).ok_or(TapeError::ScratchFull)?)?;
            }
            for x in inputs.iter().filter(|x| !x.param) {
                plan.read(x.index - self.params, act)?;
            }
            if plan.is_training() && rg {
                for (k, x) in inputs.iter().enumerate() {
                    if !x.param && (k >= 7 || back & (1 << k) != 0) {
                        plan.read_back(x.index - self.params, act)?;
                    }
                }
                if back & OWN != 0 || saved > 0 {
                    plan.read_back(act, act)?;
                }
            }
        }
        if let Some(gp) = self.grad_plan.as_mut() {
            let act = index - self.params;
            gp.record(act, if rg { numel } else { 0 })?;
            if rg {
                for x in inputs.iter().filter(|x| !x.param && x.requires_grad) {
                    gp.consumed(x.index - self.params, act)?;
                }
            }
        }
        let keep = numel.checked_add(if rg { saved } else { 0 }).ok_or(TapeError::ScratchFull)?;
        let temp = work.checked_add(if rg { 0 } else { saved }).ok_or(TapeError::ScratchFull)?;
        let end = self.top.checked_add(keep).and_then(|e| e.checked_add(temp)).ok_or(TapeError::ScratchFull)?;
        self.high = self.high.max(end);
        self.top += keep;
        self.nodes += 1;
        if rg {
            self.grads = self.grads.saturating_add(numel);
            self.back_work = self.back_work.max(back_work);
        }
        Ok(PlanId { index, shape, requires_grad: rg, param: false, corr: None })
    }

    fn op(&mut self, shape: Shape, inputs: &[PlanId], saved: usize, work: usize, back_work: usize) -> Result<PlanId, TapeError> {
        let rg = self.rg(inputs);
        self.push(shape, rg, saved, work, back_work, inputs)
    }

    fn same_or_channel(a: Shape, b: Shape) -> Result<(), TapeError> {
        if a == b || (b.rank() == 1 && a.rank() >= 2 && a.dims().get(1) == b.dims().first()) {
            Ok(())
        } else {
            Err(TapeError::ShapeMismatch)
        }
    }

    /// An elementwise op whose backward reads `back` (a mask, see `back_reads`).
    fn binary(&mut self, a: PlanId, b: PlanId, back: u8) -> Result<PlanId, TapeError> {
        Self::same_or_channel(a.shape, b.shape)?;
        self.back_reads = back;
        self.op(a.shape, &[a, b], 0, 0, 0)
    }
}

impl<'p> Graph for Planner<'p> {
    type Id = PlanId;
    const COMPUTES: bool = false;

    fn values(&self, _x: PlanId) -> Result<&[f32], TapeError> {
        Err(TapeError::NoValues)
    }

    fn param(&mut self, shape: Shape) -> Result<PlanId, TapeError> {
        if self.nodes != self.params {
            return Err(TapeError::ParamAfterActivations);
        }
        let index = self.nodes;
        let per = if self.live.is_some() && !self.grad_enabled { 1 } else { 2 };
        self.persistent = shape.numel().checked_mul(per).and_then(|n| n.checked_add(self.persistent)).ok_or(TapeError::PersistentFull)?;
        self.param_elems = self.param_elems.saturating_add(shape.numel());
        self.nodes += 1;
        self.params += 1;
        Ok(PlanId { index, shape, requires_grad: self.live.is_none() || self.grad_enabled, param: true, corr: None })
    }
    fn freeze(&mut self, mut p: PlanId) -> Result<PlanId, TapeError> {
        if !p.param {
            return Err(TapeError::NotALeaf);
        }
        p.requires_grad = false;
        Ok(p)
    }
    fn shape_of(&self, x: PlanId) -> Result<Shape, TapeError> {
        Ok(x.shape)
    }
    fn input(&mut self, shape: Shape, data: &[f32]) -> Result<PlanId, TapeError> {
        if data.len() != shape.numel() {
            return Err(TapeError::ShapeMismatch);
        }
        self.push(shape, false, 0, 0, 0, &[])
    }
    fn input_with(&mut self, shape: Shape, _fill: impl FnOnce(&mut [f32])) -> Result<PlanId, TapeError> {
        self.push(shape, false, 0, 0, 0, &[])
    }
    fn detach(&mut self, x: PlanId) -> Result<PlanId, TapeError> {
        self.push(x.shape, false, 0, 0, 0, &[x])
    }
    fn conv2d(&mut self, x: PlanId, w: PlanId, b: Option<PlanId>, opt: ConvOptions) -> Result<PlanId, TapeError> {
        if w.shape.as_nchw()?[1] != x.shape.as_nchw()?[1] {
            return Err(TapeError::ShapeMismatch);
        }
        self.conv2d_part(x, w, 0, b, opt)
    }
    fn conv2d_part(&mut self, x: PlanId, w: PlanId, first: usize, b: Option<PlanId>, opt: ConvOptions) -> Result<PlanId, TapeError> {
        let [n, cin, h, wd] = x.shape.as_nchw()?;
        let [cout, wcin, kh, kw] = w.shape.as_nchw()?;
        if first.checked_add(cin).is_none_or(|e| e > wcin) || b.is_some_and(|b| b.shape.dims() != [cout]) {
            return Err(TapeError::ShapeMismatch);
        }
        let geom = ConvGeom { cin, h, w: wd, kh, kw, stride: opt.stride, pad: opt.pad, padding: opt.padding };
        let p = Conv2dParams { n, cout, geom };
        p.check()?;
        let work = conv2d_forward_scratch_len(&p, Columns::Fast) + conv2d_forward_pack_len(&p, Columns::Fast);
        let live_work = conv2d_forward_scratch_len(&p, Columns::Lean) + conv2d_forward_pack_len(&p, Columns::Lean);
        let back_work = conv2d_scratch_len(&p) + PACK_LEN;
        let macs = (p.y_len() as u64).saturating_mul(geom.col_rows() as u64);
        self.flops = self.flops.saturating_add(macs.saturating_mul(2));
        let rg = self.rg(&[x, w]) || (self.grad_enabled && b.is_some_and(|b| b.requires_grad));
        let mut inputs = heapless::Vec::<PlanId, 3>::new();
        inputs.extend([x, w].into_iter().chain(b));
        // Backward reads the input and the weight, not the output.
        self.back_reads = 0b011;
        self.push_with(Shape::nchw(n, cout, geom.out_h(), geom.out_w()), rg, 0, work, live_work, back_work, &inputs)
    }
    fn conv2d_onto(&mut self, acc: PlanId, x: PlanId, w: PlanId, first: usize, opt: ConvOptions) -> Result<PlanId, TapeError> {
        let [n, cin, h, wd] = x.shape.as_nchw()?;
        let [cout, wcin, kh, kw] = w.shape.as_nchw()?;
        if first.checked_add(cin).is_none_or(|e| e > wcin) {
            return Err(TapeError::ShapeMismatch);
        }
        let geom = ConvGeom { cin, h, w: wd, kh, kw, stride: opt.stride, pad: opt.pad, padding: opt.padding };
        let p = Conv2dParams { n, cout, geom };
        p.check()?;
        let shape = Shape::nchw(n, cout, geom.out_h(), geom.out_w());
        if acc.shape != shape {
            return Err(TapeError::ShapeMismatch);
        }
        let work = conv2d_forward_scratch_len(&p, Columns::Fast) + conv2d_forward_pack_len(&p, Columns::Fast);
        let live_work = conv2d_forward_scratch_len(&p, Columns::Lean) + conv2d_forward_pack_len(&p, Columns::Lean);
        let back_work = conv2d_scratch_len(&p) + PACK_LEN;
        let macs = (p.y_len() as u64).saturating_mul(geom.col_rows() as u64);
        self.flops = self.flops.saturating_add(macs.saturating_mul(2));
        let rg = self.rg(&[acc, x, w]);
        self.back_reads = 0b110;
        let id = self.push_with(shape, rg, 0, work, live_work, back_work, &[acc, x, w])?;
        // Under a liveness plan the sums may continue in the accumulator's
        // own span when nothing reads it later (`LivePlan::alias`).
        if let Some(plan) = self.live.as_mut() {
            if !acc.param && acc.index >= self.params {
                plan.alias(id.index - self.params, acc.index - self.params)?;
            }
        }
        Ok(id)
    }
    fn unary(&mut self, kind: UnaryKind, x: PlanId) -> Result<PlanId, TapeError> {
        let (rx, ry) = kind.grad_reads();
        self.back_reads = u8::from(rx) | if ry { OWN } else { 0 };
        self.op(x.shape, &[x], 0, 0, 0)
    }
    fn add(&mut self, a: PlanId, b: PlanId) -> Result<PlanId, TapeError> {
        // A broadcast operand (a per-channel vector) is read, as the tape does.
        self.binary(a, b, if b.shape == a.shape { 0 } else { 0b10 })
    }
    fn sub(&mut self, a: PlanId, b: PlanId) -> Result<PlanId, TapeError> {
        self.binary(a, b, if b.shape == a.shape { 0 } else { 0b10 })
    }
    fn mul(&mut self, a: PlanId, b: PlanId) -> Result<PlanId, TapeError> {
        self.binary(a, b, 0b11)
    }
    fn div(&mut self, a: PlanId, b: PlanId) -> Result<PlanId, TapeError> {
        self.binary(a, b, 0b11)
    }
    fn instance_norm(&mut self, x: PlanId, _eps: f32) -> Result<PlanId, TapeError> {
        let [n, c, _, _] = x.shape.as_nchw()?;
        // Backward reads its output and the saved statistics only.
        self.back_reads = OWN;
        self.op(x.shape, &[x], n.saturating_mul(c).saturating_mul(2), 0, 0)
    }
    fn max_pool2d(&mut self, x: PlanId, k: usize, stride: usize, pad: usize) -> Result<PlanId, TapeError> {
        let [n, c, h, w] = x.shape.as_nchw()?;
        let o = MaxPoolParams { planes: Planes { count: n.saturating_mul(c), h, w }, k, stride, pad }.out()?;
        self.back_reads = 0b1;
        self.op(Shape::nchw(n, c, o.h, o.w), &[x], 0, 0, 0)
    }
    fn upsample_nearest2(&mut self, x: PlanId) -> Result<PlanId, TapeError> {
        let [n, c, h, w] = x.shape.as_nchw()?;
        self.back_reads = 0;
        self.op(Shape::nchw(n, c, h.saturating_mul(2), w.saturating_mul(2)), &[x], 0, 0, 0)
    }
    fn resize_bilinear(&mut self, x: PlanId, out_h: usize, out_w: usize, _ac: bool) -> Result<PlanId, TapeError> {
        let [n, c, _, _] = x.shape.as_nchw()?;
        self.back_reads = 0;
        self.op(Shape::nchw(n, c, out_h, out_w), &[x], 0, 0, 0)
    }
    fn concat(&mut self, parts: &[PlanId]) -> Result<PlanId, TapeError> {
        let first = parts.first().ok_or(TapeError::BadParam)?;
        let rank = first.shape.rank();
        if rank < 2 || parts.len() > crate::tape::MAX_CONCAT {
            return Err(TapeError::ShapeMismatch);
        }
        let mut dims = [0usize; 4];
        dims[..rank].copy_from_slice(first.shape.dims());
        let mut c = 0;
        for p in parts {
            let d = p.shape.dims();
            let same = d.len() == rank && d.iter().zip(first.shape.dims()).enumerate().all(|(i, (a, b))| i == 1 || a == b);
            if !same {
                return Err(TapeError::ShapeMismatch);
            }
            c = d.get(1).copied().unwrap_or(0).checked_add(c).ok_or(TapeError::ShapeMismatch)?;
        }
        dims[1] = c;
        self.back_reads = 0;
        self.op(Shape::new(&dims[..rank])?, parts, 0, 0, 0)
    }
    fn slice_channels(&mut self, x: PlanId, start: usize, len: usize) -> Result<PlanId, TapeError> {
        let [n, c, h, w] = x.shape.as_nchw()?;
        if len == 0 || start.checked_add(len).is_none_or(|e| e > c) {
            return Err(TapeError::BadParam);
        }
        self.back_reads = 0;
        self.op(Shape::nchw(n, len, h, w), &[x], 0, 0, 0)
    }
    fn reshape(&mut self, x: PlanId, shape: Shape) -> Result<PlanId, TapeError> {
        if x.shape.numel() != shape.numel() {
            return Err(TapeError::ShapeMismatch);
        }
        self.back_reads = 0;
        self.op(shape, &[x], 0, 0, 0)
    }
    fn corr_pyramid(&mut self, f1: PlanId, f2: PlanId, levels: usize) -> Result<PlanId, TapeError> {
        let [n1, d1, h1, w1] = f1.shape.as_nchw()?;
        let [n2, d2, h2, w2] = f2.shape.as_nchw()?;
        if n1 != 1 || n2 != 1 || d1 != d2 {
            return Err(TapeError::ShapeMismatch);
        }
        let s = CorrShape { d: d1, h1, w1, h2, w2 };
        let p = s.pyramid(levels);
        p.check()?;
        let back = p.len() + corr_volume_scratch_len(&s) + PACK_LEN;
        let pairs = (h1 as u64 * w1 as u64).saturating_mul(h2 as u64 * w2 as u64);
        self.flops = self.flops.saturating_add(pairs.saturating_mul(2 * d1 as u64));
        self.back_reads = 0b11;
        let mut id = self.op(Shape::vector(p.len()), &[f1, f2], 0, PACK_LEN, back)?;
        id.corr = Some((s, levels));
        Ok(id)
    }
    fn corr_lookup(&mut self, pyramid: PlanId, coords: PlanId, radius: usize) -> Result<PlanId, TapeError> {
        let (s, levels) = pyramid.corr.ok_or(TapeError::BadParam)?;
        let [n, two, h, w] = coords.shape.as_nchw()?;
        if n != 1 || two != 2 || h != s.h1 || w != s.w1 {
            return Err(TapeError::ShapeMismatch);
        }
        let lk = CorrLookup { pyramid: s.pyramid(levels), radius };
        lk.lengths()?;
        self.back_reads = 0b11;
        self.op(Shape::nchw(1, lk.channels(), h, w), &[pyramid, coords], 0, 0, 0)
    }
    fn weighted_sum(&mut self, x: PlanId, w: PlanId) -> Result<PlanId, TapeError> {
        if x.shape != w.shape {
            return Err(TapeError::ShapeMismatch);
        }
        self.back_reads = 0b11;
        self.op(Shape::scalar(), &[x, w], 0, 0, 0)
    }
    fn mean(&mut self, x: PlanId) -> Result<PlanId, TapeError> {
        self.back_reads = 0;
        self.op(Shape::scalar(), &[x], 0, 0, 0)
    }
    fn sum(&mut self, x: PlanId) -> Result<PlanId, TapeError> {
        self.back_reads = 0;
        self.op(Shape::scalar(), &[x], 0, 0, 0)
    }
    fn select(&mut self, x: PlanId, mask: PlanId, _fill: f32) -> Result<PlanId, TapeError> {
        if x.shape != mask.shape {
            return Err(TapeError::ShapeMismatch);
        }
        // The gradient flows to `x` only; the mask is read forward and back.
        let rg = self.rg(&[x]);
        self.back_reads = 0b10;
        self.push(x.shape, rg, 0, 0, 0, &[x, mask])
    }
    fn diff(&mut self, x: PlanId, axis: DiffAxis) -> Result<PlanId, TapeError> {
        let [n, c, h, w] = x.shape.as_nchw()?;
        let o = diff_shape(Planes { count: n.saturating_mul(c), h, w }, axis)?;
        self.back_reads = 0;
        self.op(Shape::nchw(n, c, o.h, o.w), &[x], 0, 0, 0)
    }
    fn matmul(&mut self, a: PlanId, b: PlanId) -> Result<PlanId, TapeError> {
        let [m, ka] = a.shape.as_matrix()?;
        let [kb, n] = b.shape.as_matrix()?;
        if ka != kb {
            return Err(TapeError::ShapeMismatch);
        }
        self.back_reads = 0b11;
        self.op(Shape::matrix(m, n), &[a, b], 0, PACK_LEN, PACK_LEN)
    }
    fn grid_sample(&mut self, x: PlanId, coords: PlanId, padding: SamplePadding) -> Result<PlanId, TapeError> {
        let [n, c, h, w] = x.shape.as_nchw()?;
        let [cn, two, ho, wo] = coords.shape.as_nchw()?;
        if cn != n || two != 2 {
            return Err(TapeError::ShapeMismatch);
        }
        GridSampleParams { n, c, h, w, ho, wo, padding }.lengths()?;
        self.back_reads = 0b11;
        self.op(Shape::nchw(n, c, ho, wo), &[x, coords], 0, 0, 0)
    }
    fn backward(&mut self, loss: PlanId) -> Result<(), TapeError> {
        if !loss.requires_grad {
            return Err(TapeError::NoGradient);
        }
        let grads = match self.grad_plan.as_mut() {
            Some(gp) => {
                gp.truncate(loss.index.saturating_sub(self.params) + 1);
                gp.assign()?
            }
            None => self.grads,
        };
        // The gradient region starts where the forward arena ends: the
        // values' planned peak under a training plan, the bump top otherwise.
        let arena = match self.live.as_mut() {
            Some(plan) => plan.assign()?,
            None => self.top,
        };
        let top = arena.saturating_add(grads).saturating_add(self.back_work);
        // Under a plan the forward's workspace is inside the arena's peak.
        self.high = if self.live.is_some() { top } else { self.high.max(top) };
        Ok(())
    }
    fn output(&mut self, x: PlanId) -> Result<(), TapeError> {
        match self.live.as_mut() {
            Some(plan) if !x.param => plan.keep(x.index - self.params),
            _ => Ok(()),
        }
    }
}
