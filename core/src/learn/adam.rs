//! Adam, step for step as `torch.optim.Adam` (weight_decay 0, no amsgrad):
//!
//! ```text
//! m = m + (1 - beta1) * (g - m)          (torch's lerp)
//! v = beta2 * v + (1 - beta2) * g * g
//! p = p - (lr / (1 - beta1^t)) * m / (sqrt(v) / sqrt(1 - beta2^t) + eps)
//! ```
//!
//! with `eps` outside the square root. The moments live in caller-provided
//! memory (`memory_len` / `new`), laid out parameter after parameter in the
//! tape's creation order; frozen parameters keep their moments untouched.

use crate::tape::Tape;

/// Hyper-parameters and how many parameter values the moments cover.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AdamConfig {
    pub lr: f32,
    pub beta1: f32,
    pub beta2: f32,
    pub eps: f32,
    /// Total element count of the tape's parameters.
    pub param_len: usize,
}

impl AdamConfig {
    /// torch's defaults (betas 0.9, 0.999, eps 1e-8) with the given rate.
    pub fn with_lr(lr: f32, param_len: usize) -> Self {
        AdamConfig { lr, beta1: 0.9, beta2: 0.999, eps: 1e-8, param_len }
    }
}

/// Why Adam refused.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum AdamError {
    /// The slice given to `new` is shorter than `memory_len`.
    MemoryTooSmall { needed: usize, got: usize },
    /// The tape's parameters do not add up to `param_len`.
    ParamLenMismatch { expected: usize, found: usize },
}

/// The optimiser: its two moments and the step count.
pub struct Adam<'a> {
    config: AdamConfig,
    m: &'a mut [f32],
    v: &'a mut [f32],
    steps: u32,
}

impl<'a> Adam<'a> {
    /// f32 elements `new` needs: two moments per parameter value.
    pub fn memory_len(config: &AdamConfig) -> usize {
        config.param_len.saturating_mul(2)
    }

    /// Zeroed moments carved from `memory`.
    pub fn new(config: &AdamConfig, memory: &'a mut [f32]) -> Result<Self, AdamError> {
        let needed = Self::memory_len(config);
        if memory.len() < needed {
            return Err(AdamError::MemoryTooSmall { needed, got: memory.len() });
        }
        let (used, _) = memory.split_at_mut(needed);
        let (m, v) = used.split_at_mut(config.param_len);
        m.fill(0.0);
        v.fill(0.0);
        Ok(Adam { config: *config, m, v, steps: 0 })
    }

    /// Continues from saved state: the moments already in `memory` (as
    /// [`Adam::moments`] gave them, `m` then `v`) and `steps` updates taken,
    /// so that the next `step` gives the bits an uninterrupted run would.
    pub fn resume(config: &AdamConfig, memory: &'a mut [f32], steps: u32) -> Result<Self, AdamError> {
        let needed = Self::memory_len(config);
        if memory.len() < needed {
            return Err(AdamError::MemoryTooSmall { needed, got: memory.len() });
        }
        let (used, _) = memory.split_at_mut(needed);
        let (m, v) = used.split_at_mut(config.param_len);
        Ok(Adam { config: *config, m, v, steps })
    }

    /// Changes the learning rate of the next steps (a schedule); the
    /// moments and the step count are untouched.
    pub fn set_lr(&mut self, lr: f32) {
        self.config.lr = lr;
    }

    /// The learning rate the next step uses.
    pub fn lr(&self) -> f32 {
        self.config.lr
    }

    /// Steps taken so far.
    pub fn steps(&self) -> u32 {
        self.steps
    }

    /// The first and second moments, parameter after parameter (what a
    /// checkpoint saves for [`Adam::resume`]).
    pub fn moments(&self) -> (&[f32], &[f32]) {
        (self.m, self.v)
    }

    /// One update of every trainable parameter of `tape` from the
    /// gradients its last `backward` left. Checks first that the tape's
    /// parameters add up to `param_len`, so nothing is updated on a
    /// mismatch.
    pub fn step<const N: usize>(&mut self, tape: &mut Tape<'_, N>) -> Result<(), AdamError> {
        self.step_on(&crate::exec::SEQUENTIAL, tape)
    }

    /// [`Adam::step`] with each parameter's elements split over `exec`'s
    /// workers (every element's update is independent: the same bits).
    pub fn step_on<const N: usize>(&mut self, exec: &dyn crate::exec::Executor, tape: &mut Tape<'_, N>) -> Result<(), AdamError> {
        let mut found = 0usize;
        for k in 0..tape.param_count() {
            if let Some(id) = tape.param_id(k) {
                found += tape.shape(id).map(|s| s.numel()).unwrap_or(0);
            }
        }
        if found != self.config.param_len {
            return Err(AdamError::ParamLenMismatch { expected: self.config.param_len, found });
        }
        self.steps = self.steps.saturating_add(1);
        let c = self.config;
        let t = self.steps as f32;
        let bias1 = 1.0 - libm::powf(c.beta1, t);
        let bias2_sqrt = libm::sqrtf(1.0 - libm::powf(c.beta2, t));
        let step_size = c.lr / bias1;
        let update = |p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32]| {
            for (((pi, &gi), mi), vi) in p.iter_mut().zip(g).zip(m.iter_mut()).zip(v.iter_mut()) {
                *mi += (1.0 - c.beta1) * (gi - *mi);
                *vi = c.beta2 * *vi + (1.0 - c.beta2) * gi * gi;
                let denom = libm::sqrtf(*vi) / bias2_sqrt + c.eps;
                *pi -= step_size * (*mi / denom);
            }
        };
        let mut offset = 0usize;
        for k in 0..tape.param_count() {
            let len = tape.param_id(k).and_then(|id| tape.shape(id).ok()).map(|s| s.numel()).unwrap_or(0);
            let range = offset..offset + len;
            offset += len;
            let Some((p, g)) = tape.param_value_grad_mut(k) else { continue };
            let (Some(m), Some(v)) = (self.m.get_mut(range.clone()), self.v.get_mut(range)) else { continue };
            // About 8 cheap operations an element (one is a square root).
            let tasks = crate::exec::split_count(exec, p.len().saturating_mul(8));
            if tasks <= 1 {
                update(p, g, m, v);
                continue;
            }
            let part = p.len().div_ceil(tasks).div_ceil(16) * 16;
            crate::exec::for_each_part3(exec, p, m, v, part, &|i, pp, mp, vp| {
                let s = i * part;
                update(pp, &g[s..s + pp.len()], mp, vp);
            });
        }
        Ok(())
    }
}
