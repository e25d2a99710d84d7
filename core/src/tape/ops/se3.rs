//! The left-multiplied SE(3) pose update `T' = exp(xi^) T` over a batch of
//! poses (`crate::kernels::se3` has the formulas and conventions).

use super::Out;
use crate::kernels::se3 as k;
use crate::tape::node::{Op, Shape};
use crate::tape::{Tape, TapeError, TensorId};

impl<'a, const N: usize> Tape<'a, N> {
    /// `exp(xi[f]^) pose[f]` for `xi [F, 6]` (translation first) and
    /// `pose [F, 12]` (row-major `[R | t]`): `[F, 12]`.
    pub fn se3_left_update(&mut self, xi: TensorId, pose: TensorId) -> Result<TensorId, TapeError> {
        let (nx, np) = (*self.node(xi)?, *self.node(pose)?);
        let [f, six] = nx.shape.as_matrix()?;
        let [fp, twelve] = np.shape.as_matrix()?;
        if six != 6 || twelve != 12 || f != fp {
            return Err(TapeError::ShapeMismatch);
        }
        let (sx, sp) = (nx.value, np.value);
        self.push_activation(Op::Se3LeftUpdate { xi, pose }, Shape::matrix(f, 12), &[xi, pose], 0, 0, |r, out, _, _| {
            Ok(k::se3_left_update(f, r.get(sx)?, r.get(sp)?, out)?)
        })
    }
}

pub(crate) fn backward<const N: usize>(tape: &mut Tape<'_, N>, op: Op, out: Out) -> Result<(), TapeError> {
    let Op::Se3LeftUpdate { xi, pose } = op else { return Err(TapeError::Internal) };
    let f = out.shape.as_matrix()?[0];
    let (sx, sp, g) = (tape.spans(xi)?.0, tape.spans(pose)?.0, out.grad);
    tape.accumulate(xi, 0, |r, d, _| Ok(k::se3_left_update_grad_xi(f, r.get(sx)?, r.get(sp)?, r.get(g)?, d)?))?;
    tape.accumulate(pose, 0, |r, d, _| Ok(k::se3_left_update_grad_pose(f, r.get(sx)?, r.get(sp)?, r.get(g)?, d)?))
}
