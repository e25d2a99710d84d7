//! The parameter registry: every tensor of a network's weights file under
//! its PyTorch `state_dict` name, in `state_dict` order (parameters and
//! batch-norm running statistics interleaved, as `model.state_dict()`
//! lists them), with its shape and how a fresh model draws it.
//!
//! That order is the canonical order: the tape's parameters are created in
//! it (so Adam's moments follow it too), the weights file is written in it,
//! and a fresh model's values are drawn in it from one `Pcg32` stream.

use core::fmt::Write;

use super::graph::Graph;
use super::NnError;
use crate::rng::Pcg32;
use crate::tape::{Shape, Tape, TensorId};

/// Longest name a registry holds (the longest real one has 42 bytes).
pub const NAME_LEN: usize = 64;
/// Most tensors a network registers (DepthNet has 130).
pub const MAX_TENSORS: usize = 192;

/// A tensor name.
pub type Name = heapless::String<NAME_LEN>;

/// How a fresh model draws a tensor: PyTorch's default initialisations
/// (the distributions, not PyTorch's random stream).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Init {
    /// `nn.Conv2d`'s default `kaiming_uniform_(a = sqrt(5))`: uniform in
    /// `±1/sqrt(fan_in)`, `fan_in = cin * kh * kw`.
    DefaultWeight,
    /// `nn.Conv2d`'s default bias: uniform in `±1/sqrt(fan_in)` of its weight.
    DefaultBias { fan_in: usize },
    /// `kaiming_normal_(mode = "fan_out", nonlinearity = "relu")`: normal with
    /// std `sqrt(2 / (cout * kh * kw))` (RAFT's encoders, torchvision ResNet).
    KaimingNormalFanOut,
    /// All ones (batch-norm weight, running variance).
    Ones,
    /// All zeros (batch-norm bias, running mean).
    Zeros,
}

/// Whether a tensor is trained or a frozen buffer (running statistics).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Kind {
    Param,
    Buffer,
}

/// One registered tensor.
#[derive(Clone, Debug)]
pub struct Entry<Id> {
    pub name: Name,
    pub id: Id,
    pub shape: Shape,
    pub kind: Kind,
    pub init: Init,
}

/// The registered tensors of one network, in canonical order.
#[derive(Clone, Debug)]
pub struct Registry<Id> {
    entries: heapless::Vec<Entry<Id>, MAX_TENSORS>,
}

impl<Id: Copy> Default for Registry<Id> {
    fn default() -> Self {
        Registry { entries: heapless::Vec::new() }
    }
}

/// `prefix.leaf` as a name (`NameTooLong` past [`NAME_LEN`]).
pub fn join(prefix: &str, leaf: &str) -> Result<Name, NnError> {
    let mut n = Name::new();
    if prefix.is_empty() {
        write!(n, "{leaf}").map_err(|_| NnError::NameTooLong)?;
    } else {
        write!(n, "{prefix}.{leaf}").map_err(|_| NnError::NameTooLong)?;
    }
    Ok(n)
}

/// A name from format arguments (`name(format_args!("{p}.layer{i}"))`).
pub fn name(args: core::fmt::Arguments<'_>) -> Result<Name, NnError> {
    let mut n = Name::new();
    n.write_fmt(args).map_err(|_| NnError::NameTooLong)?;
    Ok(n)
}

/// `prefix.index` as a name.
pub fn join_index(prefix: &str, index: usize) -> Result<Name, NnError> {
    let mut n = Name::new();
    write!(n, "{prefix}.{index}").map_err(|_| NnError::NameTooLong)?;
    Ok(n)
}

impl<Id: Copy> Registry<Id> {
    /// Registers `prefix.leaf` on `g` (a frozen buffer for `Kind::Buffer`).
    pub fn add<G: Graph<Id = Id>>(&mut self, g: &mut G, prefix: &str, leaf: &str, shape: Shape, kind: Kind, init: Init) -> Result<Id, NnError> {
        let name = join(prefix, leaf)?;
        if self.entries.iter().any(|e| e.name == name) {
            return Err(NnError::DuplicateName);
        }
        let mut id = g.param(shape)?;
        if kind == Kind::Buffer {
            id = g.freeze(id)?;
        }
        self.entries.push(Entry { name, id, shape, kind, init }).map_err(|_| NnError::TooManyTensors)?;
        Ok(id)
    }

    /// Every tensor, in canonical order.
    pub fn entries(&self) -> &[Entry<Id>] {
        &self.entries
    }

    /// The entry called `name`.
    pub fn find(&self, name: &str) -> Option<&Entry<Id>> {
        self.entries.iter().find(|e| e.name.as_str() == name)
    }

    /// Trained elements (what `model.parameters()` counts).
    pub fn param_count(&self) -> usize {
        self.entries.iter().filter(|e| e.kind == Kind::Param).map(|e| e.shape.numel()).sum()
    }

    /// Every element, buffers included (what Adam's `param_len` covers).
    pub fn total_len(&self) -> usize {
        self.entries.iter().map(|e| e.shape.numel()).sum()
    }
}

impl Registry<TensorId> {
    /// Draws every tensor of a fresh model from `Pcg32::new(seed, 0)`, in
    /// canonical order.
    pub fn initialise<const N: usize>(&self, tape: &mut Tape<'_, N>, seed: u64) -> Result<(), NnError> {
        let mut rng = Pcg32::new(seed, 0);
        for e in self.entries.iter() {
            let d = e.shape.dims();
            let receptive = d.iter().skip(2).product::<usize>().max(1);
            let values = tape.value_mut(e.id)?;
            match e.init {
                Init::DefaultWeight | Init::DefaultBias { .. } => {
                    let fan_in = match e.init {
                        Init::DefaultBias { fan_in } => fan_in,
                        _ => d.get(1).copied().unwrap_or(1) * receptive,
                    };
                    let bound = 1.0 / libm::sqrtf(fan_in.max(1) as f32);
                    values.iter_mut().for_each(|v| *v = rng.uniform(-bound, bound));
                }
                Init::KaimingNormalFanOut => {
                    let fan_out = d.first().copied().unwrap_or(1) * receptive;
                    let std = libm::sqrtf(2.0 / fan_out.max(1) as f32);
                    values.iter_mut().for_each(|v| *v = std * rng.normal());
                }
                Init::Ones => values.fill(1.0),
                Init::Zeros => values.fill(0.0),
            }
        }
        Ok(())
    }
}
