//! The two networks of the method on the autodiff tape: [`flownet`]
//! (RAFT-small + photometric uncertainty) and [`depthnet`] (Monodepth2 +
//! depth uncertainty), computing what `tools/reference/models.py` computes
//! for the same weights, under the same `state_dict` names.
//!
//! - [`graph`]: the op trait the networks are written against, implemented
//!   by the tape (compute) and by a planner (exact memory sizing);
//! - [`registry`]: names, shapes, canonical order and seeded init;
//! - [`layers`]: conv, eval-mode batch norm, bottleneck / basic blocks, ConvGRU.
//!
//! Memory: `plan(&config, training)` / `memory_len` say what a tape needs
//! for one inference or training step; `NetPlan::nodes` bounds the tape's
//! `MAX_NODES`. After setup a step allocates nothing. For inference,
//! `inference_plan` plans the step by liveness (`tape::liveness`): a tape
//! from `Tape::new_inference` following that plan needs the weights and the
//! peak of live tensors only.

pub mod depthnet;
pub mod flownet;
pub mod graph;
pub mod layers;
pub mod registry;

use crate::tape::liveness::LivePlan;
use crate::tape::{TapeConfig, TapeError};

/// Why building or running a network failed.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum NnError {
    /// The tape refused an op (shape, memory, nodes).
    Tape(TapeError),
    /// A configuration value is out of range (the text says which).
    BadConfig(&'static str),
    /// An input does not have the shape the configuration implies.
    InputShape,
    /// A tensor name does not fit `registry::NAME_LEN`.
    NameTooLong,
    /// Two tensors would get the same name.
    DuplicateName,
    /// More tensors than `registry::MAX_TENSORS`.
    TooManyTensors,
}

impl From<TapeError> for NnError {
    fn from(e: TapeError) -> Self {
        NnError::Tape(e)
    }
}

/// What a tape needs for one step of a network.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct NetPlan {
    /// Persistent (parameters + gradients) and scratch f32.
    pub tape: TapeConfig,
    /// Nodes the step records, parameters included: `MAX_NODES` must be at least this.
    pub nodes: usize,
    /// Parameter f32 elements, buffers included (Adam's `param_len`).
    pub param_len: usize,
}

/// A no-gradient step of a network planned by liveness (`tape::liveness`).
#[derive(Debug)]
pub struct InferencePlan<'p> {
    /// For `Tape::new_inference`: persistent = the weights (no gradients),
    /// scratch = the liveness peak.
    pub tape: TapeConfig,
    /// Nodes the step records, parameters included.
    pub nodes: usize,
    /// Scratch the same step takes on a bump-allocated tape (every tensor
    /// kept to the end: `plan(&config, false)`).
    pub bump_scratch_len: usize,
    /// The placed plan, for `Tape::set_plan(Some(plan.live.schedule()?))`.
    pub live: LivePlan<'p>,
}

impl InferencePlan<'_> {
    /// f32 of a tape for this step: weights + liveness peak.
    pub fn memory_len(&self) -> usize {
        self.tape.persistent_len.saturating_add(self.tape.scratch_len)
    }
}

/// The sizes a planner recorded, as a [`NetPlan`].
pub(crate) fn net_plan(p: &graph::Planner<'_>) -> NetPlan {
    NetPlan { tape: TapeConfig { persistent_len: p.persistent_len(), scratch_len: p.scratch_len() }, nodes: p.nodes(), param_len: p.param_len() }
}

/// A training step `record`ed on a planner whose gradients (in `grads`) and
/// values (in `values`) are placed by liveness: its sizes and the placed
/// value plan (`flownet::training_live_plan`, `depthnet::training_live_plan`).
pub(crate) fn training_live_plan_with<'v>(
    grads: &'v mut [crate::tape::liveness::PlanBuf],
    values: &'v mut [crate::tape::liveness::PlanBuf],
    record: impl FnOnce(&mut graph::Planner<'v>) -> Result<(), NnError>,
) -> Result<(NetPlan, crate::tape::liveness::LivePlan<'v>), NnError> {
    use crate::tape::liveness::{GradPlan, LivePlan};
    let mut p = graph::Planner::training_live(GradPlan::new(grads), LivePlan::training(values))?;
    record(&mut p)?;
    let np = net_plan(&p);
    Ok((np, p.finish()?))
}

/// Finishes an inference planner into an [`InferencePlan`].
pub(crate) fn finish_inference(p: graph::Planner<'_>) -> Result<InferencePlan<'_>, NnError> {
    let (persistent_len, bump_scratch_len, nodes) = (p.persistent_len(), p.scratch_len(), p.nodes());
    let live = p.finish()?;
    Ok(InferencePlan { tape: TapeConfig { persistent_len, scratch_len: live.peak() }, nodes, bump_scratch_len, live })
}
