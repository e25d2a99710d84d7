//! Self-golden of the autodiff engine: the bits of every op of two training
//! steps (forward, backward, Adam) of `tape::check_net::CheckNet` must equal
//! those stored in `fixtures/golden/self/net.json`, on every target
//! (CI runs this on x86_64 and, under qemu, on aarch64).
//!
//! On a mismatch the test names the FIRST diverging record (step, tape
//! index, phase, op kind, shape): everything before it was bit-identical.
//!
//! Regenerate (only after an intended numerical change, and say why in the
//! commit):
//!
//!     OVO_BLESS=1 cargo test -p ovo-core --release --test self_golden

#[path = "common/threads.rs"]
mod threads;

use ovo_core::audit::{hash_f32, AuditSink, Record};
use ovo_core::exec::{Executor, SEQUENTIAL};
use ovo_core::learn::adam::{Adam, AdamConfig};
use ovo_core::tape::check_net::{self, CheckNet};
use ovo_core::tape::Tape;
use serde_json::{json, Value};
use std::path::PathBuf;

const SEED: u64 = 7;
const STEPS: usize = 2;
const LR: f32 = 1e-3;

#[derive(Debug, PartialEq)]
struct Rec {
    step: u32,
    index: u32,
    phase: &'static str,
    kind: &'static str,
    shape: Vec<usize>,
    hash: u64,
}

#[derive(Default)]
struct Log(Vec<Rec>);

impl AuditSink for Log {
    fn record(&mut self, r: &Record<'_>) {
        self.0.push(Rec { step: r.step, index: r.index, phase: r.phase.name(), kind: r.kind, shape: r.dims.to_vec(), hash: r.hash });
    }
}

struct Run {
    records: Vec<Rec>,
    loss_bits: Vec<u32>,
    params_after: Vec<u64>,
    scratch_high_water: usize,
}

fn run(exec: &dyn Executor) -> Run {
    let cfg = CheckNet::tape_config();
    let mut mem = vec![0.0f32; Tape::<{ check_net::MAX_NODES }>::memory_len(&cfg)];
    let adam_cfg = AdamConfig::with_lr(LR, check_net::PARAM_LEN);
    let mut moments = vec![0.0f32; Adam::memory_len(&adam_cfg)];
    let mut log = Log::default();
    let (img1, img2) = CheckNet::images(SEED);
    let mut loss_bits = Vec::new();
    let params_after;
    let scratch_high_water;
    {
        let mut tape = Tape::<{ check_net::MAX_NODES }>::new(&cfg, &mut mem).expect("tape memory");
        let net = CheckNet::new(&mut tape, SEED).expect("network parameters");
        let mut adam = Adam::new(&adam_cfg, &mut moments).expect("adam memory");
        tape.set_audit(Some(&mut log));
        tape.set_executor(exec);
        for _ in 0..STEPS {
            tape.reset();
            let loss = net.loss(&mut tape, &img1, &img2).expect("forward");
            loss_bits.push(tape.value(loss).expect("loss")[0].to_bits());
            tape.backward(loss).expect("backward");
            adam.step(&mut tape).expect("adam");
        }
        params_after = (0..tape.param_count()).map(|k| hash_f32(tape.value(tape.param_id(k).expect("param")).expect("value"))).collect();
        scratch_high_water = tape.scratch_high_water();
    }
    Run { records: log.0, loss_bits, params_after, scratch_high_water }
}

fn golden_path() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../fixtures/golden/self/net.json")
}

fn to_json(r: &Run) -> Value {
    json!({
        "generator": "OVO_BLESS=1 cargo test -p ovo-core --release --test self_golden",
        "network": "ovo_core::tape::check_net::CheckNet",
        "seed": SEED,
        "steps": STEPS,
        "lr": LR,
        "loss_bits": r.loss_bits.iter().map(|b| format!("{b:#010x}")).collect::<Vec<_>>(),
        "params_after_hash": r.params_after.iter().map(|h| format!("{h:#018x}")).collect::<Vec<_>>(),
        "records": r.records.iter().map(|x| json!({
            "step": x.step, "index": x.index, "phase": x.phase, "kind": x.kind, "shape": x.shape,
            "hash": format!("{:#018x}", x.hash)
        })).collect::<Vec<_>>(),
    })
}

fn describe(v: &Value) -> String {
    format!("step {} #{} {} {} {} hash {}", v["step"], v["index"], v["phase"].as_str().unwrap_or("?"), v["kind"].as_str().unwrap_or("?"), v["shape"], v["hash"].as_str().unwrap_or("?"))
}

#[test]
fn check_net_training_steps_match_the_blessed_bits() {
    check_against_golden(&SEQUENTIAL);
}

/// The same golden with the kernels split over 2 and 3 threads: the
/// executor must not change a bit.
#[test]
fn check_net_training_steps_match_the_blessed_bits_with_2_and_3_threads() {
    if std::env::var_os("OVO_BLESS").is_some() {
        return;
    }
    for workers in [2, 3] {
        let exec = threads::Threads::new(workers);
        check_against_golden(&exec);
        assert!(exec.splits() > 0, "{workers} threads: no kernel split its work");
    }
}

fn check_against_golden(exec: &dyn Executor) {
    let run = run(exec);
    assert!(
        run.scratch_high_water <= check_net::SCRATCH_LEN,
        "scratch high water {} exceeds SCRATCH_LEN {}",
        run.scratch_high_water,
        check_net::SCRATCH_LEN
    );
    let got = to_json(&run);
    let path = golden_path();
    if std::env::var_os("OVO_BLESS").is_some_and(|v| v == "1") {
        std::fs::create_dir_all(path.parent().expect("parent")).expect("create fixtures/golden/self");
        std::fs::write(&path, serde_json::to_string_pretty(&got).expect("json") + "\n").expect("write golden");
        println!("blessed {} ({} records, scratch high water {})", path.display(), run.records.len(), run.scratch_high_water);
        return;
    }
    let text = std::fs::read_to_string(&path)
        .unwrap_or_else(|e| panic!("{}: {e}; bless with OVO_BLESS=1 cargo test -p ovo-core --release --test self_golden", path.display()));
    let want: Value = serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let (g, w) = (got["records"].as_array().expect("records"), want["records"].as_array().expect("golden records"));
    for (i, (a, b)) in g.iter().zip(w).enumerate() {
        assert!(a == b, "first diverging op at record {i}:\n  got      {}\n  expected {}", describe(a), describe(b));
    }
    assert_eq!(g.len(), w.len(), "record count differs after {} identical records", g.len().min(w.len()));
    assert_eq!(got["loss_bits"], want["loss_bits"], "loss bits differ");
    assert_eq!(got["params_after_hash"], want["params_after_hash"], "parameters after Adam differ");
}
