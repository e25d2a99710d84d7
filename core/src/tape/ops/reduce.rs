//! Reductions to a scalar: sum, mean and the weighted sum `sum(x * w)`.

use super::Out;
use crate::kernels::reduce as k;
use crate::tape::node::{Op, Shape};
use crate::tape::{Tape, TapeError, TensorId};

/// The single value of a scalar gradient span.
fn scalar(values: &[f32]) -> Result<f32, TapeError> {
    values.first().copied().ok_or(TapeError::Internal)
}

fn write_scalar(out: &mut [f32], v: f32) -> Result<(), TapeError> {
    *out.first_mut().ok_or(TapeError::Internal)? = v;
    Ok(())
}

impl<'a, const N: usize> Tape<'a, N> {
    /// `sum(x)`, a scalar.
    pub fn sum(&mut self, x: TensorId) -> Result<TensorId, TapeError> {
        let sx = self.node(x)?.value;
        self.push_activation(Op::Sum { x }, Shape::scalar(), &[x], 0, 0, |r, out, _, _| write_scalar(out, k::sum(r.get(sx)?)))
    }

    /// `mean(x)`, a scalar.
    pub fn mean(&mut self, x: TensorId) -> Result<TensorId, TapeError> {
        let sx = self.node(x)?.value;
        self.push_activation(Op::Mean { x }, Shape::scalar(), &[x], 0, 0, |r, out, _, _| write_scalar(out, k::mean(r.get(sx)?)))
    }

    /// `sum(x * w)` over two tensors of the same shape, a scalar.
    pub fn weighted_sum(&mut self, x: TensorId, w: TensorId) -> Result<TensorId, TapeError> {
        let (nx, nw) = (*self.node(x)?, *self.node(w)?);
        if nx.shape != nw.shape {
            return Err(TapeError::ShapeMismatch);
        }
        let (sx, sw) = (nx.value, nw.value);
        self.push_activation(Op::WeightedSum { x, w }, Shape::scalar(), &[x, w], 0, 0, |r, out, _, _| {
            write_scalar(out, k::weighted_sum(r.get(sx)?, r.get(sw)?)?)
        })
    }
}

pub(crate) fn backward<const N: usize>(tape: &mut Tape<'_, N>, op: Op, out: Out) -> Result<(), TapeError> {
    let g = out.grad;
    match op {
        Op::Sum { x } => tape.accumulate(x, 0, |r, gx, _| {
            k::fill_grad(scalar(r.get(g)?)?, 1.0, gx);
            Ok(())
        }),
        Op::Mean { x } => tape.accumulate(x, 0, |r, gx, _| {
            let n = gx.len().max(1) as f32;
            k::fill_grad(scalar(r.get(g)?)?, 1.0 / n, gx);
            Ok(())
        }),
        Op::WeightedSum { x, w } => {
            let (vx, vw) = (tape.spans(x)?.0, tape.spans(w)?.0);
            tape.accumulate(x, 0, |r, gx, _| Ok(k::weighted_sum_grad(scalar(r.get(g)?)?, r.get(vw)?, gx)?))?;
            tape.accumulate(w, 0, |r, gw, _| Ok(k::weighted_sum_grad(scalar(r.get(g)?)?, r.get(vx)?, gw)?))
        }
        _ => Err(TapeError::Internal),
    }
}
