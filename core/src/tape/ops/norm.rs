//! Instance normalisation (no affine, biased variance, as
//! `F.instance_norm`). The per-plane mean and inverse std are saved for
//! backward (2 values per plane).

use super::Out;
use crate::kernels::norm::{instance_norm_backward_par, instance_norm_forward_par};
use crate::kernels::pool::Planes;
use crate::tape::node::Op;
use crate::tape::{Tape, TapeError, TensorId};

impl<'a, const N: usize> Tape<'a, N> {
    /// Normalises every `(n, c)` plane of an NCHW tensor.
    pub fn instance_norm(&mut self, x: TensorId, eps: f32) -> Result<TensorId, TapeError> {
        let nx = *self.node(x)?;
        let [n, c, h, w] = nx.shape.as_nchw()?;
        let planes = Planes { count: n.saturating_mul(c), h, w };
        let sx = nx.value;
        let exec = self.executor();
        self.push_activation(Op::InstanceNorm { x, eps }, nx.shape, &[x], 2usize.saturating_mul(n).saturating_mul(c), 0, |r, out, saved, _| {
            Ok(instance_norm_forward_par(exec, planes, eps, r.get(sx)?, out, saved)?)
        })
    }
}

pub(crate) fn backward<const N: usize>(tape: &mut Tape<'_, N>, op: Op, out: Out) -> Result<(), TapeError> {
    let Op::InstanceNorm { x, .. } = op else { return Err(TapeError::Internal) };
    let [n, c, h, w] = out.shape.as_nchw()?;
    let planes = Planes { count: n.saturating_mul(c), h, w };
    let (y, g, stats) = (out.value, out.grad, out.saved);
    let exec = tape.executor();
    tape.accumulate(x, 0, |r, dx, _| Ok(instance_norm_backward_par(exec, planes, r.get(y)?, r.get(stats)?, r.get(g)?, dx)?))
}
