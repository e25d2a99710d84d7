//! The fused Schur-complement reduction of block-arrow normal equations and
//! the depth back-substitution (`crate::kernels::schur` has the formulas and
//! the Jacobian-stack layout). Fused because the unfused graph needs a
//! dozen `[6F, HW]` intermediates and two `[6F, HW] x [HW, 6F]` products.

use super::Out;
use crate::kernels::schur::{self as k, BackGrads, SchurGrads, SchurShape};
use crate::tape::node::{Op, Shape};
use crate::tape::{Tape, TapeError, TensorId};

impl<'a, const N: usize> Tape<'a, N> {
    fn schur_shape(&self, jac: TensorId, hdd: TensorId, gd: TensorId, frames: usize) -> Result<SchurShape, TapeError> {
        let pixels = self.shape(hdd)?.numel();
        let s = SchurShape { frames, pixels };
        s.check(self.shape(jac)?.numel(), pixels, self.shape(gd)?.numel())?;
        Ok(s)
    }

    /// `[S | g]` (`[6F, 6F + 1]`) from the Jacobian stack `jac` (`8 F HW`
    /// elements), the damped depth diagonal `hdd` and depth gradient `gd`
    /// (`HW` each); `lambda` and `epsilon` damp the pose diagonal.
    pub fn schur_reduce(&mut self, jac: TensorId, hdd: TensorId, gd: TensorId, frames: usize, lambda: f32, epsilon: f32) -> Result<TensorId, TapeError> {
        let s = self.schur_shape(jac, hdd, gd, frames)?;
        let n = s.n();
        let (sj, sh, sg) = (self.node(jac)?.value, self.node(hdd)?.value, self.node(gd)?.value);
        self.push_activation(Op::SchurReduce { jac, hdd, gd, s, lambda, epsilon }, Shape::matrix(n, n + 1), &[jac, hdd, gd], 0, 0, |r, out, _, _| {
            Ok(k::schur_reduce(&s, lambda, epsilon, r.get(sj)?, r.get(sh)?, r.get(sg)?, out)?)
        })
    }

    /// `drho_p = -(gd_p + sum_a v_a dx_a) / hdd_p` for the pose step `dx`
    /// (`6F` elements): `[HW]`.
    pub fn back_substitute(&mut self, jac: TensorId, hdd: TensorId, gd: TensorId, dx: TensorId, frames: usize) -> Result<TensorId, TapeError> {
        let s = self.schur_shape(jac, hdd, gd, frames)?;
        if self.shape(dx)?.numel() != s.n() {
            return Err(TapeError::ShapeMismatch);
        }
        let (sj, sh, sg, sx) = (self.node(jac)?.value, self.node(hdd)?.value, self.node(gd)?.value, self.node(dx)?.value);
        self.push_activation(Op::BackSubstitute { jac, hdd, gd, dx, s }, Shape::vector(s.pixels), &[jac, hdd, gd, dx], 0, 0, |r, out, _, _| {
            Ok(k::back_substitute(&s, r.get(sj)?, r.get(sh)?, r.get(sg)?, r.get(sx)?, out)?)
        })
    }
}

pub(crate) fn backward<const N: usize>(tape: &mut Tape<'_, N>, op: Op, out: Out) -> Result<(), TapeError> {
    let g = out.grad;
    match op {
        Op::SchurReduce { jac, hdd, gd, s, lambda, .. } => {
            let (sj, sh, sg) = (tape.spans(jac)?.0, tape.spans(hdd)?.0, tape.spans(gd)?.0);
            tape.accumulate(jac, 0, |r, d, _| {
                let grads = SchurGrads { jac: Some(d), hdd: None, gd: None };
                Ok(k::schur_reduce_backward(&s, lambda, r.get(sj)?, r.get(sh)?, r.get(sg)?, r.get(g)?, grads)?)
            })?;
            tape.accumulate(hdd, 0, |r, d, _| {
                let grads = SchurGrads { jac: None, hdd: Some(d), gd: None };
                Ok(k::schur_reduce_backward(&s, lambda, r.get(sj)?, r.get(sh)?, r.get(sg)?, r.get(g)?, grads)?)
            })?;
            tape.accumulate(gd, 0, |r, d, _| {
                let grads = SchurGrads { jac: None, hdd: None, gd: Some(d) };
                Ok(k::schur_reduce_backward(&s, lambda, r.get(sj)?, r.get(sh)?, r.get(sg)?, r.get(g)?, grads)?)
            })
        }
        Op::BackSubstitute { jac, hdd, gd, dx, s } => {
            let (sj, sh, sg, sx, y) = (tape.spans(jac)?.0, tape.spans(hdd)?.0, tape.spans(gd)?.0, tape.spans(dx)?.0, out.value);
            for which in 0..4 {
                let target = [jac, hdd, gd, dx][which];
                tape.accumulate(target, 0, |r, d, _| {
                    let mut grads = BackGrads { jac: None, hdd: None, gd: None, dx: None };
                    match which {
                        0 => grads.jac = Some(d),
                        1 => grads.hdd = Some(d),
                        2 => grads.gd = Some(d),
                        _ => grads.dx = Some(d),
                    }
                    Ok(k::back_substitute_backward(&s, r.get(sj)?, r.get(sh)?, r.get(sg)?, r.get(sx)?, r.get(y)?, r.get(g)?, grads)?)
                })?;
            }
            Ok(())
        }
        _ => Err(TapeError::Internal),
    }
}
