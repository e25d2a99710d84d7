//! `ovo bench pretrain`: pretraining throughput (samples per second) on 1
//! thread and on `--threads` threads, side by side, for FlowNet-S (8
//! iterations) and DepthNet-0.5 at 128x416 with a batch of 2 (data-parallel
//! replicas, `pretrain::parallel`), and whether both wrote the same weights.
//!
//! The two thread counts alternate, `reps` rounds of `STEPS` steps each on
//! the bundled street sequence (`fixtures/sequences/street-kitti`, or the
//! folder in `OVO_BENCH_DATA`); the first `WARM_UP` steps of a run (page
//! faults of fresh tape memory) are left out, and the median step of all
//! rounds is the figure, since the machine may be shared.

use std::path::PathBuf;

use anyhow::Result;
use serde_json::json;

use super::{Options, Report};
use crate::pretrain::{self, NetKind};
use crate::weights;

const STEPS: u64 = 8;
/// Steps of each run left out: fresh tape memory is faulted in over the
/// first few (measured: 3 steps on 2 replicas).
const WARM_UP: usize = 3;
const BATCH: usize = 2;

fn data() -> Result<PathBuf> {
    super::sequence_dir("OVO_BENCH_DATA", "fixtures/sequences/street-kitti")
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

struct Row {
    label: &'static str,
    one: f64,
    many: f64,
    same: bool,
}

fn measure(net: NetKind, label: &'static str, threads: usize, reps: usize, dir: &std::path::Path) -> Result<Row> {
    let data = data()?;
    let mut times = [Vec::new(), Vec::new()];
    let outs = [dir.join(format!("{label}-1.safetensors")), dir.join(format!("{label}-n.safetensors"))];
    for _ in 0..reps {
        for (k, t) in [1, threads].into_iter().enumerate() {
            let mut o = pretrain::Options::new(vec![data.clone()], net, outs[k].clone());
            (o.height, o.width, o.iters, o.width_mult) = (128, 416, 8, 0.5);
            (o.steps, o.batch, o.threads, o.verbose) = (STEPS, BATCH, t, false);
            let r = pretrain::run(&o)?;
            times[k].extend(r.step_seconds.iter().skip(WARM_UP));
        }
    }
    let bits = |p: &PathBuf| -> Result<Vec<(String, Vec<u32>)>> { Ok(weights::read_f32(p)?.into_iter().map(|(k, v)| (k, v.data.iter().map(|x| x.to_bits()).collect())).collect()) };
    let same = bits(&outs[0])? == bits(&outs[1])?;
    let [a, b] = times;
    Ok(Row { label, one: BATCH as f64 / median(a), many: BATCH as f64 / median(b), same })
}

/// The `pretrain` entry of [`super::BENCHES`].
pub fn run(opt: &Options) -> Result<Report> {
    let dir = std::env::temp_dir().join(format!("ovo-bench-pretrain-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let rows = [(NetKind::Flow, "FlowNet-S-8"), (NetKind::Depth, "DepthNet-0.5")].into_iter().map(|(n, l)| measure(n, l, opt.threads, opt.reps, &dir)).collect::<Result<Vec<_>>>();
    let _ = std::fs::remove_dir_all(&dir);
    let rows = rows?;
    let mut text = format!("pretraining at 128x416, batch {BATCH}, median of {} rounds x {} steps (the first {WARM_UP} of each run left out)\n", opt.reps, STEPS as usize - WARM_UP);
    text.push_str(&format!("{:<14} {:>16} {:>20} {:>8} {:>10}\n", "net", "samples/s 1 thr", format!("samples/s {} thr", opt.threads), "speedup", "same bits"));
    for r in &rows {
        text.push_str(&format!("{:<14} {:>16.2} {:>20.2} {:>8.2} {:>10}\n", r.label, r.one, r.many, r.many / r.one, if r.same { "yes" } else { "NO" }));
    }
    let json = json!({
        "bench": "pretrain", "height": 128, "width": 416, "batch": BATCH, "threads": opt.threads, "reps": opt.reps, "steps_per_run": STEPS,
        "results": rows.iter().map(|r| json!({"net": r.label, "samples_per_s_1_thread": r.one, "samples_per_s_threads": r.many, "speedup": r.many / r.one, "same_bits": r.same})).collect::<Vec<_>>(),
    });
    Ok(Report { json, text })
}
