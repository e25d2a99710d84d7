//! `ovo bench pretrain`: pretraining throughput (samples per second) on 1
//! thread and on `--threads` threads, for FlowNet-S (8 iterations) and
//! DepthNet-0.5 at 128x416 with a batch of 2 (data-parallel replicas,
//! `pretrain::parallel`), and whether the thread count changed a bit.
//!
//! Why the two counts alternate step by step within a run, not run by
//! run: on a shared machine the speed drifts by a fifth between two runs
//! ten seconds apart (docs/bench.md, "Threads"), more than the difference
//! being measured. One pool of `--threads` threads runs every other step on
//! the calling thread alone (`ThreadPool::set_alone`: both samples one
//! after the other on replica 0, as a 1-thread run computes them), and the
//! second run of a round swaps the parities, so each round times steps at
//! both counts within the same half minute. The two runs must write the
//! same weights bit for bit (every step ran at 1 thread in one and at N in
//! the other), or the bench says so.
//!
//! Each run is `STEPS` steps on the bundled street sequence
//! (`fixtures/sequences/street-kitti`, or the folder in `OVO_BENCH_DATA`);
//! the first `WARM_UP` steps (page faults of fresh tape memory) are left
//! out. The figure is the median step of each count over all rounds.

use std::path::PathBuf;

use anyhow::{bail, Result};
use serde_json::json;

use super::{median, Options, Report};
use crate::pool::ThreadSchedule;
use crate::pretrain::{self, NetKind};
use crate::weights;

const STEPS: u64 = 14;
/// Steps of each run left out: fresh tape memory is faulted in over the
/// first few (measured: 3 steps on 2 replicas, each of which here runs on
/// every other step).
const WARM_UP: usize = 6;
const BATCH: usize = 2;

fn data() -> Result<PathBuf> {
    super::sequence_dir("OVO_BENCH_DATA", "fixtures/sequences/street-kitti")
}

struct Row {
    label: &'static str,
    one: f64,
    many: f64,
    rounds: Vec<f64>,
    same: bool,
}

/// Step seconds of one run's measured steps, split by thread count:
/// `[alone, on all threads]`.
fn split_by_count(step_seconds: &[f64], schedule: ThreadSchedule) -> [Vec<f64>; 2] {
    let mut out = [Vec::new(), Vec::new()];
    for (s, &dt) in step_seconds.iter().enumerate().skip(WARM_UP) {
        out[usize::from(!schedule.alone_at(s))].push(dt);
    }
    out
}

fn measure(net: NetKind, label: &'static str, threads: usize, reps: usize, dir: &std::path::Path) -> Result<Row> {
    let data = data()?;
    let mut times = [Vec::new(), Vec::new()];
    let mut rounds = Vec::with_capacity(reps);
    let outs = [dir.join(format!("{label}-a.safetensors")), dir.join(format!("{label}-b.safetensors"))];
    for _ in 0..reps {
        let mut round = [Vec::new(), Vec::new()];
        for (k, all_on_even) in [true, false].into_iter().enumerate() {
            let schedule = ThreadSchedule::Alternating { all_on_even };
            let mut o = pretrain::Options::new(vec![data.clone()], net, outs[k].clone());
            (o.height, o.width, o.iters, o.width_mult) = (128, 416, 8, 0.5);
            (o.steps, o.batch, o.threads, o.thread_schedule, o.verbose) = (STEPS, BATCH, threads, schedule, false);
            let r = pretrain::run(&o)?;
            for (c, v) in split_by_count(&r.step_seconds, schedule).into_iter().enumerate() {
                round[c].extend(&v);
                times[c].extend(v);
            }
        }
        let [a, b] = round;
        rounds.push(median(a) / median(b));
    }
    let bits = |p: &PathBuf| -> Result<Vec<(String, Vec<u32>)>> { Ok(weights::read_f32(p)?.into_iter().map(|(k, v)| (k, v.data.iter().map(|x| x.to_bits()).collect())).collect()) };
    let same = bits(&outs[0])? == bits(&outs[1])?;
    let [a, b] = times;
    Ok(Row { label, one: BATCH as f64 / median(a), many: BATCH as f64 / median(b), rounds, same })
}

/// The `pretrain` entry of [`super::BENCHES`].
pub fn run(opt: &Options) -> Result<Report> {
    if opt.threads < 2 {
        bail!("ovo bench pretrain compares 1 thread with --threads: give --threads 2 or more");
    }
    let dir = std::env::temp_dir().join(format!("ovo-bench-pretrain-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let rows = [(NetKind::Flow, "FlowNet-S-8"), (NetKind::Depth, "DepthNet-0.5")].into_iter().map(|(n, l)| measure(n, l, opt.threads, opt.reps, &dir)).collect::<Result<Vec<_>>>();
    let _ = std::fs::remove_dir_all(&dir);
    let rows = rows?;
    let mut text = format!(
        "pretraining at 128x416, batch {BATCH}, 1 and {} threads alternating step by step, {} rounds of 2 runs x {STEPS} steps (the first {WARM_UP} of each run left out); median steps\n",
        opt.threads, opt.reps
    );
    text.push_str(&format!("{:<14} {:>16} {:>20} {:>8} {:>10}\n", "net", "samples/s 1 thr", format!("samples/s {} thr", opt.threads), "speedup", "same bits"));
    for r in &rows {
        text.push_str(&format!("{:<14} {:>16.2} {:>20.2} {:>8.2} {:>10}\n", r.label, r.one, r.many, r.many / r.one, if r.same { "yes" } else { "NO" }));
    }
    for r in &rows {
        let rounds: Vec<String> = r.rounds.iter().map(|x| format!("{x:.2}")).collect();
        text.push_str(&format!("{} speedup per round: {} (median {:.2})\n", r.label, rounds.join(", "), median(r.rounds.clone())));
    }
    let json = json!({
        "bench": "pretrain", "height": 128, "width": 416, "batch": BATCH, "threads": opt.threads, "schedule": "alternating steps", "reps": opt.reps, "steps_per_run": STEPS,
        "results": rows.iter().map(|r| json!({"net": r.label, "samples_per_s_1_thread": r.one, "samples_per_s_threads": r.many, "speedup": r.many / r.one, "round_speedups": r.rounds, "median_round_speedup": median(r.rounds.clone()), "same_bits": r.same})).collect::<Vec<_>>(),
    });
    Ok(Report { json, text })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_round_times_every_measured_step_once_alone_and_once_on_all_threads() {
        let steps = vec![1.0; STEPS as usize];
        let [even, odd] = [true, false].map(|all_on_even| split_by_count(&steps, ThreadSchedule::Alternating { all_on_even }));
        let measured = STEPS as usize - WARM_UP;
        for c in 0..2 {
            assert_eq!(even[c].len() + odd[c].len(), measured, "count {c}");
        }
        assert_eq!(even[0].len(), odd[1].len());
    }

    #[test]
    fn pretrain_bench_refuses_one_thread() {
        let err = run(&Options { reps: 1, threads: 1 }).err().expect("1 thread has nothing to compare").to_string();
        assert!(err.contains("--threads 2"), "{err}");
    }
}
