// A real multi-threaded `Executor` for the core's tests: each `run` starts
// `workers - 1` scoped std threads that claim task indices from one atomic
// counter (so which thread runs which task, and in which order, varies from
// run to run), and it asks kernels to split even the smallest work.
//
// Included by path (`#[path = "common/threads.rs"] mod threads;`) from
// `core/tests/*` (no inner attributes or `//!` docs in this file).

use ovo_core::exec::{Executor, Task};
use std::sync::atomic::{AtomicUsize, Ordering};

pub struct Threads {
    pub workers: usize,
    pub scratch_len: usize,
    /// Runs of more than one task so far: a test can check that a kernel
    /// really split its work.
    pub splits: AtomicUsize,
}

impl Threads {
    pub fn splits(&self) -> usize {
        self.splits.load(Ordering::Relaxed)
    }

    /// `workers` threads, each with GEMM packing scratch.
    pub fn new(workers: usize) -> Threads {
        Threads { workers, scratch_len: ovo_core::kernels::gemm::PAR_SCRATCH_LEN, splits: AtomicUsize::new(0) }
    }
}

// SAFETY: every index is claimed once from `next`; worker `w` (0 = the
// caller) has its own scratch; the scope joins every thread before `run`
// returns, and re-raises a panic after all have finished.
#[allow(unsafe_code)]
unsafe impl Executor for Threads {
    fn workers(&self) -> usize {
        self.workers
    }
    fn scratch_len(&self) -> usize {
        self.scratch_len
    }
    fn min_task_work(&self) -> usize {
        1
    }
    fn run(&self, tasks: usize, task: &(dyn Fn(Task<'_>) + Sync)) {
        if tasks > 1 {
            self.splits.fetch_add(1, Ordering::Relaxed);
        }
        let next = AtomicUsize::new(0);
        let work = |worker: usize| {
            let mut scratch = vec![f32::NAN; self.scratch_len];
            loop {
                let index = next.fetch_add(1, Ordering::Relaxed);
                if index >= tasks {
                    break;
                }
                task(Task { index, worker, scratch: &mut scratch });
            }
        };
        std::thread::scope(|s| {
            for w in 1..self.workers {
                let work = &work;
                s.spawn(move || work(w));
            }
            work(0);
        });
    }
}
