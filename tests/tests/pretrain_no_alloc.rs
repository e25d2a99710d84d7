//! A pretraining step (sampling, augmentation, forward, loss, backward,
//! Adam) allocates nothing once set up: counted with a global allocator
//! (this thread only), for both networks, augmentation on; FlowNet also
//! with the odometry's warm starts and the photometric augmentation, on
//! pairs both ways at several gaps.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use ovo::pretrain::augment::Augment;
use ovo::pretrain::data::{self, Need};
use ovo::pretrain::nets::{Batch, NODES};
use ovo::pretrain::{self, NetKind, Options, StepContext};
use ovo_core::learn::adam::Adam;
use ovo_core::learn::losses::{LossConfig, Losses};
use ovo_core::tape::Tape;

struct Counting;

thread_local! {
    static COUNT: Cell<usize> = const { Cell::new(0) };
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        let _ = COUNT.try_with(|c| c.set(c.get() + 1));
        unsafe { System.alloc(l) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        unsafe { System.dealloc(p, l) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn count() -> usize {
    COUNT.with(|c| c.get())
}

fn steps_allocate_nothing(net: NetKind, h: usize, w: usize) {
    let at_start = count();
    let street = ovo_tests::fixtures().join("sequences/street-kitti");
    let mut o = Options::new(vec![street.clone()], net, std::env::temp_dir().join("unused.safetensors"));
    o.height = h;
    o.width = w;
    o.iters = 2;
    o.width_mult = 0.25;
    o.seed = 3;
    let need = if net == NetKind::Flow { Need::Flow } else { Need::Depth };
    let flow = net == NetKind::Flow;
    // FlowNet: pairs both ways up to 3 frames apart, so that warm starts of
    // both kinds are drawn.
    let train = if flow { data::load_set_gaps(&[street], need, w, h, true, 3).unwrap() } else { data::load_set(&[street], need, w, h).unwrap() };
    let cfg = pretrain::tape_config(&o).unwrap();
    let mut mem = vec![0.0f32; Tape::<NODES>::memory_len(&cfg)];
    let mut grad_plan = vec![ovo_core::tape::liveness::PlanBuf::default(); pretrain::grad_plan_len()];
    let mut tape = Tape::<NODES>::new(&cfg, &mut mem).unwrap();
    tape.set_grad_plan(Some(&mut grad_plan));
    let built = pretrain::build(&o, &mut tape).unwrap();
    let lcfg = LossConfig { batch: 1, channels: 3, height: h, width: w };
    let mut lmem = vec![0.0f32; Losses::memory_len(&lcfg).unwrap()];
    let mut losses = Losses::new(&lcfg, &mut lmem).unwrap();
    let acfg = pretrain::adam_config(&o).unwrap();
    let mut amem = vec![0.0f32; Adam::memory_len(&acfg)];
    let mut adam = Adam::new(&acfg, &mut amem).unwrap();
    let mut batch = Batch::new(h, w);
    let cx = StepContext { seed: o.seed, fixed_sample: None, width: w, height: h, need, augment: Augment { enabled: true, photometric: flow }, train: &train, warm_start: flow, warm_start_backward: flow, targets: None };
    assert!(count() > at_start, "the counter sees the setup's allocations");
    let mut warm = 0;
    for step in 0..8 {
        let before = count();
        let r = pretrain::train_step(&cx, &built, &mut tape, &mut losses, &mut adam, &mut batch, step);
        let n = count() - before;
        let (_, l) = r.unwrap();
        assert!(l.total.is_finite());
        assert_eq!(n, 0, "{net:?} step {step} allocated {n} times");
        warm += usize::from(batch.warm.on);
    }
    assert_eq!(adam.steps(), 8);
    if flow {
        assert!(warm > 0, "no step was warm started");
    }
}

fn on_big_stack(f: impl FnOnce() + Send + 'static) {
    std::thread::Builder::new().stack_size(256 << 20).spawn(f).unwrap().join().unwrap();
}

#[test]
fn flownet_training_step_allocates_nothing() {
    on_big_stack(|| steps_allocate_nothing(NetKind::Flow, 64, 208));
}

#[test]
fn depthnet_training_step_allocates_nothing() {
    on_big_stack(|| steps_allocate_nothing(NetKind::Depth, 64, 192));
}
