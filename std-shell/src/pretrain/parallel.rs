//! Data-parallel pretraining steps: `--batch B` samples a step on
//! `--threads N` network replicas, with a result that does not depend on N.
//!
//! Each replica is the whole network on its own tape, loss workspace and
//! batch buffers, set up once. Sample `b` of step `k` is draw `k * B + b`
//! of the run (`sample_step`: its own random stream), computed on whichever
//! replica is free, and its gradient is copied into that sample's own
//! buffer. The batch gradient is then summed on replica 0 in sample order,
//! `((g_0 + g_1) + g_2) + ...`, and divided by `B` (the batch mean, as a
//! mean-reduced PyTorch loss gives), Adam steps replica 0, and the new
//! weights are copied to the others. So N only decides where a sample is
//! computed, never what is summed in which order: any N gives the same
//! bits. B changes the result (it is recorded in the checkpoint); B = 1 is
//! exactly the single-sample step.
//!
//! With one replica (N = 1, or B = 1) the samples run one after the other
//! on the calling thread and the replica's kernels are split over the N
//! threads instead (`ovo_core::exec`: the same bits again). With several
//! replicas their kernels run sequentially: a worker never waits for
//! another inside a kernel.

use std::sync::{Mutex, MutexGuard};

use anyhow::{anyhow, Result};
use ovo_core::exec::{for_each_part_on_worker, Executor};
use ovo_core::learn::adam::Adam;
use ovo_core::learn::losses::Losses;
use ovo_core::tape::Tape;

use super::nets::{Batch, Built, StepLoss, NODES};
use super::{sample_step, StepContext, StepFailure};
use crate::pool::ThreadPool;

/// One network with everything a sample step writes.
pub struct Replica<'m> {
    pub tape: Tape<'m, NODES>,
    pub losses: Losses<'m>,
    pub batch: Batch,
    pub built: Built,
}

/// Elements one task of the weight copy moves.
const COPY_PART: usize = 1 << 18;

/// Elements of the batch gradient one summing task adds up.
const SUM_PART: usize = 1 << 16;

type Outcome = Option<Result<(usize, StepLoss), StepFailure>>;

/// The replicas, the pool they run on and the per-sample gradients.
pub struct Trainer<'m> {
    replicas: Vec<Mutex<Replica<'m>>>,
    pool: &'m ThreadPool,
    batch: usize,
    grad_len: usize,
    grads: Vec<f32>,
    outcomes: Vec<Mutex<Outcome>>,
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

/// f32 elements of all trainable gradients of a tape, in parameter order.
fn grad_len<const N: usize>(tape: &mut Tape<'_, N>) -> usize {
    (0..tape.param_count()).filter_map(|k| tape.param_value_grad_mut(k).map(|(_, g)| g.len())).sum()
}

fn copy_grads_out<const N: usize>(tape: &mut Tape<'_, N>, out: &mut [f32]) {
    let mut off = 0;
    for k in 0..tape.param_count() {
        if let Some((_, g)) = tape.param_value_grad_mut(k) {
            out[off..off + g.len()].copy_from_slice(g);
            off += g.len();
        }
    }
}

impl<'m> Trainer<'m> {
    /// `replicas` built alike (same network, same weights), `batch` samples
    /// a step. With one replica, its tape's kernels should run on `pool`;
    /// with several, `pool` must have exactly one worker per replica.
    pub fn new(mut replicas: Vec<Replica<'m>>, pool: &'m ThreadPool, batch: usize) -> Result<Trainer<'m>> {
        if replicas.is_empty() || batch == 0 {
            return Err(anyhow!("a trainer needs at least one replica and a batch of at least 1"));
        }
        if replicas.len() > 1 && pool.workers() != replicas.len() {
            return Err(anyhow!("{} replicas need a pool of {} workers, not {}", replicas.len(), replicas.len(), pool.workers()));
        }
        let grad_len = grad_len(&mut replicas[0].tape);
        let grads = vec![0.0; if batch > 1 { batch * grad_len } else { 0 }];
        let outcomes = (0..batch).map(|_| Mutex::new(None)).collect();
        Ok(Trainer { replicas: replicas.into_iter().map(Mutex::new).collect(), pool, batch, grad_len, grads, outcomes })
    }

    /// Replica 0: the one Adam steps, validation runs on and checkpoints
    /// are written from.
    pub fn main(&mut self) -> &mut Replica<'m> {
        self.replicas[0].get_mut().unwrap_or_else(|e| e.into_inner())
    }

    /// Every replica (to load the same weights into each).
    pub fn all(&mut self) -> impl Iterator<Item = &mut Replica<'m>> {
        self.replicas.iter_mut().map(|m| m.get_mut().unwrap_or_else(|e| e.into_inner()))
    }

    /// Copies replica 0's weights to the others (after loading or Adam).
    pub fn sync_weights(&mut self) {
        let (first, rest) = self.replicas.split_at_mut(1);
        let main = first[0].get_mut().unwrap_or_else(|e| e.into_inner());
        for r in rest {
            let r = r.get_mut().unwrap_or_else(|e| e.into_inner());
            for k in 0..main.tape.param_count() {
                let (Some(id), Some(rid)) = (main.tape.param_id(k), r.tape.param_id(k)) else { continue };
                if let (Ok(src), Ok(dst)) = (main.tape.value(id), r.tape.value_mut(rid)) {
                    if dst.len() == src.len() {
                        ovo_core::exec::for_each_part(self.pool, dst, COPY_PART, &|i, d, _| {
                            let s = i * COPY_PART;
                            d.copy_from_slice(&src[s..s + d.len()]);
                        });
                    }
                }
            }
        }
    }

    /// Training step `step`: the batch's samples, their gradients summed in
    /// sample order and averaged on replica 0, one Adam step, the weights
    /// copied to every replica. Returns the samples' indices (in `samples`,
    /// cleared first) and the batch-mean loss terms. Allocates nothing on
    /// success once `samples` has room for the batch.
    pub fn step(&mut self, cx: &StepContext<'_>, adam: &mut Adam<'_>, step: u64, samples: &mut Vec<usize>) -> Result<StepLoss, StepFailure> {
        let b = self.batch as u64;
        samples.clear();
        if self.batch == 1 {
            let main = self.replicas[0].get_mut().unwrap_or_else(|e| e.into_inner());
            let (idx, l) = sample_step(cx, &main.built, &mut main.tape, &mut main.losses, &mut main.batch, step)?;
            let exec = main.tape.executor();
            adam.step_on(exec, &mut main.tape).map_err(|e| StepFailure::Other(anyhow!("Adam: {e:?}")))?;
            samples.push(idx);
            return Ok(l);
        }
        let (replicas, outcomes) = (&self.replicas, &self.outcomes);
        let draw = |i: usize, worker: usize, g: &mut [f32]| {
            let mut rep = lock(&replicas[worker]);
            let Replica { tape, losses, batch, built } = &mut *rep;
            let r = sample_step(cx, built, tape, losses, batch, step * b + i as u64);
            if r.is_ok() {
                copy_grads_out(tape, g);
            }
            *lock(&outcomes[i]) = Some(r);
        };
        if self.replicas.len() == 1 {
            // One replica: samples in turn here, its kernels on the pool.
            for (i, g) in self.grads.chunks_mut(self.grad_len.max(1)).enumerate().take(self.batch) {
                draw(i, 0, g);
            }
        } else {
            for_each_part_on_worker(self.pool, &mut self.grads, self.grad_len.max(1), &draw);
        }
        let mut sum = [0.0f32; 3];
        for o in &self.outcomes {
            let (idx, l) = lock(o).take().unwrap_or_else(|| Err(StepFailure::Other(anyhow!("a sample of the batch did not run"))))?;
            samples.push(idx);
            for (s, v) in sum.iter_mut().zip([l.total, l.main, l.aux]) {
                *s += v;
            }
        }
        let n = self.batch as f32;
        // Sample 0's buffer becomes the sum, `((g_0 + g_1) + g_2) + ...` per
        // element, split over the pool by elements (the order within an
        // element is the sample order whatever the split).
        let len = self.grad_len;
        let (sum0, others) = self.grads.split_at_mut(len);
        let others = &*others;
        let add_rest = |i: usize, part: &mut [f32], _: &mut [f32]| {
            let start = i * SUM_PART;
            for (e, x) in part.iter_mut().enumerate() {
                for j in 0..others.len() / len.max(1) {
                    *x += others[j * len + start + e];
                }
            }
        };
        if self.replicas.len() > 1 {
            ovo_core::exec::for_each_part(self.pool, sum0, SUM_PART, &add_rest);
        } else {
            for (i, part) in sum0.chunks_mut(SUM_PART).enumerate() {
                add_rest(i, part, &mut []);
            }
        }
        let many = self.replicas.len() > 1;
        let main = self.replicas[0].get_mut().unwrap_or_else(|e| e.into_inner());
        let mut off = 0;
        for k in 0..main.tape.param_count() {
            // The trainable parameters, in the order `copy_grads_out` wrote them.
            if main.tape.param_value_grad_mut(k).is_none() {
                continue;
            }
            if let Some(g) = main.tape.param_id(k).and_then(|id| main.tape.param_grad_mut(id).ok()) {
                for (x, &s) in g.iter_mut().zip(&sum0[off..]) {
                    *x = s / n;
                }
                off += g.len();
            }
        }
        // The replicas' own kernels run sequentially; Adam and the copies
        // have the pool to themselves.
        let exec: &dyn Executor = if many { self.pool } else { main.tape.executor() };
        adam.step_on(exec, &mut main.tape).map_err(|e| StepFailure::Other(anyhow!("Adam: {e:?}")))?;
        self.sync_weights();
        Ok(StepLoss { total: sum[0] / n, main: sum[1] / n, aux: sum[2] / n })
    }
}
