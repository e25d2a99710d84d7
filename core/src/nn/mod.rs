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
//! `MAX_NODES`. After setup a step allocates nothing.

pub mod depthnet;
pub mod flownet;
pub mod graph;
pub mod layers;
pub mod registry;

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
