//! With threads, still nothing allocated per step or per frame after
//! setup: the network front end's per-frame path with its kernels on a
//! 2-thread pool, and data-parallel pretraining steps (batch 2 on 2
//! replicas). Allocations are counted on EVERY thread of the process (the
//! pool's workers too), so this binary holds one test only: no other test
//! may run beside it.

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

use ovo::pool::ThreadPool;
use ovo::pretrain::augment::Augment;
use ovo::pretrain::data::{self, Need};
use ovo::pretrain::nets::{Batch, NODES};
use ovo::pretrain::parallel::{Replica, Trainer};
use ovo::pretrain::{self, NetKind, Options, StepContext};
use ovo_core::learn::adam::Adam;
use ovo_core::learn::losses::{LossConfig, Losses};
use ovo_core::tape::liveness::PlanBuf;
use ovo_core::tape::Tape;
use ovo_core::vo::adapt::NetFrontEnd;

struct Global;
static COUNTING: AtomicBool = AtomicBool::new(false);
static COUNTED: AtomicUsize = AtomicUsize::new(0);

// SAFETY: forwards every call to the system allocator; only bumps atomics.
unsafe impl GlobalAlloc for Global {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        if COUNTING.load(Ordering::Relaxed) {
            COUNTED.fetch_add(1, Ordering::Relaxed);
        }
        unsafe { System.alloc(l) }
    }
    unsafe fn alloc_zeroed(&self, l: Layout) -> *mut u8 {
        if COUNTING.load(Ordering::Relaxed) {
            COUNTED.fetch_add(1, Ordering::Relaxed);
        }
        unsafe { System.alloc_zeroed(l) }
    }
    unsafe fn realloc(&self, p: *mut u8, l: Layout, n: usize) -> *mut u8 {
        if COUNTING.load(Ordering::Relaxed) {
            COUNTED.fetch_add(1, Ordering::Relaxed);
        }
        unsafe { System.realloc(p, l, n) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        unsafe { System.dealloc(p, l) }
    }
}

#[global_allocator]
static ALLOCATOR: Global = Global;

/// Allocations on any thread while `f` runs.
fn allocations_during(f: impl FnOnce()) -> usize {
    let before = COUNTED.load(Ordering::SeqCst);
    COUNTING.store(true, Ordering::SeqCst);
    f();
    COUNTING.store(false, Ordering::SeqCst);
    COUNTED.load(Ordering::SeqCst) - before
}

fn front_end_frames_on_a_pool_allocate_nothing() {
    const N: usize = 2048;
    let (h, w) = (64, 96);
    let ovo_tests::front_end::IndoorFrames { mut cfg, images, pose_2_0: pose } = ovo_tests::front_end::indoor(h, w, 3);
    // As `ovo run --threads 2`: F(t,k) on FlowNet's copy beside F(k,t).
    cfg.parallel_flows = true;
    let pool = ThreadPool::for_kernels(2).unwrap();
    let mut plans = vec![PlanBuf::default(); NetFrontEnd::<N>::plan_len(&cfg).unwrap()];
    let mut mem = vec![0.0f32; NetFrontEnd::<N>::memory_len(&cfg, &mut plans).unwrap()];
    let mut fe = Box::new(NetFrontEnd::<N>::new(&cfg, &mut mem, &mut plans, 1).unwrap());
    fe.set_executor(&pool);
    let inv = vec![0.5f32; w * h];
    let mut steps = 0;
    let n = allocations_during(|| steps = ovo_tests::front_end::adapt_over_frames(&mut fe, &images, &inv, &pose));
    assert_eq!(steps, 4, "every adaptation step ran");
    assert!(pool.split_runs() > 0, "no kernel was split: the pool was not used");
    assert!(pool.sides_on_workers() > 0, "no side task (DepthNet's half of a step, F(t,k)) ran on the worker");
    assert_eq!(n, 0, "the per-frame path on 2 threads allocated {n} times");
}

fn data_parallel_pretraining_steps_allocate_nothing(net: NetKind, h: usize, w: usize) {
    let street = ovo_tests::fixtures().join("sequences/street-kitti");
    let mut o = Options::new(vec![street.clone()], net, std::env::temp_dir().join("unused.safetensors"));
    (o.height, o.width, o.iters, o.width_mult, o.seed) = (h, w, 2, 0.25, 3);
    let need = if net == NetKind::Flow { Need::Flow } else { Need::Depth };
    let train = data::load_set(&[street], need, w, h).unwrap();
    let cfg = pretrain::tape_config(&o).unwrap();
    let lcfg = LossConfig { batch: 1, channels: 3, height: h, width: w };
    let pool = ThreadPool::with_stack(2, 0, 64 << 20).unwrap();
    let mut mems: Vec<Vec<f32>> = (0..2).map(|_| vec![0.0f32; Tape::<NODES>::memory_len(&cfg)]).collect();
    let mut lmems: Vec<Vec<f32>> = (0..2).map(|_| vec![0.0f32; Losses::memory_len(&lcfg).unwrap()]).collect();
    let mut gmems: Vec<Vec<ovo_core::tape::liveness::PlanBuf>> = (0..2).map(|_| vec![Default::default(); pretrain::grad_plan_len()]).collect();
    let mut replicas = Vec::new();
    for ((m, l), g) in mems.iter_mut().zip(lmems.iter_mut()).zip(gmems.iter_mut()) {
        let mut tape = Tape::<NODES>::new(&cfg, m).unwrap();
        tape.set_grad_plan(Some(g));
        let built = pretrain::build(&o, &mut tape).unwrap();
        replicas.push(Replica { tape, losses: Losses::new(&lcfg, l).unwrap(), batch: Batch::new(h, w), built });
    }
    let mut trainer = Trainer::new(replicas, &pool, 2).unwrap();
    let acfg = pretrain::adam_config(&o).unwrap();
    let mut amem = vec![0.0f32; Adam::memory_len(&acfg)];
    let mut adam = Adam::new(&acfg, &mut amem).unwrap();
    let cx = StepContext { seed: o.seed, fixed_sample: None, width: w, height: h, need, augment: Augment { enabled: true, photometric: false }, train: &train, warm_start: false, warm_start_backward: false, targets: None };
    let mut samples = Vec::with_capacity(2);
    for step in 0..3 {
        let mut r = None;
        let n = allocations_during(|| r = Some(trainer.step(&cx, &mut adam, step, &mut samples)));
        let l = r.unwrap().unwrap();
        assert!(l.total.is_finite());
        assert_eq!(samples.len(), 2);
        assert_eq!(n, 0, "{net:?} batch step {step} on 2 replicas allocated {n} times");
    }
    assert!(pool.split_runs() >= 3, "the replicas did not run as split tasks");
}

#[test]
fn threaded_per_frame_and_pretraining_steps_allocate_nothing_on_any_thread() {
    // A large stack: the tapes keep their nodes inline.
    std::thread::Builder::new()
        .stack_size(256 << 20)
        .spawn(|| {
            assert!(allocations_during(|| drop(vec![0u8; 8])) >= 1, "the counter sees an allocation");
            front_end_frames_on_a_pool_allocate_nothing();
            data_parallel_pretraining_steps_allocate_nothing(NetKind::Flow, 64, 208);
            data_parallel_pretraining_steps_allocate_nothing(NetKind::Depth, 64, 192);
        })
        .unwrap()
        .join()
        .unwrap();
}
