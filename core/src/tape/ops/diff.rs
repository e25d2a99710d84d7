//! Forward differences between neighbouring pixels (`diff_x`, `diff_y`) of
//! an NCHW tensor: the spatial gradients of smoothness losses
//! (`crate::kernels::diff` has the arithmetic).

use super::Out;
use crate::kernels::diff::{diff_backward_par, diff_forward_par, diff_shape, DiffAxis};
use crate::kernels::pool::Planes;
use crate::tape::node::{Op, Shape};
use crate::tape::{Tape, TapeError, TensorId};

fn planes_of(s: Shape) -> Result<(usize, usize, Planes), TapeError> {
    let [n, c, h, w] = s.as_nchw()?;
    Ok((n, c, Planes { count: n.saturating_mul(c), h, w }))
}

impl<'a, const N: usize> Tape<'a, N> {
    /// `x[..., 1:] - x[..., :-1]` along `axis` of `x [n, c, h, w]`:
    /// `[n, c, h, w - 1]` (X) or `[n, c, h - 1, w]` (Y). A dimension below 2
    /// is `Pool(TooSmall)`.
    pub fn diff(&mut self, x: TensorId, axis: DiffAxis) -> Result<TensorId, TapeError> {
        let nx = *self.node(x)?;
        let (n, c, p) = planes_of(nx.shape)?;
        let o = diff_shape(p, axis)?;
        let sx = nx.value;
        let exec = self.executor();
        self.push_activation(Op::Diff { x, axis }, Shape::nchw(n, c, o.h, o.w), &[x], 0, 0, |r, out, _, _| Ok(diff_forward_par(exec, p, axis, r.get(sx)?, out)?))
    }

    /// [`Tape::diff`] along x (width shrinks by one).
    pub fn diff_x(&mut self, x: TensorId) -> Result<TensorId, TapeError> {
        self.diff(x, DiffAxis::X)
    }

    /// [`Tape::diff`] along y (height shrinks by one).
    pub fn diff_y(&mut self, x: TensorId) -> Result<TensorId, TapeError> {
        self.diff(x, DiffAxis::Y)
    }
}

pub(crate) fn backward<const N: usize>(tape: &mut Tape<'_, N>, op: Op, out: Out) -> Result<(), TapeError> {
    let Op::Diff { x, axis } = op else { return Err(TapeError::Internal) };
    let (_, _, p) = planes_of(tape.shape(x)?)?;
    let g = out.grad;
    let exec = tape.executor();
    tape.accumulate(x, 0, |r, dx, _| Ok(diff_backward_par(exec, p, axis, r.get(g)?, dx)?))
}
