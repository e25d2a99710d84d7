//! The reverse pass: one loop over the nodes in reverse creation order.

use super::arena::Span;
use super::node::{Node, Op, Role};
use super::ops::{self, Out};
use super::{Tape, TapeError, TensorId};
use crate::audit::Phase;

impl<'a, const MAX_NODES: usize> Tape<'a, MAX_NODES> {
    /// Computes `d loss / d t` for every tensor `t` that requires a
    /// gradient and was made before `loss` (a one-element tensor).
    ///
    /// Parameter gradients are *overwritten* (zeroed first), so call it
    /// once per step. The activations' gradients take scratch memory (one
    /// buffer per node that requires a gradient), allocated here: size the
    /// scratch with [`Tape::scratch_high_water`] after a full step.
    pub fn backward(&mut self, loss: TensorId) -> Result<(), TapeError> {
        let li = self.index(loss)?;
        let ln = *self.nodes.get(li).ok_or(TapeError::UnknownId)?;
        if ln.shape.numel() != 1 {
            return Err(TapeError::NotScalar);
        }
        if !ln.requires_grad {
            return Err(TapeError::NoGradient);
        }
        // Plan the gradient buffers before touching anything, so a scratch
        // shortage leaves the tape as it was.
        let mut top = self.scratch_top;
        for node in self.nodes.iter().take(li + 1).skip(self.params) {
            if node.requires_grad && node.grad.is_none() {
                top = top.checked_add(node.shape.numel()).ok_or(TapeError::ScratchFull)?;
            }
        }
        if top > self.mem.len() {
            return Err(TapeError::ScratchFull);
        }
        let mut next = self.scratch_top;
        for k in 0..=li {
            let Some(node) = self.nodes.get_mut(k) else { return Err(TapeError::Internal) };
            let is_param = matches!(node.role, Role::Param { .. });
            if !(node.requires_grad || is_param) {
                continue;
            }
            let span = match node.grad {
                Some(s) => s,
                None => {
                    let s = Span { off: next, len: node.shape.numel() };
                    next += s.len;
                    node.grad = Some(s);
                    s
                }
            };
            self.mem.get_mut(span.off..span.end()).ok_or(TapeError::Internal)?.fill(0.0);
        }
        // Frozen parameters past the loss still get a zero gradient.
        for k in li + 1..self.params {
            if let Some(s) = self.nodes.get(k).and_then(|n| n.grad) {
                self.mem.get_mut(s.off..s.end()).ok_or(TapeError::Internal)?.fill(0.0);
            }
        }
        self.scratch_top = next;
        self.high_water = self.high_water.max(next - self.persistent_len);
        let seed = self.nodes.get(li).and_then(|n| n.grad).ok_or(TapeError::Internal)?.off;
        *self.mem.get_mut(seed).ok_or(TapeError::Internal)? = 1.0;

        for i in (0..=li).rev() {
            let node: Node = *self.nodes.get(i).ok_or(TapeError::Internal)?;
            if !node.requires_grad {
                continue;
            }
            let grad = node.grad.ok_or(TapeError::Internal)?;
            let kind = match node.role {
                Role::Param { .. } => "param",
                Role::Input => "input",
                Role::Activation => node.op.name(),
            };
            self.report(i, Phase::Backward, kind, node.shape, grad);
            if node.op == Op::Leaf {
                continue;
            }
            let out = Out { value: node.value, grad, saved: node.saved, shape: node.shape };
            ops::backward(self, node.op, out)?;
        }
        Ok(())
    }
}
