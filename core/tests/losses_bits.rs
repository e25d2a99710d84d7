//! Self-golden of the losses: the bits of every term of the total online
//! loss (rigid-flow warp on the tape, all five terms) and of every gradient
//! it sends back must equal those stored in
//! `fixtures/golden/losses/online_bits.json`, on every target (run it on
//! x86_64 and, under qemu, on aarch64: the same fixture).
//!
//! Regenerate (only after an intended numerical change, and say why in the
//! commit):
//!
//!     OVO_BLESS=1 cargo test -p ovo-core --release --test losses_bits

#[path = "common/threads.rs"]
mod threads;

use ovo_core::audit::hash_f32;
use ovo_core::exec::{Executor, SEQUENTIAL};
use ovo_core::learn::losses::*;
use ovo_core::refine::photometric::Camera;
use ovo_core::rng::Pcg32;
use ovo_core::tape::{Shape, Tape, TapeConfig};
use serde_json::{json, Value};

const H: usize = 24;
const W: usize = 32;
const MAX_NODES: usize = 512;

/// `(name, hash of the bits)` of each term and gradient, in a fixed order.
fn run() -> Vec<(String, u64)> {
    run_on(&SEQUENTIAL)
}

fn run_on(exec: &dyn Executor) -> Vec<(String, u64)> {
    let config = TapeConfig { persistent_len: 0, scratch_len: 1 << 22 };
    let mut mem = vec![0.0f32; Tape::<MAX_NODES>::memory_len(&config)];
    let cfg = LossConfig { batch: 1, channels: 3, height: H, width: W };
    let mut work = vec![0.0f32; Losses::memory_len(&cfg).expect("memory_len")];
    let mut tape = Tape::<MAX_NODES>::new(&config, &mut mem).expect("tape");
    tape.set_executor(exec);
    let mut losses = Losses::new(&cfg, &mut work).expect("losses");
    let mut rng = Pcg32::new(31, 4);
    let hw = H * W;
    let mut draw = |n: usize, lo: f32, hi: f32| -> Vec<f32> { (0..n).map(|_| rng.uniform(lo, hi)).collect() };
    let (s1, s2, s3) = (Shape::nchw(1, 1, H, W), Shape::nchw(1, 2, H, W), Shape::nchw(1, 3, H, W));
    let image_k = tape.input(s3, &draw(3 * hw, 0.0, 1.0)).expect("input");
    let image_t = tape.input(s3, &draw(3 * hw, 0.0, 1.0)).expect("input");
    let inv_depth = tape.input_with_grad(s1, &draw(hw, 0.2, 0.6)).expect("input");
    let sigma = tape.input_with_grad(s1, &draw(hw, 0.1, 1.0)).expect("input");
    let flow = tape.input_with_grad(s2, &draw(2 * hw, -3.0, 3.0)).expect("input");
    let gamma = tape.input_with_grad(s1, &draw(hw, 0.2, 1.0)).expect("input");
    let target_inv_depth = tape.input(s1, &draw(hw, 0.2, 0.6)).expect("input");
    let mask: Vec<f32> = draw(hw, 0.0, 1.0).iter().map(|&u| if u < 0.7 { 1.0 } else { 0.0 }).collect();
    let depth_mask = tape.input(s1, &mask).expect("input");
    let target_flow = tape.input(s2, &draw(2 * hw, -3.0, 3.0)).expect("input");
    let pose = tape.input_with_grad(Shape::matrix(1, 12), &[0.9998, -0.0175, 0.0, 0.05, 0.0175, 0.9998, 0.0, -0.02, 0.0, 0.0, 1.0, 0.03]).expect("input");
    let cam = Camera { fx: 30.0, fy: 30.0, cx: 15.5, cy: 11.5 };
    let rigid = losses.rigid_flow(&mut tape, &cam, inv_depth, pose, 1e-3).expect("rigid flow");
    let inp = OnlineInputs {
        image_k,
        image_t,
        inv_depth,
        sigma,
        flow,
        gamma,
        target_inv_depth,
        depth_mask,
        target_flow,
        flow_mask: rigid.mask,
        warp_flow: rigid.flow,
        warp_mask: Some(rigid.mask),
    };
    let t = losses.online(&mut tape, &inp, &OnlineWeights::default()).expect("online loss");
    tape.backward(t.total).expect("backward");
    let mut out = Vec::new();
    for (name, id) in [("total", t.total), ("photometric", t.photometric), ("depth_nll", t.depth_nll), ("depth_smoothness", t.depth_smoothness), ("flow_l1", t.flow_l1), ("flow_smoothness", t.flow_smoothness)] {
        out.push((format!("value {name}"), hash_f32(tape.value(id).expect("value"))));
    }
    for (name, id) in [("inv_depth", inv_depth), ("sigma", sigma), ("flow", flow), ("gamma", gamma), ("pose", pose)] {
        out.push((format!("grad {name}"), hash_f32(tape.grad(id).expect("grad"))));
    }
    out
}

/// The kernels of the losses split over 2 and 3 threads (elementwise ops,
/// in parts as small as the executor allows) give the same bits.
#[test]
fn online_loss_bits_are_the_same_with_2_and_3_threads() {
    let want = run();
    for workers in [2, 3] {
        let exec = threads::Threads::new(workers);
        assert_eq!(run_on(&exec), want, "{workers} threads");
        assert!(exec.splits() > 0, "{workers} threads: no kernel split its work");
    }
}

#[test]
fn online_loss_bits_match_the_blessed_run() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../fixtures/golden/losses/online_bits.json");
    let got = run();
    assert_eq!(got, run(), "two runs in one process differ");
    if std::env::var("OVO_BLESS").as_deref() == Ok("1") {
        let doc = json!({
            "generator": "OVO_BLESS=1 cargo test -p ovo-core --release --test losses_bits",
            "hashes": got.iter().map(|(k, h)| json!({"name": k, "fnv1a64": format!("{h:016x}")})).collect::<Vec<_>>(),
        });
        std::fs::write(path, serde_json::to_string_pretty(&doc).expect("json") + "\n").expect("write the golden");
        eprintln!("blessed {path}");
        return;
    }
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{path}: {e} (bless: OVO_BLESS=1 cargo test -p ovo-core --release --test losses_bits)"));
    let doc: Value = serde_json::from_str(&text).expect("json");
    let want: Vec<(String, String)> =
        doc["hashes"].as_array().expect("hashes").iter().map(|h| (h["name"].as_str().expect("name").to_string(), h["fnv1a64"].as_str().expect("hash").to_string())).collect();
    let got: Vec<(String, String)> = got.into_iter().map(|(k, h)| (k, format!("{h:016x}"))).collect();
    assert_eq!(got.len(), want.len(), "number of records");
    for (g, w) in got.iter().zip(&want) {
        assert_eq!(g, w, "first diverging record");
    }
}
