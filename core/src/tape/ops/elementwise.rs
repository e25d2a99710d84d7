//! Elementwise ops: add/sub/mul/div (same shape, or `b` of shape `[C]`
//! broadcast over the channels of `a`), scalar ops and unary functions.

use super::Out;
use crate::kernels::elementwise::{self as k, BinaryKind, Broadcast, UnaryKind};
use crate::tape::node::{Op, Shape};
use crate::tape::{Tape, TapeError, TensorId};

/// How `b` lines up with `a`: equal shapes, or `b = [C]` with `C = a.dims[1]`.
fn broadcast_of(a: Shape, b: Shape) -> Result<Broadcast, TapeError> {
    if a == b {
        return Ok(Broadcast::None);
    }
    let (ad, bd) = (a.dims(), b.dims());
    if bd.len() == 1 && ad.len() >= 2 && ad.get(1) == bd.first() {
        let channels = bd[0];
        let inner = ad.iter().skip(2).product::<usize>();
        if channels > 0 && inner > 0 {
            return Ok(Broadcast::Channel { channels, inner });
        }
    }
    Err(TapeError::ShapeMismatch)
}

impl<'a, const N: usize> Tape<'a, N> {
    fn binary(&mut self, kind: BinaryKind, a: TensorId, b: TensorId) -> Result<TensorId, TapeError> {
        let (na, nb) = (*self.node(a)?, *self.node(b)?);
        let bc = broadcast_of(na.shape, nb.shape)?;
        let (sa, sb) = (na.value, nb.value);
        let exec = self.executor();
        self.push_activation(Op::Binary { kind, a, b, bc }, na.shape, &[a, b], 0, 0, |r, out, _, _| {
            Ok(k::binary_par(exec, kind, r.get(sa)?, r.get(sb)?, bc, out)?)
        })
    }

    /// `a + b` (`b` same shape, or `[C]` per channel).
    pub fn add(&mut self, a: TensorId, b: TensorId) -> Result<TensorId, TapeError> {
        self.binary(BinaryKind::Add, a, b)
    }
    /// `a - b` (`b` same shape, or `[C]` per channel).
    pub fn sub(&mut self, a: TensorId, b: TensorId) -> Result<TensorId, TapeError> {
        self.binary(BinaryKind::Sub, a, b)
    }
    /// `a * b` (`b` same shape, or `[C]` per channel).
    pub fn mul(&mut self, a: TensorId, b: TensorId) -> Result<TensorId, TapeError> {
        self.binary(BinaryKind::Mul, a, b)
    }
    /// `a / b` (`b` same shape, or `[C]` per channel).
    pub fn div(&mut self, a: TensorId, b: TensorId) -> Result<TensorId, TapeError> {
        self.binary(BinaryKind::Div, a, b)
    }

    /// `f(x)` elementwise.
    pub fn unary(&mut self, kind: UnaryKind, x: TensorId) -> Result<TensorId, TapeError> {
        let nx = *self.node(x)?;
        let sx = nx.value;
        let exec = self.executor();
        self.push_activation(Op::Unary { kind, x }, nx.shape, &[x], 0, 0, |r, out, _, _| Ok(k::unary_par(exec, kind, r.get(sx)?, out)?))
    }

    pub fn add_scalar(&mut self, x: TensorId, s: f32) -> Result<TensorId, TapeError> {
        self.unary(UnaryKind::AddScalar(s), x)
    }
    pub fn mul_scalar(&mut self, x: TensorId, s: f32) -> Result<TensorId, TapeError> {
        self.unary(UnaryKind::MulScalar(s), x)
    }
    /// `1 - x` (the GRU's complement gate), as `(-1) * x + 1`.
    pub fn one_minus(&mut self, x: TensorId) -> Result<TensorId, TapeError> {
        let n = self.mul_scalar(x, -1.0)?;
        self.add_scalar(n, 1.0)
    }
    pub fn relu(&mut self, x: TensorId) -> Result<TensorId, TapeError> {
        self.unary(UnaryKind::Relu, x)
    }
    pub fn elu(&mut self, x: TensorId) -> Result<TensorId, TapeError> {
        self.unary(UnaryKind::Elu, x)
    }
    pub fn sigmoid(&mut self, x: TensorId) -> Result<TensorId, TapeError> {
        self.unary(UnaryKind::Sigmoid, x)
    }
    pub fn tanh(&mut self, x: TensorId) -> Result<TensorId, TapeError> {
        self.unary(UnaryKind::Tanh, x)
    }
    pub fn softplus(&mut self, x: TensorId) -> Result<TensorId, TapeError> {
        self.unary(UnaryKind::Softplus, x)
    }
    pub fn exp(&mut self, x: TensorId) -> Result<TensorId, TapeError> {
        self.unary(UnaryKind::Exp, x)
    }
    pub fn log(&mut self, x: TensorId) -> Result<TensorId, TapeError> {
        self.unary(UnaryKind::Log, x)
    }
    pub fn abs(&mut self, x: TensorId) -> Result<TensorId, TapeError> {
        self.unary(UnaryKind::Abs, x)
    }
    pub fn sqrt(&mut self, x: TensorId) -> Result<TensorId, TapeError> {
        self.unary(UnaryKind::Sqrt, x)
    }
    pub fn square(&mut self, x: TensorId) -> Result<TensorId, TapeError> {
        self.unary(UnaryKind::Square, x)
    }
}

pub(crate) fn backward<const N: usize>(tape: &mut Tape<'_, N>, op: Op, out: Out) -> Result<(), TapeError> {
    let g = out.grad;
    match op {
        Op::Binary { kind, a, b, bc } => {
            // Add and Sub read no operand value: `g` (as long as `a`, and as
            // `b` without broadcast) stands in for what a training plan may
            // have freed; a broadcast `b` is a per-channel vector, read.
            let va = if kind.grad_reads_values() { tape.spans(a)?.0 } else { g };
            let vb = if kind.grad_reads_values() || bc != k::Broadcast::None { tape.spans(b)?.0 } else { g };
            let exec = tape.executor();
            tape.accumulate(a, 0, |r, ga, _| Ok(k::binary_grad_a_par(exec, kind, r.get(va)?, r.get(vb)?, bc, r.get(g)?, ga)?))?;
            tape.accumulate(b, 0, |r, gb, _| Ok(k::binary_grad_b_par(exec, kind, r.get(va)?, r.get(vb)?, bc, r.get(g)?, gb)?))
        }
        Op::Unary { kind, x } => {
            // Only what the kind's gradient reads is fetched; `g` (the same
            // length) stands in for the other, which may be freed.
            let (rx, ry) = kind.grad_reads();
            let vx = if rx { tape.spans(x)?.0 } else { g };
            let vy = if ry { out.value } else { g };
            let exec = tape.executor();
            tape.accumulate(x, 0, |r, gx, _| Ok(k::unary_grad_par(exec, kind, r.get(vx)?, r.get(vy)?, r.get(g)?, gx)?))
        }
        _ => Err(TapeError::Internal),
    }
}
