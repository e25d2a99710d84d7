//! Masked selection `y = mask != 0 ? x : fill`, elementwise, with a mask of
//! the same shape (a constant: it gets no gradient).
//!
//! Why an op and not `x * mask`: a masked-out `x` may be NaN or infinite
//! (a point behind the camera, an inverse depth of 0), and `NaN * 0` is NaN.
//! `select` never reads a masked-out value into its output or its gradient.

use super::Out;
use crate::exec::for_each_range;
use crate::tape::node::Op;
use crate::tape::{Tape, TapeError, TensorId};

impl<'a, const N: usize> Tape<'a, N> {
    /// `mask[i] != 0 ? x[i] : fill` (same shapes). The gradient flows to `x`
    /// where the mask is set, nowhere else; `mask` receives none.
    pub fn select(&mut self, x: TensorId, mask: TensorId, fill: f32) -> Result<TensorId, TapeError> {
        let (nx, nm) = (*self.node(x)?, *self.node(mask)?);
        if nx.shape != nm.shape {
            return Err(TapeError::ShapeMismatch);
        }
        let (sx, sm) = (nx.value, nm.value);
        let exec = self.executor();
        self.push_activation(Op::Select { x, mask, fill }, nx.shape, &[x], 0, 0, |r, out, _, _| {
            let (xs, ms) = (r.get(sx)?, r.get(sm)?);
            for_each_range(exec, out, 1, &|start, part| {
                for ((o, &v), &m) in part.iter_mut().zip(&xs[start..]).zip(&ms[start..]) {
                    *o = if m != 0.0 { v } else { fill };
                }
            });
            Ok(())
        })
    }
}

pub(crate) fn backward<const N: usize>(tape: &mut Tape<'_, N>, op: Op, out: Out) -> Result<(), TapeError> {
    let Op::Select { x, mask, .. } = op else { return Err(TapeError::Internal) };
    let sm = tape.spans(mask)?.0;
    let g = out.grad;
    let exec = tape.executor();
    tape.accumulate(x, 0, |r, gx, _| {
        let (gs, ms) = (r.get(g)?, r.get(sm)?);
        for_each_range(exec, gx, 1, &|start, part| {
            for ((d, &gv), &m) in part.iter_mut().zip(&gs[start..]).zip(&ms[start..]) {
                if m != 0.0 {
                    *d += gv;
                }
            }
        });
        Ok(())
    })
}
