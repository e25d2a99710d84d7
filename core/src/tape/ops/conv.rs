//! 2-D convolution (stride, zero or reflect padding, optional bias) over
//! NCHW tensors, through the im2col + GEMM kernels.
//!
//! Nothing is saved for backward: the column matrix is recomputed into
//! temporary workspace, which keeps the scratch a step needs close to the
//! activations alone.

use super::Out;
use crate::kernels::conv::{conv2d_backward, conv2d_forward_cut, conv2d_forward_onto, conv2d_forward_pack_len, conv2d_forward_scratch_len, conv2d_scratch_len, Columns, Conv2dParams, WeightPart};
use crate::kernels::gemm::PACK_LEN;
use crate::kernels::im2col::{ConvGeom, Padding};
use crate::tape::node::{Op, Shape};
use crate::tape::{Tape, TapeError, TensorId};

/// Options of [`Tape::conv2d`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ConvOptions {
    pub stride: usize,
    pub pad: usize,
    pub padding: Padding,
}

impl<'a, const N: usize> Tape<'a, N> {
    /// `conv2d(x [n, cin, h, w], w [cout, cin, kh, kw], b [cout]?)`.
    pub fn conv2d(&mut self, x: TensorId, w: TensorId, b: Option<TensorId>, opt: ConvOptions) -> Result<TensorId, TapeError> {
        let [_, cin, _, _] = self.shape(x)?.as_nchw()?;
        if self.shape(w)?.as_nchw()?[1] != cin {
            return Err(TapeError::ShapeMismatch);
        }
        self.conv2d_part(x, w, 0, b, opt)
    }

    /// `conv2d` over input channels `first .. first + cin` of a wider
    /// weight `w [cout, total, kh, kw]`, read in place (no copy of the
    /// part); its gradient lands in those channels of `w`'s.
    pub fn conv2d_part(&mut self, x: TensorId, w: TensorId, first: usize, b: Option<TensorId>, opt: ConvOptions) -> Result<TensorId, TapeError> {
        let (nx, nw) = (*self.node(x)?, *self.node(w)?);
        let (p, wp, first32) = part_params(nx.shape, nw.shape, first, opt)?;
        let cout = p.cout;
        let sb = match b {
            Some(b) => {
                let nb = *self.node(b)?;
                if nb.shape.dims() != [cout] {
                    return Err(TapeError::ShapeMismatch);
                }
                Some(nb.value)
            }
            None => None,
        };
        let shape = Shape::nchw(p.n, cout, p.geom.out_h(), p.geom.out_w());
        // The forward needs one band of columns; backward plans its own.
        let cut = self.columns();
        let cols_len = conv2d_forward_scratch_len(&p, cut);
        let work = cols_len + conv2d_forward_pack_len(&p, cut);
        let (sx, sw) = (nx.value, nw.value);
        let exec = self.executor();
        let mut inputs = [x, w, x];
        let count = if let Some(b) = b {
            inputs[2] = b;
            3
        } else {
            2
        };
        self.push_activation(Op::Conv2d { x, w, b, p, first: first32 }, shape, inputs.get(..count).unwrap_or(&[]), 0, work, |r, out, _, work| {
            let (cols, pack) = work.split_at_mut(cols_len);
            let bias = match sb {
                Some(s) => Some(r.get(s)?),
                None => None,
            };
            Ok(conv2d_forward_cut(exec, &p, r.get(sx)?, r.get(sw)?, wp, bias, out, cols, pack, cut)?)
        })
    }
}

impl<'a, const N: usize> Tape<'a, N> {
    /// `acc + conv2d(x, w's channels first..)` without bias, summed onto
    /// `acc` in the GEMM's order (`kernels::conv::conv2d_forward_onto`):
    /// `conv2d(concat([a, b]), w, bias)` is `conv2d_onto(conv2d_part(a, w,
    /// 0, bias), b, w, ca)` to the bit, forward and backward, and neither
    /// the concatenated input nor a copy of the weight's halves exists.
    /// `acc` has the convolution's output shape.
    pub fn conv2d_onto(&mut self, acc: TensorId, x: TensorId, w: TensorId, first: usize, opt: ConvOptions) -> Result<TensorId, TapeError> {
        let (na, nx, nw) = (*self.node(acc)?, *self.node(x)?, *self.node(w)?);
        let (p, wp, first32) = part_params(nx.shape, nw.shape, first, opt)?;
        let shape = Shape::nchw(p.n, p.cout, p.geom.out_h(), p.geom.out_w());
        if na.shape != shape {
            return Err(TapeError::ShapeMismatch);
        }
        let cut = self.columns();
        let cols_len = conv2d_forward_scratch_len(&p, cut);
        let work = cols_len + conv2d_forward_pack_len(&p, cut);
        let (sa, sx, sw) = (na.value, nx.value, nw.value);
        let exec = self.executor();
        // Under a liveness plan the output may be planned over `acc`'s span
        // (acc read by nothing later): it then already holds the sums'
        // starting values.
        let in_place = self.plan.is_some_and(|pl| self.nodes.len().checked_sub(self.params).is_some_and(|i| pl.aliased(i)));
        self.push_activation(Op::Conv2dOnto { acc, x, w, p, first: first32 }, shape, &[acc, x, w], 0, work, |r, out, _, work| {
            if !in_place {
                out.copy_from_slice(r.get(sa)?);
            }
            let (cols, pack) = work.split_at_mut(cols_len);
            Ok(conv2d_forward_onto(exec, &p, r.get(sx)?, r.get(sw)?, wp, out, cols, pack, cut)?)
        })
    }
}

impl<const N: usize> Tape<'_, N> {
    /// How convolutions cut their columns: lean under a liveness plan
    /// (inference's memory is its peak, which a convolution's workspace
    /// can set), fast otherwise. The bits are the same.
    fn columns(&self) -> Columns {
        if self.planned() {
            Columns::Lean
        } else {
            Columns::Fast
        }
    }
}

/// The convolution of `x [n, cin, h, w]` over channels `first .. first +
/// cin` of `w [cout, total, kh, kw]`: its parameters, the weight part, and
/// `first` as the node stores it.
fn part_params(xs: Shape, ws: Shape, first: usize, opt: ConvOptions) -> Result<(Conv2dParams, WeightPart, u32), TapeError> {
    let [n, cin, h, wd] = xs.as_nchw()?;
    let [cout, total, kh, kw] = ws.as_nchw()?;
    if first.checked_add(cin).is_none_or(|e| e > total) {
        return Err(TapeError::ShapeMismatch);
    }
    let geom = ConvGeom { cin, h, w: wd, kh, kw, stride: opt.stride, pad: opt.pad, padding: opt.padding };
    let p = Conv2dParams { n, cout, geom };
    p.check()?;
    Ok((p, WeightPart { first, total }, u32::try_from(first).map_err(|_| TapeError::BadParam)?))
}

pub(crate) fn backward<const N: usize>(tape: &mut Tape<'_, N>, op: Op, out: Out) -> Result<(), TapeError> {
    let (x, w, b, p, first) = match op {
        Op::Conv2d { x, w, b, p, first } => (x, w, b, p, first),
        Op::Conv2dOnto { acc, x, w, p, first } => {
            // d acc = dy: the sum continued from acc's values term by term.
            let g = out.grad;
            tape.accumulate(acc, 0, |r, da, _| {
                for (d, &v) in da.iter_mut().zip(r.get(g)?) {
                    *d += v;
                }
                Ok(())
            })?;
            (x, w, None, p, first)
        }
        _ => return Err(TapeError::Internal),
    };
    let wp = WeightPart { first: first as usize, total: tape.shape(w)?.as_nchw()?[1] };
    let g = out.grad;
    let (vx, vw) = (tape.spans(x)?.0, tape.spans(w)?.0);
    let cols = conv2d_scratch_len(&p);
    let work = cols + PACK_LEN;
    let exec = tape.executor();
    if let Some(b) = b {
        tape.accumulate(b, work, |r, db, work| {
            let (c, pack) = work.split_at_mut(cols);
            Ok(conv2d_backward(exec, &p, r.get(vx)?, r.get(vw)?, wp, r.get(g)?, None, None, Some(db), c, pack)?)
        })?;
    }
    tape.accumulate(w, work, |r, dw, work| {
        let (c, pack) = work.split_at_mut(cols);
        Ok(conv2d_backward(exec, &p, r.get(vx)?, r.get(vw)?, wp, r.get(g)?, None, Some(dw), None, c, pack)?)
    })?;
    tape.accumulate(x, work, |r, dx, work| {
        let (c, pack) = work.split_at_mut(cols);
        Ok(conv2d_backward(exec, &p, r.get(vx)?, r.get(vw)?, wp, r.get(g)?, Some(dx), None, None, c, pack)?)
    })
}
