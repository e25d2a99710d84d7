//! Matrix product (through the deterministic GEMM) and the small dense
//! solve `x = A^{-1} b` (A up to 24x24).

use super::Out;
use crate::kernels::gemm::{gemm, MatRef, PACK_LEN};
use crate::kernels::linalg as k;
use crate::tape::node::{Op, Shape};
use crate::tape::{Tape, TapeError, TensorId};

impl<'a, const N: usize> Tape<'a, N> {
    /// `a [m, k] @ b [k, n] -> [m, n]`.
    pub fn matmul(&mut self, a: TensorId, b: TensorId) -> Result<TensorId, TapeError> {
        let (na, nb) = (*self.node(a)?, *self.node(b)?);
        let [m, ka] = na.shape.as_matrix()?;
        let [kb, n] = nb.shape.as_matrix()?;
        if ka != kb {
            return Err(TapeError::ShapeMismatch);
        }
        let (sa, sb) = (na.value, nb.value);
        self.push_activation(Op::MatMul { a, b }, Shape::matrix(m, n), &[a, b], 0, PACK_LEN, |r, out, _, pack| {
            Ok(gemm(MatRef::row_major(r.get(sa)?, m, ka), MatRef::row_major(r.get(sb)?, kb, n), out, n, false, pack)?)
        })
    }

    /// `x = A^{-1} b` for `A [n, n]` (n <= 24, LU with partial pivoting) and
    /// `b [n, m]`. A singular `A` is `Kernel(Singular)`.
    pub fn solve(&mut self, a: TensorId, b: TensorId) -> Result<TensorId, TapeError> {
        let (na, nb) = (*self.node(a)?, *self.node(b)?);
        let [n, n2] = na.shape.as_matrix()?;
        let [nr, m] = nb.shape.as_matrix()?;
        if n != n2 || nr != n {
            return Err(TapeError::ShapeMismatch);
        }
        let (sa, sb) = (na.value, nb.value);
        self.push_activation(Op::Solve { a, b }, Shape::matrix(n, m), &[a, b], 0, 0, |r, out, _, _| {
            Ok(k::solve(r.get(sa)?, n, r.get(sb)?, m, out)?)
        })
    }
}

pub(crate) fn backward<const N: usize>(tape: &mut Tape<'_, N>, op: Op, out: Out) -> Result<(), TapeError> {
    let g = out.grad;
    match op {
        Op::MatMul { a, b } => {
            let [m, kk] = tape.shape(a)?.as_matrix()?;
            let n = tape.shape(b)?.as_matrix()?[1];
            let (va, vb) = (tape.spans(a)?.0, tape.spans(b)?.0);
            // dA += g [m, n] @ B^T [n, k]
            tape.accumulate(a, PACK_LEN, |r, ga, pack| {
                let gm = MatRef::row_major(r.get(g)?, m, n);
                let bt = MatRef::row_major(r.get(vb)?, kk, n).t();
                Ok(gemm(gm, bt, ga, kk, true, pack)?)
            })?;
            // dB += A^T [k, m] @ g [m, n]
            tape.accumulate(b, PACK_LEN, |r, gb, pack| {
                let at = MatRef::row_major(r.get(va)?, m, kk).t();
                let gm = MatRef::row_major(r.get(g)?, m, n);
                Ok(gemm(at, gm, gb, n, true, pack)?)
            })
        }
        Op::Solve { a, b } => {
            let [n, m] = out.shape.as_matrix()?;
            let (va, vx) = (tape.spans(a)?.0, out.value);
            tape.accumulate(a, 0, |r, ga, _| Ok(k::solve_grad_a(r.get(va)?, n, m, r.get(vx)?, r.get(g)?, ga)?))?;
            tape.accumulate(b, 0, |r, gb, _| Ok(k::solve_grad_b(r.get(va)?, n, m, r.get(g)?, gb)?))
        }
        _ => Err(TapeError::Internal),
    }
}
