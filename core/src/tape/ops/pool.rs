//! Resampling of NCHW planes: 2x2 average pool, nearest x2 upsample and
//! bilinear resize (align_corners true or false).

use super::Out;
use crate::kernels::pool::{avg_pool2_backward_par, avg_pool2_forward_par, avg_pool2_shape, upsample_nearest2_backward_par, upsample_nearest2_forward_par, upsample_nearest2_shape, Planes};
use crate::kernels::resize::{resize_bilinear_backward_par, resize_bilinear_forward_par};
use crate::tape::node::{Op, Shape};
use crate::tape::{Tape, TapeError, TensorId};

fn planes_of(s: Shape) -> Result<(usize, usize, Planes), TapeError> {
    let [n, c, h, w] = s.as_nchw()?;
    Ok((n, c, Planes { count: n.saturating_mul(c), h, w }))
}

impl<'a, const N: usize> Tape<'a, N> {
    /// `avg_pool2d(x, 2, stride 2)`, floor (odd sizes drop the last row/col).
    pub fn avg_pool2(&mut self, x: TensorId) -> Result<TensorId, TapeError> {
        let nx = *self.node(x)?;
        let (n, c, p) = planes_of(nx.shape)?;
        let o = avg_pool2_shape(p);
        let sx = nx.value;
        let exec = self.executor();
        self.push_activation(Op::AvgPool2 { x }, Shape::nchw(n, c, o.h, o.w), &[x], 0, 0, |r, out, _, _| Ok(avg_pool2_forward_par(exec, p, r.get(sx)?, out)?))
    }

    /// Nearest-neighbour upsampling by 2: `[n, c, 2h, 2w]`.
    pub fn upsample_nearest2(&mut self, x: TensorId) -> Result<TensorId, TapeError> {
        let nx = *self.node(x)?;
        let (n, c, p) = planes_of(nx.shape)?;
        let o = upsample_nearest2_shape(p);
        let sx = nx.value;
        let exec = self.executor();
        self.push_activation(Op::UpsampleNearest2 { x }, Shape::nchw(n, c, o.h, o.w), &[x], 0, 0, |r, out, _, _| {
            Ok(upsample_nearest2_forward_par(exec, p, r.get(sx)?, out)?)
        })
    }

    /// `interpolate(x, size = (out_h, out_w), mode = "bilinear", align_corners)`.
    pub fn resize_bilinear(&mut self, x: TensorId, out_h: usize, out_w: usize, align_corners: bool) -> Result<TensorId, TapeError> {
        let nx = *self.node(x)?;
        let (n, c, p) = planes_of(nx.shape)?;
        let sx = nx.value;
        let exec = self.executor();
        self.push_activation(Op::ResizeBilinear { x, out_h, out_w, align_corners }, Shape::nchw(n, c, out_h, out_w), &[x], 0, 0, |r, out, _, _| {
            Ok(resize_bilinear_forward_par(exec, p, out_h, out_w, align_corners, r.get(sx)?, out)?)
        })
    }
}

pub(crate) fn backward<const N: usize>(tape: &mut Tape<'_, N>, op: Op, out: Out) -> Result<(), TapeError> {
    let g = out.grad;
    match op {
        Op::AvgPool2 { x } => {
            let (_, _, p) = planes_of(tape.shape(x)?)?;
            let exec = tape.executor();
            tape.accumulate(x, 0, |r, dx, _| Ok(avg_pool2_backward_par(exec, p, r.get(g)?, dx)?))
        }
        Op::UpsampleNearest2 { x } => {
            let (_, _, p) = planes_of(tape.shape(x)?)?;
            let exec = tape.executor();
            tape.accumulate(x, 0, |r, dx, _| Ok(upsample_nearest2_backward_par(exec, p, r.get(g)?, dx)?))
        }
        Op::ResizeBilinear { x, out_h, out_w, align_corners } => {
            let (_, _, p) = planes_of(tape.shape(x)?)?;
            let exec = tape.executor();
            tape.accumulate(x, 0, |r, dx, _| Ok(resize_bilinear_backward_par(exec, p, out_h, out_w, align_corners, r.get(g)?, dx)?))
        }
        _ => Err(TapeError::Internal),
    }
}
