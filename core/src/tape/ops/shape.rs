//! Channel concat and channel slice (dim 1 of a rank >= 2 tensor), and
//! reshape (same elements, new shape; a copy, so every node keeps owning
//! its own buffer).

use super::Out;
use crate::tape::node::{Op, Shape, MAX_CONCAT};
use crate::tape::{Span, Tape, TapeError, TensorId};

/// `(outer, channels, inner)` of a rank >= 2 shape split at dim 1.
fn split(s: Shape) -> Result<(usize, usize, usize), TapeError> {
    let d = s.dims();
    if d.len() < 2 {
        return Err(TapeError::ShapeMismatch);
    }
    Ok((d[0], d[1], d.iter().skip(2).product()))
}

impl<'a, const N: usize> Tape<'a, N> {
    /// Concatenation along dim 1 of 1 to 4 tensors that agree elsewhere.
    pub fn concat(&mut self, parts: &[TensorId]) -> Result<TensorId, TapeError> {
        if parts.is_empty() || parts.len() > MAX_CONCAT {
            return Err(TapeError::BadParam);
        }
        let first = self.node(parts[0])?.shape;
        let (outer, _, inner) = split(first)?;
        let mut spans = [(Span::EMPTY, 0usize); MAX_CONCAT];
        let mut ids = [parts[0]; MAX_CONCAT];
        let mut total = 0usize;
        for (i, &p) in parts.iter().enumerate() {
            let n = *self.node(p)?;
            let (o, c, inn) = split(n.shape)?;
            let same_rest = n.shape.rank() == first.rank() && n.shape.dims().iter().zip(first.dims()).enumerate().all(|(d, (a, b))| d == 1 || a == b);
            if o != outer || inn != inner || !same_rest {
                return Err(TapeError::ShapeMismatch);
            }
            spans[i] = (n.value, c);
            ids[i] = p;
            total += c;
        }
        let mut dims = [0usize; 4];
        dims[..first.rank()].copy_from_slice(first.dims());
        dims[1] = total;
        let shape = Shape::new(&dims[..first.rank()])?;
        let count = parts.len();
        self.push_activation(Op::Concat { inputs: ids, count: count as u8 }, shape, parts, 0, 0, |r, out, _, _| {
            let mut o = 0usize;
            for b in 0..outer {
                for &(s, c) in spans.iter().take(count) {
                    let src = r.get(s)?.get(b * c * inner..(b + 1) * c * inner).ok_or(TapeError::Internal)?;
                    out.get_mut(o..o + src.len()).ok_or(TapeError::Internal)?.copy_from_slice(src);
                    o += src.len();
                }
            }
            Ok(())
        })
    }

    /// `x[:, start..start + len]`.
    pub fn slice_channels(&mut self, x: TensorId, start: usize, len: usize) -> Result<TensorId, TapeError> {
        let n = *self.node(x)?;
        let (outer, c, inner) = split(n.shape)?;
        if len == 0 || start.checked_add(len).is_none_or(|e| e > c) {
            return Err(TapeError::BadParam);
        }
        let mut dims = [0usize; 4];
        dims[..n.shape.rank()].copy_from_slice(n.shape.dims());
        dims[1] = len;
        let shape = Shape::new(&dims[..n.shape.rank()])?;
        let sx = n.value;
        self.push_activation(Op::SliceChannels { x, start, len }, shape, &[x], 0, 0, |r, out, _, _| {
            let src = r.get(sx)?;
            for b in 0..outer {
                let from = (b * c + start) * inner;
                let s = src.get(from..from + len * inner).ok_or(TapeError::Internal)?;
                out.get_mut(b * len * inner..(b + 1) * len * inner).ok_or(TapeError::Internal)?.copy_from_slice(s);
            }
            Ok(())
        })
    }
}

impl<'a, const N: usize> Tape<'a, N> {
    /// The same elements in row-major order under a new shape.
    pub fn reshape(&mut self, x: TensorId, shape: Shape) -> Result<TensorId, TapeError> {
        let n = *self.node(x)?;
        if n.shape.numel() != shape.numel() {
            return Err(TapeError::ShapeMismatch);
        }
        let sx = n.value;
        self.push_activation(Op::Reshape { x }, shape, &[x], 0, 0, |r, out, _, _| {
            out.copy_from_slice(r.get(sx)?);
            Ok(())
        })
    }
}

fn add_into(dst: &mut [f32], src: &[f32]) -> Result<(), TapeError> {
    if dst.len() != src.len() {
        return Err(TapeError::Internal);
    }
    for (d, &s) in dst.iter_mut().zip(src) {
        *d += s;
    }
    Ok(())
}

pub(crate) fn backward<const N: usize>(tape: &mut Tape<'_, N>, op: Op, out: Out) -> Result<(), TapeError> {
    let g = out.grad;
    if let Op::Reshape { x } = op {
        return tape.accumulate(x, 0, |r, gx, _| add_into(gx, r.get(g)?));
    }
    let (outer, total, inner) = split(out.shape)?;
    match op {
        Op::Concat { inputs, count } => {
            let mut offset = 0usize;
            for &p in inputs.iter().take(count as usize) {
                let c = split(tape.shape(p)?)?.1;
                let off = offset;
                tape.accumulate(p, 0, |r, gp, _| {
                    let gv = r.get(g)?;
                    for b in 0..outer {
                        let from = (b * total + off) * inner;
                        let s = gv.get(from..from + c * inner).ok_or(TapeError::Internal)?;
                        add_into(gp.get_mut(b * c * inner..(b + 1) * c * inner).ok_or(TapeError::Internal)?, s)?;
                    }
                    Ok(())
                })?;
                offset += c;
            }
            Ok(())
        }
        Op::SliceChannels { x, start, len } => {
            let c = split(tape.shape(x)?)?.1;
            tape.accumulate(x, 0, |r, gx, _| {
                let gv = r.get(g)?;
                for b in 0..outer {
                    let s = gv.get(b * len * inner..(b + 1) * len * inner).ok_or(TapeError::Internal)?;
                    let from = (b * c + start) * inner;
                    add_into(gx.get_mut(from..from + len * inner).ok_or(TapeError::Internal)?, s)?;
                }
                Ok(())
            })
        }
        _ => Err(TapeError::Internal),
    }
}
