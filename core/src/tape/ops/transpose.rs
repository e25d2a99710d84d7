//! Matrix transpose `[m, n] -> [n, m]` (a copy; backward transposes back).
//! The Gauss-Newton layer forms `J J^T` products with it.

use super::Out;
use crate::tape::node::{Op, Shape};
use crate::tape::{Tape, TapeError, TensorId};

/// `dst[j, i] (+)= src[i, j]` for row-major `src [m, n]`.
fn transpose_into(src: &[f32], m: usize, n: usize, dst: &mut [f32], add: bool) -> Result<(), TapeError> {
    if src.len() != m * n || dst.len() != m * n {
        return Err(TapeError::Internal);
    }
    for (i, row) in src.chunks_exact(n.max(1)).enumerate() {
        for (j, &v) in row.iter().enumerate() {
            let d = dst.get_mut(j * m + i).ok_or(TapeError::Internal)?;
            *d = if add { *d + v } else { v };
        }
    }
    Ok(())
}

impl<'a, const N: usize> Tape<'a, N> {
    /// `x^T` of a rank-2 `x [m, n]`: `[n, m]`.
    pub fn transpose(&mut self, x: TensorId) -> Result<TensorId, TapeError> {
        let nx = *self.node(x)?;
        let [m, n] = nx.shape.as_matrix()?;
        let sx = nx.value;
        self.push_activation(Op::Transpose { x }, Shape::matrix(n, m), &[x], 0, 0, |r, out, _, _| transpose_into(r.get(sx)?, m, n, out, false))
    }
}

pub(crate) fn backward<const N: usize>(tape: &mut Tape<'_, N>, op: Op, out: Out) -> Result<(), TapeError> {
    let Op::Transpose { x } = op else { return Err(TapeError::Internal) };
    let [n, m] = out.shape.as_matrix()?;
    let g = out.grad;
    tape.accumulate(x, 0, |r, gx, _| transpose_into(r.get(g)?, n, m, gx, true))
}
