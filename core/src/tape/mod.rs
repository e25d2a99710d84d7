//! The tape-based reverse-mode autodiff engine.
//!
//! A [`Tape`] records ops in creation order, which is a topological order,
//! so [`Tape::backward`] is one reverse loop over the nodes. The set of ops
//! is the closed [`Op`] enum (no boxed closures); each op's arithmetic is a
//! plain slice kernel in `crate::kernels`, and its tape wrapper (shape
//! checks, recording, backward) lives in `tape/ops/<family>.rs`.
//!
//! # Memory
//! The caller owns every byte: [`Tape::memory_len`] says how many f32 a
//! [`TapeConfig`] needs and [`Tape::new`] carves the caller's slice once:
//! - the *persistent* region holds parameters and their gradients (they
//!   survive [`Tape::reset`]);
//! - the *scratch* region holds this step's inputs, activations, what ops
//!   saved for backward, and the gradients `backward` allocates. `reset`
//!   (called at the start of every step) empties it in O(1).
//!
//! Running out of nodes or scratch is an error value returned by the op
//! call (`NodesFull`, `ScratchFull`), never a panic. A step that builds the
//! same graph on same-sized inputs needs exactly the same nodes and scratch
//! every time, so once one step has fit (see [`Tape::scratch_high_water`]),
//! every later step fits too: the per-frame path cannot run out of memory.
//!
//! # Gradients
//! Parameters that are trainable, and inputs made with
//! [`Tape::input_with_grad`], require gradients; an op's output requires a
//! gradient when any input does (and grad mode is on). A tensor used more
//! than once receives the sum of its consumers' contributions, added in
//! reverse creation order. With [`Tape::set_grad_enabled`]`(false)`
//! (inference) ops save nothing and nothing gets a gradient.
//!
//! # Inference planned by liveness
//! With a [`liveness::Schedule`] installed ([`Tape::set_plan`]) the tape
//! runs without gradients and puts every output and workspace at the offset
//! the plan gave it, reusing a span once its last reader has run, so the
//! scratch an inference step needs is the peak of live tensors
//! ([`liveness`]). Every node is checked against the plan (`PlanMismatch`)
//! and reading a tensor after its planned last reader is `Freed`. A tape
//! made with [`Tape::new_inference`] keeps no parameter gradients either.

pub mod arena;
pub mod check_net;
pub mod liveness;
mod backward;
mod node;
pub mod ops;

pub use arena::Span;
pub use node::{Op, Role, Shape, TensorId, MAX_CONCAT};

use crate::exec::{Executor, SEQUENTIAL};
use crate::audit::{hash_f32, AuditSink, Phase, Record};
use crate::kernels::conv::ConvError;
use crate::kernels::corr::CorrError;
use crate::kernels::gemm::GemmError;
use crate::kernels::maxpool::MaxPoolError;
use crate::kernels::norm::NormError;
use crate::kernels::pool::PoolError;
use crate::kernels::resize::ResizeError;
use crate::kernels::sample::SampleError;
use crate::kernels::KernelError;
use arena::{carve, carve2, prefix, Reader};
use liveness::{GradPlan, PlanBuf, Schedule};
use node::Node;

/// Why a tape call failed. After a failed op the tape is unchanged.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TapeError {
    /// The slice given to `new` is shorter than `memory_len`.
    MemoryTooSmall { needed: usize, got: usize },
    /// All `MAX_NODES` node slots are used this step.
    NodesFull,
    /// The scratch region cannot hold this op's output (or its gradients).
    ScratchFull,
    /// The persistent region cannot hold another parameter.
    PersistentFull,
    /// Parameters must all be made before the first input or activation.
    ParamAfterActivations,
    /// The id belongs to an earlier step (the tape was reset since).
    StaleId,
    /// The id does not name a node of this tape.
    UnknownId,
    /// Input shapes do not fit the op.
    ShapeMismatch,
    /// More than four dims.
    RankTooHigh,
    /// An op parameter is out of range (stride 0, slice past the end, ...).
    BadParam,
    /// `backward` needs a one-element loss.
    NotScalar,
    /// The loss does not depend on anything that requires a gradient, or a
    /// gradient was asked for a tensor that has none.
    NoGradient,
    /// Only leaves (parameters and inputs) can be written from outside.
    NotALeaf,
    /// A kernel refused its arguments (e.g. a singular matrix to solve).
    Kernel(KernelError),
    /// The GEMM refused its arguments.
    Gemm(GemmError),
    /// The convolution kernel refused its arguments.
    Conv(ConvError),
    /// The instance-norm kernel refused its arguments.
    Norm(NormError),
    /// The pooling / upsampling kernel refused its arguments.
    Pool(PoolError),
    /// The max-pooling kernel refused its arguments.
    MaxPool(MaxPoolError),
    /// The bilinear resize kernel refused its arguments.
    Resize(ResizeError),
    /// The bilinear sampler refused its arguments.
    Sample(SampleError),
    /// The correlation kernels refused their arguments.
    Corr(CorrError),
    /// The step does not follow the installed liveness plan (another node
    /// count, output or workspace length), or the plan is not placed yet.
    PlanMismatch,
    /// The liveness plan's caller slice has no room for another node.
    PlanFull,
    /// The tensor's span was handed to another tensor after its planned
    /// last reader (a read the plan did not record).
    Freed,
    /// A [`Planner`](crate::nn::graph::Planner) follows shapes only and has
    /// no values to read (see `Graph::COMPUTES`).
    NoValues,
    /// A span escaped its region: a bug in the tape, reported rather than
    /// turned into a panic.
    Internal,
}

impl From<KernelError> for TapeError {
    fn from(e: KernelError) -> Self {
        TapeError::Kernel(e)
    }
}

impl From<ConvError> for TapeError {
    fn from(e: ConvError) -> Self {
        TapeError::Conv(e)
    }
}

impl From<NormError> for TapeError {
    fn from(e: NormError) -> Self {
        TapeError::Norm(e)
    }
}

impl From<MaxPoolError> for TapeError {
    fn from(e: MaxPoolError) -> Self {
        TapeError::MaxPool(e)
    }
}

impl From<PoolError> for TapeError {
    fn from(e: PoolError) -> Self {
        TapeError::Pool(e)
    }
}

impl From<ResizeError> for TapeError {
    fn from(e: ResizeError) -> Self {
        TapeError::Resize(e)
    }
}

impl From<SampleError> for TapeError {
    fn from(e: SampleError) -> Self {
        TapeError::Sample(e)
    }
}

impl From<CorrError> for TapeError {
    fn from(e: CorrError) -> Self {
        TapeError::Corr(e)
    }
}

impl From<GemmError> for TapeError {
    fn from(e: GemmError) -> Self {
        TapeError::Gemm(e)
    }
}

/// How much memory a tape gets (in f32 elements).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct TapeConfig {
    /// Parameters and their gradients: twice the parameters' element count.
    pub persistent_len: usize,
    /// One step's inputs, activations, saved values, gradients and kernel
    /// workspace (see [`Tape::scratch_high_water`] to size it).
    pub scratch_len: usize,
}

/// The tape. `MAX_NODES` bounds the nodes of one step, parameters included.
pub struct Tape<'a, const MAX_NODES: usize> {
    mem: &'a mut [f32],
    persistent_len: usize,
    persistent_top: usize,
    scratch_top: usize,
    high_water: usize,
    nodes: heapless::Vec<Node, MAX_NODES>,
    params: usize,
    grad_enabled: bool,
    /// Parameters get a gradient span (`false`: [`Tape::new_inference`]).
    param_grads: bool,
    /// The liveness plan of the current inference step, if any.
    plan: Option<Schedule<'a>>,
    /// Under a training plan during `backward`: the plan time of the node
    /// whose backward runs (liveness checks read values at that time).
    back_clock: Option<usize>,
    /// Where `backward` plans its gradient buffers by liveness, if anywhere.
    grad_plan: Option<GradPlan<'a>>,
    /// This step's `backward` reused activation gradients: reading one is `Freed`.
    grads_planned: bool,
    /// Where this step's planned gradients start (a second `backward` in
    /// the same step places them there again).
    grad_base: usize,
    step: u32,
    audit: Option<&'a mut (dyn AuditSink + Send)>,
    /// Where kernels that can split their work run it ([`crate::exec`]):
    /// never changes a bit, only the time.
    exec: &'a dyn Executor,
}

impl<'a, const MAX_NODES: usize> Tape<'a, MAX_NODES> {
    /// f32 elements `new` needs for `config`.
    pub fn memory_len(config: &TapeConfig) -> usize {
        config.persistent_len.saturating_add(config.scratch_len)
    }

    /// Carves `memory` (at least `memory_len(config)` long) into the two
    /// regions. Nothing is allocated later.
    pub fn new(config: &TapeConfig, memory: &'a mut [f32]) -> Result<Self, TapeError> {
        let needed = Self::memory_len(config);
        if memory.len() < needed {
            return Err(TapeError::MemoryTooSmall { needed, got: memory.len() });
        }
        let (mem, _) = memory.split_at_mut(needed);
        Ok(Tape {
            mem,
            persistent_len: config.persistent_len,
            persistent_top: 0,
            scratch_top: config.persistent_len,
            high_water: 0,
            nodes: heapless::Vec::new(),
            params: 0,
            grad_enabled: true,
            param_grads: true,
            plan: None,
            back_clock: None,
            grad_plan: None,
            grads_planned: false,
            grad_base: 0,
            step: 0,
            audit: None,
            exec: &SEQUENTIAL,
        })
    }

    /// Runs the kernels that can split their work (convolutions, GEMMs) on
    /// `exec` from now on. The results are the same bits with any executor
    /// ([`crate::exec`]); the default is [`crate::exec::Sequential`].
    pub fn set_executor(&mut self, exec: &'a dyn Executor) {
        self.exec = exec;
    }

    /// The executor kernels run on (see [`Tape::set_executor`]).
    pub fn executor(&self) -> &'a dyn Executor {
        self.exec
    }

    /// A tape for inference only: parameters take their values and no
    /// gradient (`persistent_len` = the parameters' element count), and
    /// gradients are off for good. Size it with `Planner::inference`.
    pub fn new_inference(config: &TapeConfig, memory: &'a mut [f32]) -> Result<Self, TapeError> {
        let mut t = Self::new(config, memory)?;
        t.param_grads = false;
        t.grad_enabled = false;
        Ok(t)
    }

    /// Installs (or, with `None`, removes) the liveness plan the next ops
    /// follow: only at the start of a step (right after [`Tape::reset`],
    /// before any input), and only a plan whose peak fits the scratch.
    /// While an inference plan is installed nothing requires a gradient; a
    /// training plan (`LivePlan::training`) records them, and `backward`
    /// reads each value at its planned time.
    pub fn set_plan(&mut self, plan: Option<Schedule<'a>>) -> Result<(), TapeError> {
        if self.nodes.len() != self.params {
            return Err(TapeError::PlanMismatch);
        }
        if let Some(p) = plan {
            if p.peak() > self.mem.len() - self.persistent_len {
                return Err(TapeError::ScratchFull);
            }
        }
        self.plan = plan;
        Ok(())
    }

    /// Makes every later [`Tape::backward`] plan its gradient buffers by
    /// liveness in `bufs` (at least [`GradPlan::buffers_for`] the nodes up
    /// to the loss, parameters excluded), or, with `None`, keep one buffer
    /// per node to the end of the pass as before. The gradients are the
    /// same bits either way; what changes is that an activation's gradient
    /// is gone once its node's backward has run (reading it is `Freed`),
    /// and the scratch the pass takes is the peak of live gradients, not
    /// their sum. Parameters' and inputs' gradients stay readable.
    pub fn set_grad_plan(&mut self, bufs: Option<&'a mut [PlanBuf]>) {
        self.grad_plan = bufs.map(GradPlan::new);
    }

    /// Gradient f32 the last planned `backward` placed at once (0 without
    /// a gradient plan), and what keeping every gradient would have taken.
    pub fn grad_plan_peak(&self) -> Option<(usize, usize)> {
        self.grad_plan.as_ref().map(|p| (p.peak(), p.total_len()))
    }

    /// Whether a liveness plan is installed.
    pub fn planned(&self) -> bool {
        self.plan.is_some()
    }

    /// Marks `id` as an output the caller reads after the step. Under a
    /// liveness plan the plan must keep it to the end (`PlanMismatch`
    /// otherwise); without one there is nothing to do.
    pub fn output(&self, id: TensorId) -> Result<(), TapeError> {
        let i = self.index(id)?;
        match self.plan {
            Some(p) if i >= self.params && !p.kept(i - self.params) => Err(TapeError::PlanMismatch),
            _ => Ok(()),
        }
    }

    /// Starts a new step: forgets every input, activation and gradient of
    /// the previous one (ids of them become stale). Parameters stay.
    pub fn reset(&mut self) {
        self.nodes.truncate(self.params);
        self.scratch_top = self.persistent_len;
        self.back_clock = None;
        self.grads_planned = false;
        // Generation 0 marks parameters, so activations never use it.
        self.step = self.step.wrapping_add(1).max(1);
    }

    /// The step counter reported to the audit sink: 0 before the first
    /// `reset`, then 1, 2, ...
    pub fn step(&self) -> u32 {
        self.step
    }

    /// Gradient mode; off for inference (nothing saved, no gradients). An
    /// inference tape ([`Tape::new_inference`]) stays off.
    pub fn set_grad_enabled(&mut self, on: bool) {
        self.grad_enabled = on && self.param_grads;
    }

    /// Whether ops record gradients (off under a liveness plan too).
    pub fn grad_enabled(&self) -> bool {
        self.grad_enabled && self.plan.is_none_or(|p| p.is_training())
    }

    /// Installs (or removes) the audit sink that sees every op.
    pub fn set_audit(&mut self, sink: Option<&'a mut (dyn AuditSink + Send)>) {
        self.audit = sink;
    }

    /// Removes the audit sink and hands it back.
    pub fn take_audit(&mut self) -> Option<&'a mut (dyn AuditSink + Send)> {
        self.audit.take()
    }

    /// Most scratch f32 used at once since `new` (outputs, saved values,
    /// gradients and kernel workspace): size `scratch_len` with it. Under a
    /// liveness plan: the highest planned span end reached.
    pub fn scratch_high_water(&self) -> usize {
        self.high_water
    }

    /// Scratch f32 held right now by this step's tensors, saved values and
    /// gradients (workspace excluded: it is released after each kernel).
    pub fn scratch_used(&self) -> usize {
        self.scratch_top - self.persistent_len
    }

    /// Persistent f32 used by the parameters so far.
    pub fn persistent_used(&self) -> usize {
        self.persistent_top
    }

    /// Nodes recorded this step (parameters included).
    pub fn len(&self) -> usize {
        self.nodes.len()
    }

    pub fn is_empty(&self) -> bool {
        self.nodes.is_empty()
    }

    // ----- leaves -----

    /// A new trainable parameter (zero-filled; write it with `value_mut`).
    /// All parameters must be made before the first input or op.
    pub fn param(&mut self, shape: Shape) -> Result<TensorId, TapeError> {
        if self.nodes.len() != self.params {
            return Err(TapeError::ParamAfterActivations);
        }
        if self.nodes.is_full() {
            return Err(TapeError::NodesFull);
        }
        let n = shape.numel();
        let per = if self.param_grads { 2 } else { 1 };
        let end = n.checked_mul(per).and_then(|x| x.checked_add(self.persistent_top)).ok_or(TapeError::PersistentFull)?;
        if end > self.persistent_len {
            return Err(TapeError::PersistentFull);
        }
        let value = Span { off: self.persistent_top, len: n };
        let grad = Span { off: self.persistent_top + n, len: n };
        if let Some(s) = self.mem.get_mut(value.off..end) {
            s.fill(0.0);
        }
        self.persistent_top = end;
        let id = self.push_node(Node {
            op: Op::Leaf,
            shape,
            role: Role::Param { trainable: self.param_grads },
            value,
            saved: Span::EMPTY,
            grad: if self.param_grads { Some(grad) } else { None },
            requires_grad: self.param_grads,
            generation: 0,
        })?;
        self.params += 1;
        Ok(id)
    }

    /// Freezes (or unfreezes) a parameter: a frozen one gets no gradient.
    pub fn set_trainable(&mut self, param: TensorId, trainable: bool) -> Result<(), TapeError> {
        let i = self.index(param)?;
        let node = self.nodes.get_mut(i).ok_or(TapeError::UnknownId)?;
        match node.role {
            Role::Param { .. } => {
                let trainable = trainable && node.grad.is_some();
                node.role = Role::Param { trainable };
                node.requires_grad = trainable;
                Ok(())
            }
            _ => Err(TapeError::NotALeaf),
        }
    }

    /// An input (or constant) of this step, copied from `data`.
    pub fn input(&mut self, shape: Shape, data: &[f32]) -> Result<TensorId, TapeError> {
        self.leaf(shape, data, false)
    }

    /// An input whose gradient `backward` computes (sensitivity analysis,
    /// the PyTorch reference tests).
    pub fn input_with_grad(&mut self, shape: Shape, data: &[f32]) -> Result<TensorId, TapeError> {
        self.leaf(shape, data, true)
    }

    fn leaf(&mut self, shape: Shape, data: &[f32], wants_grad: bool) -> Result<TensorId, TapeError> {
        if data.len() != shape.numel() {
            return Err(TapeError::ShapeMismatch);
        }
        let requires_grad = wants_grad && self.grad_enabled();
        self.push_op(Op::Leaf, shape, requires_grad, Role::Input, 0, 0, |_, out, _, _| {
            out.copy_from_slice(data);
            Ok(())
        })
    }

    // ----- access -----

    pub(crate) fn index(&self, id: TensorId) -> Result<usize, TapeError> {
        let i = id.index as usize;
        let node = self.nodes.get(i).ok_or(TapeError::StaleId)?;
        if node.generation != id.generation {
            return Err(TapeError::StaleId);
        }
        Ok(i)
    }

    /// The node of `id` for reading its values: under a liveness plan, a
    /// tensor past its planned last reader is `Freed` (its span may hold
    /// another tensor by now).
    pub(crate) fn node(&self, id: TensorId) -> Result<&Node, TapeError> {
        let i = self.index(id)?;
        if let Some(p) = self.plan {
            if i >= self.params && !p.live_at(i - self.params, self.plan_clock()) {
                return Err(TapeError::Freed);
            }
        }
        self.nodes.get(i).ok_or(TapeError::UnknownId)
    }

    /// The plan time now: the node being recorded in the forward pass, the
    /// node whose backward runs in the reverse pass (`liveness::backward_time`).
    fn plan_clock(&self) -> usize {
        self.back_clock.unwrap_or(self.nodes.len() - self.params)
    }

    /// The node of `id` for its metadata (shape, flags), live or not.
    fn meta(&self, id: TensorId) -> Result<&Node, TapeError> {
        let i = self.index(id)?;
        self.nodes.get(i).ok_or(TapeError::UnknownId)
    }

    pub fn shape(&self, id: TensorId) -> Result<Shape, TapeError> {
        Ok(self.meta(id)?.shape)
    }

    pub fn requires_grad(&self, id: TensorId) -> Result<bool, TapeError> {
        Ok(self.meta(id)?.requires_grad)
    }

    /// The values of a tensor.
    pub fn value(&self, id: TensorId) -> Result<&[f32], TapeError> {
        let s = self.node(id)?.value;
        self.mem.get(s.off..s.end()).ok_or(TapeError::Internal)
    }

    /// Writable values of a leaf (a parameter or an input).
    pub fn value_mut(&mut self, id: TensorId) -> Result<&mut [f32], TapeError> {
        let node = self.node(id)?;
        if node.op != Op::Leaf {
            return Err(TapeError::NotALeaf);
        }
        let s = node.value;
        self.mem.get_mut(s.off..s.end()).ok_or(TapeError::Internal)
    }

    /// The gradient `backward` left for `id` (`NoGradient` if it has none).
    pub fn grad(&self, id: TensorId) -> Result<&[f32], TapeError> {
        // A gradient's liveness is the gradient plan's, not its value's.
        let node = self.meta(id)?;
        if !node.requires_grad {
            return Err(TapeError::NoGradient);
        }
        if self.grads_planned && node.role == Role::Activation {
            return Err(TapeError::Freed);
        }
        let s = node.grad.ok_or(TapeError::NoGradient)?;
        self.mem.get(s.off..s.end()).ok_or(TapeError::Internal)
    }

    /// Writable gradient of a parameter (to feed external gradients to an
    /// optimiser, or to clip them).
    pub fn param_grad_mut(&mut self, param: TensorId) -> Result<&mut [f32], TapeError> {
        let node = self.node(param)?;
        let s = match (node.role, node.grad) {
            (Role::Param { .. }, Some(s)) => s,
            _ => return Err(TapeError::NotALeaf),
        };
        self.mem.get_mut(s.off..s.end()).ok_or(TapeError::Internal)
    }

    /// Number of parameters (they are nodes `0..param_count()`).
    pub fn param_count(&self) -> usize {
        self.params
    }

    /// The id of the `k`-th parameter, in creation order.
    pub fn param_id(&self, k: usize) -> Option<TensorId> {
        if k < self.params {
            self.nodes.get(k).map(|n| TensorId { index: k as u32, generation: n.generation })
        } else {
            None
        }
    }

    /// Values (writable) and gradient of the `k`-th parameter, or `None`
    /// when it is frozen or does not exist.
    pub fn param_value_grad_mut(&mut self, k: usize) -> Option<(&mut [f32], &[f32])> {
        if k >= self.params {
            return None;
        }
        let node = self.nodes.get(k)?;
        if !matches!(node.role, Role::Param { trainable: true }) {
            return None;
        }
        let v = node.value;
        let g = node.grad?;
        // A parameter's gradient sits right after its value.
        let both = self.mem.get_mut(v.off..g.end())?;
        let (value, grad) = both.split_at_mut(v.len);
        Some((value, &*grad))
    }

    // ----- recording -----

    fn push_node(&mut self, node: Node) -> Result<TensorId, TapeError> {
        let index = self.nodes.len() as u32;
        let generation = node.generation;
        self.nodes.push(node).map_err(|_| TapeError::NodesFull)?;
        Ok(TensorId { index, generation })
    }

    fn report(&mut self, index: usize, phase: Phase, kind: &'static str, shape: Shape, span: Span) {
        if let Some(sink) = self.audit.as_deref_mut() {
            let values = self.mem.get(span.off..span.end()).unwrap_or(&[]);
            sink.record(&Record { step: self.step, index: index as u32, phase, kind, dims: shape.dims(), hash: hash_f32(values) });
        }
    }

    /// Whether an op over `inputs` records a gradient path.
    pub(crate) fn any_requires_grad(&self, inputs: &[TensorId]) -> Result<bool, TapeError> {
        let mut any = false;
        for &id in inputs {
            any |= self.node(id)?.requires_grad;
        }
        Ok(any && self.grad_enabled())
    }

    /// Records one op: allocates its output (plus `saved_len` kept for
    /// backward when it needs a gradient) and `work_len` of temporary
    /// workspace, runs `kernel(reader, out, saved, work)` where the reader
    /// sees every earlier tensor, and reports the output to the audit sink.
    /// Under no-grad the saved part is temporary too.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn push_op<F>(&mut self, op: Op, shape: Shape, requires_grad: bool, role: Role, saved_len: usize, work_len: usize, kernel: F) -> Result<TensorId, TapeError>
    where
        F: FnOnce(&Reader<'_>, &mut [f32], &mut [f32], &mut [f32]) -> Result<(), TapeError>,
    {
        if self.nodes.is_full() {
            return Err(TapeError::NodesFull);
        }
        if let Some(plan) = self.plan {
            return self.push_planned(plan, op, shape, requires_grad, role, saved_len, work_len, kernel);
        }
        let numel = shape.numel();
        let keep_saved = requires_grad;
        let keep = numel.checked_add(if keep_saved { saved_len } else { 0 }).ok_or(TapeError::ScratchFull)?;
        let temp = work_len.checked_add(if keep_saved { 0 } else { saved_len }).ok_or(TapeError::ScratchFull)?;
        let start = self.scratch_top;
        let end = start.checked_add(keep).and_then(|e| e.checked_add(temp)).ok_or(TapeError::ScratchFull)?;
        if end > self.mem.len() {
            return Err(TapeError::ScratchFull);
        }
        {
            let (before, rest) = self.mem.split_at_mut(start);
            let reader = prefix(before, start)?;
            let rest = rest.get_mut(..keep + temp).ok_or(TapeError::Internal)?;
            let (out_saved, tmp) = rest.split_at_mut(keep);
            let (out, kept) = out_saved.split_at_mut(numel);
            let (saved, work) = if keep_saved { (kept, tmp) } else { tmp.split_at_mut(saved_len) };
            kernel(&reader, out, saved, work)?;
        }
        self.high_water = self.high_water.max(end - self.persistent_len);
        self.scratch_top = start + keep;
        let value = Span { off: start, len: numel };
        let saved = if keep_saved { Span { off: start + numel, len: saved_len } } else { Span::EMPTY };
        let index = self.nodes.len();
        let id = self.push_node(Node { op, shape, role, value, saved, grad: None, requires_grad, generation: self.step })?;
        self.report(index, Phase::Forward, if op == Op::Leaf { "input" } else { op.name() }, shape, value);
        Ok(id)
    }

    /// `push_op` under a liveness plan: the output and the workspace at
    /// their planned offsets, after checking the node against the plan.
    /// Under an inference plan nothing has a gradient and the saved values
    /// are thrown away with the workspace; under a training plan
    /// ([`LivePlan::training`](liveness::LivePlan::training)) a node that
    /// requires a gradient keeps them after its output, as `push_op` does.
    #[allow(clippy::too_many_arguments)]
    fn push_planned<F>(&mut self, plan: Schedule<'a>, op: Op, shape: Shape, requires_grad: bool, role: Role, saved_len: usize, work_len: usize, kernel: F) -> Result<TensorId, TapeError>
    where
        F: FnOnce(&Reader<'_>, &mut [f32], &mut [f32], &mut [f32]) -> Result<(), TapeError>,
    {
        let index = self.nodes.len();
        let numel = shape.numel();
        let keep_saved = requires_grad && plan.is_training();
        let out_len = numel.checked_add(if keep_saved { saved_len } else { 0 }).ok_or(TapeError::ScratchFull)?;
        let temp = work_len.checked_add(if keep_saved { 0 } else { saved_len }).ok_or(TapeError::ScratchFull)?;
        let act = index.checked_sub(self.params).ok_or(TapeError::PlanMismatch)?;
        let (pout, pwork) = plan.node(act)?;
        if pout.len != out_len || pwork.len != temp || pout.first as usize != act {
            return Err(TapeError::PlanMismatch);
        }
        let base = self.persistent_len;
        let out = Span { off: base.checked_add(pout.off).ok_or(TapeError::ScratchFull)?, len: out_len };
        let work = Span { off: base.checked_add(pwork.off).ok_or(TapeError::ScratchFull)?, len: temp };
        let end = out.end().max(work.end());
        if end > self.mem.len() {
            return Err(TapeError::ScratchFull);
        }
        {
            let (reader, o, w) = carve2(self.mem, out, work)?;
            let (o, kept) = o.split_at_mut(numel);
            let (saved, w) = if keep_saved { (kept, w) } else { w.split_at_mut(saved_len) };
            kernel(&reader, o, saved, w)?;
        }
        self.high_water = self.high_water.max(end - base);
        self.scratch_top = self.scratch_top.max(end);
        let value = Span { off: out.off, len: numel };
        let saved = if keep_saved { Span { off: out.off + numel, len: saved_len } } else { Span::EMPTY };
        let id = self.push_node(Node { op, shape, role, value, saved, grad: None, requires_grad: keep_saved, generation: self.step })?;
        self.report(index, Phase::Forward, if op == Op::Leaf { "input" } else { op.name() }, shape, value);
        Ok(id)
    }

    /// Shorthand for an activation op.
    pub(crate) fn push_activation<F>(&mut self, op: Op, shape: Shape, inputs: &[TensorId], saved_len: usize, work_len: usize, kernel: F) -> Result<TensorId, TapeError>
    where
        F: FnOnce(&Reader<'_>, &mut [f32], &mut [f32], &mut [f32]) -> Result<(), TapeError>,
    {
        let rg = self.any_requires_grad(inputs)?;
        self.push_op(op, shape, rg, Role::Activation, saved_len, work_len, kernel)
    }

    /// Checks that `work_len` f32 of temporary workspace fit above
    /// everything else and counts them in the high-water mark; returns where
    /// they start.
    fn reserve_work(&mut self, work_len: usize) -> Result<usize, TapeError> {
        let start = self.scratch_top;
        let end = start.checked_add(work_len).ok_or(TapeError::ScratchFull)?;
        if end > self.mem.len() {
            return Err(TapeError::ScratchFull);
        }
        self.high_water = self.high_water.max(end - self.persistent_len);
        Ok(start)
    }

    /// Adds one gradient contribution to `target`'s gradient: runs
    /// `kernel(reader, grad_of_target, work)` with `work_len` of temporary
    /// workspace above everything else. Does nothing when `target` needs no
    /// gradient.
    pub(crate) fn accumulate<F>(&mut self, target: TensorId, work_len: usize, kernel: F) -> Result<(), TapeError>
    where
        F: FnOnce(&Reader<'_>, &mut [f32], &mut [f32]) -> Result<(), TapeError>,
    {
        // A gradient outlives its node's value under a training plan.
        let node = self.meta(target)?;
        if !node.requires_grad {
            return Ok(());
        }
        let g = node.grad.ok_or(TapeError::Internal)?;
        let start = self.reserve_work(work_len)?;
        let (lower, upper) = self.mem.split_at_mut(start);
        let work = upper.get_mut(..work_len).ok_or(TapeError::Internal)?;
        let (reader, gslice) = carve(lower, g)?;
        kernel(&reader, gslice, work)
    }

    /// [`Self::accumulate`] into two targets at once, for a backward that
    /// shares work between its two inputs' gradients (the correlation
    /// pyramid folds its levels once for both features): runs
    /// `kernel(reader, grads, work)` with the gradients of the targets that
    /// need one. Nothing runs when neither does.
    pub(crate) fn accumulate2<F>(&mut self, a: TensorId, b: TensorId, work_len: usize, kernel: F) -> Result<(), TapeError>
    where
        F: FnOnce(&Reader<'_>, TwoGrads<'_>, &mut [f32]) -> Result<(), TapeError>,
    {
        let grad_of = |t: &Self, id: TensorId| -> Result<Option<Span>, TapeError> {
            let node = t.meta(id)?;
            if node.requires_grad {
                Ok(Some(node.grad.ok_or(TapeError::Internal)?))
            } else {
                Ok(None)
            }
        };
        let (ga, gb) = (grad_of(self, a)?, grad_of(self, b)?);
        if ga.is_none() && gb.is_none() {
            return Ok(());
        }
        let same = self.index(a)? == self.index(b)?;
        let start = self.reserve_work(work_len)?;
        let (lower, upper) = self.mem.split_at_mut(start);
        let work = upper.get_mut(..work_len).ok_or(TapeError::Internal)?;
        if same {
            let (reader, g) = carve(lower, ga.ok_or(TapeError::Internal)?)?;
            return kernel(&reader, TwoGrads::Same(g), work);
        }
        let (reader, x, y) = carve2(lower, ga.unwrap_or(Span::EMPTY), gb.unwrap_or(Span::EMPTY))?;
        let (x, y) = (ga.map(|_| x), gb.map(|_| y));
        kernel(&reader, TwoGrads::Each(x, y), work)
    }

    /// Spans an op's backward reads: (value, gradient, saved) of a node.
    pub(crate) fn spans(&self, id: TensorId) -> Result<(Span, Span, Span), TapeError> {
        let n = self.node(id)?;
        Ok((n.value, n.grad.unwrap_or(Span::EMPTY), n.saved))
    }
}

/// The gradients [`Tape::accumulate2`] lends its kernel.
pub(crate) enum TwoGrads<'g> {
    /// Each target's own gradient, `None` for one that needs none.
    Each(Option<&'g mut [f32]>, Option<&'g mut [f32]>),
    /// Both targets are one tensor: one gradient takes both contributions.
    Same(&'g mut [f32]),
}

#[cfg(test)]
mod tests;
