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
        if self.grad_plan.is_some() {
            return self.backward_planned(li);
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
                crate::exec::fill_par(self.exec, self.mem.get_mut(s.off..s.end()).ok_or(TapeError::Internal)?, 0.0);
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
            self.backward_node(i, node, grad)?;
        }
        Ok(())
    }

    /// `backward` with the gradient buffers placed by liveness
    /// ([`GradPlan`](super::liveness::GradPlan)): planned from this step's graph before anything is
    /// written, each zeroed where its first contribution is made (the
    /// backward of its last consumer, or its own when it has none), in the
    /// same reverse order and with the same kernels, so every gradient is
    /// the same bits as without the plan.
    fn backward_planned(&mut self, li: usize) -> Result<(), TapeError> {
        let params = self.params;
        let Some(gp) = self.grad_plan.as_mut() else { return Err(TapeError::Internal) };
        gp.clear();
        for k in params..=li {
            let node = self.nodes.get(k).ok_or(TapeError::Internal)?;
            let len = if node.requires_grad { node.shape.numel() } else { 0 };
            gp.record(k - params, len)?;
            if !node.requires_grad {
                continue;
            }
            for x in node.op.inputs().iter() {
                let xi = x.index as usize;
                if xi >= params && self.nodes.get(xi).is_some_and(|n| n.requires_grad) {
                    gp.consumed(xi - params, k - params)?;
                }
            }
            if node.role == Role::Input {
                gp.keep(k - params)?;
            }
        }
        let peak = gp.assign()?;
        let base = if self.grads_planned { self.grad_base } else { self.scratch_top };
        let end = base.checked_add(peak).ok_or(TapeError::ScratchFull)?;
        if end > self.mem.len() {
            return Err(TapeError::ScratchFull);
        }
        for k in params..=li {
            let (off, len, _) = gp.grad(k - params).ok_or(TapeError::Internal)?;
            let node = self.nodes.get_mut(k).ok_or(TapeError::Internal)?;
            node.grad = if node.requires_grad { Some(Span { off: base + off, len }) } else { None };
        }
        for k in 0..params {
            if let Some(s) = self.nodes.get(k).and_then(|n| n.grad) {
                crate::exec::fill_par(self.exec, self.mem.get_mut(s.off..s.end()).ok_or(TapeError::Internal)?, 0.0);
            }
        }
        self.scratch_top = end;
        self.high_water = self.high_water.max(end - self.persistent_len);
        self.grads_planned = true;
        self.grad_base = base;

        for i in (0..=li).rev() {
            let node: Node = *self.nodes.get(i).ok_or(TapeError::Internal)?;
            if !node.requires_grad {
                continue;
            }
            let grad = node.grad.ok_or(TapeError::Internal)?;
            if i >= params {
                let born_here = |t: &Self, x: usize| -> Result<bool, TapeError> {
                    let gp = t.grad_plan.as_ref().ok_or(TapeError::Internal)?;
                    Ok(gp.grad(x - params).ok_or(TapeError::Internal)?.2 == i - params)
                };
                if born_here(self, i)? {
                    crate::exec::fill_par(self.exec, self.mem.get_mut(grad.off..grad.end()).ok_or(TapeError::Internal)?, 0.0);
                    if i == li {
                        *self.mem.get_mut(grad.off).ok_or(TapeError::Internal)? = 1.0;
                    }
                }
                for x in node.op.inputs().iter() {
                    let xi = x.index as usize;
                    let Some(xn) = self.nodes.get(xi).copied() else { return Err(TapeError::Internal) };
                    if xi < params || !xn.requires_grad || !born_here(self, xi)? {
                        continue;
                    }
                    let s = xn.grad.ok_or(TapeError::Internal)?;
                    crate::exec::fill_par(self.exec, self.mem.get_mut(s.off..s.end()).ok_or(TapeError::Internal)?, 0.0);
                }
            }
            self.backward_node(i, node, grad)?;
        }
        Ok(())
    }

    /// One node of the reverse loop: reports its (complete) gradient to the
    /// audit sink and passes it back to its inputs.
    fn backward_node(&mut self, i: usize, node: Node, grad: Span) -> Result<(), TapeError> {
        let kind = match node.role {
            Role::Param { .. } => "param",
            Role::Input => "input",
            Role::Activation => node.op.name(),
        };
        self.report(i, Phase::Backward, kind, node.shape, grad);
        if node.op == Op::Leaf {
            return Ok(());
        }
        // Under a training plan the node's own output (and saved values)
        // exist here only if its backward was planned to read them; an op
        // that reads them anyway gets empty spans, an error, not stale data.
        let (value, saved) = match self.plan {
            Some(p) if i >= self.params => {
                let t = super::liveness::backward_time(p.nodes(), i - self.params)? as usize;
                self.back_clock = Some(t);
                if p.live_at(i - self.params, t) {
                    (node.value, node.saved)
                } else {
                    (Span::EMPTY, Span::EMPTY)
                }
            }
            _ => (node.value, node.saved),
        };
        let out = Out { value, grad, saved, shape: node.shape };
        ops::backward(self, node.op, out)
    }
}
