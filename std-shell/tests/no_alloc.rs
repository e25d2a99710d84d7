//! A training step of the core (forward, backward, Adam) allocates nothing:
//! every byte comes from the caller's buffers handed over at setup.
//!
//! A counting global allocator counts the allocations made by the thread
//! under test while a flag is set; setup (buffers, tape, network, Adam) is
//! outside the counted window, the training steps inside it.

use ovo_core::learn::adam::{Adam, AdamConfig};
use ovo_core::tape::check_net::{self, CheckNet};
use ovo_core::tape::Tape;
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicUsize, Ordering};

struct Counting;

static COUNTED: AtomicUsize = AtomicUsize::new(0);

thread_local! {
    // const-initialised and without a destructor, so reading it from inside
    // the allocator never allocates itself.
    static COUNTING: Cell<bool> = const { Cell::new(false) };
}

fn note() {
    if COUNTING.with(|c| c.get()) {
        COUNTED.fetch_add(1, Ordering::SeqCst);
    }
}

// SAFETY: every call is forwarded unchanged to the system allocator; the
// wrapper only bumps a counter.
unsafe impl GlobalAlloc for Counting {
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

#[global_allocator]
static ALLOCATOR: Counting = Counting;

/// Allocations made by `f` on this thread.
fn allocations_during(f: impl FnOnce()) -> usize {
    let before = COUNTED.load(Ordering::SeqCst);
    COUNTING.with(|c| c.set(true));
    f();
    COUNTING.with(|c| c.set(false));
    COUNTED.load(Ordering::SeqCst) - before
}

#[test]
fn training_steps_allocate_nothing() {
    // Setup: allocation allowed.
    let cfg = CheckNet::tape_config();
    let mut mem = vec![0.0f32; Tape::<{ check_net::MAX_NODES }>::memory_len(&cfg)];
    let adam_cfg = AdamConfig::with_lr(1e-3, check_net::PARAM_LEN);
    let mut moments = vec![0.0f32; Adam::memory_len(&adam_cfg)];
    let mut tape = Tape::<{ check_net::MAX_NODES }>::new(&cfg, &mut mem).expect("tape memory");
    let net = CheckNet::new(&mut tape, 3).expect("parameters");
    let mut adam = Adam::new(&adam_cfg, &mut moments).expect("adam memory");
    let (img1, img2) = CheckNet::images(3);

    // The counter works: a deliberate allocation inside the window is seen.
    assert_eq!(allocations_during(|| drop(std::hint::black_box(vec![1u8; 16]))), 1);

    let mut losses = [0.0f32; 4];
    let mut failure = None;
    let n = allocations_during(|| {
        for l in losses.iter_mut() {
            tape.reset();
            let step = net.loss(&mut tape, &img1, &img2).and_then(|loss| {
                *l = tape.value(loss)?.first().copied().unwrap_or(f32::NAN);
                tape.backward(loss)
            });
            if let Err(e) = step {
                failure = Some(e);
                return;
            }
            if adam.step(&mut tape).is_err() {
                return;
            }
        }
    });
    assert_eq!(failure, None, "training step failed");
    assert_eq!(adam.steps(), 4, "every step reached Adam");
    assert_eq!(n, 0, "{n} allocations during 4 training steps");
    assert!(losses.iter().all(|l| l.is_finite()), "losses {losses:?}");
}
