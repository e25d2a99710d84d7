//! RAFT's correlation block (batch 1): the all-pairs volume, the pooled
//! pyramid and the `(2r + 1)^2` window lookup.
//!
//! As in RAFT, the pyramid is built once per image pair
//! ([`Tape::corr_pyramid`], a flat tensor holding every level) and looked up
//! once per refinement iteration ([`Tape::corr_lookup`]). Backward of the
//! pyramid folds the level gradients down in a temporary copy (the
//! pyramid's own gradient is read-only there), once for both features.

use super::Out;
use crate::kernels::corr::{
    copy_par, corr_block_backward_par, corr_block_forward_par, corr_lookup_backward_par, corr_lookup_forward_par, corr_volume_backward_par,
    corr_volume_forward, corr_volume_scratch_len, CorrGrads, CorrLookup, CorrShape,
};
use crate::kernels::gemm::PACK_LEN;
use crate::tape::node::{Op, Shape};
use crate::tape::{Tape, TapeError, TensorId, TwoGrads};

/// The correlation shape of two `[1, D, H, W]` feature maps.
fn corr_shape<const N: usize>(tape: &Tape<'_, N>, f1: TensorId, f2: TensorId) -> Result<CorrShape, TapeError> {
    let [n1, d1, h1, w1] = tape.shape(f1)?.as_nchw()?;
    let [n2, d2, h2, w2] = tape.shape(f2)?.as_nchw()?;
    if n1 != 1 || n2 != 1 || d1 != d2 {
        return Err(TapeError::ShapeMismatch);
    }
    Ok(CorrShape { d: d1, h1, w1, h2, w2 })
}

impl<'a, const N: usize> Tape<'a, N> {
    /// `vol[i*W + j, 0, y, x] = sum_d f1[0, d, i, j] f2[0, d, y, x] / sqrt(D)`
    /// for `f1, f2 [1, D, H, W]`: shape `[H1*W1, 1, H2, W2]`.
    pub fn corr_volume(&mut self, f1: TensorId, f2: TensorId) -> Result<TensorId, TapeError> {
        let s = corr_shape(self, f1, f2)?;
        let shape = Shape::nchw(s.h1.saturating_mul(s.w1), 1, s.h2, s.w2);
        let (a, b) = (self.node(f1)?.value, self.node(f2)?.value);
        self.push_activation(Op::CorrVolume { f1, f2, s }, shape, &[f1, f2], 0, PACK_LEN, |r, out, _, pack| {
            Ok(corr_volume_forward(&s, r.get(a)?, r.get(b)?, out, pack)?)
        })
    }

    /// The volume and its `levels - 1` average-pooled levels, stored level
    /// after level in one flat tensor (layout: `CorrShape::pyramid`).
    pub fn corr_pyramid(&mut self, f1: TensorId, f2: TensorId, levels: usize) -> Result<TensorId, TapeError> {
        let s = corr_shape(self, f1, f2)?;
        let p = s.pyramid(levels);
        p.check()?;
        let (a, b) = (self.node(f1)?.value, self.node(f2)?.value);
        let exec = self.executor();
        self.push_activation(Op::CorrPyramid { f1, f2, s, levels }, Shape::vector(p.len()), &[f1, f2], 0, PACK_LEN, |r, out, _, pack| {
            Ok(corr_block_forward_par(exec, &s, levels, r.get(a)?, r.get(b)?, out, pack)?)
        })
    }

    /// Window lookup of `pyramid` (from [`Tape::corr_pyramid`]) at `coords
    /// [1, 2, H, W]` (level-0 pixels, x then y) with radius `r`: output
    /// `[1, levels (2r+1)^2, H, W]` in RAFT's channel order.
    pub fn corr_lookup(&mut self, pyramid: TensorId, coords: TensorId, radius: usize) -> Result<TensorId, TapeError> {
        let op = *self.node(pyramid)?;
        let Op::CorrPyramid { s, levels, .. } = op.op else { return Err(TapeError::BadParam) };
        let [n, two, h, w] = self.shape(coords)?.as_nchw()?;
        if n != 1 || two != 2 || h != s.h1 || w != s.w1 {
            return Err(TapeError::ShapeMismatch);
        }
        let lk = CorrLookup { pyramid: s.pyramid(levels), radius };
        lk.lengths()?;
        let shape = Shape::nchw(1, lk.channels(), h, w);
        let (vp, vc) = (op.value, self.node(coords)?.value);
        let exec = self.executor();
        self.push_activation(Op::CorrLookup { pyramid, coords, lk }, shape, &[pyramid, coords], 0, 0, |r, out, _, _| {
            Ok(corr_lookup_forward_par(exec, &lk, r.get(vp)?, r.get(vc)?, out)?)
        })
    }
}

pub(crate) fn backward<const N: usize>(tape: &mut Tape<'_, N>, op: Op, out: Out) -> Result<(), TapeError> {
    let g = out.grad;
    match op {
        Op::CorrVolume { f1, f2, s } => {
            let (a, b) = (tape.spans(f1)?.0, tape.spans(f2)?.0);
            let sl = corr_volume_scratch_len(&s);
            let exec = tape.executor();
            tape.accumulate(f1, sl + PACK_LEN, |r, d1, work| {
                let (scratch, pack) = work.split_at_mut(sl);
                Ok(corr_volume_backward_par(exec, &s, r.get(a)?, r.get(b)?, r.get(g)?, Some(d1), None, scratch, pack)?)
            })?;
            tape.accumulate(f2, sl + PACK_LEN, |r, d2, work| {
                let (scratch, pack) = work.split_at_mut(sl);
                Ok(corr_volume_backward_par(exec, &s, r.get(a)?, r.get(b)?, r.get(g)?, None, Some(d2), scratch, pack)?)
            })
        }
        Op::CorrPyramid { f1, f2, s, levels } => {
            let (a, b) = (tape.spans(f1)?.0, tape.spans(f2)?.0);
            let (pl, sl) = (g.len, corr_volume_scratch_len(&s));
            let exec = tape.executor();
            tape.accumulate2(f1, f2, pl + sl + PACK_LEN, |r, grads, work| {
                let (dpyr, rest) = work.split_at_mut(pl);
                let (scratch, pack) = rest.split_at_mut(sl);
                copy_par(exec, r.get(g)?, dpyr)?;
                let grads = match grads {
                    TwoGrads::Each(d1, d2) => CorrGrads::Each(d1, d2),
                    TwoGrads::Same(d) => CorrGrads::Same(d),
                };
                Ok(corr_block_backward_par(exec, &s, levels, r.get(a)?, r.get(b)?, dpyr, grads, scratch, pack)?)
            })
        }
        Op::CorrLookup { pyramid, coords, lk } => {
            let (vp, vc) = (tape.spans(pyramid)?.0, tape.spans(coords)?.0);
            let exec = tape.executor();
            tape.accumulate(pyramid, 0, |r, dp, _| Ok(corr_lookup_backward_par(exec, &lk, r.get(vp)?, r.get(vc)?, r.get(g)?, Some(dp), None)?))?;
            tape.accumulate(coords, 0, |r, dc, _| Ok(corr_lookup_backward_par(exec, &lk, r.get(vp)?, r.get(vc)?, r.get(g)?, None, Some(dc))?))
        }
        _ => Err(TapeError::Internal),
    }
}
