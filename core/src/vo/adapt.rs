//! The network front end of the odometry and its online adaptation
//! (METHOD.md steps 1, 2 and 13): FlowNet and DepthNet, each on its own
//! tape, turn images into [`super::FrameInputs`], and after each tracked
//! frame both
//! networks take a few Adam steps on the online loss
//! `L = L_pho + L_d + L_flow` with the refined depth and the rigid flow of
//! the tracked pose as targets.
//!
//! # What runs per frame (in this order, each its own call so the caller can time it)
//!
//! 1. [`NetFrontEnd::flow`]: FlowNet (no gradients) gives F(k,t), warm
//!    started from the previous frame's 1/8-resolution F(k,t-1), and
//!    F(t,k) (cold, or with `warm_start_backward` from this F(k,t)), both
//!    interleaved `[u, v]` for the odometry, plus Gamma_t. Warm starts: the source image of
//!    F(k,t-1) and F(k,t) is the same keyframe, so F(k,t-1) is already
//!    defined on F(k,t)'s pixel grid and is used as RAFT's `flow_init` as
//!    it is (RAFT forward-splats only because its source frame moves on;
//!    here it does not). A new keyframe resets it, so F(k,k+1) starts cold.
//!    F(t,k) lives on frame t's grid: its optional start is F(k,t) at 1/8,
//!    negated and splatted to where it lands (`kernels::splat`;
//!    `warm_start_backward`, off by default: it lets wrong flows pass the
//!    forward-backward check).
//! 2. [`NetFrontEnd::set_keyframe`] (a frame that became a keyframe, and
//!    the first frame): DepthNet (no gradients) gives D0_k and Sigma_k,
//!    sanitised so the depth filter accepts them (non-finite values are
//!    replaced and counted in [`KeyframeDepth::replaced`]).
//! 3. [`NetFrontEnd::set_targets`] (the "refinement" the loss uses): the
//!    keyframe's refined inverse depth `1 / D'_k` is the depth filter's MAP
//!    estimate after this frame's triangulations (the Gauss-Newton layer is
//!    not run here: see below), the pose is the tracked `T_t_k`; the flow
//!    target `F'` is their rigid flow (`learn::losses::rigid_flow`).
//! 4. [`NetFrontEnd::adapt`]: `steps` times: forward both networks with
//!    gradients (F(k,t) with the same warm start, DepthNet on I_k), the
//!    online loss, backward, one Adam step over every parameter of both
//!    networks. L_pho is the Gamma-weighted Laplacian NLL of I_t warped
//!    into the keyframe by FlowNet's own F(k,t), so it trains FlowNet and
//!    Gamma; L_d = depth NLL of DepthNet's inverse depth and Sigma against
//!    `1 / D'_k` + smoothness of the normalised inverse depth; L_flow = L1
//!    to `F'` + flow smoothness (weights: `learn::losses::OnlineWeights`).
//!    The paper's L_pho is the residual of the Gauss-Newton layer, warped
//!    by the optimised depth and pose; without that layer, warping with the
//!    rigid flow of DepthNet's depth was tried first and fails on untrained
//!    networks (a depth of 0.2 m sends every pixel out of the image, so the
//!    loss has no valid pixel), while FlowNet's flow keeps it defined.
//!
//! Ablations: `refined_depth_supervision = false` (w/o RDS) drops the depth
//! NLL (DepthNet then only sees its smoothness term) and builds `F'` from
//! the network's own depth instead of the refined one; `photometric_uncertainty = false` (w/o PU) fixes Gamma to 1 in
//! L_pho (it becomes a plain L1).
//!
//! The Gauss-Newton layer (`refine::gauss_newton`) is optional
//! (`gn_iterations`, default 0): when on, it runs without gradients over
//! the current frame only (F = 1, not all <= 4 frames since the keyframe),
//! on grey images with Gamma_t and an inverse-depth prior `1 / Sigma_k^2`,
//! from the filter's depth and the solver's pose, and its result becomes
//! the targets (rejected, keeping the inputs, if not finite). It is not
//! differentiated through, so L_pho does not reach Gamma through the layer
//! as in the paper. Off by default because, measured on the indoor
//! fixture at 64x96 with untrained networks (frames 0 and 4, ground-truth
//! depth, translation started 20% long), 3 iterations moved the
//! translation error from 0.0054 to 0.0069 m (|t| = 0.027 m): with an
//! untrained Gamma and Sigma it does not refine yet.
//!
//! # Never a NaN pose, never poisoned weights
//!
//! Network outputs go to the odometry as they are: a NaN flow pixel is
//! never selected, and NaN flow everywhere gives the odometry's flagged
//! fallback pose. An adaptation step whose loss is not finite, or whose
//! gradients are not all finite, is skipped before Adam touches anything
//! ([`Skip`]); the frame's [`AdaptReport`] says so.
//!
//! # Two tapes, one step
//!
//! The online loss splits cleanly: FlowNet's half (its forward pass, L_pho
//! and L_flow) and DepthNet's (its forward pass, L_d) share no parameter
//! and no loss term. So each network has a tape of its own, with its Adam
//! and its loss workspace, and `adapt` runs the two halves side by side
//! ([`crate::exec::Executor::beside`]): DepthNet's on a worker with its
//! kernels sequential, FlowNet's on the calling thread with its kernels
//! split over the other workers (and over DepthNet's worker once it is
//! done). Whole halves are coarser tasks than any kernel's, and splitting
//! every kernel of a step cost 1.48x the CPU time of the same work
//! (docs/bench.md). The bits are those of one tape holding both
//! networks: a sum passes its gradient to each term unchanged, so each
//! half's backward sees the gradients it saw on the one tape; the reported
//! total adds the weighted terms in the loss's own order
//! (`tests/tests/adapt_threads.rs` checks both against a run blessed
//! before the split). A step is taken or skipped for both networks
//! together, as before.
//!
//! The two flows of a frame are independent too, but they need the same
//! weights: with [`AdaptConfig::parallel_flows`] an inference-only copy of
//! FlowNet (its own tape: the weights, copied after every change, and one
//! cold inference peak) computes F(t,k) beside F(k,t).
//!
//! # Memory
//!
//! One caller slice ([`NetFrontEnd::memory_len`]): the two tapes (each
//! network's parameters and gradients, and a scratch region sized by the
//! planner for its half of one adaptation step), Adam's moments, the
//! losses' workspaces and the frame buffers. Each half is written once,
//! against [`Graph`] (`record_flow_half`, `record_depth_half`), and the
//! [`Planner`] follows that very function before anything runs, so each
//! scratch plan is its half's memory, not a bound: the tapes' high-water
//! marks equal them (`adapt_no_alloc.rs`, `ovo bench memory`). The halves'
//! forward values and gradients are placed by liveness
//! (`Planner::training_live`; FlowNet's half has two value plans, warm
//! started and cold, since the two record different graphs): a value lives
//! until its last reader in the forward or the reverse pass, a gradient
//! from its last consumer's backward to its own. `new` still rehearses one
//! adaptation step (forward, loss, backward, no update, and the
//! Gauss-Newton refinement on FlowNet's tape, which runs without gradients
//! and is not planned: it needs far less than the step) on constant inputs
//! and fails if anything does not fit, so the per-frame path cannot run out
//! of memory: shapes, not values, decide what it uses. Since the halves may
//! run at the same time, their peaks add: at 128x416 (FlowNet-S 8
//! iterations, DepthNet-0.5) the scratch is 201.8 MB planned and used,
//! against 190.6 MB for one tape whose planner could overlap the two
//! (`ovo bench memory`; docs/bench.md).
//! FlowNet and DepthNet inference (`flow`, `set_keyframe`) run under
//! liveness plans kept in a second caller slice ([`NetFrontEnd::plan_len`]
//! `PlanBuf`s, with the gradient plans); with `steps = 0` each tape holds
//! its network's weights without gradients and its inference's liveness
//! peak, and there is no Adam or loss memory (`ovo bench memory`, whose
//! high-water mark equals that plan).

// `!(x > 0.0)` is deliberate: it also rejects NaN.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use crate::exec::{SidePlace, SEQUENTIAL};
use crate::learn::adam::{Adam, AdamConfig, AdamError};
use crate::learn::losses::{rigid_flow, LossConfig, LossError, Losses, OnlineWeights};
use crate::nn::depthnet::{self, DepthNet, DepthNetConfig};
use crate::nn::flownet::{self, FlowNet, FlowNetConfig};
use crate::nn::graph::{Graph, Planner};
use crate::nn::registry::Registry;
use crate::nn::NnError;
use crate::refine::gauss_newton::{GaussNewton, GaussNewtonConfig, GaussNewtonError, GaussNewtonInputs};
use crate::refine::photometric::{Camera, Pose};
use crate::tape::liveness::{GradPlan, LivePlan, PlanBuf, Schedule};
use crate::tape::{Shape, Tape, TapeConfig, TapeError, TensorId};

/// Most adaptation steps per frame.
pub const MAX_STEPS: usize = 8;

/// Range DepthNet's Sigma is clamped to before it seeds the depth filter
/// (whose seeds need a finite, normal `sigma^2`).
pub const SIGMA_MIN: f32 = 1e-6;
pub const SIGMA_MAX: f32 = 1e6;

/// What the front end and its adaptation are.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AdaptConfig {
    /// FlowNet at the network size (`height`, `width` multiples of 8).
    pub flow: FlowNetConfig,
    /// DepthNet at the same size (multiples of 32) and its depth range.
    pub depth: DepthNetConfig,
    /// Intrinsics at the network size.
    pub camera: Camera,
    /// Adam steps per frame (0 = no adaptation; at most [`MAX_STEPS`]).
    pub steps: usize,
    pub lr: f32,
    pub beta1: f32,
    pub beta2: f32,
    pub eps: f32,
    pub weights: OnlineWeights,
    /// `false` = the w/o RDS ablation (module docs).
    pub refined_depth_supervision: bool,
    /// `false` = the w/o PU ablation (Gamma fixed to 1 in L_pho).
    pub photometric_uncertainty: bool,
    /// RAFT warm start of F(k,t) from F(k,t-1).
    pub warm_start: bool,
    /// Warm start of F(t,k) from this frame's F(k,t), negated and splatted
    /// to frame t (`kernels::splat`). Off by default: a backward flow
    /// started from the forward one agrees with it whether or not either is
    /// right, which defeats the forward-backward check (measured in
    /// docs/pretrain.md: ATE 0.66 -> 3.86 m on the bundled held-out street
    /// sequence with the shipped FlowNet).
    pub warm_start_backward: bool,
    /// Gauss-Newton iterations that refine the filter's depth and the
    /// tracked pose before they become targets (0 = the filter's depth and
    /// the solver's pose as they are; module docs).
    pub gn_iterations: usize,
    /// F(t,k) on a second, inference-only copy of FlowNet, beside F(k,t)
    /// when the executor has a free worker (the copy's weights follow
    /// FlowNet's after every change; the bits are the same either way).
    /// Costs FlowNet's weights and one cold inference peak of memory (about
    /// 17 MB at 128x416) for the use of a second core; `ovo run` turns it
    /// on with `--threads` above 1. No effect with `warm_start_backward`,
    /// whose F(t,k) starts from F(k,t).
    pub parallel_flows: bool,
}

impl AdaptConfig {
    /// The paper's adaptation: 2 Adam steps, lr 1e-4, betas (0.9, 0.99).
    pub fn new(flow: FlowNetConfig, depth: DepthNetConfig, camera: Camera) -> AdaptConfig {
        AdaptConfig {
            flow,
            depth,
            camera,
            steps: 2,
            lr: 1e-4,
            beta1: 0.9,
            beta2: 0.99,
            eps: 1e-8,
            weights: OnlineWeights::default(),
            refined_depth_supervision: true,
            photometric_uncertainty: true,
            warm_start: true,
            warm_start_backward: false,
            gn_iterations: 0,
            parallel_flows: false,
        }
    }

    fn check(&self) -> Result<(), AdaptError> {
        if self.steps == 0 && self.gn_iterations > 0 {
            return Err(AdaptError::BadConfig("the Gauss-Newton refinement feeds adaptation: with steps = 0 set gn_iterations = 0"));
        }
        if self.flow.height != self.depth.height || self.flow.width != self.depth.width {
            return Err(AdaptError::BadConfig("FlowNet and DepthNet must have the same size"));
        }
        if self.gn_iterations > crate::refine::gauss_newton::MAX_ITERATIONS {
            return Err(AdaptError::BadConfig("at most 8 Gauss-Newton iterations"));
        }
        if self.steps > MAX_STEPS {
            return Err(AdaptError::BadConfig("at most 8 adaptation steps per frame"));
        }
        let ok = |v: f32| v.is_finite() && v > 0.0;
        if !(ok(self.lr) && ok(self.eps) && self.beta1 >= 0.0 && self.beta1 < 1.0 && self.beta2 >= 0.0 && self.beta2 < 1.0) {
            return Err(AdaptError::BadConfig("Adam needs lr, eps > 0 and betas in [0, 1)"));
        }
        let c = &self.camera;
        if !(ok(c.fx) && ok(c.fy) && c.cx.is_finite() && c.cy.is_finite()) {
            return Err(AdaptError::BadConfig("intrinsics must be finite with positive focal lengths"));
        }
        Ok(())
    }

    fn pixels(&self) -> usize {
        self.flow.height * self.flow.width
    }

    fn has_mirror(&self) -> bool {
        self.parallel_flows && !self.warm_start_backward
    }
}

/// Why the front end refused.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum AdaptError {
    BadConfig(&'static str),
    /// The caller's slice is shorter than `memory_len`.
    MemoryTooSmall { needed: usize, got: usize },
    /// The tape's `MAX_NODES` is below what one adaptation step records.
    TooFewNodes { needed: usize, max: usize },
    /// An image or target slice has the wrong length.
    LengthMismatch { expected: usize, got: usize },
    /// The caller's liveness-plan slice is shorter than `plan_len`.
    PlanTooSmall { needed: usize, got: usize },
    /// `adapt` or `loss` on a front end made with `steps = 0` (it has no
    /// training memory).
    AdaptationOff,
    /// `flow` or `adapt` before `set_keyframe`, or `adapt` before `set_targets`.
    NotReady,
    Nn(NnError),
    Tape(TapeError),
    Loss(LossError),
    Adam(AdamError),
    GaussNewton(GaussNewtonError),
}

impl From<NnError> for AdaptError {
    fn from(e: NnError) -> Self {
        AdaptError::Nn(e)
    }
}
impl From<TapeError> for AdaptError {
    fn from(e: TapeError) -> Self {
        AdaptError::Tape(e)
    }
}
impl From<LossError> for AdaptError {
    fn from(e: LossError) -> Self {
        AdaptError::Loss(e)
    }
}
impl From<GaussNewtonError> for AdaptError {
    fn from(e: GaussNewtonError) -> Self {
        AdaptError::GaussNewton(e)
    }
}
impl From<AdamError> for AdaptError {
    fn from(e: AdamError) -> Self {
        AdaptError::Adam(e)
    }
}

impl core::fmt::Display for AdaptError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            AdaptError::BadConfig(s) => write!(f, "network front end: {s}"),
            AdaptError::MemoryTooSmall { needed, got } => write!(f, "network front end memory too small: needs {needed} f32, got {got}"),
            AdaptError::TooFewNodes { needed, max } => write!(f, "tape MAX_NODES {max} below the {needed} nodes of one adaptation step"),
            AdaptError::LengthMismatch { expected, got } => write!(f, "input has {got} values, expected {expected}"),
            AdaptError::PlanTooSmall { needed, got } => write!(f, "liveness plan slice too small: needs {needed} entries, got {got}"),
            AdaptError::AdaptationOff => f.write_str("adaptation is off (steps = 0): the front end has no training memory"),
            AdaptError::NotReady => f.write_str("network front end used out of order (keyframe or targets missing)"),
            AdaptError::Nn(e) => write!(f, "network: {e:?}"),
            AdaptError::Tape(e) => write!(f, "tape: {e:?}"),
            AdaptError::Loss(e) => write!(f, "online loss: {e:?}"),
            AdaptError::Adam(e) => write!(f, "Adam: {e:?}"),
            AdaptError::GaussNewton(e) => write!(f, "Gauss-Newton layer: {e:?}"),
        }
    }
}

/// Why an adaptation step was skipped (nothing was updated).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Skip {
    /// The loss came out NaN or infinite.
    NonFiniteLoss,
    /// Some parameter gradient came out NaN or infinite.
    NonFiniteGradient,
    /// The loss had no valid pixel (e.g. every warped pixel left the image).
    NoValidPixels,
}

/// What [`NetFrontEnd::adapt`] did on one frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AdaptReport {
    /// Adam steps taken.
    pub steps: usize,
    /// The total loss before each step (`loss[i]` for `i < attempted`).
    pub loss: [f32; MAX_STEPS],
    /// Steps attempted (taken or skipped at the loss / gradient check).
    pub attempted: usize,
    /// The first reason a step was skipped; adaptation stops there.
    pub skipped: Option<Skip>,
}

/// The terms of the online loss, evaluated (see [`NetFrontEnd::loss`]).
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct LossValues {
    pub total: f32,
    pub photometric: f32,
    /// 0 without refined depth supervision.
    pub depth_nll: f32,
    pub depth_smoothness: f32,
    pub flow_l1: f32,
    pub flow_smoothness: f32,
}

/// DepthNet's keyframe output, ready for `vo::DepthPrior`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct KeyframeDepth {
    /// Pixels whose depth or sigma was not finite and positive and was
    /// replaced (depth by `max_depth`, sigma by `1 / min_depth`); other
    /// depths are clamped to the range, sigmas to [`SIGMA_MIN`, `SIGMA_MAX`].
    pub replaced: usize,
}

/// What [`NetFrontEnd::set_targets`] did.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct TargetReport {
    /// Pixels where the rigid-flow target is defined.
    pub flow_valid: usize,
    /// The Gauss-Newton layer ran and its result became the targets.
    pub gauss_newton: bool,
    /// The layer ran but gave a non-finite pose or depth (or a singular
    /// system): the filter's depth and the solver's pose were kept.
    pub gauss_newton_rejected: bool,
}

/// What [`NetFrontEnd::flow`] produced.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FlowReport {
    /// F(k,t) was warm started from F(k,t-1).
    pub warm_started: bool,
    /// Flow values (both directions) that are not finite.
    pub non_finite: usize,
}

/// One network's share of the front end (FlowNet's or DepthNet's): its
/// tape, which holds its weights, their gradients and the scratch of its
/// half of an adaptation step, its optimiser and its loss workspace. Each
/// network has its own so that the two halves of a step can run at the same
/// time ([`crate::exec::Executor::beside`]): they share no parameter, and
/// every term of the online loss reads one network's outputs only.
struct Learner<'m, const N: usize> {
    tape: Tape<'m, N>,
    /// `None` with `steps = 0` (inference only).
    adam: Option<Adam<'m>>,
    losses: Option<Losses<'m>>,
    /// The scratch high-water mark of the rehearsal in `new`.
    rehearsed: usize,
}

impl<const N: usize> Learner<'_, N> {
    fn high_water(&self) -> usize {
        self.tape.scratch_high_water().max(self.rehearsed)
    }

    /// Backward from `total`; `true` if every parameter gradient is finite.
    fn backward(&mut self, total: TensorId) -> Result<bool, AdaptError> {
        self.tape.backward(total)?;
        let mut finite = true;
        for k in 0..self.tape.param_count() {
            if let Some((_, g)) = self.tape.param_value_grad_mut(k) {
                finite &= g.iter().all(|v| v.is_finite());
            }
        }
        Ok(finite)
    }

    fn adam_step(&mut self) -> Result<(), AdaptError> {
        let exec = self.tape.executor();
        self.adam.as_mut().ok_or(AdaptError::AdaptationOff)?.step_on(exec, &mut self.tape)?;
        Ok(())
    }

    /// Drops the recorded step and its plan.
    fn end(&mut self) -> Result<(), AdaptError> {
        self.tape.reset();
        self.tape.set_plan(None)?;
        Ok(())
    }

    fn scalar(&self, id: TensorId) -> Result<f32, AdaptError> {
        Ok(self.tape.value(id)?.first().copied().unwrap_or(f32::NAN))
    }
}

/// The inference-only copy of FlowNet that computes F(t,k) beside F(k,t)
/// ([`AdaptConfig::parallel_flows`]).
struct Mirror<'m, const N: usize> {
    tape: Tape<'m, N>,
    net: FlowNet<TensorId>,
    /// FlowNet's weights changed since they were last copied here.
    stale: bool,
    rehearsed: usize,
}

/// FlowNet and DepthNet, each on its tape with its optimiser and loss
/// workspace, and the frame buffers (module docs). `N` is each tape's
/// `MAX_NODES`.
pub struct NetFrontEnd<'m, const N: usize> {
    cfg: AdaptConfig,
    /// FlowNet's tape also runs the Gauss-Newton refinement.
    flow_learner: Learner<'m, N>,
    depth_learner: Learner<'m, N>,
    flownet: FlowNet<TensorId>,
    depthnet: DepthNet<TensorId>,
    mirror: Option<Mirror<'m, N>>,
    gn: Option<GaussNewton<'m>>,
    /// Liveness plans of the three inference steps (F(k,t) warm started,
    /// a cold FlowNet, DepthNet).
    plan_flow_warm: Schedule<'m>,
    plan_flow_cold: Schedule<'m>,
    plan_depth: Schedule<'m>,
    /// FlowNet's half of the adaptation step, its values placed by
    /// liveness, warm started (with `warm_start`) and cold, and DepthNet's
    /// half (`None` without adaptation).
    plan_step_warm: Option<Schedule<'m>>,
    plan_step_cold: Option<Schedule<'m>>,
    plan_step_depth: Option<Schedule<'m>>,
    /// Planar `[3, H, W]` in [0, 1].
    image_k: &'m mut [f32],
    image_t: &'m mut [f32],
    /// Interleaved `[u, v]` for the odometry.
    flow_fwd: &'m mut [f32],
    flow_bwd: &'m mut [f32],
    gamma: &'m mut [f32],
    depth: &'m mut [f32],
    sigma: &'m mut [f32],
    /// `[2, H/8, W/8]`: the warm start of this frame and the one produced.
    warm: &'m mut [f32],
    warm_next: &'m mut [f32],
    /// `[2, H/8, W/8]`: F(t,k)'s warm start; `[H/8, W/8]` its splat weights.
    warm_bwd: &'m mut [f32],
    splat_weight: &'m mut [f32],
    target_inv: &'m mut [f32],
    target_mask: &'m mut [f32],
    target_flow: &'m mut [f32],
    target_flow_mask: &'m mut [f32],
    pose: Pose,
    have_keyframe: bool,
    have_frame: bool,
    have_targets: bool,
    warm_valid: bool,
    warm_pending: bool,
    scratch_budget: usize,
    nodes_needed: usize,
}

/// The sizes of everything `new` carves.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct MemoryPlan {
    /// FlowNet's tape and DepthNet's. Persistent: the network's weights and
    /// gradients (weights only with `steps = 0`); scratch: its half of one
    /// adaptation step, or with `steps = 0` the liveness peak of its
    /// inference steps.
    pub flow_tape: TapeConfig,
    pub depth_tape: TapeConfig,
    /// FlowNet's inference-only copy ([`AdaptConfig::parallel_flows`]):
    /// its weights and F(t,k)'s cold liveness peak; zero without it.
    pub mirror_tape: TapeConfig,
    /// Liveness-plan entries (`PlanBuf`, not f32): the three inference
    /// steps', then (when adapting) each tape's gradient plan (one per node
    /// of its half of the step, `Tape::set_grad_plan`) and two per node for
    /// each value plan (FlowNet's half warm started and cold, DepthNet's).
    pub plan_bufs: usize,
    /// The networks' training step as planned: gradient f32 live at once
    /// under both tapes' gradient plans (the halves may run at the same
    /// time, so their peaks add), and what one buffer per node would take.
    pub grad_peak: usize,
    pub grad_sum: usize,
    /// Liveness peaks (f32) of FlowNet warm started, cold, and DepthNet.
    pub flow_warm_peak: usize,
    pub flow_cold_peak: usize,
    pub depth_peak: usize,
    /// Nodes the fuller tape records in one step (`MAX_NODES` must be at
    /// least this).
    pub nodes: usize,
    /// Parameter elements of both networks (Adam covers twice that).
    pub param_len: usize,
    /// `steps = 0`: no gradients, Adam or loss memory.
    pub adam: usize,
    /// Both loss workspaces.
    pub losses: usize,
    /// The Gauss-Newton layer's workspace (0 without it).
    pub gauss_newton: usize,
    pub buffers: usize,
    pub inference_only: bool,
}

impl MemoryPlan {
    /// Every f32 of the one setup allocation.
    pub fn total(&self) -> usize {
        let mirror = if self.mirror_tape == NO_TAPE { 0 } else { Tape::<1>::memory_len(&self.mirror_tape) };
        Tape::<1>::memory_len(&self.flow_tape)
            .saturating_add(Tape::<1>::memory_len(&self.depth_tape))
            .saturating_add(mirror)
            .saturating_add(self.adam)
            .saturating_add(self.losses)
            .saturating_add(self.gauss_newton)
            .saturating_add(self.buffers)
    }

    /// All tapes together (persistent, scratch).
    pub fn tapes(&self) -> TapeConfig {
        let all = [self.flow_tape, self.depth_tape, self.mirror_tape];
        TapeConfig {
            persistent_len: all.iter().fold(0usize, |a, t| a.saturating_add(t.persistent_len)),
            scratch_len: all.iter().fold(0usize, |a, t| a.saturating_add(t.scratch_len)),
        }
    }
}

/// A tape that is not there (FlowNet's copy without `parallel_flows`).
const NO_TAPE: TapeConfig = TapeConfig { persistent_len: 0, scratch_len: 0 };

fn carve<'m>(rest: &mut &'m mut [f32], n: usize) -> Result<&'m mut [f32], AdaptError> {
    let all = core::mem::take(rest);
    if all.len() < n {
        return Err(AdaptError::BadConfig("memory plan inconsistent"));
    }
    let (a, b) = all.split_at_mut(n);
    *rest = b;
    Ok(a)
}

/// FlowNet's half of one adaptation step planned: the network built, its
/// forward pass and loss terms recorded (warm started or cold) and the
/// backward, by the very function a frame runs ([`record_flow_half`]), so
/// the plan is that half's memory.
fn plan_flow_half(p: &mut Planner<'_>, cfg: &AdaptConfig, warm: bool) -> Result<(), AdaptError> {
    let f = FlowNet::build(p, &cfg.flow)?;
    let mut losses = Losses::planning(&loss_config(cfg))?;
    let terms = record_flow_half(p, cfg, &f, &mut losses, Step::Plan { warm })?;
    p.backward(terms.total)?;
    Ok(())
}

/// DepthNet's half, planned as [`plan_flow_half`] plans FlowNet's.
fn plan_depth_half(p: &mut Planner<'_>, cfg: &AdaptConfig) -> Result<(), AdaptError> {
    let d = DepthNet::build(p, &cfg.depth)?;
    let mut losses = Losses::planning(&loss_config(cfg))?;
    let terms = record_depth_half(p, cfg, &d, &mut losses, Step::Plan { warm: false })?;
    p.backward(terms.total)?;
    Ok(())
}

/// The buffers one recorded adaptation step reads.
struct StepData<'b> {
    image_k: &'b [f32],
    image_t: &'b [f32],
    /// F(k,t-1) at 1/8 resolution, when the step is warm started.
    warm: Option<&'b [f32]>,
    target_inv: &'b [f32],
    target_mask: &'b [f32],
    target_flow: &'b [f32],
    target_flow_mask: &'b [f32],
}

/// What a half of the step records: a frame's from its buffers, or the
/// shapes of one for a planner.
enum Step<'s, 'b> {
    Run(&'s StepData<'b>),
    Plan { warm: bool },
}

impl<'b> Step<'_, 'b> {
    /// An input of `shape` from `pick`'s buffer (a planner records the shape).
    fn input<G: Graph>(&self, g: &mut G, shape: Shape, pick: impl FnOnce(&StepData<'b>) -> &'b [f32]) -> Result<G::Id, TapeError> {
        match self {
            Step::Run(d) => g.input(shape, pick(d)),
            Step::Plan { .. } => g.input_with(shape, |_| {}),
        }
    }
    fn warm(&self) -> bool {
        match self {
            Step::Run(d) => d.warm.is_some(),
            Step::Plan { warm } => *warm,
        }
    }
}

/// A loss term as recorded (`raw`) and times its weight (`weighted`, what
/// the total adds).
#[derive(Clone, Copy, Debug)]
struct Term<Id> {
    raw: Id,
    weighted: Id,
}

fn term<G: Graph>(g: &mut G, raw: G::Id, weight: f32) -> Result<Term<G::Id>, AdaptError> {
    let weighted = g.mul_scalar(raw, weight)?;
    g.output(raw)?;
    g.output(weighted)?;
    Ok(Term { raw, weighted })
}

/// FlowNet's terms of one recorded step; backward starts at `total`.
#[derive(Clone, Copy, Debug)]
struct FlowTerms<Id> {
    total: Id,
    photometric: Term<Id>,
    flow_l1: Term<Id>,
    flow_smoothness: Term<Id>,
}

/// DepthNet's terms of one recorded step; backward starts at `total`.
#[derive(Clone, Copy, Debug)]
struct DepthTerms<Id> {
    total: Id,
    depth_nll: Option<Term<Id>>,
    depth_smoothness: Term<Id>,
}

/// FlowNet's forward pass with gradients and its terms of the online loss
/// (L_pho, L_flow: module docs), on its tape for a frame or on a planner.
fn record_flow_half<G: Graph>(g: &mut G, c: &AdaptConfig, flownet: &FlowNet<G::Id>, losses: &mut Losses<'_>, step: Step<'_, '_>) -> Result<FlowTerms<G::Id>, AdaptError> {
    let (h, w) = (c.flow.height, c.flow.width);
    let img = Shape::nchw(1, 3, h, w);
    let map = Shape::nchw(1, 1, h, w);
    let ik = step.input(g, img, |d| d.image_k)?;
    let it = step.input(g, img, |d| d.image_t)?;
    let ik255 = g.mul_scalar(ik, 255.0)?;
    let it255 = g.mul_scalar(it, 255.0)?;
    let init = if step.warm() { Some(step.input(g, Shape::nchw(1, 2, h / 8, w / 8), |d| d.warm.unwrap_or(&[]))?) } else { None };
    let fo = flownet.forward(g, ik255, it255, init)?;
    let flow = fo.flows.last().copied().ok_or(AdaptError::Nn(NnError::InputShape))?;
    let gamma = if c.photometric_uncertainty { fo.gamma } else { g.input_with(map, |v| v.fill(1.0))? };
    let wts = c.weights;
    let photometric = losses.photometric_nll(g, ik, it, flow, gamma, None)?;
    let photometric = term(g, photometric, wts.photometric)?;
    let target_flow = step.input(g, Shape::nchw(1, 2, h, w), |d| d.target_flow)?;
    let flow_mask = step.input(g, map, |d| d.target_flow_mask)?;
    let flow_l1 = losses.flow_l1(g, flow, target_flow, flow_mask)?;
    let flow_l1 = term(g, flow_l1, wts.flow)?;
    let flow_smoothness = losses.smoothness(g, flow, ik, false)?;
    let flow_smoothness = term(g, flow_smoothness, wts.flow * wts.flow_smoothness)?;
    let total = g.add(photometric.weighted, flow_l1.weighted)?;
    let total = g.add(total, flow_smoothness.weighted)?;
    g.output(total)?;
    Ok(FlowTerms { total, photometric, flow_l1, flow_smoothness })
}

/// DepthNet's forward pass with gradients and its terms of the online loss
/// (L_d: the depth NLL against the refined depth, without RDS left out,
/// and the smoothness of the normalised inverse depth).
fn record_depth_half<G: Graph>(g: &mut G, c: &AdaptConfig, depthnet: &DepthNet<G::Id>, losses: &mut Losses<'_>, step: Step<'_, '_>) -> Result<DepthTerms<G::Id>, AdaptError> {
    let (h, w) = (c.depth.height, c.depth.width);
    let map = Shape::nchw(1, 1, h, w);
    let ik = step.input(g, Shape::nchw(1, 3, h, w), |d| d.image_k)?;
    let dout = depthnet.forward(g, ik)?;
    let (min_disp, max_disp) = (1.0 / c.depth.max_depth, 1.0 / c.depth.min_depth);
    let rho = g.mul_scalar(dout.disp[0], max_disp - min_disp)?;
    let rho = g.add_scalar(rho, min_disp)?;
    let wts = c.weights;
    let depth_nll = if c.refined_depth_supervision {
        let target = step.input(g, map, |d| d.target_inv)?;
        let mask = step.input(g, map, |d| d.target_mask)?;
        let nll = losses.depth_nll(g, rho, dout.sigma, target, mask)?;
        Some(term(g, nll, wts.depth)?)
    } else {
        None
    };
    let depth_smoothness = losses.smoothness(g, rho, ik, true)?;
    let depth_smoothness = term(g, depth_smoothness, wts.depth * wts.depth_smoothness)?;
    let total = match depth_nll {
        Some(n) => g.add(n.weighted, depth_smoothness.weighted)?,
        None => depth_smoothness.weighted,
    };
    g.output(total)?;
    Ok(DepthTerms { total, depth_nll, depth_smoothness })
}

/// The online loss's total from both halves' weighted terms, added in the
/// order the loss is written in (L_pho, L_d's NLL and smoothness, L_flow's
/// L1 and smoothness) so that it does not depend on how the two tapes
/// split the terms. Backward does not read it: each half starts from its
/// own sum, and a sum passes its gradient to every term unchanged.
fn online_total(photometric: f32, depth_nll: Option<f32>, depth_smoothness: f32, flow_l1: f32, flow_smoothness: f32) -> f32 {
    let mut total = photometric;
    if let Some(n) = depth_nll {
        total += n;
    }
    total += depth_smoothness;
    total += flow_l1;
    total + flow_smoothness
}

/// How the caller's `PlanBuf` slice is cut: the inference plans (FlowNet's
/// two, DepthNet's), each tape's gradient plan, and the value plans of the
/// adaptation step's halves (FlowNet's warm started and cold, DepthNet's).
struct PlanSplit {
    flow_inference: usize,
    depth_inference: usize,
    flow_grads: usize,
    depth_grads: usize,
    flow_warm: usize,
    flow_cold: usize,
    depth_values: usize,
}

/// The parts of a `PlanBuf` slice cut by a [`PlanSplit`].
struct PlanParts<'p> {
    flow_inference: &'p mut [PlanBuf],
    depth_inference: &'p mut [PlanBuf],
    flow_grads: &'p mut [PlanBuf],
    depth_grads: &'p mut [PlanBuf],
    flow_warm: &'p mut [PlanBuf],
    flow_cold: &'p mut [PlanBuf],
    depth_values: &'p mut [PlanBuf],
}

impl PlanSplit {
    fn lens(&self) -> [usize; 7] {
        [self.flow_inference, self.depth_inference, self.flow_grads, self.depth_grads, self.flow_warm, self.flow_cold, self.depth_values]
    }

    fn total(&self) -> usize {
        self.lens().iter().fold(0usize, |a, &b| a.saturating_add(b))
    }

    fn carve<'p>(&self, plans: &'p mut [PlanBuf]) -> Result<PlanParts<'p>, AdaptError> {
        let needed = self.total();
        if plans.len() < needed {
            return Err(AdaptError::PlanTooSmall { needed, got: plans.len() });
        }
        let (flow_inference, rest) = plans.split_at_mut(self.flow_inference);
        let (depth_inference, rest) = rest.split_at_mut(self.depth_inference);
        let (flow_grads, rest) = rest.split_at_mut(self.flow_grads);
        let (depth_grads, rest) = rest.split_at_mut(self.depth_grads);
        let (flow_warm, rest) = rest.split_at_mut(self.flow_warm);
        let (flow_cold, rest) = rest.split_at_mut(self.flow_cold);
        let (depth_values, _) = rest.split_at_mut(self.depth_values);
        Ok(PlanParts { flow_inference, depth_inference, flow_grads, depth_grads, flow_warm, flow_cold, depth_values })
    }
}

/// The three liveness plans carved from the caller's slices, placed.
struct InferencePlans<'p> {
    flow_warm: crate::nn::InferencePlan<'p>,
    flow_cold: crate::nn::InferencePlan<'p>,
    depth: crate::nn::InferencePlan<'p>,
}

fn plan_lens(cfg: &AdaptConfig) -> Result<(usize, usize), AdaptError> {
    Ok((flownet::inference_plan_len(&cfg.flow)?, depthnet::inference_plan_len(&cfg.depth)?))
}

fn inference_plans<'p>(cfg: &AdaptConfig, flow: &'p mut [PlanBuf], depth: &'p mut [PlanBuf]) -> Result<InferencePlans<'p>, AdaptError> {
    let (lf, ld) = plan_lens(cfg)?;
    if flow.len() < 2 * lf || depth.len() < ld {
        return Err(AdaptError::PlanTooSmall { needed: 2 * lf + ld, got: flow.len() + depth.len() });
    }
    let (a, b) = flow.split_at_mut(lf);
    Ok(InferencePlans {
        flow_warm: flownet::inference_plan(&cfg.flow, true, a)?,
        flow_cold: flownet::inference_plan(&cfg.flow, false, b)?,
        depth: depthnet::inference_plan(&cfg.depth, depth)?,
    })
}

/// One half of the step as planned for a tape: its scratch, nodes and
/// gradient plan's peak and sum.
#[derive(Clone, Copy, Default)]
struct HalfPlan {
    scratch: usize,
    nodes: usize,
    grad_peak: usize,
    grad_sum: usize,
}

impl HalfPlan {
    /// The larger of two graphs planned for the same tape (FlowNet's warm
    /// started and cold halves).
    fn max(self, o: HalfPlan) -> HalfPlan {
        let (grad_peak, grad_sum) = if o.grad_peak >= self.grad_peak { (o.grad_peak, o.grad_sum) } else { (self.grad_peak, self.grad_sum) };
        HalfPlan { scratch: self.scratch.max(o.scratch), nodes: self.nodes.max(o.nodes), grad_peak, grad_sum }
    }
}

/// Plans `half` with its values and gradients placed by liveness, as the
/// tape will place them.
fn plan_half(grads: &mut [PlanBuf], values: &mut [PlanBuf], half: impl FnOnce(&mut Planner<'_>) -> Result<(), AdaptError>) -> Result<HalfPlan, AdaptError> {
    let mut t = Planner::training_live(GradPlan::new(grads), LivePlan::training(values))?;
    half(&mut t)?;
    let (grad_peak, grad_sum) = t.grad_plan().map_or((0, 0), |g| (g.peak(), g.total_len()));
    Ok(HalfPlan { scratch: t.scratch_len(), nodes: t.nodes(), grad_peak, grad_sum })
}

impl<'m, const N: usize> NetFrontEnd<'m, N> {
    /// Liveness-plan entries (`PlanBuf`) `plan` and `new` need.
    pub fn plan_len(cfg: &AdaptConfig) -> Result<usize, AdaptError> {
        Ok(Self::plan_split(cfg)?.total())
    }

    /// `PlanBuf` entries of the inference plans, the gradient plans and the
    /// adaptation step halves' value plans.
    fn plan_split(cfg: &AdaptConfig) -> Result<PlanSplit, AdaptError> {
        cfg.check()?;
        let (lf, ld) = plan_lens(cfg)?;
        let mut split = PlanSplit { flow_inference: 2 * lf, depth_inference: ld, flow_grads: 0, depth_grads: 0, flow_warm: 0, flow_cold: 0, depth_values: 0 };
        if cfg.steps == 0 {
            return Ok(split);
        }
        let nodes = |half: &dyn Fn(&mut Planner<'_>) -> Result<(), AdaptError>| -> Result<usize, AdaptError> {
            let mut p = Planner::new(true);
            half(&mut p)?;
            Ok(p.nodes())
        };
        let warm = if cfg.warm_start { nodes(&|p| plan_flow_half(p, cfg, true))? } else { 0 };
        let cold = nodes(&|p| plan_flow_half(p, cfg, false))?;
        let depth = nodes(&|p| plan_depth_half(p, cfg))?;
        split.flow_grads = GradPlan::buffers_for(warm.max(cold));
        split.depth_grads = GradPlan::buffers_for(depth);
        split.flow_warm = if cfg.warm_start { LivePlan::buffers_for(warm) } else { 0 };
        split.flow_cold = LivePlan::buffers_for(cold);
        split.depth_values = LivePlan::buffers_for(depth);
        Ok(split)
    }

    /// The sizes `new` will carve (module docs: Memory); plans the three
    /// inference steps into `plans` (at least [`Self::plan_len`] entries)
    /// to know their peaks.
    pub fn plan(cfg: &AdaptConfig, plans: &mut [PlanBuf]) -> Result<MemoryPlan, AdaptError> {
        let split = Self::plan_split(cfg)?;
        let plan_bufs = split.total();
        let parts = split.carve(plans)?;
        let ip = inference_plans(cfg, parts.flow_inference, parts.depth_inference)?;
        let (flow_warm_peak, flow_cold_peak, depth_peak) = (ip.flow_warm.tape.scratch_len, ip.flow_cold.tape.scratch_len, ip.depth.tape.scratch_len);
        let flow_live_peak = flow_warm_peak.max(flow_cold_peak);
        let inference_only = cfg.steps == 0;
        let mut pf = Planner::new(true);
        plan_flow_half(&mut pf, cfg, cfg.warm_start)?;
        let mut pd = Planner::new(true);
        plan_depth_half(&mut pd, cfg)?;
        // The halves of the adaptation step (FlowNet's warm started and
        // cold: two graphs), values and gradients placed as the tapes will.
        let (mut flow_half, mut depth_half) = (HalfPlan::default(), HalfPlan::default());
        if !inference_only {
            if cfg.warm_start {
                flow_half = plan_half(&mut *parts.flow_grads, &mut *parts.flow_warm, |p| plan_flow_half(p, cfg, true))?;
            }
            flow_half = flow_half.max(plan_half(&mut *parts.flow_grads, &mut *parts.flow_cold, |p| plan_flow_half(p, cfg, false))?);
            depth_half = plan_half(&mut *parts.depth_grads, &mut *parts.depth_values, |p| plan_depth_half(p, cfg))?;
        }
        let hw = cfg.pixels();
        let param_len = pf.param_len().saturating_add(pd.param_len());
        let (flow_tape, depth_tape, adam, losses) = if inference_only {
            (TapeConfig { persistent_len: pf.param_len(), scratch_len: flow_live_peak }, TapeConfig { persistent_len: pd.param_len(), scratch_len: depth_peak }, 0, 0)
        } else {
            let adam = |params: usize| Adam::memory_len(&AdamConfig::with_lr(cfg.lr, params));
            (
                TapeConfig { persistent_len: pf.persistent_len(), scratch_len: flow_half.scratch.max(flow_live_peak) },
                TapeConfig { persistent_len: pd.persistent_len(), scratch_len: depth_half.scratch.max(depth_peak) },
                adam(pf.param_len()).saturating_add(adam(pd.param_len())),
                2 * Losses::memory_len(&loss_config(cfg))?,
            )
        };
        let low = 2 * (cfg.flow.height / 8) * (cfg.flow.width / 8);
        // images k, t (3 each), flows (2 + 2), gamma, depth, sigma, targets (1 + 1 + 2 + 1).
        // warm starts: F(k,t-1), F(k,t) and F(t,k) at 1/8, and the splat's weights.
        let buffers = hw * (3 + 3 + 2 + 2 + 1 + 1 + 1 + 1 + 1 + 2 + 1) + 3 * low + low / 2;
        let gauss_newton = match gn_config(cfg) {
            Some(g) => GaussNewton::memory_len(&g)?,
            None => 0,
        };
        // Each network's parameters come first on its tape; plan nodes count after them.
        let flow_inference_nodes = pf.param_count().saturating_add(ip.flow_warm.live.nodes().max(ip.flow_cold.live.nodes()));
        let depth_inference_nodes = pd.param_count().saturating_add(ip.depth.live.nodes());
        let nodes = flow_inference_nodes.max(depth_inference_nodes).max(flow_half.nodes).max(depth_half.nodes);
        let mirror_tape = if cfg.has_mirror() { TapeConfig { persistent_len: pf.param_len(), scratch_len: flow_cold_peak } } else { NO_TAPE };
        Ok(MemoryPlan {
            flow_tape,
            depth_tape,
            mirror_tape,
            plan_bufs,
            grad_peak: flow_half.grad_peak.saturating_add(depth_half.grad_peak),
            grad_sum: flow_half.grad_sum.saturating_add(depth_half.grad_sum),
            flow_warm_peak,
            flow_cold_peak,
            depth_peak,
            nodes,
            param_len,
            adam,
            losses,
            gauss_newton,
            buffers,
            inference_only,
        })
    }

    /// f32 `new` needs (plans into `plans`, see [`Self::plan`]).
    pub fn memory_len(cfg: &AdaptConfig, plans: &mut [PlanBuf]) -> Result<usize, AdaptError> {
        Ok(Self::plan(cfg, plans)?.total())
    }

    /// Builds both networks with seeded weights (FlowNet from `seed`,
    /// DepthNet from `seed + 1`; load trained ones through
    /// [`Self::flow_tape_and_registry`] and
    /// [`Self::depth_tape_and_registry`]), carves every buffer, and
    /// rehearses one adaptation step to prove the budget (module docs).
    /// `plans` (at least [`Self::plan_len`] entries) holds the liveness
    /// plans for as long as the front end lives.
    pub fn new(cfg: &AdaptConfig, memory: &'m mut [f32], plans: &'m mut [PlanBuf], seed: u64) -> Result<Self, AdaptError> {
        let plan = Self::plan(cfg, plans)?;
        let needed = plan.total();
        if memory.len() < needed {
            return Err(AdaptError::MemoryTooSmall { needed, got: memory.len() });
        }
        if plan.nodes > N {
            return Err(AdaptError::TooFewNodes { needed: plan.nodes, max: N });
        }
        let mut rest: &'m mut [f32] = memory;
        let flow_mem = carve(&mut rest, Tape::<N>::memory_len(&plan.flow_tape))?;
        let depth_mem = carve(&mut rest, Tape::<N>::memory_len(&plan.depth_tape))?;
        let mirror = if cfg.has_mirror() {
            let mut tape = Tape::<N>::new_inference(&plan.mirror_tape, carve(&mut rest, Tape::<N>::memory_len(&plan.mirror_tape))?)?;
            let net = FlowNet::build(&mut tape, &cfg.flow)?;
            Some(Mirror { tape, net, stale: true, rehearsed: 0 })
        } else {
            None
        };
        let hw = cfg.pixels();
        let low = 2 * (cfg.flow.height / 8) * (cfg.flow.width / 8);
        let parts = Self::plan_split(cfg)?.carve(plans)?;
        let ip = inference_plans(cfg, parts.flow_inference, parts.depth_inference)?;
        let plan_flow_warm = ip.flow_warm.live.into_schedule()?;
        let plan_flow_cold = ip.flow_cold.live.into_schedule()?;
        let plan_depth = ip.depth.live.into_schedule()?;
        let tape = |tc: &TapeConfig, mem: &'m mut [f32]| if plan.inference_only { Tape::<N>::new_inference(tc, mem) } else { Tape::<N>::new(tc, mem) };
        let mut flow_tape = tape(&plan.flow_tape, flow_mem)?;
        let mut depth_tape = tape(&plan.depth_tape, depth_mem)?;
        // The halves' value placements (their scratch is already in `plan`:
        // this only places the values again, into `'m` memory).
        let value_plan = |bufs: &'m mut [PlanBuf], half: &dyn Fn(&mut Planner<'_>) -> Result<(), AdaptError>| -> Result<Schedule<'m>, AdaptError> {
            let mut t = Planner::training_values(LivePlan::training(bufs))?;
            half(&mut t)?;
            Ok(t.finish()?.into_schedule()?)
        };
        let (mut plan_step_warm, mut plan_step_cold, mut plan_step_depth) = (None, None, None);
        if !plan.inference_only {
            flow_tape.set_grad_plan(Some(parts.flow_grads));
            depth_tape.set_grad_plan(Some(parts.depth_grads));
            if cfg.warm_start {
                plan_step_warm = Some(value_plan(parts.flow_warm, &|p| plan_flow_half(p, cfg, true))?);
            }
            plan_step_cold = Some(value_plan(parts.flow_cold, &|p| plan_flow_half(p, cfg, false))?);
            plan_step_depth = Some(value_plan(parts.depth_values, &|p| plan_depth_half(p, cfg))?);
        }
        let flownet = FlowNet::build(&mut flow_tape, &cfg.flow)?;
        let depthnet = DepthNet::build(&mut depth_tape, &cfg.depth)?;
        flownet.registry.initialise(&mut flow_tape, seed)?;
        depthnet.registry.initialise(&mut depth_tape, seed.wrapping_add(1))?;
        let learner = |tape: Tape<'m, N>, rest: &mut &'m mut [f32]| -> Result<Learner<'m, N>, AdaptError> {
            if plan.inference_only {
                return Ok(Learner { tape, adam: None, losses: None, rehearsed: 0 });
            }
            let params = tape.param_count();
            let param_len = (0..params).filter_map(|k| tape.param_id(k)).filter_map(|id| tape.shape(id).ok()).map(|s| s.numel()).sum();
            let adam_cfg = AdamConfig { lr: cfg.lr, beta1: cfg.beta1, beta2: cfg.beta2, eps: cfg.eps, param_len };
            let adam = Adam::new(&adam_cfg, carve(rest, Adam::memory_len(&adam_cfg))?)?;
            let lc = loss_config(cfg);
            let losses = Losses::new(&lc, carve(rest, Losses::memory_len(&lc)?)?)?;
            Ok(Learner { tape, adam: Some(adam), losses: Some(losses), rehearsed: 0 })
        };
        let flow_learner = learner(flow_tape, &mut rest)?;
        let depth_learner = learner(depth_tape, &mut rest)?;
        let gn = match gn_config(cfg) {
            Some(g) => Some(GaussNewton::new(&g, carve(&mut rest, plan.gauss_newton)?)?),
            None => None,
        };
        let mut fe = NetFrontEnd {
            cfg: *cfg,
            flow_learner,
            depth_learner,
            flownet,
            depthnet,
            mirror,
            gn,
            plan_flow_warm,
            plan_flow_cold,
            plan_depth,
            plan_step_warm,
            plan_step_cold,
            plan_step_depth,
            image_k: carve(&mut rest, 3 * hw)?,
            image_t: carve(&mut rest, 3 * hw)?,
            flow_fwd: carve(&mut rest, 2 * hw)?,
            flow_bwd: carve(&mut rest, 2 * hw)?,
            gamma: carve(&mut rest, hw)?,
            depth: carve(&mut rest, hw)?,
            sigma: carve(&mut rest, hw)?,
            warm: carve(&mut rest, low)?,
            warm_next: carve(&mut rest, low)?,
            warm_bwd: carve(&mut rest, low)?,
            splat_weight: carve(&mut rest, low / 2)?,
            target_inv: carve(&mut rest, hw)?,
            target_mask: carve(&mut rest, hw)?,
            target_flow: carve(&mut rest, 2 * hw)?,
            target_flow_mask: carve(&mut rest, hw)?,
            pose: [1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0],
            have_keyframe: false,
            have_frame: false,
            have_targets: false,
            warm_valid: false,
            warm_pending: false,
            scratch_budget: plan.tapes().scratch_len,
            nodes_needed: plan.nodes,
        };
        fe.rehearse()?;
        Ok(fe)
    }

    /// One adaptation step's forward, loss and backward on constant inputs
    /// (a textured image, a small forward motion): the same shapes as every
    /// frame, so the same memory. No parameter changes; the state is reset.
    /// With `steps = 0`: the three planned inference steps instead.
    fn rehearse(&mut self) -> Result<(), AdaptError> {
        let (h, w) = (self.cfg.flow.height, self.cfg.flow.width);
        let hw = h * w;
        let texture = |buf: &mut [f32]| {
            for (i, v) in buf.iter_mut().enumerate() {
                let p = i % hw;
                *v = if ((p % w) / 4 + (p / w) / 4) % 2 == 0 { 0.25 } else { 0.75 };
            }
        };
        texture(&mut *self.image_t);
        texture(&mut *self.image_k);
        if self.flow_learner.adam.is_none() {
            // DepthNet, FlowNet cold, FlowNet warm started (when configured).
            self.depth_step()?;
            self.flow_step()?;
            self.flow_step()?;
            // The copy too: on a 1-worker executor (as in `new`) the flow
            // steps leave it out.
            self.rehearse_mirror()?;
            self.flow_learner.rehearsed = self.flow_learner.tape.scratch_high_water();
            self.depth_learner.rehearsed = self.depth_learner.tape.scratch_high_water();
            if let Some(m) = self.mirror.as_mut() {
                m.rehearsed = m.tape.scratch_high_water();
            }
            self.have_keyframe = false;
            self.have_frame = false;
            self.warm_valid = false;
            self.warm_pending = false;
            return Ok(());
        }
        self.target_inv.fill(0.2);
        self.pose = [1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, -0.1];
        let pose = self.pose;
        let n = rigid_flow(&self.cfg.camera, &pose, h, w, self.cfg.depth.min_depth, self.target_inv, self.target_flow, self.target_flow_mask)?;
        if n == 0 {
            return Err(AdaptError::BadConfig("rehearsal motion leaves no valid pixel"));
        }
        self.target_mask.fill(1.0);
        self.warm.fill(0.0);
        self.warm_valid = self.cfg.warm_start;
        let (flow, depth) = self.step_halves(Backward::Always);
        flow?;
        depth?;
        self.rehearse_mirror()?;
        if self.gn.is_some() {
            self.gamma.fill(0.5);
            self.sigma.fill(0.5);
            self.refine_gn()?;
        }
        self.flow_learner.rehearsed = self.flow_learner.tape.scratch_high_water();
        self.depth_learner.rehearsed = self.depth_learner.tape.scratch_high_water();
        self.flow_learner.end()?;
        self.depth_learner.end()?;
        self.warm_valid = false;
        self.have_targets = false;
        Ok(())
    }

    pub fn config(&self) -> &AdaptConfig {
        &self.cfg
    }

    /// Scratch f32 reserved for one step (both tapes), nodes the fuller
    /// tape needs, and the scratch high-water marks of the rehearsal (and of
    /// every step since), both tapes added.
    pub fn budget(&self) -> (usize, usize, usize) {
        let mirror = self.mirror.as_ref().map_or(0, |m| m.tape.scratch_high_water().max(m.rehearsed));
        (self.scratch_budget, self.nodes_needed, self.flow_learner.high_water().saturating_add(self.depth_learner.high_water()).saturating_add(mirror))
    }

    /// F(t,k) once on FlowNet's copy: neither the rehearsed training step
    /// nor the flow steps on `new`'s 1-worker executor run it, so the
    /// copy's peak is reached here.
    fn rehearse_mirror(&mut self) -> Result<(), AdaptError> {
        self.sync_mirror()?;
        let Some(m) = self.mirror.as_mut() else { return Ok(()) };
        run_flow(&mut m.tape, self.plan_flow_cold, &m.net, &self.cfg, self.image_t, self.image_k, None, &mut *self.flow_bwd, None)?;
        m.rehearsed = m.tape.scratch_high_water();
        Ok(())
    }

    /// Copies FlowNet's weights into its copy if they changed.
    fn sync_mirror(&mut self) -> Result<(), AdaptError> {
        let Some(m) = self.mirror.as_mut().filter(|m| m.stale) else { return Ok(()) };
        let src = &self.flow_learner.tape;
        let mismatch = AdaptError::BadConfig("FlowNet's copy does not have FlowNet's parameters");
        if src.param_count() != m.tape.param_count() {
            return Err(mismatch);
        }
        for k in 0..src.param_count() {
            let (Some(a), Some(b)) = (src.param_id(k), m.tape.param_id(k)) else { return Err(mismatch) };
            let (from, to) = (src.value(a)?, m.tape.value_mut(b)?);
            if from.len() != to.len() {
                return Err(mismatch);
            }
            to.copy_from_slice(from);
        }
        m.stale = false;
        Ok(())
    }

    /// FlowNet's tape and registry, to load or save its weights.
    pub fn flow_tape_and_registry(&mut self) -> (&mut Tape<'m, N>, &Registry<TensorId>) {
        if let Some(m) = self.mirror.as_mut() {
            m.stale = true;
        }
        (&mut self.flow_learner.tape, &self.flownet.registry)
    }

    /// DepthNet's tape and registry, to load or save its weights.
    pub fn depth_tape_and_registry(&mut self) -> (&mut Tape<'m, N>, &Registry<TensorId>) {
        (&mut self.depth_learner.tape, &self.depthnet.registry)
    }

    /// Both tapes run their kernels on `exec` from now on (the default is
    /// [`crate::exec::Sequential`]); with more than one worker the two
    /// networks' halves of an adaptation step also run side by side. No
    /// result changes a bit ([`crate::exec`]).
    pub fn set_executor(&mut self, exec: &'m dyn crate::exec::Executor) {
        self.flow_learner.tape.set_executor(exec);
        self.depth_learner.tape.set_executor(exec);
        if let Some(m) = self.mirror.as_mut() {
            m.tape.set_executor(exec);
        }
    }

    /// Every parameter value of both networks, FlowNet's first, in order,
    /// folded into FNV-1a-64 over their bits (to prove they did or did not
    /// change).
    pub fn weights_hash(&self) -> u64 {
        let mut h: u64 = 0xcbf2_9ce4_8422_2325;
        for tape in [&self.flow_learner.tape, &self.depth_learner.tape] {
            for k in 0..tape.param_count() {
                let Some(id) = tape.param_id(k) else { continue };
                let Ok(v) = tape.value(id) else { continue };
                for x in v {
                    for b in x.to_bits().to_le_bytes() {
                        h ^= b as u64;
                        h = h.wrapping_mul(0x0000_0100_0000_01b3);
                    }
                }
            }
        }
        h
    }

    fn check_image(&self, image: &[f32]) -> Result<(), AdaptError> {
        let expected = 3 * self.cfg.pixels();
        if image.len() != expected {
            return Err(AdaptError::LengthMismatch { expected, got: image.len() });
        }
        Ok(())
    }

    /// DepthNet on the new keyframe `image` (planar `[3, H, W]` in [0, 1]);
    /// the result is in [`Self::depth`] / [`Self::sigma`]. Resets the warm start.
    pub fn set_keyframe(&mut self, image: &[f32]) -> Result<KeyframeDepth, AdaptError> {
        self.check_image(image)?;
        self.image_k.copy_from_slice(image);
        self.depth_step()
    }

    /// DepthNet on `image_k` under its liveness plan (`set_keyframe`'s work).
    fn depth_step(&mut self) -> Result<KeyframeDepth, AdaptError> {
        let (h, w) = (self.cfg.depth.height, self.cfg.depth.width);
        let (tape, net, image) = (&mut self.depth_learner.tape, &self.depthnet, &*self.image_k);
        let (depth, sigma) = (&mut *self.depth, &mut *self.sigma);
        planned(tape, self.plan_depth, |tape| {
            let img = tape.input(Shape::nchw(1, 3, h, w), image)?;
            let out = net.forward(tape, img)?;
            depth.copy_from_slice(tape.value(out.depth)?);
            sigma.copy_from_slice(tape.value(out.sigma)?);
            Ok(())
        })?;
        let (dmin, dmax) = (self.cfg.depth.min_depth, self.cfg.depth.max_depth);
        let mut replaced = 0;
        for (d, s) in self.depth.iter_mut().zip(self.sigma.iter_mut()) {
            let good = d.is_finite() && *d > 0.0 && s.is_finite() && *s > 0.0;
            if !good {
                replaced += 1;
                *d = dmax;
                *s = 1.0 / dmin;
            } else {
                *d = d.clamp(dmin, dmax);
                // The filter needs sigma^2 finite and normal in f32.
                *s = s.clamp(SIGMA_MIN, SIGMA_MAX);
            }
        }
        self.have_keyframe = true;
        self.have_frame = false;
        self.have_targets = false;
        self.warm_valid = false;
        self.warm_pending = false;
        Ok(KeyframeDepth { replaced })
    }

    /// FlowNet between the keyframe and `image` (planar `[3, H, W]` in
    /// [0, 1]), both directions; results in [`Self::flow_fwd`],
    /// [`Self::flow_bwd`] and [`Self::gamma`].
    pub fn flow(&mut self, image: &[f32]) -> Result<FlowReport, AdaptError> {
        if !self.have_keyframe {
            return Err(AdaptError::NotReady);
        }
        self.check_image(image)?;
        self.image_t.copy_from_slice(image);
        self.flow_step()
    }

    /// FlowNet both ways between `image_k` and `image_t`, each under its
    /// liveness plan (`flow`'s work); F(t,k) on FlowNet's copy beside F(k,t)
    /// when there is one and the executor has a second worker. On one
    /// worker both run on FlowNet's own tape, one after the other, as
    /// without a copy: the copy would only add its weights' refresh and a
    /// second tape's memory to the same sequential work (same bits).
    fn flow_step(&mut self) -> Result<FlowReport, AdaptError> {
        if self.warm_pending && self.cfg.warm_start {
            self.warm.copy_from_slice(self.warm_next);
            self.warm_valid = true;
        }
        let warm_started = self.warm_valid;
        let (h, w) = (self.cfg.flow.height, self.cfg.flow.width);
        let forward_plan = if warm_started { self.plan_flow_warm } else { self.plan_flow_cold };
        let beside = self.flow_learner.tape.executor().workers() > 1;
        if beside {
            self.sync_mirror()?;
        }
        let (image_k, image_t, cfg) = (&*self.image_k, &*self.image_t, &self.cfg);
        let init = if warm_started { Some(&*self.warm) } else { None };
        let mut extras = Some((&mut *self.gamma, &mut *self.warm_next));
        let non_finite = match self.mirror.as_mut().filter(|_| beside) {
            Some(m) => {
                let (tape, net, flow_fwd) = (&mut self.flow_learner.tape, &self.flownet, &mut *self.flow_fwd);
                let (cold, flow_bwd) = (self.plan_flow_cold, &mut *self.flow_bwd);
                let (mut fwd, mut bwd) = (None, None);
                tape.executor().beside(
                    &mut |place| {
                        let own = m.tape.executor();
                        if place == SidePlace::Beside {
                            m.tape.set_executor(&SEQUENTIAL);
                        }
                        bwd = Some(run_flow(&mut m.tape, cold, &m.net, cfg, image_t, image_k, None, flow_bwd, None));
                        m.tape.set_executor(own);
                    },
                    &mut || fwd = Some(run_flow(tape, forward_plan, net, cfg, image_k, image_t, init, &mut *flow_fwd, extras.as_mut().map(|(g, l)| (&mut **g, &mut **l)))),
                );
                let unrun = AdaptError::BadConfig("the executor did not run both flows");
                let fwd = fwd.unwrap_or(Err(unrun))?;
                fwd + bwd.unwrap_or(Err(unrun))?
            }
            None => {
                let tape = &mut self.flow_learner.tape;
                let fwd = run_flow(tape, forward_plan, &self.flownet, cfg, image_k, image_t, init, &mut *self.flow_fwd, extras)?;
                let warm = cfg.warm_start_backward;
                if warm {
                    // F(k,t) at 1/8 was just written to warm_next.
                    crate::kernels::splat::backward_from_forward(self.warm_next, h / 8, w / 8, self.warm_bwd, self.splat_weight).map_err(|_| AdaptError::BadConfig("warm start buffers do not match the flow size"))?;
                }
                let plan = if warm { self.plan_flow_warm } else { self.plan_flow_cold };
                let init = if warm { Some(&*self.warm_bwd) } else { None };
                fwd + run_flow(tape, plan, &self.flownet, cfg, image_t, image_k, init, &mut *self.flow_bwd, None)?
            }
        };
        self.warm_pending = true;
        self.have_frame = true;
        self.have_targets = false;
        Ok(FlowReport { warm_started, non_finite })
    }

    /// F(k,t), interleaved `[u, v]` (after [`Self::flow`]).
    pub fn flow_fwd(&self) -> &[f32] {
        self.flow_fwd
    }
    /// F(t,k), interleaved.
    pub fn flow_bwd(&self) -> &[f32] {
        self.flow_bwd
    }
    /// Gamma_t at the keyframe pixels.
    pub fn gamma(&self) -> &[f32] {
        self.gamma
    }
    /// The keyframe's depth (sanitised, clamped to the range).
    pub fn depth(&self) -> &[f32] {
        self.depth
    }
    /// The keyframe's inverse-depth uncertainty (sanitised).
    pub fn sigma(&self) -> &[f32] {
        self.sigma
    }

    /// The targets of this frame's adaptation: the keyframe's refined
    /// inverse depth (`H W`, e.g. the depth filter's MAP) and the tracked
    /// pose `T_t_k` (`X_t = R X_k + t`), refined further by the
    /// Gauss-Newton layer when `gn_iterations > 0` (kept as given if the
    /// layer's result is not finite).
    pub fn set_targets(&mut self, refined_inv_depth: &[f32], pose: &Pose) -> Result<TargetReport, AdaptError> {
        if !self.have_frame {
            return Err(AdaptError::NotReady);
        }
        let hw = self.cfg.pixels();
        if refined_inv_depth.len() != hw {
            return Err(AdaptError::LengthMismatch { expected: hw, got: refined_inv_depth.len() });
        }
        if !pose.iter().all(|v| v.is_finite()) {
            return Err(AdaptError::BadConfig("pose not finite"));
        }
        for ((t, m), r) in self.target_inv.iter_mut().zip(self.target_mask.iter_mut()).zip(refined_inv_depth) {
            let ok = r.is_finite() && *r > 0.0;
            // Unusable pixels start the layer from the network's depth.
            *t = if ok { *r } else { 0.0 };
            *m = if ok { 1.0 } else { 0.0 };
        }
        self.pose = *pose;
        let mut report = TargetReport { flow_valid: 0, gauss_newton: false, gauss_newton_rejected: false };
        if self.gn.is_some() {
            for ((t, m), d) in self.target_inv.iter_mut().zip(self.target_mask.iter()).zip(self.depth.iter()) {
                if *m == 0.0 {
                    *t = 1.0 / d;
                }
            }
            match self.refine_gn() {
                Ok(true) => report.gauss_newton = true,
                Ok(false) | Err(AdaptError::GaussNewton(GaussNewtonError::Tape(TapeError::Kernel(crate::kernels::KernelError::Singular)))) => {
                    report.gauss_newton_rejected = true;
                    for ((t, m), r) in self.target_inv.iter_mut().zip(self.target_mask.iter()).zip(refined_inv_depth) {
                        *t = if *m != 0.0 { *r } else { 0.0 };
                    }
                    self.pose = *pose;
                }
                Err(e) => return Err(e),
            }
        }
        // w/o RDS: the rigid flow of the network's own depth.
        if !self.cfg.refined_depth_supervision {
            for (t, d) in self.target_inv.iter_mut().zip(self.depth.iter()) {
                *t = 1.0 / d;
            }
        }
        let (h, w) = (self.cfg.flow.height, self.cfg.flow.width);
        let pose = self.pose;
        report.flow_valid = rigid_flow(&self.cfg.camera, &pose, h, w, self.cfg.depth.min_depth, self.target_inv, self.target_flow, self.target_flow_mask)?;
        if !self.cfg.refined_depth_supervision {
            // Without RDS the depth NLL is not built; nothing reads the mask.
            self.target_mask.fill(0.0);
        }
        self.have_targets = true;
        Ok(report)
    }

    /// The Gauss-Newton layer (no gradients) from `target_inv` and `pose`
    /// over this frame (F = 1), on the grey images, with this frame's
    /// Gamma (1 without PU) and an inverse-depth prior of weight
    /// `1 / Sigma_k^2` around the start. Writes the result into
    /// `target_inv` / `pose` and returns `true` when it is finite and
    /// positive; leaves them and returns `false` otherwise.
    fn refine_gn(&mut self) -> Result<bool, AdaptError> {
        let Some(gn) = self.gn.as_mut() else { return Ok(false) };
        let (h, w) = (self.cfg.flow.height, self.cfg.flow.width);
        let hw = h * w;
        let t = &mut self.flow_learner.tape;
        t.reset();
        t.set_plan(None)?;
        t.set_grad_enabled(false);
        let grey = |src: &[f32], v: &mut [f32]| {
            for (k, o) in v.iter_mut().enumerate() {
                let at = |c: usize| src.get(c * hw + k).copied().unwrap_or(0.0);
                *o = (at(0) + at(1) + at(2)) / 3.0;
            }
        };
        let (ik, it) = (&*self.image_k, &*self.image_t);
        let image_k = t.input_with(Shape::vector(hw), |v| grey(ik, v))?;
        let frames = t.input_with(Shape::nchw(1, 1, h, w), |v| grey(it, v))?;
        let pu = self.cfg.photometric_uncertainty;
        let gm = &*self.gamma;
        let gamma = t.input_with(Shape::vector(hw), |v| {
            for (o, g) in v.iter_mut().zip(gm) {
                *o = if pu { *g } else { 1.0 };
            }
        })?;
        let inv_depth = t.input(Shape::vector(hw), self.target_inv)?;
        let pose = t.input(Shape::matrix(1, 12), &self.pose)?;
        let sg = &*self.sigma;
        let prior = t.input_with(Shape::vector(hw), |v| {
            for (o, s) in v.iter_mut().zip(sg) {
                *o = 1.0 / (s * s);
            }
        })?;
        let out = gn.run(t, &self.cfg.camera, &GaussNewtonInputs { image_k, frames, gamma, inv_depth, pose, prior_weight: Some(prior) })?;
        let last = out.last().ok_or(AdaptError::GaussNewton(GaussNewtonError::BadIterations))?;
        let (rho, p) = (t.value(last.inv_depth)?, t.value(last.pose)?);
        let good = rho.iter().all(|r| r.is_finite() && *r > 0.0) && p.iter().all(|v| v.is_finite()) && p.len() == 12;
        if good {
            self.target_inv.copy_from_slice(rho);
            self.pose.copy_from_slice(p);
        }
        t.reset();
        Ok(good)
    }

    /// The targets in use: refined inverse depth and pose `T_t_k` (after
    /// [`Self::set_targets`], Gauss-Newton refinement included).
    pub fn targets(&self) -> (&[f32], &Pose) {
        (self.target_inv, &self.pose)
    }

    /// Both networks' halves of one adaptation step on the current frame and
    /// targets, side by side on FlowNet's executor when it has workers
    /// ([`crate::exec::Executor::beside`]: DepthNet's half beside,
    /// FlowNet's, the larger, on the calling thread). Each half leaves its
    /// step recorded on its tape (the caller ends it).
    fn step_halves(&mut self, backward: Backward) -> (HalfResult<FlowTerms<f32>>, HalfResult<DepthTerms<f32>>) {
        let flow_plan = if self.warm_valid { self.plan_step_warm } else { self.plan_step_cold };
        let depth_plan = self.plan_step_depth;
        let data = StepData {
            image_k: self.image_k,
            image_t: self.image_t,
            warm: if self.warm_valid { Some(&*self.warm) } else { None },
            target_inv: self.target_inv,
            target_mask: self.target_mask,
            target_flow: self.target_flow,
            target_flow_mask: self.target_flow_mask,
        };
        let (flow, depth, cfg) = (&mut self.flow_learner, &mut self.depth_learner, &self.cfg);
        let (flownet, depthnet) = (&self.flownet, &self.depthnet);
        let exec = flow.tape.executor();
        let (mut flow_out, mut depth_out) = (None, None);
        exec.beside(
            &mut |place| {
                let own = depth.tape.executor();
                if place == SidePlace::Beside {
                    depth.tape.set_executor(&SEQUENTIAL);
                }
                depth_out = Some(run_depth_half(depth, depth_plan, cfg, depthnet, &data, backward));
                depth.tape.set_executor(own);
            },
            &mut || flow_out = Some(run_flow_half(flow, flow_plan, cfg, flownet, &data, backward)),
        );
        let unrun = AdaptError::BadConfig("the executor did not run both halves of the adaptation step");
        (flow_out.unwrap_or(Err(unrun)), depth_out.unwrap_or(Err(unrun)))
    }

    /// The online loss of the current frame and targets with the current
    /// weights, without updating anything.
    pub fn loss(&mut self) -> Result<LossValues, AdaptError> {
        if self.flow_learner.adam.is_none() {
            return Err(AdaptError::AdaptationOff);
        }
        if !self.have_targets {
            return Err(AdaptError::NotReady);
        }
        let (f, d) = self.step_halves(Backward::Never);
        self.flow_learner.end()?;
        self.depth_learner.end()?;
        let (f, d) = (f?.terms, d?.terms);
        Ok(LossValues {
            total: online_total(f.photometric.weighted, d.depth_nll.map(|t| t.weighted), d.depth_smoothness.weighted, f.flow_l1.weighted, f.flow_smoothness.weighted),
            photometric: f.photometric.raw,
            depth_nll: d.depth_nll.map_or(0.0, |t| t.raw),
            depth_smoothness: d.depth_smoothness.raw,
            flow_l1: f.flow_l1.raw,
            flow_smoothness: f.flow_smoothness.raw,
        })
    }

    /// `steps` Adam steps on the online loss of the current frame (module
    /// docs). A step whose loss or gradients are not finite, or whose loss
    /// has no valid pixel, is skipped and ends the frame's adaptation.
    pub fn adapt(&mut self, steps: usize) -> Result<AdaptReport, AdaptError> {
        if self.flow_learner.adam.is_none() {
            return Err(AdaptError::AdaptationOff);
        }
        if !self.have_targets {
            return Err(AdaptError::NotReady);
        }
        let mut report = AdaptReport { steps: 0, loss: [f32::NAN; MAX_STEPS], attempted: 0, skipped: None };
        let no_pixels = AdaptError::Loss(LossError::NoValidPixels);
        for i in 0..steps.min(MAX_STEPS) {
            report.attempted = i + 1;
            let (f, d) = match self.step_halves(Backward::IfFinite) {
                (Ok(f), Ok(d)) => (f, d),
                (Err(e), _) | (Ok(_), Err(e)) if e != no_pixels => return Err(e),
                (_, Err(e)) if e != no_pixels => return Err(e),
                _ => {
                    report.skipped = Some(Skip::NoValidPixels);
                    break;
                }
            };
            let (ft, dt) = (f.terms, d.terms);
            let total = online_total(ft.photometric.weighted, dt.depth_nll.map(|t| t.weighted), dt.depth_smoothness.weighted, ft.flow_l1.weighted, ft.flow_smoothness.weighted);
            report.loss[i] = total;
            if !total.is_finite() {
                report.skipped = Some(Skip::NonFiniteLoss);
                break;
            }
            // A finite total has every term finite, so both halves ran backward.
            if f.finite_grads != Some(true) || d.finite_grads != Some(true) {
                report.skipped = Some(Skip::NonFiniteGradient);
                break;
            }
            self.flow_learner.adam_step()?;
            self.depth_learner.adam_step()?;
            if let Some(m) = self.mirror.as_mut() {
                m.stale = true;
            }
            report.steps += 1;
        }
        self.flow_learner.end()?;
        self.depth_learner.end()?;
        Ok(report)
    }
}

/// Whether a half of the step runs backward after its loss terms.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Backward {
    /// The loss only (`loss`).
    Never,
    /// When every term of the half is finite (`adapt`: a step with a
    /// non-finite loss is skipped anyway).
    IfFinite,
    /// Whatever the terms (the rehearsal, which must reach the peak).
    Always,
}

/// What one half of a step gave: its terms' values and, when backward ran,
/// whether every gradient of its network is finite.
struct HalfOut<T> {
    terms: T,
    finite_grads: Option<bool>,
}

type HalfResult<T> = Result<HalfOut<T>, AdaptError>;

/// Resets `tape`, installs `plan` (`None`: no plan was made for this step)
/// and turns gradients on.
fn begin<'m, const N: usize>(tape: &mut Tape<'m, N>, plan: Option<Schedule<'m>>) -> Result<(), AdaptError> {
    tape.reset();
    tape.set_plan(Some(plan.ok_or(AdaptError::BadConfig("no plan for this adaptation step"))?))?;
    tape.set_grad_enabled(true);
    Ok(())
}

/// Runs one planned inference step on `tape`: installs `plan`, runs `body`,
/// removes the plan and resets the tape whatever happened.
fn planned<'m, const N: usize, T>(tape: &mut Tape<'m, N>, plan: Schedule<'m>, body: impl FnOnce(&mut Tape<'m, N>) -> Result<T, AdaptError>) -> Result<T, AdaptError> {
    tape.reset();
    tape.set_grad_enabled(false);
    tape.set_plan(Some(plan))?;
    let r = body(tape);
    tape.reset();
    tape.set_plan(None)?;
    r
}

/// FlowNet from `a` to `b` (planar `[3, H, W]` in [0, 1]) under `plan`,
/// started from `init` (`[2, H/8, W/8]`) if given: the flow goes to `dst`
/// interleaved, and with `extras` Gamma and the 1/8-resolution flow (the
/// next warm start) to its two buffers. Returns the flow values that are not
/// finite.
#[allow(clippy::too_many_arguments)]
fn run_flow<'m, const N: usize>(tape: &mut Tape<'m, N>, plan: Schedule<'m>, net: &FlowNet<TensorId>, cfg: &AdaptConfig, a: &[f32], b: &[f32], init: Option<&[f32]>, dst: &mut [f32], extras: Option<(&mut [f32], &mut [f32])>) -> Result<usize, AdaptError> {
    let (h, w) = (cfg.flow.height, cfg.flow.width);
    let hw = h * w;
    let img = Shape::nchw(1, 3, h, w);
    planned(tape, plan, |tape| {
        let ia = tape.input_with(img, |v| v.iter_mut().zip(a).for_each(|(o, x)| *o = 255.0 * x))?;
        let ib = tape.input_with(img, |v| v.iter_mut().zip(b).for_each(|(o, x)| *o = 255.0 * x))?;
        let init = match init {
            Some(src) => Some(tape.input(Shape::nchw(1, 2, h / 8, w / 8), src)?),
            None => None,
        };
        let out = net.forward(tape, ia, ib, init)?;
        let last = out.flows.last().copied().ok_or(AdaptError::Nn(NnError::InputShape))?;
        let planar = tape.value(last)?;
        let (pu, pv) = planar.split_at(hw.min(planar.len()));
        let mut bad = 0;
        for (k, (u, v)) in pu.iter().zip(pv).enumerate() {
            if let Some(o) = dst.get_mut(2 * k..2 * k + 2) {
                o[0] = *u;
                o[1] = *v;
            }
            bad += usize::from(!u.is_finite()) + usize::from(!v.is_finite());
        }
        if let Some((gamma, low)) = extras {
            gamma.copy_from_slice(tape.value(out.gamma)?);
            low.copy_from_slice(tape.value(out.flow_low)?);
        }
        Ok(bad)
    })
}

fn term_values<const N: usize>(l: &Learner<'_, N>, t: Term<TensorId>) -> Result<Term<f32>, AdaptError> {
    Ok(Term { raw: l.scalar(t.raw)?, weighted: l.scalar(t.weighted)? })
}

/// FlowNet's half of a step on its tape (see [`record_flow_half`]).
fn run_flow_half<'m, const N: usize>(l: &mut Learner<'m, N>, plan: Option<Schedule<'m>>, cfg: &AdaptConfig, net: &FlowNet<TensorId>, data: &StepData<'_>, backward: Backward) -> HalfResult<FlowTerms<f32>> {
    begin(&mut l.tape, plan)?;
    let losses = l.losses.as_mut().ok_or(AdaptError::AdaptationOff)?;
    let t = record_flow_half(&mut l.tape, cfg, net, losses, Step::Run(data))?;
    let v = FlowTerms { total: l.scalar(t.total)?, photometric: term_values(l, t.photometric)?, flow_l1: term_values(l, t.flow_l1)?, flow_smoothness: term_values(l, t.flow_smoothness)? };
    let finite = [v.photometric, v.flow_l1, v.flow_smoothness].iter().all(|x| x.weighted.is_finite());
    let finite_grads = if backward == Backward::Always || (backward == Backward::IfFinite && finite) { Some(l.backward(t.total)?) } else { None };
    Ok(HalfOut { terms: v, finite_grads })
}

/// DepthNet's half of a step on its tape (see [`record_depth_half`]).
fn run_depth_half<'m, const N: usize>(l: &mut Learner<'m, N>, plan: Option<Schedule<'m>>, cfg: &AdaptConfig, net: &DepthNet<TensorId>, data: &StepData<'_>, backward: Backward) -> HalfResult<DepthTerms<f32>> {
    begin(&mut l.tape, plan)?;
    let losses = l.losses.as_mut().ok_or(AdaptError::AdaptationOff)?;
    let t = record_depth_half(&mut l.tape, cfg, net, losses, Step::Run(data))?;
    let depth_nll = match t.depth_nll {
        Some(n) => Some(term_values(l, n)?),
        None => None,
    };
    let v = DepthTerms { total: l.scalar(t.total)?, depth_nll, depth_smoothness: term_values(l, t.depth_smoothness)? };
    let finite = v.depth_nll.iter().chain([&v.depth_smoothness]).all(|x| x.weighted.is_finite());
    let finite_grads = if backward == Backward::Always || (backward == Backward::IfFinite && finite) { Some(l.backward(t.total)?) } else { None };
    Ok(HalfOut { terms: v, finite_grads })
}

fn gn_config(cfg: &AdaptConfig) -> Option<GaussNewtonConfig> {
    if cfg.gn_iterations == 0 {
        return None;
    }
    let mut g = GaussNewtonConfig::new(1, cfg.flow.height, cfg.flow.width);
    g.iterations = cfg.gn_iterations;
    g.min_depth = cfg.depth.min_depth;
    Some(g)
}

fn loss_config(cfg: &AdaptConfig) -> LossConfig {
    LossConfig { batch: 1, channels: 3, height: cfg.flow.height, width: cfg.flow.width }
}
