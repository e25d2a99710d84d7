//! The shell's [`Executor`]: a fixed pool of std threads that the core's
//! kernels split their work over.
//!
//! The core guarantees that no result depends on the executor (see
//! `ovo_core::exec`), so this pool only has to be correct and cheap: it
//! starts its threads once, hands each `run` to them without allocating
//! (one mutex, two condition variables that are only waited on after a
//! spin, an atomic task counter and an atomic count of the workers inside
//! the current job), and the
//! calling thread works as worker 0. Workers spin briefly before they sleep
//! because a network step calls `run` hundreds of times back to back.

use std::panic::{catch_unwind, resume_unwind, AssertUnwindSafe};
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::thread::JoinHandle;

use anyhow::{bail, Context, Result};
use ovo_core::exec::{Executor, SidePlace, SideTask, Task};

/// The job of one `run`, with its lifetime erased. It is only dereferenced
/// between the `run` that publishes it and that `run`'s return, which
/// waits until every worker has left the job (see `ThreadPool::run`).
#[derive(Clone, Copy)]
struct JobRef(*const (dyn Fn(Task<'_>) + Sync + 'static));

// SAFETY: the pointee is `Sync` and outlives every use (see `JobRef`).
#[allow(unsafe_code)]
unsafe impl Send for JobRef {}

/// The side task of one `beside`, with its lifetime erased. Whoever takes
/// it out of `State::side` (one worker, or the caller taking it back) is
/// its only user, and `beside` returns only after that use has ended.
struct SideRef(*mut (dyn FnMut(SidePlace) + Send + 'static));

// SAFETY: the pointee is `Send`, has one user at a time and outlives it
// (see `SideRef`).
#[allow(unsafe_code)]
unsafe impl Send for SideRef {}

struct State {
    job: Option<JobRef>,
    tasks: usize,
    panic: Option<Box<dyn std::any::Any + Send>>,
    shutdown: bool,
    /// Workers asleep on `start` (the caller notifies only if any are).
    sleepers: usize,
    /// The caller is asleep on `done` (the last worker out wakes it only then).
    caller_asleep: bool,
    /// A `beside`'s side task, until a worker takes it.
    side: Option<SideRef>,
    side_panic: Option<Box<dyn std::any::Any + Send>>,
}

struct Shared {
    state: Mutex<State>,
    /// Bumped (under `state`) each time a job is published; workers spin on it.
    generation: AtomicU64,
    start: Condvar,
    done: Condvar,
    next: AtomicUsize,
    /// Whether the current job takes workers ([`OPEN`]) and how many have
    /// joined it and not yet left (the other bits). A worker joins only an
    /// open job, and the caller waits only for those that joined: one that
    /// is slow to wake (a busy core) misses a job instead of holding it up,
    /// and the caller does its tasks. Atomic, so that joining and leaving
    /// take no lock and the caller can spin for the last worker to leave
    /// instead of sleeping: a frame of `ovo run` hands out about 10,000
    /// jobs, and the caller used to wait 21 us a job on average
    /// (docs/bench.md).
    entry: AtomicUsize,
    /// `State::side` holds a task (read without the lock by waking workers).
    side_posted: AtomicBool,
    /// The worker that took the side task has finished it.
    side_finished: AtomicBool,
    /// Side tasks workers took so far (tests check that one ran beside).
    sides_taken: AtomicUsize,
    /// Scratch of workers 1.. (the caller's is `ThreadPool::own`).
    scratch: Vec<Mutex<Vec<f32>>>,
}

/// The smallest task worth handing out, in multiply-adds or elements. The
/// core's default (2^18) assumes a worker that has to be woken; this pool's
/// workers spin between the `run`s of a network step, so a task costs about
/// a microsecond to hand over, about what 2^14 copied elements take.
/// Measured on FlowNet-S 12's training step at 2 threads (docs/bench.md):
/// 2^18 left the im2col copies and the small heads' kernels of the
/// 1/8-resolution GRU on the calling thread.
const MIN_TASK_WORK: usize = 1 << 14;

/// A pool of `threads - 1` std threads plus the caller.
pub struct ThreadPool {
    shared: Arc<Shared>,
    own: Mutex<Vec<f32>>,
    /// One `run` at a time: `Executor` is `Sync`, so two threads may call it.
    running: Mutex<()>,
    /// One `beside` at a time (a nested one runs its two tasks in turn).
    beside: Mutex<()>,
    threads: usize,
    scratch_len: usize,
    handles: Vec<JoinHandle<()>>,
    /// `run`s of more than one task so far (tests check that work was split).
    split_runs: AtomicUsize,
    /// [`ThreadPool::set_alone`].
    alone: AtomicBool,
}

/// Spins before a worker sleeps on the condition variable: about the gap
/// between two kernels of a network step.
const SPIN: u32 = 20_000;

/// The bit of `Shared::entry` that says the current job takes workers.
const OPEN: usize = 1 << (usize::BITS - 1);

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    // A task that panicked is reported by `run`; the data stays usable.
    m.lock().unwrap_or_else(|e| e.into_inner())
}

impl ThreadPool {
    /// A pool of `threads` workers (the caller included, so `threads - 1`
    /// new threads), each with `scratch_len` f32 of scratch for its tasks.
    pub fn new(threads: usize, scratch_len: usize) -> Result<ThreadPool> {
        ThreadPool::with_stack(threads, scratch_len, 2 << 20)
    }

    /// [`ThreadPool::new`] whose threads get `stack` bytes of stack (the
    /// pretraining replicas' tapes need the training thread's large one).
    pub fn with_stack(threads: usize, scratch_len: usize, stack: usize) -> Result<ThreadPool> {
        if threads == 0 {
            bail!("--threads must be at least 1");
        }
        let shared = Arc::new(Shared {
            state: Mutex::new(State { job: None, tasks: 0, panic: None, shutdown: false, sleepers: 0, caller_asleep: false, side: None, side_panic: None }),
            generation: AtomicU64::new(0),
            start: Condvar::new(),
            done: Condvar::new(),
            next: AtomicUsize::new(0),
            entry: AtomicUsize::new(0),
            side_posted: AtomicBool::new(false),
            side_finished: AtomicBool::new(false),
            sides_taken: AtomicUsize::new(0),
            scratch: (1..threads).map(|_| Mutex::new(vec![0.0; scratch_len])).collect(),
        });
        let mut handles = Vec::with_capacity(threads - 1);
        for w in 1..threads {
            let s = Arc::clone(&shared);
            let h = std::thread::Builder::new()
                .name(format!("ovo-worker-{w}"))
                .stack_size(stack)
                .spawn(move || worker(&s, w))
                .context("cannot start a worker thread")?;
            handles.push(h);
        }
        Ok(ThreadPool { shared, own: Mutex::new(vec![0.0; scratch_len]), running: Mutex::new(()), beside: Mutex::new(()), threads, scratch_len, handles, split_runs: AtomicUsize::new(0), alone: AtomicBool::new(false) })
    }

    /// While `alone` holds, the pool is a 1-thread pool to its callers:
    /// `workers()` is 1, so kernels do not split, and `run` and `beside`
    /// run everything on the calling thread (the other threads sleep after
    /// their spin). Why: `ovo bench frames` alternates 1 and N threads
    /// frame by frame within one run, so that both thread counts see the
    /// same minutes of a shared machine; the bits are the same either way.
    pub fn set_alone(&self, alone: bool) {
        self.alone.store(alone, Ordering::Relaxed);
    }

    /// The workers the next kernels may split over: 1 while
    /// [`ThreadPool::set_alone`] holds, else the pool's threads.
    fn working(&self) -> usize {
        if self.alone.load(Ordering::Relaxed) {
            1
        } else {
            self.threads
        }
    }

    /// How many `run`s so far had more than one task.
    pub fn split_runs(&self) -> usize {
        self.split_runs.load(Ordering::Relaxed)
    }

    /// How many `beside` side tasks a worker ran so far (the others ran on
    /// the calling thread, before or after the main task).
    pub fn sides_on_workers(&self) -> usize {
        self.shared.sides_taken.load(Ordering::Relaxed)
    }

    /// A pool sized for the core's kernels (GEMM packing scratch per
    /// worker). Its threads get 16 MiB of stack (virtual memory; only what
    /// is touched is resident) because a worker may run a whole network's
    /// half of an adaptation step beside the caller (`Executor::beside`).
    pub fn for_kernels(threads: usize) -> Result<ThreadPool> {
        ThreadPool::with_stack(threads, ovo_core::kernels::gemm::PAR_SCRATCH_LEN, 16 << 20)
    }
}

/// Which units of work (frames of `ovo run`, steps of `ovo pretrain`) use
/// every thread of a pool and which the calling thread alone
/// ([`ThreadPool::set_alone`]). Why: the benches that compare 1 and N
/// threads (`ovo bench frames`, `ovo bench pretrain`) alternate the two
/// within one run, so both see the same minutes of a shared machine; the
/// bits are those of any thread count.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ThreadSchedule {
    /// Every unit on all threads.
    All,
    /// Units alternate between all threads and the calling thread alone,
    /// starting with all threads on even units when `all_on_even`.
    Alternating { all_on_even: bool },
}

impl ThreadSchedule {
    /// Whether unit `t` runs on the calling thread alone.
    pub fn alone_at(self, t: usize) -> bool {
        match self {
            ThreadSchedule::All => false,
            ThreadSchedule::Alternating { all_on_even } => t.is_multiple_of(2) != all_on_even,
        }
    }
}

/// The default `--threads`: `OVO_THREADS` when it holds a positive number
/// (how `ovo study` shares the cores between the runs it starts side by
/// side), else the machine's cores (1 if it cannot tell).
pub fn default_threads() -> usize {
    if let Some(n) = std::env::var("OVO_THREADS").ok().and_then(|v| v.trim().parse::<usize>().ok()).filter(|&n| n > 0) {
        return n;
    }
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

fn run_tasks(job: JobRef, tasks: usize, next: &AtomicUsize, worker: usize, scratch: &mut [f32]) -> Option<Box<dyn std::any::Any + Send>> {
    loop {
        let index = next.fetch_add(1, Ordering::Relaxed);
        if index >= tasks {
            return None;
        }
        // SAFETY: the job is alive until every worker has left it (`JobRef`).
        #[allow(unsafe_code)]
        let f = unsafe { &*job.0 };
        if let Err(p) = catch_unwind(AssertUnwindSafe(|| f(Task { index, worker, scratch: &mut *scratch }))) {
            // Let the others finish their tasks; `run` re-raises.
            next.store(usize::MAX / 2, Ordering::Relaxed);
            return Some(p);
        }
    }
}

/// Takes the posted side task, if no one has yet, and runs it beside the
/// caller's main task; `true` if this worker ran it.
fn run_side(s: &Shared) -> bool {
    let taken = {
        let mut st = lock(&s.state);
        s.side_posted.store(false, Ordering::Relaxed);
        st.side.take()
    };
    let Some(side) = taken else { return false };
    s.sides_taken.fetch_add(1, Ordering::Relaxed);
    // SAFETY: taken out of `State::side`, so this is its only user, and
    // `beside` waits for `side_finished` before it returns (`SideRef`).
    #[allow(unsafe_code)]
    let f = unsafe { &mut *side.0 };
    let r = catch_unwind(AssertUnwindSafe(|| f(SidePlace::Beside)));
    let mut st = lock(&s.state);
    if let Err(p) = r {
        st.side_panic = Some(p);
    }
    // Release under the lock: a caller between its check and its wait
    // cannot miss the wake-up, and it sees every write of the side task.
    s.side_finished.store(true, Ordering::Release);
    if st.caller_asleep {
        s.done.notify_all();
    }
    true
}

fn worker(s: &Shared, w: usize) {
    let mut seen = 0u64;
    loop {
        let mut spins = 0;
        while s.generation.load(Ordering::Acquire) == seen && spins < SPIN {
            std::hint::spin_loop();
            spins += 1;
        }
        if s.generation.load(Ordering::Acquire) == seen {
            let mut st = lock(&s.state);
            while s.generation.load(Ordering::Acquire) == seen && !st.shutdown {
                st.sleepers += 1;
                st = s.start.wait(st).unwrap_or_else(|e| e.into_inner());
                st.sleepers -= 1;
            }
            if st.shutdown {
                return;
            }
        }
        seen = s.generation.load(Ordering::Acquire);
        if s.side_posted.load(Ordering::Acquire) && run_side(s) {
            // Jobs published meanwhile bumped `generation`: the next turn
            // joins the current one if it is still open.
            continue;
        }
        // Join the job if it is still open (a later one is as good: the job
        // is read only after joining, and it cannot change until we leave).
        let mut e = s.entry.load(Ordering::Acquire);
        let joined = loop {
            if e & OPEN == 0 {
                break false;
            }
            match s.entry.compare_exchange_weak(e, e + 1, Ordering::AcqRel, Ordering::Acquire) {
                Ok(_) => break true,
                Err(now) => e = now,
            }
        };
        if !joined {
            continue;
        }
        let job = {
            let st = lock(&s.state);
            st.job.map(|j| (j, st.tasks))
        };
        let panic = match job {
            Some((job, tasks)) => {
                let mut scratch = lock(&s.scratch[w - 1]);
                run_tasks(job, tasks, &s.next, w, &mut scratch)
            }
            None => None,
        };
        if panic.is_some() {
            let mut st = lock(&s.state);
            if st.panic.is_none() {
                st.panic = panic;
            }
        }
        // Release: the caller's Acquire load of 0 sees every write of our
        // tasks. 1 before: the job was closed and we were the last inside.
        if s.entry.fetch_sub(1, Ordering::AcqRel) == 1 {
            // Under the lock, so that a caller between its check of `entry`
            // and its wait cannot miss this wake-up.
            let st = lock(&s.state);
            if st.caller_asleep {
                s.done.notify_all();
            }
        }
    }
}

// SAFETY: each index is claimed once through one atomic counter and run by
// whoever claimed it; the caller is worker 0 and pool thread `w` worker
// `w`, each with its own scratch of `scratch_len`; a worker reads the job
// only after joining it, and `run` returns (or re-raises a task's panic)
// only after closing the job and seeing every worker that joined leave.
#[allow(unsafe_code)]
unsafe impl Executor for ThreadPool {
    fn workers(&self) -> usize {
        self.working()
    }
    fn scratch_len(&self) -> usize {
        self.scratch_len
    }
    fn min_task_work(&self) -> usize {
        MIN_TASK_WORK
    }
    fn run(&self, tasks: usize, task: &(dyn Fn(Task<'_>) + Sync)) {
        let _one = lock(&self.running);
        if tasks == 0 {
            return;
        }
        let mut own = lock(&self.own);
        if tasks > 1 {
            self.split_runs.fetch_add(1, Ordering::Relaxed);
        }
        if self.working() == 1 || tasks == 1 {
            for index in 0..tasks {
                task(Task { index, worker: 0, scratch: &mut own });
            }
            return;
        }
        // SAFETY: only the lifetime is erased; see `JobRef` for why the
        // pointer is not used past this call.
        #[allow(unsafe_code)]
        let job = JobRef(unsafe { std::mem::transmute::<*const (dyn Fn(Task<'_>) + Sync + '_), *const (dyn Fn(Task<'_>) + Sync + 'static)>(task) });
        let s = &*self.shared;
        {
            let mut st = lock(&s.state);
            st.job = Some(job);
            st.tasks = tasks;
            s.next.store(0, Ordering::Relaxed);
            // Every worker left the previous job before its `run` returned.
            s.entry.store(OPEN, Ordering::Release);
            s.generation.fetch_add(1, Ordering::Release);
            if st.sleepers > 0 {
                s.start.notify_all();
            }
        }
        let mine = run_tasks(job, tasks, &s.next, 0, &mut own);
        // No worker joins from here on; those inside are usually in their
        // last task: spin for them as they spin for the next job, and sleep
        // only after that.
        s.entry.fetch_and(!OPEN, Ordering::AcqRel);
        let mut spins = 0;
        while s.entry.load(Ordering::Acquire) != 0 && spins < SPIN {
            std::hint::spin_loop();
            spins += 1;
        }
        let theirs = {
            let mut st = lock(&s.state);
            while s.entry.load(Ordering::Acquire) != 0 {
                st.caller_asleep = true;
                st = s.done.wait(st).unwrap_or_else(|e| e.into_inner());
            }
            st.caller_asleep = false;
            st.job = None;
            st.panic.take()
        };
        if let Some(p) = mine.or(theirs) {
            resume_unwind(p);
        }
    }

    fn beside(&self, side: &mut SideTask<'_>, main: &mut (dyn FnMut() + '_)) {
        // One thread, or a `beside` inside another's main task: in turn.
        let one = if self.working() > 1 { self.beside.try_lock().ok() } else { None };
        if one.is_none() {
            side(SidePlace::Alone);
            main();
            return;
        }
        let s = &*self.shared;
        // SAFETY: only the lifetime is erased; see `SideRef` for why the
        // pointer is not used past this call.
        #[allow(unsafe_code)]
        let erased = SideRef(unsafe { std::mem::transmute::<*mut (dyn FnMut(SidePlace) + Send + '_), *mut (dyn FnMut(SidePlace) + Send + 'static)>(&mut *side) });
        {
            let mut st = lock(&s.state);
            st.side = Some(erased);
            st.side_panic = None;
            s.side_finished.store(false, Ordering::Relaxed);
            s.side_posted.store(true, Ordering::Release);
            s.generation.fetch_add(1, Ordering::Release);
            if st.sleepers > 0 {
                s.start.notify_all();
            }
        }
        let main_panic = catch_unwind(AssertUnwindSafe(&mut *main)).err();
        let reclaimed = {
            let mut st = lock(&s.state);
            s.side_posted.store(false, Ordering::Relaxed);
            st.side.take().is_some()
        };
        let side_panic = if reclaimed {
            // No worker was free before `main` ended: the pool is free now.
            catch_unwind(AssertUnwindSafe(|| side(SidePlace::Alone))).err()
        } else {
            let mut spins = 0;
            while !s.side_finished.load(Ordering::Acquire) && spins < SPIN {
                std::hint::spin_loop();
                spins += 1;
            }
            let mut st = lock(&s.state);
            while !s.side_finished.load(Ordering::Acquire) {
                st.caller_asleep = true;
                st = s.done.wait(st).unwrap_or_else(|e| e.into_inner());
            }
            st.caller_asleep = false;
            st.side_panic.take()
        };
        drop(one);
        if let Some(p) = main_panic.or(side_panic) {
            resume_unwind(p);
        }
    }
}

impl Drop for ThreadPool {
    fn drop(&mut self) {
        {
            let mut st = lock(&self.shared.state);
            st.shutdown = true;
            self.shared.generation.fetch_add(1, Ordering::Release);
            self.shared.start.notify_all();
        }
        for h in self.handles.drain(..) {
            let _ = h.join();
        }
    }
}

/// Runs `f` on a thread named `name` with a `stack` byte stack and returns
/// its result. A tape keeps its nodes inline (8192 of them are about
/// 1.8 MB) and the front end is built on the stack before it is boxed, more
/// than a test harness thread's 2 MiB holds beside the caller's frames.
pub fn on_large_stack<T: Send>(name: &str, stack: usize, f: impl FnOnce() -> anyhow::Result<T> + Send) -> anyhow::Result<T> {
    std::thread::scope(|s| {
        std::thread::Builder::new()
            .name(name.into())
            .stack_size(stack)
            .spawn_scoped(s, f)
            .map_err(|e| anyhow::anyhow!("cannot start the {name} thread: {e}"))?
            .join()
            .map_err(|_| anyhow::anyhow!("the {name} thread panicked (a bug)"))?
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use ovo_core::exec::for_each_part;

    #[test]
    fn every_task_runs_once_on_a_worker_with_its_own_scratch() {
        for threads in 1..=4 {
            let pool = ThreadPool::new(threads, 8).unwrap();
            for round in 0..200usize {
                let mut v = vec![0usize; round % 37];
                for_each_part(&pool, &mut v, 3, &|i, part, scratch| {
                    assert_eq!(scratch.len(), 8);
                    scratch.fill(i as f32);
                    for x in part.iter_mut() {
                        *x += i + 1;
                    }
                });
                let want: Vec<usize> = (0..v.len()).map(|j| j / 3 + 1).collect();
                assert_eq!(v, want, "threads {threads} round {round}");
            }
        }
    }

    #[test]
    fn a_panicking_task_is_raised_in_the_caller_and_the_pool_still_works() {
        let pool = ThreadPool::new(3, 0).unwrap();
        let r = catch_unwind(AssertUnwindSafe(|| {
            pool.run(16, &|t| {
                if t.index == 5 {
                    panic!("task 5 broke");
                }
            })
        }));
        assert!(r.is_err());
        let count = AtomicUsize::new(0);
        pool.run(16, &|_| {
            count.fetch_add(1, Ordering::Relaxed);
        });
        assert_eq!(count.load(Ordering::Relaxed), 16);
    }

    #[test]
    fn beside_runs_each_task_once_and_the_side_on_a_free_worker() {
        for threads in 1..=3 {
            let pool = ThreadPool::new(threads, 0).unwrap();
            for round in 0..20 {
                let (mut sides, mut mains) = (0, 0);
                let mut place = None;
                let started = AtomicBool::new(false);
                pool.beside(
                    &mut |p| {
                        started.store(true, Ordering::Release);
                        sides += 1;
                        place = Some(p);
                    },
                    &mut || {
                        mains += 1;
                        // Kernels of the main task still split meanwhile.
                        let count = AtomicUsize::new(0);
                        pool.run(8, &|_| {
                            count.fetch_add(1, Ordering::Relaxed);
                        });
                        assert_eq!(count.load(Ordering::Relaxed), 8);
                        // Give a worker time to take the side (threads > 1).
                        let t = std::time::Instant::now();
                        while threads > 1 && !started.load(Ordering::Acquire) && t.elapsed().as_secs() < 5 {
                            std::hint::spin_loop();
                        }
                    },
                );
                assert_eq!((sides, mains), (1, 1), "threads {threads} round {round}");
                let want = if threads == 1 { SidePlace::Alone } else { SidePlace::Beside };
                assert_eq!(place, Some(want), "threads {threads} round {round}");
            }
            assert_eq!(pool.sides_on_workers(), if threads == 1 { 0 } else { 20 });
        }
    }

    #[test]
    fn an_alone_pool_runs_everything_on_the_caller_and_splits_again_after() {
        let pool = ThreadPool::new(3, 0).unwrap();
        let caller = std::thread::current().id();
        for alone in [true, false, true, false] {
            pool.set_alone(alone);
            assert_eq!(pool.workers(), if alone { 1 } else { 3 });
            let others = AtomicUsize::new(0);
            for _ in 0..50 {
                pool.run(6, &|t| {
                    if std::thread::current().id() != caller || t.worker != 0 {
                        others.fetch_add(1, Ordering::Relaxed);
                    }
                    // Long enough that a spinning worker joins when it may.
                    std::thread::sleep(std::time::Duration::from_micros(200));
                });
            }
            let mut place = None;
            let before = pool.sides_on_workers();
            pool.beside(&mut |p| place = Some((p, std::thread::current().id() == caller)), &mut || {
                // Give a worker time to take the side when it may.
                let t = std::time::Instant::now();
                while !alone && pool.sides_on_workers() == before && t.elapsed().as_secs() < 5 {
                    std::hint::spin_loop();
                }
            });
            if alone {
                assert_eq!(others.load(Ordering::Relaxed), 0, "a task left the calling thread of an alone pool");
                assert_eq!(place, Some((SidePlace::Alone, true)));
            } else {
                assert!(others.load(Ordering::Relaxed) > 0, "the pool no longer splits after set_alone(false)");
                assert_eq!(place, Some((SidePlace::Beside, false)));
            }
        }
    }

    #[test]
    fn a_beside_inside_the_main_task_runs_its_tasks_in_turn() {
        let pool = ThreadPool::new(2, 0).unwrap();
        let mut inner = None;
        pool.beside(&mut |_| {}, &mut || pool.beside(&mut |p| inner = Some(p), &mut || {}));
        assert_eq!(inner, Some(SidePlace::Alone));
    }

    #[test]
    fn a_panic_in_either_task_is_raised_after_both_ran_and_the_pool_still_works() {
        let pool = ThreadPool::new(2, 0).unwrap();
        for side_panics in [true, false] {
            let (sides, mains) = (AtomicUsize::new(0), AtomicUsize::new(0));
            let r = catch_unwind(AssertUnwindSafe(|| {
                pool.beside(
                    &mut |_| {
                        sides.fetch_add(1, Ordering::Relaxed);
                        assert!(!side_panics, "the side broke");
                    },
                    &mut || {
                        mains.fetch_add(1, Ordering::Relaxed);
                        assert!(side_panics, "the main task broke");
                    },
                )
            }));
            assert!(r.is_err());
            assert_eq!((sides.load(Ordering::Relaxed), mains.load(Ordering::Relaxed)), (1, 1));
        }
        let count = AtomicUsize::new(0);
        pool.beside(
            &mut |_| {
                count.fetch_add(1, Ordering::Relaxed);
            },
            &mut || {
                pool.run(4, &|_| {
                    count.fetch_add(1, Ordering::Relaxed);
                });
            },
        );
        assert_eq!(count.load(Ordering::Relaxed), 5);
    }

    #[test]
    fn zero_threads_is_a_clear_error() {
        assert!(ThreadPool::new(0, 0).err().unwrap().to_string().contains("at least 1"));
    }
}
