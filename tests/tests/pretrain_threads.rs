//! Data-parallel pretraining (`ovo pretrain --batch B --threads N`): N never
//! changes a bit of the weights, the moments or the losses; B does and is
//! recorded in the checkpoint; a batch of one is the single-sample step;
//! a run resumed on another thread count equals the uninterrupted run.

use std::path::{Path, PathBuf};

use ovo::pool::ThreadSchedule;
use ovo::pretrain::{self, checkpoint, NetKind, Options};
use ovo::weights;

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("ovo-pretrain-threads-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn options(net: NetKind, dir: &Path, out: &str, batch: usize, threads: usize) -> Options {
    let street = ovo_tests::fixtures().join("sequences/street-kitti");
    let mut o = Options::new(vec![street], net, dir.join(out));
    match net {
        NetKind::Flow => {
            (o.height, o.width, o.iters) = (64, 208, 2);
        }
        NetKind::Depth => {
            (o.height, o.width, o.width_mult) = (64, 192, 0.25);
        }
    }
    o.seed = 9;
    o.steps = 3;
    o.batch = batch;
    o.threads = threads;
    o.verbose = false;
    o
}

fn bits(p: &Path) -> Vec<(String, Vec<u32>)> {
    let t = weights::read_f32(p).unwrap_or_else(|e| panic!("{}: {e:#}", p.display()));
    t.into_iter().map(|(k, v)| (k, v.data.iter().map(|x| x.to_bits()).collect())).collect()
}

fn same_run(a: &Options, b: &Options) -> bool {
    bits(&a.out) == bits(&b.out) && bits(&checkpoint::adam_path(&a.checkpoint_path())) == bits(&checkpoint::adam_path(&b.checkpoint_path()))
}

fn thread_count_changes_no_bit(net: NetKind, name: &str) {
    let dir = tmp(name);
    for batch in [1, 2, 3] {
        let one = options(net, &dir, &format!("b{batch}-t1.safetensors"), batch, 1);
        let r1 = pretrain::run(&one).unwrap();
        for threads in [2, 3] {
            let many = options(net, &dir, &format!("b{batch}-t{threads}.safetensors"), batch, threads);
            let rn = pretrain::run(&many).unwrap();
            assert!(same_run(&one, &many), "batch {batch}: {threads} threads changed the weights or moments");
            let l1: Vec<u32> = r1.losses.iter().map(|l| l.total.to_bits()).collect();
            let ln: Vec<u32> = rn.losses.iter().map(|l| l.total.to_bits()).collect();
            assert_eq!(l1, ln, "batch {batch}, {threads} threads: losses differ");
            assert_eq!(rn.replicas, if batch > 1 { threads.min(batch) } else { 1 });
        }
    }
    let (b1, b2) = (options(net, &dir, "b1-t1.safetensors", 1, 1), options(net, &dir, "b2-t1.safetensors", 2, 1));
    assert!(bits(&b1.out) != bits(&b2.out), "batch 2 gave the weights of batch 1: the batch is not used");
}

#[test]
fn flownet_weights_do_not_depend_on_the_thread_count() {
    thread_count_changes_no_bit(NetKind::Flow, "flow");
}

#[test]
fn depthnet_weights_do_not_depend_on_the_thread_count() {
    thread_count_changes_no_bit(NetKind::Depth, "depth");
}

#[test]
fn a_batch_run_resumed_on_another_thread_count_equals_the_uninterrupted_run() {
    let dir = tmp("resume");
    let whole = options(NetKind::Depth, &dir, "whole.safetensors", 2, 2);
    let mut whole = whole;
    whole.steps = 4;
    pretrain::run(&whole).unwrap();
    let mut half = options(NetKind::Depth, &dir, "half.safetensors", 2, 1);
    half.steps = 2;
    pretrain::run(&half).unwrap();
    let mut rest = options(NetKind::Depth, &dir, "rest.safetensors", 2, 3);
    rest.steps = 4;
    rest.resume = Some(half.checkpoint_path());
    let r = pretrain::run(&rest).unwrap();
    assert_eq!(r.start_step, 2);
    assert!(same_run(&whole, &rest), "resumed batch run differs from the uninterrupted one");
}

/// What `ovo bench pretrain` runs: a 2-thread pool that computes every
/// other step on the calling thread alone (both samples on replica 0).
#[test]
fn steps_alternating_between_one_and_two_threads_give_the_one_thread_bits() {
    let dir = tmp("alternating");
    let mut one = options(NetKind::Depth, &dir, "t1.safetensors", 2, 1);
    one.steps = 4;
    let r1 = pretrain::run(&one).unwrap();
    for all_on_even in [true, false] {
        let mut alt = options(NetKind::Depth, &dir, &format!("alt-{all_on_even}.safetensors"), 2, 2);
        alt.steps = 4;
        alt.thread_schedule = ThreadSchedule::Alternating { all_on_even };
        let r = pretrain::run(&alt).unwrap();
        assert_eq!(r.replicas, 2);
        assert!(same_run(&one, &alt), "all threads on even steps {all_on_even}: the weights or moments changed");
        let l = |r: &pretrain::Report| r.losses.iter().map(|l| l.total.to_bits()).collect::<Vec<_>>();
        assert_eq!(l(&r1), l(&r), "all threads on even steps {all_on_even}: losses differ");
    }
}

#[test]
fn the_batch_is_recorded_and_resuming_with_another_is_refused() {
    let dir = tmp("batch-recorded");
    let mut a = options(NetKind::Depth, &dir, "a.safetensors", 2, 1);
    a.steps = 1;
    pretrain::run(&a).unwrap();
    let mut b = options(NetKind::Depth, &dir, "b.safetensors", 3, 1);
    b.steps = 2;
    b.resume = Some(a.checkpoint_path());
    let e = format!("{:#}", pretrain::run(&b).unwrap_err());
    assert!(e.contains("batch"), "{e}");
}

#[test]
fn bad_batch_and_thread_counts_are_clear_errors() {
    let dir = tmp("bad");
    for (batch, threads, want) in [(0, 1, "--batch"), (pretrain::MAX_BATCH + 1, 1, "--batch"), (1, 0, "--threads")] {
        let o = options(NetKind::Depth, &dir, "x.safetensors", batch, threads);
        let e = format!("{:#}", pretrain::run(&o).unwrap_err());
        assert!(e.contains(want), "batch {batch} threads {threads}: {e}");
    }
}
