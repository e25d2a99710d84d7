//! The network front end's per-frame path (FlowNet both ways, DepthNet on
//! a keyframe, the refinement targets, adaptation steps with forward, loss,
//! backward and Adam) allocates nothing: every byte is the one slice handed
//! to `NetFrontEnd::new`. A counting global allocator counts this thread's
//! allocations inside the window; image decoding and setup stay outside.

use ovo::datasets::{self, ColorMode};
use ovo::vo_inputs::{planar_rgb, relative_pose_f32, to_core};
use ovo_core::nn::depthnet::DepthNetConfig;
use ovo_core::nn::flownet::FlowNetConfig;
use ovo_core::refine::photometric::Camera;
use ovo_core::vo::adapt::{AdaptConfig, NetFrontEnd};
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

struct Counting;

thread_local! {
    static COUNTING: Cell<bool> = const { Cell::new(false) };
    static COUNTED: Cell<usize> = const { Cell::new(0) };
}

fn note() {
    if COUNTING.with(|c| c.get()) {
        COUNTED.with(|n| n.set(n.get() + 1));
    }
}

// SAFETY: every call is forwarded unchanged to the system allocator; the
// wrapper only bumps a per-thread counter.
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

fn allocations_during(f: impl FnOnce()) -> usize {
    let before = COUNTED.with(|n| n.get());
    COUNTING.with(|c| c.set(true));
    f();
    COUNTING.with(|c| c.set(false));
    COUNTED.with(|n| n.get()) - before
}

#[test]
fn per_frame_network_and_adaptation_path_allocates_nothing() {
    const N: usize = 2048;
    let (h, w) = (64, 96);
    std::thread::scope(|s| {
        std::thread::Builder::new()
            .stack_size(64 << 20)
            .spawn_scoped(s, || {
                let seq = datasets::open(&ovo_tests::fixtures().join("sequences/indoor-tum")).unwrap();
                let k = seq.intrinsics().resized(seq.native_size(), (w, h));
                let mut d = DepthNetConfig::new(h, w, 0.5);
                d.max_depth = 10.0;
                let cfg = AdaptConfig::new(FlowNetConfig::small(h, w, 2), d, Camera { fx: k.fx as f32, fy: k.fy as f32, cx: k.cx as f32, cy: k.cy as f32 });
                let mut mem = vec![0.0f32; NetFrontEnd::<N>::memory_len(&cfg).unwrap()];
                let mut fe = Box::new(NetFrontEnd::<N>::new(&cfg, &mut mem, 1).unwrap());
                let mut images = Vec::new();
                for i in 0..3 {
                    let f = seq.frame(i, ColorMode::Rgb, Some((w, h))).unwrap();
                    let mut v = vec![0.0; 3 * w * h];
                    planar_rgb(&f.image, &mut v).unwrap();
                    images.push(v);
                }
                let inv = vec![0.5f32; w * h];
                let (p0, p2) = (seq.gt_pose(0).unwrap().unwrap(), seq.gt_pose(2).unwrap().unwrap());
                let pose = relative_pose_f32(&to_core(&p2), &to_core(&p0));
                let mut steps = 0;
                let n = allocations_during(|| {
                    fe.set_keyframe(&images[0]).unwrap();
                    for img in &images[1..] {
                        fe.flow(img).unwrap();
                        fe.set_targets(&inv, &pose).unwrap();
                        steps += fe.adapt(2).unwrap().steps;
                    }
                    fe.set_keyframe(&images[2]).unwrap();
                });
                assert_eq!(steps, 4, "every adaptation step ran");
                assert_eq!(n, 0, "the per-frame path allocated {n} times");
            })
            .unwrap()
            .join()
            .unwrap()
    });
}
