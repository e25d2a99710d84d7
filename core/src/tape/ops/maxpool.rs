//! Max pooling (`max_pool2d(k, stride, padding)`, the ResNet stem). Nothing
//! is saved: backward recomputes each window's winner from the input.

use super::Out;
use crate::kernels::maxpool::{max_pool_backward_par, max_pool_forward_par, MaxPoolParams};
use crate::kernels::pool::Planes;
use crate::tape::node::{Op, Shape};
use crate::tape::{Tape, TapeError, TensorId};

impl<'a, const N: usize> Tape<'a, N> {
    /// `max_pool2d(x, k, stride, pad)` over an NCHW tensor (padding is -inf).
    pub fn max_pool2d(&mut self, x: TensorId, k: usize, stride: usize, pad: usize) -> Result<TensorId, TapeError> {
        let nx = *self.node(x)?;
        let [n, c, h, w] = nx.shape.as_nchw()?;
        let p = MaxPoolParams { planes: Planes { count: n.saturating_mul(c), h, w }, k, stride, pad };
        let o = p.out()?;
        let sx = nx.value;
        let exec = self.executor();
        self.push_activation(Op::MaxPool2d { x, p }, Shape::nchw(n, c, o.h, o.w), &[x], 0, 0, |r, out, _, _| Ok(max_pool_forward_par(exec, &p, r.get(sx)?, out)?))
    }
}

pub(crate) fn backward<const N: usize>(tape: &mut Tape<'_, N>, op: Op, out: Out) -> Result<(), TapeError> {
    let Op::MaxPool2d { x, p } = op else { return Err(TapeError::Internal) };
    let (g, vx) = (out.grad, tape.spans(x)?.0);
    let exec = tape.executor();
    tape.accumulate(x, 0, |r, dx, _| Ok(max_pool_backward_par(exec, &p, r.get(vx)?, r.get(g)?, dx)?))
}
