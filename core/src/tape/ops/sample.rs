//! Bilinear sampling of an NCHW tensor at per-pixel coordinates in pixels
//! (`grid_sample` with align_corners = true), with gradients to both the
//! tensor and the coordinates.

use super::Out;
use crate::kernels::sample::{grid_sample_backward_par, grid_sample_forward_par, GridSampleParams, SamplePadding};
use crate::tape::node::{Op, Shape};
use crate::tape::{Tape, TapeError, TensorId};

impl<'a, const N: usize> Tape<'a, N> {
    /// Samples `x [n, c, h, w]` at `coords [n, 2, ho, wo]` (channel 0 = x,
    /// channel 1 = y, pixels) into `[n, c, ho, wo]`.
    pub fn grid_sample(&mut self, x: TensorId, coords: TensorId, padding: SamplePadding) -> Result<TensorId, TapeError> {
        let (nx, nc) = (*self.node(x)?, *self.node(coords)?);
        let [n, c, h, w] = nx.shape.as_nchw()?;
        let [cn, two, ho, wo] = nc.shape.as_nchw()?;
        if cn != n || two != 2 {
            return Err(TapeError::ShapeMismatch);
        }
        let p = GridSampleParams { n, c, h, w, ho, wo, padding };
        p.lengths()?;
        let (sx, sc) = (nx.value, nc.value);
        let exec = self.executor();
        self.push_activation(Op::GridSample { x, coords, p }, Shape::nchw(n, c, ho, wo), &[x, coords], 0, 0, |r, out, _, _| {
            Ok(grid_sample_forward_par(exec, &p, r.get(sx)?, r.get(sc)?, out)?)
        })
    }
}

pub(crate) fn backward<const N: usize>(tape: &mut Tape<'_, N>, op: Op, out: Out) -> Result<(), TapeError> {
    let Op::GridSample { x, coords, p } = op else { return Err(TapeError::Internal) };
    let g = out.grad;
    let (vx, vc) = (tape.spans(x)?.0, tape.spans(coords)?.0);
    let exec = tape.executor();
    tape.accumulate(x, 0, |r, dx, _| Ok(grid_sample_backward_par(exec, &p, r.get(vx)?, r.get(vc)?, r.get(g)?, Some(dx), None)?))?;
    tape.accumulate(coords, 0, |r, dc, _| Ok(grid_sample_backward_par(exec, &p, r.get(vx)?, r.get(vc)?, r.get(g)?, None, Some(dc))?))
}
