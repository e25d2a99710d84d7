//! Parallel work, supplied by the caller, that cannot change a bit.
//!
//! The core owns no threads (it has none to own on a microcontroller). A
//! kernel that can split its work hands independent tasks to an
//! [`Executor`] the caller supplies: the shell's thread pool, or
//! [`Sequential`], the default everywhere, which runs nothing in parallel.
//!
//! Why the result cannot depend on the executor: a task writes only its own
//! disjoint part of the output (a block of GEMM rows, a range of pixels) and
//! reads only inputs, and no sum is ever split across tasks. Every output
//! element is therefore computed by the same instructions in the same order
//! whichever thread runs its task, in whatever order the tasks run, and for
//! any number of workers. Parallel kernels check everything before they
//! hand out a task, so a task has nothing left to refuse.
//!
//! This module holds one of the core's two pieces of `unsafe` (the other is
//! the GEMM's SIMD): [`for_each_part`] lends each task its own `&mut` part
//! of one output slice. It is sound because [`Executor`] is an `unsafe
//! trait` whose implementor promises to run each task index exactly once.

use core::marker::PhantomData;

/// One task as the executor hands it over.
pub struct Task<'s> {
    /// Which task, `0..tasks`.
    pub index: usize,
    /// Which worker runs it, `0..workers()`; no two tasks that run at the
    /// same time share it (state kept per worker can be used without locks
    /// being contended).
    pub worker: usize,
    /// This worker's scratch, `scratch_len()` elements, not shared with any
    /// task running at the same time; its contents on entry are unspecified.
    pub scratch: &'s mut [f32],
}

/// Runs independent tasks, possibly at the same time.
///
/// # Safety
/// An implementation promises, for every call of [`Executor::run`]:
/// - `task` is called exactly once for each index in `0..tasks`, and `run`
///   returns only after every call has returned;
/// - calls that overlap in time get different `worker` values, each below
///   [`Executor::workers`], and non-overlapping `scratch` slices, each of
///   [`Executor::scratch_len`] elements;
/// - if a call panics, `run` still waits for all the others before it
///   returns or unwinds;
/// - [`Executor::beside`] calls `side` and `main` exactly once each and
///   returns or unwinds only after both have returned.
///
/// The core relies on the first promise for memory safety: a task writes
/// through a `&mut` part of an output that only its index owns.
#[allow(unsafe_code)]
pub unsafe trait Executor: Sync {
    /// How many tasks may run at the same time (1: sequential).
    fn workers(&self) -> usize;
    /// f32 elements of per-worker scratch each task gets (0 if none). A
    /// kernel that needs more runs sequentially on its own scratch instead.
    fn scratch_len(&self) -> usize;
    /// Multiply-adds (or elements, for kernels without them) below which a
    /// task is not worth handing out: about what waking a worker costs.
    /// Tests return 1 to make kernels split even tiny work.
    fn min_task_work(&self) -> usize {
        1 << 18
    }
    /// Runs `task` for every index in `0..tasks` (see the trait's contract).
    fn run(&self, tasks: usize, task: &(dyn Fn(Task<'_>) + Sync));
    /// Runs `side` and `main`, each exactly once, possibly at the same time
    /// (`side` on a worker, `main` on the calling thread), and returns when
    /// both have returned. A panic in either is raised only after both
    /// have returned.
    ///
    /// Why: two independent pieces of work (the two networks' halves of an
    /// adaptation step) are coarser tasks than any kernel's, and a core
    /// that runs a whole piece on its own data avoids the cost of splitting
    /// each kernel in two (docs/bench.md: the same work took 1.48x the CPU
    /// time split kernel by kernel). `main`'s kernels go on splitting over
    /// this executor, and a worker that finishes `side` joins them.
    ///
    /// `side` is told where it runs ([`SidePlace`]): beside `main` it must
    /// run its kernels on [`SEQUENTIAL`]. Neither can see the other's
    /// data (the borrows are disjoint), so the results are the same bits
    /// however the two overlap. The default runs `side` alone, then `main`.
    fn beside(&self, side: &mut SideTask<'_>, main: &mut (dyn FnMut() + '_)) {
        side(SidePlace::Alone);
        main();
    }
}

/// Where [`Executor::beside`] runs its side task.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SidePlace {
    /// Before or after the main task: its kernels may split their work over
    /// the executor as usual.
    Alone,
    /// On a worker at the same time as the main task, whose kernels the
    /// other workers serve: its own kernels must run on [`SEQUENTIAL`].
    Beside,
}

/// What [`Executor::beside`] runs beside the main task.
pub type SideTask<'f> = dyn FnMut(SidePlace) + Send + 'f;

/// The executor that runs every task on the calling thread, in index order.
/// Kernels never split work for it (it has one worker), so with it every
/// kernel runs exactly its sequential code.
#[derive(Clone, Copy, Debug, Default)]
pub struct Sequential;

/// A `Sequential` to point at where an `&'static dyn Executor` is wanted.
pub static SEQUENTIAL: Sequential = Sequential;

// SAFETY: indices in order, one at a time, on this thread; worker 0 only.
#[allow(unsafe_code)]
unsafe impl Executor for Sequential {
    fn workers(&self) -> usize {
        1
    }
    fn scratch_len(&self) -> usize {
        0
    }
    fn run(&self, tasks: usize, task: &(dyn Fn(Task<'_>) + Sync)) {
        for index in 0..tasks {
            task(Task { index, worker: 0, scratch: &mut [] });
        }
    }
}

/// A slice cut into consecutive parts of `part` elements (the last may be
/// shorter), each of which can be borrowed mutably by the one task that owns
/// its index.
struct Parts<'a, T> {
    ptr: *mut T,
    len: usize,
    part: usize,
    _borrow: PhantomData<&'a mut [T]>,
}

// SAFETY: a `Parts` only hands out disjoint `&mut [T]` (one per index, see
// `get`), so sharing it between threads is sharing `&mut [T]` parts, which
// is sound for `T: Send`.
#[allow(unsafe_code)]
unsafe impl<T: Send> Sync for Parts<'_, T> {}

impl<'a, T> Parts<'a, T> {
    fn new(data: &'a mut [T], part: usize) -> Self {
        Parts { ptr: data.as_mut_ptr(), len: data.len(), part: part.max(1), _borrow: PhantomData }
    }
    fn count(&self) -> usize {
        self.len.div_ceil(self.part)
    }
    /// The borrowed slice's first element (a method, so that a closure
    /// captures the `Sync` whole rather than its pointer field).
    fn base(&self) -> *mut T {
        self.ptr
    }
    /// Part `i` (empty past the end).
    ///
    /// # Safety
    /// No two borrows of the same `i` may be alive at once.
    #[allow(unsafe_code)]
    unsafe fn get(&self, i: usize) -> &'a mut [T] {
        let start = i.saturating_mul(self.part).min(self.len);
        let end = start.saturating_add(self.part).min(self.len);
        // SAFETY: `start..end` lies inside the borrowed slice; parts of
        // different indices do not overlap, and the caller promises one
        // borrow per index.
        unsafe { core::slice::from_raw_parts_mut(self.ptr.add(start), end - start) }
    }
}

/// What [`for_each_part`] runs: `(part index, the part, the worker's scratch)`.
pub type PartTask<'f, T> = dyn Fn(usize, &mut [T], &mut [f32]) + Sync + 'f;

/// What [`for_each_part_on_worker`] runs: `(part index, worker, the part)`.
pub type WorkerPartTask<'f, T> = dyn Fn(usize, usize, &mut [T]) + Sync + 'f;

/// Runs `f(i, part_i, scratch)` for every consecutive part of `part`
/// elements of `data` (the last may be shorter; none if `data` is empty),
/// on `exec`. Each part is borrowed by exactly one task.
pub fn for_each_part<T: Send>(exec: &dyn Executor, data: &mut [T], part: usize, f: &PartTask<'_, T>) {
    let parts = Parts::new(data, part);
    exec.run(parts.count(), &|t: Task<'_>| {
        // SAFETY: the executor's contract runs each index exactly once, so
        // part `t.index` has exactly one borrower.
        #[allow(unsafe_code)]
        let p = unsafe { parts.get(t.index) };
        f(t.index, p, t.scratch);
    });
}

/// [`for_each_part`] whose `f(i, worker, part_i)` also learns which worker
/// runs it, so that state kept per worker (one network replica each, say)
/// can serve the task without contention.
pub fn for_each_part_on_worker<T: Send>(exec: &dyn Executor, data: &mut [T], part: usize, f: &WorkerPartTask<'_, T>) {
    let parts = Parts::new(data, part);
    exec.run(parts.count(), &|t: Task<'_>| {
        // SAFETY: as in `for_each_part`: one borrower per index.
        #[allow(unsafe_code)]
        let p = unsafe { parts.get(t.index) };
        f(t.index, t.worker, p);
    });
}

/// What [`for_each_part2`] runs: `(part index, part of a, part of b, the
/// worker's scratch)`.
pub type Part2Task<'f, T> = dyn Fn(usize, &mut [T], &mut [T], &mut [f32]) + Sync + 'f;

/// Two slices cut into the same number of parts, `part_a` elements of `a`
/// and `part_b` of `b` each (a plane's values and its two statistics, the x
/// and y rows of a coordinate gradient): task `i` gets part `i` of both.
/// Slices whose part counts differ run nothing and give `false`.
pub fn for_each_part2<T: Send>(exec: &dyn Executor, a: &mut [T], part_a: usize, b: &mut [T], part_b: usize, f: &Part2Task<'_, T>) -> bool {
    let (pa, pb) = (Parts::new(a, part_a), Parts::new(b, part_b));
    if pa.count() != pb.count() {
        return false;
    }
    exec.run(pa.count(), &|t: Task<'_>| {
        // SAFETY: as in `for_each_part`: one borrower per index, in each slice.
        #[allow(unsafe_code)]
        let (x, y) = unsafe { (pa.get(t.index), pb.get(t.index)) };
        f(t.index, x, y, t.scratch);
    });
    true
}

/// What [`for_each_part3`] runs: `(part index, part of a, of b, of c)`.
pub type Part3Task<'f, T> = dyn Fn(usize, &mut [T], &mut [T], &mut [T]) + Sync + 'f;

/// [`for_each_part`] over three slices of one length at once: task `i`
/// gets part `i` of each (an optimiser updating values and two moments
/// element by element). Slices of different lengths run nothing and give
/// `false`.
pub fn for_each_part3<T: Send>(exec: &dyn Executor, a: &mut [T], b: &mut [T], c: &mut [T], part: usize, f: &Part3Task<'_, T>) -> bool {
    if a.len() != b.len() || a.len() != c.len() {
        return false;
    }
    let (pa, pb, pc) = (Parts::new(a, part), Parts::new(b, part), Parts::new(c, part));
    exec.run(pa.count(), &|t: Task<'_>| {
        // SAFETY: as in `for_each_part`: one borrower per index, in each slice.
        #[allow(unsafe_code)]
        let (x, y, z) = unsafe { (pa.get(t.index), pb.get(t.index), pc.get(t.index)) };
        f(t.index, x, y, z);
    });
    true
}

/// Columns `first..first + width` of every row of a row-major matrix,
/// lent to one task by [`for_each_column_block`].
pub struct ColumnBlock<'b, T> {
    ptr: *mut T,
    rows: usize,
    row_len: usize,
    first: usize,
    width: usize,
    _borrow: PhantomData<&'b mut [T]>,
}

impl<T> ColumnBlock<'_, T> {
    /// The block's first column.
    pub fn first(&self) -> usize {
        self.first
    }
    /// Its number of columns.
    pub fn width(&self) -> usize {
        self.width
    }
    /// The block's part of row `r` (empty past the last row).
    pub fn row(&mut self, r: usize) -> &mut [T] {
        if r >= self.rows {
            return &mut [];
        }
        // SAFETY: `r < rows` and `first + width <= row_len`, so the range lies
        // inside the matrix `for_each_column_block` borrowed; blocks of other
        // tasks cover other columns, and `&mut self` makes this the only
        // borrow of the block.
        #[allow(unsafe_code)]
        unsafe {
            core::slice::from_raw_parts_mut(self.ptr.add(r * self.row_len + self.first), self.width)
        }
    }
}

/// What [`for_each_column_block`] runs: `(block index, the block)`.
pub type ColumnTask<'f, T> = dyn Fn(usize, ColumnBlock<'_, T>) + Sync + 'f;

/// Cuts the row-major matrix `data` (`row_len` columns, as many rows as
/// fit) into blocks of `width` consecutive columns across every row (the
/// last may be narrower) and runs `f(i, block_i)` for each on `exec`. For
/// kernels whose work is per pixel over several planes (sampling an image
/// at a pixel's coordinates writes that pixel in every channel): a task
/// owns its pixels in every plane. Nothing runs when `row_len` or `width`
/// is 0 or `data` holds no whole row.
pub fn for_each_column_block<T: Send>(exec: &dyn Executor, data: &mut [T], row_len: usize, width: usize, f: &ColumnTask<'_, T>) {
    if row_len == 0 || width == 0 {
        return;
    }
    let rows = data.len() / row_len;
    if rows == 0 {
        return;
    }
    let whole = Parts::new(data, rows * row_len);
    let blocks = row_len.div_ceil(width);
    exec.run(blocks, &|t: Task<'_>| {
        let first = t.index * width;
        // The executor's contract runs each index exactly once, and block
        // `t.index` covers columns no other index covers, so no two blocks
        // alive at once overlap (what `ColumnBlock::row` relies on).
        let block = ColumnBlock { ptr: whole.base(), rows, row_len, first, width: width.min(row_len - first), _borrow: PhantomData };
        f(t.index, block);
    });
}

/// Sets every element of `data` to `value`, split over `exec` when it is
/// long enough (parts of whole cache lines). A store of one value: the
/// bits cannot depend on the split.
///
/// Why: a backward pass zeroes every gradient buffer before the kernels
/// that fill it, megabytes a step; on the calling thread alone that is
/// time the other workers wait through.
pub fn fill_par(exec: &dyn Executor, data: &mut [f32], value: f32) {
    for_each_range(exec, data, 1, &|_, p| p.fill(value));
}

/// Runs `f(start, part)` over consecutive ranges of `data` (`start` is the
/// range's offset; ranges of whole cache lines), split over `exec` only
/// when `data.len() * cost` units of work are worth it, else once over all
/// of it. For element-by-element work, whose bits cannot depend on the
/// split.
pub fn for_each_range(exec: &dyn Executor, data: &mut [f32], cost: usize, f: &(dyn Fn(usize, &mut [f32]) + Sync)) {
    let tasks = split_count(exec, data.len().saturating_mul(cost));
    if tasks <= 1 {
        f(0, data);
        return;
    }
    let part = data.len().div_ceil(tasks).div_ceil(16) * 16;
    for_each_part(exec, data, part, &|i, p, _| f(i * part, p));
}

/// The number of tasks worth splitting `work` units (multiply-adds or
/// elements) into on `exec`: one per worker, but none smaller than
/// [`Executor::min_task_work`]; at least 1.
pub fn split_count(exec: &dyn Executor, work: usize) -> usize {
    exec.workers().min(work / exec.min_task_work().max(1)).max(1)
}

#[cfg(test)]
mod tests {
    use super::*;
    use core::sync::atomic::{AtomicUsize, Ordering};

    /// Runs tasks in reverse order on worker 1 with scratch: a valid
    /// executor that is not `Sequential`.
    struct Reversed;
    #[allow(unsafe_code)]
    unsafe impl Executor for Reversed {
        fn workers(&self) -> usize {
            2
        }
        fn scratch_len(&self) -> usize {
            4
        }
        fn run(&self, tasks: usize, task: &(dyn Fn(Task<'_>) + Sync)) {
            let mut s = [0.0f32; 4];
            for index in (0..tasks).rev() {
                task(Task { index, worker: 1, scratch: &mut s });
            }
        }
    }

    #[test]
    fn every_element_is_in_exactly_one_part_whatever_the_order() {
        for exec in [&Sequential as &dyn Executor, &Reversed] {
            for (len, part) in [(10, 3), (9, 3), (1, 5), (0, 4), (7, 1)] {
                let mut v = vec![0u32; len];
                let calls = AtomicUsize::new(0);
                for_each_part(exec, &mut v, part, &|i, p, _| {
                    calls.fetch_add(1, Ordering::Relaxed);
                    for (j, x) in p.iter_mut().enumerate() {
                        *x += (i * part + j) as u32 + 1;
                    }
                });
                assert_eq!(calls.load(Ordering::Relaxed), len.div_ceil(part));
                assert_eq!(v, (1..=len as u32).collect::<Vec<_>>());
            }
        }
    }

    #[test]
    fn the_default_beside_runs_the_side_alone_then_the_main_task() {
        for exec in [&Sequential as &dyn Executor, &Reversed] {
            let order = AtomicUsize::new(0);
            let (mut side_at, mut main_at, mut place) = (0, 0, None);
            exec.beside(
                &mut |p| {
                    side_at = order.fetch_add(1, Ordering::Relaxed) + 1;
                    place = Some(p);
                },
                &mut || main_at = order.fetch_add(1, Ordering::Relaxed) + 1,
            );
            assert_eq!((side_at, main_at, place), (1, 2, Some(SidePlace::Alone)));
        }
    }

    #[test]
    fn split_count_respects_workers_and_minimum_size() {
        assert_eq!(split_count(&Sequential, 1 << 30), 1);
        assert_eq!(split_count(&Reversed, 1 << 30), 2);
        assert_eq!(split_count(&Reversed, 1 << 18), 1);
        assert_eq!(split_count(&Reversed, 0), 1);
    }
}
