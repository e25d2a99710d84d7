//! The network front end's online adaptation gives the same bits on the
//! sequential executor and on the shell's pool of 2 and 3 threads, where
//! DepthNet's half of every step runs on a worker beside FlowNet's
//! (`Executor::beside`), with and without F(t,k) on FlowNet's copy beside
//! F(k,t) (`AdaptConfig::parallel_flows`), and the same bits as blessed in
//! `fixtures/golden/self/front_end.json`. That file was blessed while both
//! networks still shared one tape, so it also pins the split into two
//! tapes: the losses, the flow and depth outputs and the adapted weights
//! did not move.
//!
//! Bless (only after a change that is meant to move these bits):
//! `OVO_BLESS=1 cargo test --release -p ovo-tests --test adapt_threads`.

use std::path::PathBuf;

use ovo::pool::ThreadPool;
use ovo_core::tape::liveness::PlanBuf;
use ovo_core::vo::adapt::NetFrontEnd;
use serde_json::{json, Value};

const N: usize = 2048;
const H: usize = 64;
const W: usize = 96;
const SEED: u64 = 4;

fn hash_bits(v: &[f32]) -> String {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for x in v {
        for b in x.to_bits().to_le_bytes() {
            h ^= b as u64;
            h = h.wrapping_mul(0x0000_0100_0000_01b3);
        }
    }
    format!("{h:#018x}")
}

fn bits(v: f32) -> String {
    format!("{:#010x}", v.to_bits())
}

/// Three frames of the bundled indoor sequence through the front end: a
/// keyframe, then per frame FlowNet both ways, the targets, the online
/// loss and two adaptation steps. Everything that could move is recorded
/// as bits. With `alternate`, the pool runs the first frame alone
/// (`ThreadPool::set_alone`, as `ovo bench frames` does) and the next on
/// all its threads.
fn run(pool: Option<&ThreadPool>, parallel_flows: bool, alternate: bool) -> Value {
    let ovo_tests::front_end::IndoorFrames { mut cfg, images, pose_2_0: pose } = ovo_tests::front_end::indoor(H, W, 3);
    cfg.parallel_flows = parallel_flows;
    let mut plans = vec![PlanBuf::default(); NetFrontEnd::<N>::plan_len(&cfg).unwrap()];
    let mut mem = vec![0.0f32; NetFrontEnd::<N>::memory_len(&cfg, &mut plans).unwrap()];
    let mut fe = Box::new(NetFrontEnd::<N>::new(&cfg, &mut mem, &mut plans, SEED).unwrap());
    if let Some(p) = pool {
        fe.set_executor(p);
    }
    let weights_start = format!("{:#018x}", fe.weights_hash());
    fe.set_keyframe(&images[0]).unwrap();
    let depth = hash_bits(fe.depth());
    let inv: Vec<f32> = fe.depth().iter().map(|d| 1.0 / d).collect();
    let mut frames = Vec::new();
    for (i, img) in images[1..].iter().enumerate() {
        if let (Some(p), true) = (pool, alternate) {
            p.set_alone(i % 2 == 0);
        }
        fe.flow(img).unwrap();
        let (flow_fwd, flow_bwd, gamma) = (hash_bits(fe.flow_fwd()), hash_bits(fe.flow_bwd()), hash_bits(fe.gamma()));
        fe.set_targets(&inv, &pose).unwrap();
        let l = fe.loss().unwrap();
        let rep = fe.adapt(2).unwrap();
        assert_eq!((rep.steps, rep.skipped), (2, None), "both steps ran");
        frames.push(json!({
            "flow_fwd": flow_fwd, "flow_bwd": flow_bwd, "gamma": gamma,
            "loss": [bits(l.total), bits(l.photometric), bits(l.depth_nll), bits(l.depth_smoothness), bits(l.flow_l1), bits(l.flow_smoothness)],
            "step_losses": rep.loss[..rep.attempted].iter().map(|&v| bits(v)).collect::<Vec<_>>(),
            "weights": format!("{:#018x}", fe.weights_hash()),
        }));
    }
    fe.set_keyframe(&images[2]).unwrap();
    json!({
        "generator": "OVO_BLESS=1 cargo test --release -p ovo-tests --test adapt_threads",
        "sequence": "fixtures/sequences/indoor-tum, frames 0-2",
        "size": [H, W], "seed": SEED,
        "weights_start": weights_start,
        "keyframe_depth": depth,
        "frames": frames,
        "adapted_keyframe_depth": hash_bits(fe.depth()),
    })
}

fn golden_path() -> PathBuf {
    ovo_tests::fixtures().join("golden/self/front_end.json")
}

#[test]
fn adaptation_bits_match_the_blessed_run_on_1_2_and_3_threads() {
    // The front end is built on the stack before it is boxed (its tape
    // nodes inline): more than a test thread's stack.
    std::thread::Builder::new()
        .stack_size(64 << 20)
        .spawn(check)
        .unwrap()
        .join()
        .unwrap();
}

fn check() {
    let sequential = run(None, false, false);
    let path = golden_path();
    if std::env::var_os("OVO_BLESS").is_some_and(|v| v == "1") {
        std::fs::write(&path, serde_json::to_string_pretty(&sequential).unwrap() + "\n").unwrap();
        println!("blessed {}", path.display());
        return;
    }
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}; bless with OVO_BLESS=1 cargo test --release -p ovo-tests --test adapt_threads", path.display()));
    let want: Value = serde_json::from_str(&text).unwrap();
    assert_eq!(sequential, want, "sequential run against {}", path.display());
    // One worker leaves FlowNet's copy out (both flows on FlowNet's tape).
    assert_eq!(run(None, true, false), want, "sequential run configured with FlowNet's copy against {}", path.display());
    for threads in [2, 3] {
        for parallel_flows in [false, true] {
            let pool = ThreadPool::for_kernels(threads).unwrap();
            let got = run(Some(&pool), parallel_flows, false);
            assert_eq!(got, want, "{threads} threads (parallel flows {parallel_flows}) against {}", path.display());
            assert!(pool.split_runs() > 0, "{threads} threads: no kernel split its work");
            // 4 adaptation steps, and with the copy 3 pairs of flows.
            assert!(pool.sides_on_workers() > 0, "{threads} threads: no side task ran on a worker");
        }
    }
    // A frame alone, then one on both threads: FlowNet's copy is left out,
    // goes stale with the first frame's adaptation and is refreshed.
    let pool = ThreadPool::for_kernels(2).unwrap();
    assert_eq!(run(Some(&pool), true, true), want, "1 thread, then 2 (parallel flows), against {}", path.display());
    assert!(pool.sides_on_workers() > 0, "the frame on 2 threads ran nothing beside");
}

/// New FlowNet weights (loaded through `flow_tape_and_registry`, here one
/// bias changed) reach FlowNet's copy before the next F(t,k).
#[test]
fn weights_loaded_after_setup_reach_flownets_copy() {
    std::thread::Builder::new()
        .stack_size(64 << 20)
        .spawn(|| {
            let ovo_tests::front_end::IndoorFrames { mut cfg, images, .. } = ovo_tests::front_end::indoor(H, W, 3);
            let mut flows = Vec::new();
            for parallel_flows in [false, true] {
                cfg.parallel_flows = parallel_flows;
                // Two workers: on one, the copy is left out.
                let pool = ThreadPool::for_kernels(2).unwrap();
                let mut plans = vec![PlanBuf::default(); NetFrontEnd::<N>::plan_len(&cfg).unwrap()];
                let mut mem = vec![0.0f32; NetFrontEnd::<N>::memory_len(&cfg, &mut plans).unwrap()];
                let mut fe = Box::new(NetFrontEnd::<N>::new(&cfg, &mut mem, &mut plans, SEED).unwrap());
                fe.set_executor(&pool);
                fe.set_keyframe(&images[0]).unwrap();
                fe.flow(&images[1]).unwrap();
                let before = fe.flow_bwd().to_vec();
                {
                    let (tape, reg) = fe.flow_tape_and_registry();
                    let e = reg.find("update_block.flow_head.conv2.bias").expect("tensor registered");
                    tape.value_mut(e.id).unwrap().iter_mut().for_each(|b| *b += 0.5);
                }
                fe.flow(&images[1]).unwrap();
                assert_ne!(fe.flow_bwd(), &before[..], "parallel flows {parallel_flows}: the new bias did not move F(t,k)");
                assert_eq!(pool.sides_on_workers() > 0, parallel_flows, "F(t,k) beside F(k,t) exactly when there is a copy");
                flows.push(fe.flow_bwd().to_vec());
            }
            assert_eq!(flows[0], flows[1], "F(t,k) on FlowNet's copy differs from FlowNet's own");
        })
        .unwrap()
        .join()
        .unwrap();
}
