//! What it costs one core to read what another core has just written,
//! against reading what it wrote itself (docs/bench.md, issue 12).
//!
//! A kernel split over threads hands its output to the next kernel, and
//! ovo's kernels each choose their own split. Where the cores share a cache
//! that costs little; where they do not (a VM's two vCPUs on different core
//! complexes, say) every line the other core wrote comes over the
//! interconnect. Two measurements:
//!
//! - a round trip of one cache line between two threads (each waits for the
//!   other's store, then stores);
//! - read bandwidth over buffers from 128 KB to 64 MB, right after the
//!   other thread filled the buffer, and right after this thread did.
//!
//! Run: `cargo run --release -p ovo --example core_to_core`.

use std::hint::black_box;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Barrier;
use std::time::Instant;

const ROUND_TRIPS: usize = 1_000_000;
const READS: usize = 20;

/// Sums `data` with eight independent 8-lane accumulators, so the loop is
/// bound by loads rather than by the latency of one add chain.
fn sum(data: &[f32]) -> f32 {
    let mut acc = [[0.0f32; 8]; 8];
    for block in data.chunks_exact(64) {
        for (a, lane) in acc.iter_mut().zip(block.chunks_exact(8)) {
            for (x, &v) in a.iter_mut().zip(lane) {
                *x += v;
            }
        }
    }
    acc.iter().flatten().sum()
}

fn fill(data: &mut [f32], salt: usize) {
    for (i, x) in data.iter_mut().enumerate() {
        *x = (i.wrapping_add(salt) % 1024) as f32;
    }
}

/// Nanoseconds for one line to go to the other thread and back.
fn round_trip() -> f64 {
    let flag = AtomicUsize::new(0);
    let t = Instant::now();
    std::thread::scope(|s| {
        s.spawn(|| {
            for i in 0..ROUND_TRIPS {
                while flag.load(Ordering::Acquire) != 2 * i + 1 {
                    std::hint::spin_loop();
                }
                flag.store(2 * i + 2, Ordering::Release);
            }
        });
        for i in 0..ROUND_TRIPS {
            flag.store(2 * i + 1, Ordering::Release);
            while flag.load(Ordering::Acquire) != 2 * i + 2 {
                std::hint::spin_loop();
            }
        }
    });
    t.elapsed().as_secs_f64() / ROUND_TRIPS as f64 * 1e9
}

/// GB/s reading `len` f32 right after the other thread wrote them, and
/// right after this thread did.
fn handoff(len: usize) -> (f64, f64) {
    let mut data = vec![0.0f32; len];
    let ptr = SendPtr(data.as_mut_ptr());
    let barrier = Barrier::new(2);
    let (mut theirs, mut mine) = (0.0, 0.0);
    std::thread::scope(|s| {
        s.spawn(|| {
            let ptr = &ptr;
            for r in 0..READS {
                barrier.wait();
                // SAFETY: between the two barriers only this thread touches
                // the buffer; the main thread reads it after the second.
                #[allow(unsafe_code)]
                let data = unsafe { std::slice::from_raw_parts_mut(ptr.0, len) };
                fill(data, r);
                barrier.wait();
            }
        });
        for r in 0..READS {
            barrier.wait();
            barrier.wait();
            // SAFETY: the other thread is between its second and first
            // barrier, not touching the buffer, until this round ends.
            #[allow(unsafe_code)]
            let data = unsafe { std::slice::from_raw_parts_mut(ptr.0, len) };
            let t = Instant::now();
            black_box(sum(data));
            theirs += t.elapsed().as_secs_f64();
            fill(data, r + 1);
            let t = Instant::now();
            black_box(sum(data));
            mine += t.elapsed().as_secs_f64();
        }
    });
    let bytes = (len * 4 * READS) as f64;
    (bytes / theirs / 1e9, bytes / mine / 1e9)
}

/// The buffer's pointer, handed to the other thread, which uses it only
/// between barriers (see `handoff`).
struct SendPtr(*mut f32);
// SAFETY: see `handoff`: the two threads never touch the buffer at once.
#[allow(unsafe_code)]
unsafe impl Sync for SendPtr {}

fn main() {
    println!("one cache line, there and back: {:.0} ns", round_trip());
    println!("read GB/s: after the other core wrote the buffer / after this core did");
    for kb in [128usize, 256, 1024, 4096, 16384, 65536] {
        let (theirs, mine) = handoff(kb * 1024 / 4);
        println!("{kb:>6} KB: {theirs:6.1} / {mine:6.1}");
    }
}
