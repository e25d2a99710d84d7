//! Leaves made from inside the tape: a detached copy of a tensor (PyTorch's
//! `.detach()`, a new input that carries no gradient path) and constants
//! filled in place (coordinate grids, ones), so a caller needs no buffer of
//! its own to build them.

use crate::tape::node::{Op, Role, Shape};
use crate::tape::{Tape, TapeError, TensorId};

impl<'a, const N: usize> Tape<'a, N> {
    /// A copy of `x` that is an input of this step: nothing before it
    /// receives a gradient through it.
    pub fn detach(&mut self, x: TensorId) -> Result<TensorId, TapeError> {
        let nx = *self.node(x)?;
        let sx = nx.value;
        self.push_op(Op::Leaf, nx.shape, false, Role::Input, 0, 0, |r, out, _, _| {
            out.copy_from_slice(r.get(sx)?);
            Ok(())
        })
    }

    /// A constant input whose values `fill(out)` writes (it gets the
    /// zero-initialised buffer).
    pub fn input_with(&mut self, shape: Shape, fill: impl FnOnce(&mut [f32])) -> Result<TensorId, TapeError> {
        self.push_op(Op::Leaf, shape, false, Role::Input, 0, 0, |_, out, _, _| {
            out.fill(0.0);
            fill(out);
            Ok(())
        })
    }

    /// A constant input with every value `v`.
    pub fn input_full(&mut self, shape: Shape, v: f32) -> Result<TensorId, TapeError> {
        self.input_with(shape, |out| out.fill(v))
    }
}
