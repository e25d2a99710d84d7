//! `ovo bench nets`: forward and forward+backward time of FlowNet-S (8 and
//! 12 GRU iterations) and DepthNet (width 0.5) at 128x416 and 192x256, on
//! `--threads` threads (`ovo::pool`; the output bits do not depend on it),
//! with the peak tape arena and the achieved GFLOP/s.
//!
//! The same cases as `tools/reference/bench_models.py` (PyTorch), so the
//! two reports line up: batch 1, float32; forward = the whole network with
//! gradients off; forward+backward = forward with gradients, the same
//! scalar loss as the PyTorch script (FlowNet: sum_i 0.8^(n-1-i)
//! mean|flow_i| + mean(gamma); DepthNet: sum_s mean(disp_s) + mean(sigma)),
//! then backward. One warm-up, then `reps` timed runs; best and median are
//! reported (the best is the steadier figure on a shared machine).
//! GFLOP = 2 x the forward multiply-adds of the convolutions and the
//! correlation volume (the planner counts them), GFLOP/s = GFLOP / best
//! forward time. Peak arena = persistent (weights + gradients) + the
//! tape's scratch high-water mark, in MB of f32.
//!
//! Inference is also run planned by liveness (`tape::liveness`): a tape
//! from `Tape::new_inference` (weights, no gradients) following the plan of
//! `flownet::inference_plan` / `depthnet::inference_plan`; its arena is the
//! weights + the plan's peak, its measured high-water mark is reported
//! beside the plan, and its outputs are compared bit for bit with the
//! bump-allocated forward.
//!
//! Training is also run with its gradients planned by liveness
//! (`Tape::set_grad_plan`): the same step on a tape sized by
//! `Planner::training`, timed the same way; its arena (weights and
//! gradients + the measured high-water mark) is reported, and every
//! parameter gradient is compared bit for bit with the unplanned step's.
//!
//! And with its forward values planned by liveness as well
//! (`Planner::training_live`: a value lives until its last forward or
//! backward reader): time, the measured arena beside the plan, and the
//! gradients' bits against the unplanned step's.
//!
//! `OVO_BENCH_NETS=<substring>` runs only the cases whose label contains it
//! (e.g. `DepthNet`, `FlowNet-S 12`, `192x256`), for profiling.

use std::time::Instant;

use anyhow::{anyhow, Result};
use ovo_core::nn::depthnet::{self, DepthNet, DepthNetConfig};
use ovo_core::nn::flownet::{self, FlowNet, FlowNetConfig};
use ovo_core::tape::liveness::{GradPlan, LivePlan, PlanBuf, Schedule};
use ovo_core::nn::graph::{Graph, Planner};
use ovo_core::nn::NnError;
use ovo_core::rng::Pcg32;
use ovo_core::tape::{Shape, Tape, TapeConfig};
use serde_json::json;

use super::{best_median, Options, Report};
use crate::pool::ThreadPool;

/// Nodes of the largest case (FlowNet, 12 iterations) with room to spare.
const NODES: usize = 2048;

const SIZES: [(usize, usize); 2] = [(128, 416), (192, 256)];

#[derive(Clone, Copy, Debug)]
enum Net {
    Flow(usize),
    Depth,
}

impl Net {
    fn label(&self) -> &'static str {
        match self {
            Net::Flow(_) => "FlowNet-S",
            Net::Depth => "DepthNet-0.5",
        }
    }
}

/// Either network, built on some graph (one per case: the size difference
/// of the variants does not matter).
#[allow(clippy::large_enum_variant)]
enum Built<Id> {
    Flow(FlowNet<Id>),
    Depth(DepthNet<Id>),
}

fn build<G: Graph>(g: &mut G, net: Net, h: usize, w: usize) -> Result<Built<G::Id>, NnError> {
    Ok(match net {
        Net::Flow(iters) => Built::Flow(FlowNet::build(g, &FlowNetConfig::small(h, w, iters))?),
        Net::Depth => Built::Depth(DepthNet::build(g, &DepthNetConfig::new(h, w, 0.5))?),
    })
}

/// Records inputs (from `images`, or constants on a planner), the forward
/// pass and, when `train`, the loss; returns the loss and the outputs.
type Step<Id> = (Option<Id>, Vec<Id>);
fn step<G: Graph>(g: &mut G, built: &Built<G::Id>, images: Option<(&[f32], &[f32])>, h: usize, w: usize, train: bool) -> Result<Step<G::Id>, NnError> {
    let shape = Shape::nchw(1, 3, h, w);
    let input = |g: &mut G, k: usize| -> Result<G::Id, NnError> {
        Ok(match images {
            Some((a, b)) => g.input(shape, if k == 0 { a } else { b })?,
            None => g.input_with(shape, |_| {})?,
        })
    };
    let terms = |g: &mut G, parts: &[(G::Id, f32)]| -> Result<G::Id, NnError> {
        let mut loss = None;
        for &(x, s) in parts {
            let m = g.mean(x)?;
            let m = g.mul_scalar(m, s)?;
            loss = Some(match loss {
                Some(l) => g.add(l, m)?,
                None => m,
            });
        }
        loss.ok_or(NnError::InputShape)
    };
    match built {
        Built::Flow(net) => {
            let i1 = input(g, 0)?;
            let i2 = input(g, 1)?;
            let out = net.forward(g, i1, i2, None)?;
            let outs: Vec<G::Id> = out.flows.iter().copied().chain([out.flow_low, out.gamma]).collect();
            if !train {
                return Ok((None, outs));
            }
            let n = out.flows.len();
            let mut parts: Vec<(G::Id, f32)> = Vec::with_capacity(n + 1);
            for (i, &f) in out.flows.iter().enumerate() {
                let a = g.unary(ovo_core::kernels::elementwise::UnaryKind::Abs, f)?;
                parts.push((a, libm_powf(0.8, (n - 1 - i) as i32)));
            }
            parts.push((out.gamma, 1.0));
            Ok((Some(terms(g, &parts)?), outs))
        }
        Built::Depth(net) => {
            let i = input(g, 0)?;
            let out = net.forward(g, i)?;
            let outs: Vec<G::Id> = out.disp.iter().copied().chain([out.depth, out.sigma]).collect();
            if !train {
                return Ok((None, outs));
            }
            let parts: Vec<(G::Id, f32)> = out.disp.iter().map(|&d| (d, 1.0)).chain([(out.sigma, 1.0)]).collect();
            Ok((Some(terms(g, &parts)?), outs))
        }
    }
}

fn libm_powf(b: f32, e: i32) -> f32 {
    (0..e).fold(1.0, |a, _| a * b)
}

/// Memory, nodes and forward FLOP of one step, from the planner.
fn plan(net: Net, h: usize, w: usize, train: bool) -> Result<(TapeConfig, usize, u64)> {
    plan_on(Planner::new(train), net, h, w, train)
}

/// [`plan`] of a training step whose gradients are planned by liveness (into `grads`).
fn plan_planned_grads(net: Net, h: usize, w: usize, grads: &mut [PlanBuf]) -> Result<TapeConfig> {
    Ok(plan_on(Planner::training(GradPlan::new(grads)), net, h, w, true)?.0)
}

fn plan_on(mut p: Planner<'_>, net: Net, h: usize, w: usize, train: bool) -> Result<(TapeConfig, usize, u64)> {
    plan_recorded(&mut p, net, h, w, train)
}

fn plan_recorded(p: &mut Planner<'_>, net: Net, h: usize, w: usize, train: bool) -> Result<(TapeConfig, usize, u64)> {
    let built = build(p, net, h, w).map_err(|e| anyhow!("{e:?}"))?;
    let (loss, _) = step(p, &built, None, h, w, train).map_err(|e| anyhow!("{e:?}"))?;
    if let Some(l) = loss {
        p.backward(l).map_err(|e| anyhow!("{e:?}"))?;
    }
    Ok((TapeConfig { persistent_len: p.persistent_len(), scratch_len: p.scratch_len() }, p.nodes(), p.forward_flops()))
}

/// A training step timed `reps` times on a tape of `cfg` whose gradients
/// are planned in `grad_bufs` and, with `values`, whose values follow that
/// plan: the times, the arena (persistent + measured high-water mark) and
/// every parameter gradient's bits.
#[allow(clippy::too_many_arguments)]
fn train_planned(net: Net, h: usize, w: usize, reps: usize, pool: &ThreadPool, cfg: &TapeConfig, grad_bufs: &mut [PlanBuf], values: Option<Schedule<'_>>) -> Result<(Vec<f64>, usize, Vec<Option<Vec<u32>>>)> {
    let mut mem = vec![0.0f32; Tape::<NODES>::memory_len(cfg)];
    let mut tape = Tape::<NODES>::new(cfg, &mut mem).map_err(|e| anyhow!("{e:?}"))?;
    tape.set_executor(pool);
    tape.set_grad_plan(Some(grad_bufs));
    let built = match net {
        Net::Flow(iters) => Built::Flow(FlowNet::new(&mut tape, &FlowNetConfig::small(h, w, iters), 1).map_err(|e| anyhow!("{e:?}"))?),
        Net::Depth => Built::Depth(DepthNet::new(&mut tape, &DepthNetConfig::new(h, w, 0.5), 2).map_err(|e| anyhow!("{e:?}"))?),
    };
    let (a, b) = bench_images(net, h, w);
    let mut times = Vec::with_capacity(reps);
    for k in 0..=reps {
        tape.reset();
        tape.set_plan(values).map_err(|e| anyhow!("{e:?}"))?;
        let t0 = Instant::now();
        let (loss, _) = step(&mut tape, &built, Some((&a, &b)), h, w, true).map_err(|e| anyhow!("{e:?}"))?;
        tape.backward(loss.ok_or_else(|| anyhow!("no loss"))?).map_err(|e| anyhow!("{e:?}"))?;
        let dt = t0.elapsed().as_secs_f64();
        if k > 0 {
            times.push(dt);
        }
    }
    let grads = (0..tape.param_count()).map(|k| tape.param_id(k).and_then(|id| tape.grad(id).ok()).map(|g| g.iter().map(|x| x.to_bits()).collect())).collect();
    Ok((times, tape.persistent_used() + tape.scratch_high_water(), grads))
}

/// The two input images of every case (seeded; FlowNet's in [0, 255]).
fn bench_images(net: Net, h: usize, w: usize) -> (Vec<f32>, Vec<f32>) {
    let mut rng = Pcg32::new(3, 0);
    let scale = if matches!(net, Net::Flow(_)) { 255.0 } else { 1.0 };
    let a: Vec<f32> = (0..3 * h * w).map(|_| rng.uniform(0.0, scale)).collect();
    let b: Vec<f32> = (0..3 * h * w).map(|_| rng.uniform(0.0, scale)).collect();
    (a, b)
}

/// One case: (forward best, median), (fwd+bwd best, median) in seconds,
/// forward FLOP, peak arena f32 of forward and of a training step.
struct Row {
    net: Net,
    h: usize,
    w: usize,
    fwd: (f64, f64),
    train: (f64, f64),
    flops: u64,
    peak_fwd: usize,
    peak_train: usize,
    /// Liveness-planned inference: time, arena (weights + plan peak), the
    /// measured high-water mark + weights, and whether every output bit
    /// equals the bump-allocated forward's.
    live: (f64, f64),
    live_arena: usize,
    live_measured: usize,
    live_same_bits: bool,
    planned_train: usize,
    /// Training with the gradients planned by liveness: time, arena
    /// (persistent + measured high-water), and whether every parameter
    /// gradient equals the unplanned step's.
    grad_planned: (f64, f64),
    grad_planned_arena: usize,
    grad_planned_same_bits: bool,
    /// Training with the values planned by liveness too
    /// (`Planner::training_live`): time, measured arena, bits, and the plan.
    values_planned: (f64, f64),
    values_planned_arena: usize,
    values_planned_same_bits: bool,
    values_plan: usize,
    nodes: usize,
    params: usize,
}

fn measure(net: Net, h: usize, w: usize, reps: usize, pool: &ThreadPool) -> Result<Row> {
    let (cfg_train, nodes, flops) = plan(net, h, w, true)?;
    if nodes > NODES {
        return Err(anyhow!("{} needs {nodes} tape nodes, the bench has {NODES}", net.label()));
    }
    let mut mem = vec![0.0f32; Tape::<NODES>::memory_len(&cfg_train)];
    let mut tape = Tape::<NODES>::new(&cfg_train, &mut mem).map_err(|e| anyhow!("{e:?}"))?;
    tape.set_executor(pool);
    let built = match net {
        Net::Flow(iters) => Built::Flow(FlowNet::new(&mut tape, &FlowNetConfig::small(h, w, iters), 1).map_err(|e| anyhow!("{e:?}"))?),
        Net::Depth => Built::Depth(DepthNet::new(&mut tape, &DepthNetConfig::new(h, w, 0.5), 2).map_err(|e| anyhow!("{e:?}"))?),
    };
    let params = match &built {
        Built::Flow(n) => n.registry.param_count(),
        Built::Depth(n) => n.registry.param_count(),
    };
    let (a, b) = bench_images(net, h, w);
    let persistent = tape.persistent_used();

    let time = |tape: &mut Tape<'_, NODES>, train: bool| -> Result<(Vec<f64>, usize)> {
        tape.set_grad_enabled(train);
        let mut times = Vec::with_capacity(reps);
        let mut peak = 0;
        for k in 0..=reps {
            tape.reset();
            let t0 = Instant::now();
            let (loss, _) = step(tape, &built, Some((&a, &b)), h, w, train).map_err(|e| anyhow!("{e:?}"))?;
            if let Some(l) = loss {
                tape.backward(l).map_err(|e| anyhow!("{e:?}"))?;
            }
            let dt = t0.elapsed().as_secs_f64();
            if k > 0 {
                times.push(dt);
            }
            peak = peak.max(tape.scratch_used());
        }
        Ok((times, peak))
    };
    let (tf, _) = time(&mut tape, false)?;
    let peak_fwd_scratch = tape.scratch_high_water();
    let bits = |tape: &Tape<'_, NODES>, ids: &[ovo_core::tape::TensorId]| -> Result<Vec<u32>> {
        let mut v = Vec::new();
        for &id in ids {
            v.extend(tape.value(id).map_err(|e| anyhow!("{e:?}"))?.iter().map(|x| x.to_bits()));
        }
        Ok(v)
    };
    tape.reset();
    let (_, outs) = step(&mut tape, &built, Some((&a, &b)), h, w, false).map_err(|e| anyhow!("{e:?}"))?;
    let want = bits(&tape, &outs)?;

    // The same inference planned by liveness, on a tape without gradients.
    let mut bufs = vec![PlanBuf::default(); LivePlan::buffers_for(nodes)];
    let ip = match net {
        Net::Flow(iters) => flownet::inference_plan(&FlowNetConfig::small(h, w, iters), false, &mut bufs),
        Net::Depth => depthnet::inference_plan(&DepthNetConfig::new(h, w, 0.5), &mut bufs),
    }
    .map_err(|e| anyhow!("{e:?}"))?;
    let mut live_mem = vec![0.0f32; ip.memory_len()];
    let mut live_tape = Tape::<NODES>::new_inference(&ip.tape, &mut live_mem).map_err(|e| anyhow!("{e:?}"))?;
    live_tape.set_executor(pool);
    let live_built = match net {
        Net::Flow(iters) => Built::Flow(FlowNet::new(&mut live_tape, &FlowNetConfig::small(h, w, iters), 1).map_err(|e| anyhow!("{e:?}"))?),
        Net::Depth => Built::Depth(DepthNet::new(&mut live_tape, &DepthNetConfig::new(h, w, 0.5), 2).map_err(|e| anyhow!("{e:?}"))?),
    };
    let schedule = ip.live.schedule().map_err(|e| anyhow!("{e:?}"))?;
    let mut live_times = Vec::with_capacity(reps);
    let mut live_same_bits = true;
    for k in 0..=reps {
        live_tape.reset();
        live_tape.set_plan(Some(schedule)).map_err(|e| anyhow!("{e:?}"))?;
        let t0 = Instant::now();
        let (_, outs) = step(&mut live_tape, &live_built, Some((&a, &b)), h, w, false).map_err(|e| anyhow!("{e:?}"))?;
        let dt = t0.elapsed().as_secs_f64();
        if k > 0 {
            live_times.push(dt);
        }
        live_same_bits &= bits(&live_tape, &outs)? == want;
    }
    let live_measured = live_tape.persistent_used() + live_tape.scratch_high_water();
    drop(live_tape);
    let (tt, _) = time(&mut tape, true)?;
    let peak_train_scratch = tape.scratch_high_water();
    let want_grads: Vec<Option<Vec<u32>>> = (0..tape.param_count()).map(|k| tape.param_id(k).and_then(|id| tape.grad(id).ok()).map(|g| g.iter().map(|x| x.to_bits()).collect())).collect();
    drop(tape);

    // The same training step with its gradients planned by liveness, and
    // with its values planned too.
    let mut grad_bufs = vec![PlanBuf::default(); GradPlan::buffers_for(nodes)];
    let cfg_planned = plan_planned_grads(net, h, w, &mut grad_bufs)?;
    let (gp_times, grad_planned_arena, gp_grads) = train_planned(net, h, w, reps, pool, &cfg_planned, &mut grad_bufs, None)?;
    let grad_planned_same_bits = gp_grads == want_grads;
    let mut planner_grads = vec![PlanBuf::default(); GradPlan::buffers_for(nodes)];
    let mut value_bufs = vec![PlanBuf::default(); LivePlan::buffers_for(nodes)];
    let mut p = Planner::training_live(GradPlan::new(&mut planner_grads), LivePlan::training(&mut value_bufs)).map_err(|e| anyhow!("{e:?}"))?;
    let cfg_live = plan_recorded(&mut p, net, h, w, true)?.0;
    let values = p.finish().map_err(|e| anyhow!("{e:?}"))?;
    let (vp_times, values_planned_arena, vp_grads) = train_planned(net, h, w, reps, pool, &cfg_live, &mut grad_bufs, Some(values.schedule().map_err(|e| anyhow!("{e:?}"))?))?;
    let values_planned_same_bits = vp_grads == want_grads;
    Ok(Row {
        net,
        h,
        w,
        fwd: best_median(tf),
        train: best_median(tt),
        flops,
        peak_fwd: persistent + peak_fwd_scratch,
        peak_train: persistent + peak_train_scratch,
        live: best_median(live_times),
        live_arena: ip.memory_len(),
        live_measured,
        live_same_bits,
        planned_train: cfg_train.persistent_len + cfg_train.scratch_len,
        grad_planned: best_median(gp_times),
        grad_planned_arena,
        grad_planned_same_bits,
        values_planned: best_median(vp_times),
        values_planned_arena,
        values_planned_same_bits,
        values_plan: cfg_live.persistent_len + cfg_live.scratch_len,
        nodes,
        params,
    })
}

/// Runs every case.
pub fn run(opt: &Options) -> Result<Report> {
    let pool = ThreadPool::for_kernels(opt.threads)?;
    let mut rows = Vec::new();
    let only = std::env::var("OVO_BENCH_NETS").ok();
    for (h, w) in SIZES {
        for net in [Net::Flow(8), Net::Flow(12), Net::Depth] {
            let label = match net {
                Net::Flow(i) => format!("{} {i} {h}x{w}", net.label()),
                Net::Depth => format!("{} {h}x{w}", net.label()),
            };
            if only.as_deref().is_some_and(|o| !label.contains(o)) {
                continue;
            }
            rows.push(measure(net, h, w, opt.reps, &pool)?);
        }
    }
    let mb = |f32s: usize| f32s as f64 * 4.0 / 1e6;
    let mut text = format!("{} thread(s) for the core's kernels\n", opt.threads);
    text.push_str("net           iters  size     fwd best (med) ms     fwd+bwd best (med) ms   GFLOP  GFLOP/s  peak arena fwd/train MB   liveness fwd ms  arena MB (measured)  same bits   planned-grads fwd+bwd ms  train arena MB  same bits   planned-values fwd+bwd ms  train arena MB (plan)  same bits\n");
    let mut results = Vec::new();
    for r in &rows {
        let iters = match r.net {
            Net::Flow(i) => Some(i),
            Net::Depth => None,
        };
        let gflop = r.flops as f64 / 1e9;
        let gps = gflop / r.fwd.0;
        text.push_str(&format!(
            "{:13} {:>5}  {}x{}  {:8.1} ({:8.1})    {:8.1} ({:8.1})   {:6.2}  {:6.1}   {:7.1} / {:7.1}   {:8.1}        {:6.1} ({:6.1})     {:3}         {:8.1} ({:8.1})     {:7.1}      {}         {:8.1} ({:8.1})      {:7.1} ({:7.1})    {}\n",
            r.net.label(),
            iters.map(|i| i.to_string()).unwrap_or_else(|| "-".into()),
            r.h,
            r.w,
            1e3 * r.fwd.0,
            1e3 * r.fwd.1,
            1e3 * r.train.0,
            1e3 * r.train.1,
            gflop,
            gps,
            mb(r.peak_fwd),
            mb(r.peak_train),
            1e3 * r.live.0,
            mb(r.live_arena),
            mb(r.live_measured),
            if r.live_same_bits { "yes" } else { "NO" },
            1e3 * r.grad_planned.0,
            1e3 * r.grad_planned.1,
            mb(r.grad_planned_arena),
            if r.grad_planned_same_bits { "yes" } else { "NO" },
            1e3 * r.values_planned.0,
            1e3 * r.values_planned.1,
            mb(r.values_planned_arena),
            mb(r.values_plan),
            if r.values_planned_same_bits { "yes" } else { "NO" },
        ));
        results.push(json!({
            "net": r.net.label(), "iters": iters, "height": r.h, "width": r.w, "threads": opt.threads,
            "parameters": r.params,
            "forward_ms_best": 1e3 * r.fwd.0, "forward_ms_median": 1e3 * r.fwd.1,
            "forward_backward_ms_best": 1e3 * r.train.0, "forward_backward_ms_median": 1e3 * r.train.1,
            "forward_gflop": gflop, "forward_gflops_per_s": gps,
            "forward_backward_gflops_per_s": 3.0 * gflop / r.train.0,
            "peak_arena_mb_forward": mb(r.peak_fwd), "peak_arena_mb_train": mb(r.peak_train),
            "planned_arena_mb_train": mb(r.planned_train), "tape_nodes_train": r.nodes,
            "liveness_forward_ms_best": 1e3 * r.live.0, "liveness_forward_ms_median": 1e3 * r.live.1,
            "liveness_arena_mb_forward": mb(r.live_arena), "liveness_arena_mb_forward_measured": mb(r.live_measured),
            "liveness_same_bits": r.live_same_bits,
            "grad_planned_forward_backward_ms_best": 1e3 * r.grad_planned.0, "grad_planned_forward_backward_ms_median": 1e3 * r.grad_planned.1,
            "grad_planned_arena_mb_train": mb(r.grad_planned_arena), "grad_planned_same_bits": r.grad_planned_same_bits,
            "values_planned_forward_backward_ms_best": 1e3 * r.values_planned.0, "values_planned_forward_backward_ms_median": 1e3 * r.values_planned.1,
            "values_planned_arena_mb_train": mb(r.values_planned_arena), "values_planned_arena_mb_train_plan": mb(r.values_plan), "values_planned_same_bits": r.values_planned_same_bits,
        }));
    }
    text.push_str("(forward+backward GFLOP/s in the JSON counts backward as 2x forward)\n");
    let load = std::fs::read_to_string("/proc/loadavg").ok().and_then(|s| s.split_whitespace().next().map(str::to_string));
    let json = json!({
        "bench": "nets", "dtype": "float32", "batch": 1, "threads": opt.threads, "reps": opt.reps,
        "gemm_path": ovo_core::kernels::gemm::best_path().name(),
        "loadavg_1min_at_end": load, "results": results,
    });
    Ok(Report { json, text })
}
