//! A counting global allocator for the "allocates nothing" tests.
//!
//! A test binary installs it with
//! `#[global_allocator] static A: CountingAllocator = CountingAllocator;`
//! and wraps the code under test in [`allocations_during`]. Setup outside
//! the closure may allocate freely. The flag and the count are per thread:
//! tests run in parallel, and one test's allocations must not show up in
//! another's window. Both thread-locals are const-initialised and have no
//! destructor, so reading them from inside the allocator never allocates.
//!
//! Also included by path from `std-shell/tests/` (one copy of the code for
//! every allocation test of the workspace).

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

pub struct CountingAllocator;

thread_local! {
    static COUNTING: Cell<bool> = const { Cell::new(false) };
    static COUNTED: Cell<usize> = const { Cell::new(0) };
}

fn note() {
    // try_with: a thread being torn down may still free or allocate.
    let _ = COUNTING.try_with(|c| {
        if c.get() {
            let _ = COUNTED.try_with(|n| n.set(n.get() + 1));
        }
    });
}

// SAFETY: every call is forwarded unchanged to the system allocator; the
// wrapper only bumps a thread-local counter, which never allocates.
unsafe impl GlobalAlloc for CountingAllocator {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        note();
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        note();
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        note();
        unsafe { System.realloc(ptr, layout, new_size) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
}

/// Allocations (alloc, alloc_zeroed, realloc) made by `f` on this thread.
/// Only meaningful in a binary whose global allocator is [`CountingAllocator`].
pub fn allocations_during(f: impl FnOnce()) -> usize {
    let before = COUNTED.with(|n| n.get());
    COUNTING.with(|c| c.set(true));
    f();
    COUNTING.with(|c| c.set(false));
    COUNTED.with(|n| n.get()) - before
}
