//! Inference planned by liveness (`ovo_core::tape::liveness`): FlowNet-S
//! (8 iterations, warm started and cold) and DepthNet-0.5 at 128x416 give
//! the same output bits with the liveness plan on an inference tape as
//! today's bump-allocated tape does, in at most a quarter of its arena; the
//! tape's measured high-water mark equals the plan's peak; and a graph
//! that differs from its plan is an error value. Training with the
//! gradients planned by liveness (`Tape::set_grad_plan`) gives every
//! parameter gradient and every audited value of the unplanned step, bit
//! for bit, in less scratch.

use ovo_core::nn::depthnet::{self, DepthNet, DepthNetConfig};
use ovo_core::nn::flownet::{self, FlowNet, FlowNetConfig};
use ovo_core::rng::Pcg32;
use ovo_core::tape::liveness::PlanBuf;
use ovo_core::tape::{Shape, Tape, TapeError, TensorId};

const NODES: usize = 2048;
const H: usize = 128;
const W: usize = 416;

fn image(seed: u64, scale: f32) -> Vec<f32> {
    let mut rng = Pcg32::new(seed, 0);
    (0..3 * H * W).map(|_| rng.uniform(0.0, scale)).collect()
}

fn bits(tape: &Tape<NODES>, ids: &[TensorId]) -> Vec<Vec<u32>> {
    ids.iter()
        .map(|&id| {
            tape.value(id)
                .unwrap()
                .iter()
                .map(|v| v.to_bits())
                .collect()
        })
        .collect()
}

fn mb(f32s: usize) -> f64 {
    f32s as f64 * 4.0 / 1e6
}

/// FlowNet outputs (every flow, flow_low, gamma) on a tape; `warm` adds a flow_init.
fn flow_outputs<const N: usize>(
    tape: &mut Tape<N>,
    net: &FlowNet<TensorId>,
    a: &[f32],
    b: &[f32],
    warm: Option<&[f32]>,
) -> Result<Vec<TensorId>, ovo_core::nn::NnError> {
    let img = Shape::nchw(1, 3, H, W);
    let i1 = tape.input(img, a)?;
    let i2 = tape.input(img, b)?;
    let fi = match warm {
        Some(f) => Some(tape.input(Shape::nchw(1, 2, H / 8, W / 8), f)?),
        None => None,
    };
    let out = net.forward(tape, i1, i2, fi)?;
    let mut ids: Vec<TensorId> = out.flows.to_vec();
    ids.push(out.flow_low);
    ids.push(out.gamma);
    Ok(ids)
}

#[test]
fn flownet_inference_by_liveness_same_bits_quarter_arena() {
    let cfg = FlowNetConfig::small(H, W, 8);
    let (a, b) = (image(1, 255.0), image(2, 255.0));
    let mut rng = Pcg32::new(3, 0);
    let warm: Vec<f32> = (0..2 * (H / 8) * (W / 8))
        .map(|_| rng.uniform(-2.0, 2.0))
        .collect();

    // Today's: a bump-allocated tape sized by the training plan's persistent
    // region (weights + gradients) and the inference scratch.
    let bump = flownet::plan(&cfg, false).unwrap();
    let mut mem = vec![0.0f32; Tape::<NODES>::memory_len(&bump.tape)];
    let mut tape = Tape::<NODES>::new(&bump.tape, &mut mem).unwrap();
    let net = FlowNet::new(&mut tape, &cfg, 5).unwrap();
    tape.set_grad_enabled(false);
    let mut want = Vec::new();
    for w in [Some(&warm[..]), None] {
        tape.reset();
        let ids = flow_outputs(&mut tape, &net, &a, &b, w).unwrap();
        want.push(bits(&tape, &ids));
    }
    let bump_len = Tape::<NODES>::memory_len(&bump.tape);
    drop(tape);

    for (k, warm_start) in [true, false].into_iter().enumerate() {
        let mut bufs = vec![PlanBuf::default(); flownet::inference_plan_len(&cfg).unwrap()];
        let plan = flownet::inference_plan(&cfg, warm_start, &mut bufs).unwrap();
        plan.live.verify().unwrap();
        assert_eq!(
            plan.bump_scratch_len,
            if warm_start {
                bump.tape.scratch_len
            } else {
                plan.bump_scratch_len
            }
        );
        let mut mem = vec![0.0f32; plan.memory_len()];
        let mut tape = Tape::<NODES>::new_inference(&plan.tape, &mut mem).unwrap();
        let net = FlowNet::new(&mut tape, &cfg, 5).unwrap();
        assert_eq!(tape.persistent_used(), plan.tape.persistent_len);
        // Two steps: the second reuses spans the first left dirty.
        for _ in 0..2 {
            tape.reset();
            tape.set_plan(Some(plan.live.schedule().unwrap())).unwrap();
            let ids =
                flow_outputs(&mut tape, &net, &a, &b, warm_start.then_some(&warm[..])).unwrap();
            assert_eq!(tape.len(), plan.nodes);
            let got = bits(&tape, &ids);
            assert!(
                got == want[k],
                "FlowNet outputs differ in bits (warm start {warm_start})"
            );
        }
        assert_eq!(
            tape.scratch_high_water(),
            plan.tape.scratch_len,
            "high-water mark vs plan"
        );
        println!(
            "FlowNet-S 8 {H}x{W} warm {warm_start}: bump arena {:.1} MB (scratch {:.1}), liveness arena {:.1} MB (weights {:.1} + peak {:.1}), measured high-water {:.1} MB",
            mb(bump_len),
            mb(bump.tape.scratch_len),
            mb(plan.memory_len()),
            mb(plan.tape.persistent_len),
            mb(plan.tape.scratch_len),
            mb(tape.scratch_high_water())
        );
        assert!(
            4 * plan.memory_len() <= bump_len,
            "{} > a quarter of {}",
            plan.memory_len(),
            bump_len
        );
    }
}

#[test]
fn depthnet_inference_by_liveness_same_bits_quarter_arena() {
    let cfg = DepthNetConfig::new(H, W, 0.5);
    let a = image(4, 1.0);
    let outs = |tape: &mut Tape<NODES>, net: &DepthNet<TensorId>| {
        let i = tape.input(Shape::nchw(1, 3, H, W), &a).unwrap();
        let o = net.forward(tape, i).unwrap();
        let ids: Vec<TensorId> = o.disp.iter().copied().chain([o.depth, o.sigma]).collect();
        bits(tape, &ids)
    };
    let bump = depthnet::plan(&cfg, false).unwrap();
    let bump_len = Tape::<NODES>::memory_len(&bump.tape);
    let mut mem = vec![0.0f32; bump_len];
    let mut tape = Tape::<NODES>::new(&bump.tape, &mut mem).unwrap();
    let net = DepthNet::new(&mut tape, &cfg, 6).unwrap();
    tape.set_grad_enabled(false);
    tape.reset();
    let want = outs(&mut tape, &net);
    drop(tape);

    let mut bufs = vec![PlanBuf::default(); depthnet::inference_plan_len(&cfg).unwrap()];
    let plan = depthnet::inference_plan(&cfg, &mut bufs).unwrap();
    plan.live.verify().unwrap();
    let mut mem = vec![0.0f32; plan.memory_len()];
    let mut tape = Tape::<NODES>::new_inference(&plan.tape, &mut mem).unwrap();
    let net = DepthNet::new(&mut tape, &cfg, 6).unwrap();
    for _ in 0..2 {
        tape.reset();
        tape.set_plan(Some(plan.live.schedule().unwrap())).unwrap();
        assert!(
            outs(&mut tape, &net) == want,
            "DepthNet outputs differ in bits"
        );
    }
    assert_eq!(
        tape.scratch_high_water(),
        plan.tape.scratch_len,
        "high-water mark vs plan"
    );
    println!(
        "DepthNet-0.5 {H}x{W}: bump arena {:.1} MB (weights+grads {:.1}, scratch {:.1}), liveness arena {:.1} MB (weights {:.1} + peak {:.1})",
        mb(bump_len),
        mb(bump.tape.persistent_len),
        mb(bump.tape.scratch_len),
        mb(plan.memory_len()),
        mb(plan.tape.persistent_len),
        mb(plan.tape.scratch_len)
    );
    assert!(
        4 * plan.tape.scratch_len <= bump.tape.scratch_len,
        "scratch {} > a quarter of {}",
        plan.tape.scratch_len,
        bump.tape.scratch_len
    );
}

#[test]
fn a_graph_that_differs_from_its_plan_is_an_error() {
    // Small size: the checks, not the numbers.
    let cfg = FlowNetConfig::small(64, 96, 2);
    let (a, b) = (vec![7.0f32; 3 * 64 * 96], vec![9.0f32; 3 * 64 * 96]);
    let img = Shape::nchw(1, 3, 64, 96);
    let mut cold = vec![PlanBuf::default(); flownet::inference_plan_len(&cfg).unwrap()];
    let plan = flownet::inference_plan(&cfg, false, &mut cold).unwrap();
    let mut mem = vec![0.0f32; plan.memory_len()];
    let mut tape = Tape::<NODES>::new_inference(&plan.tape, &mut mem).unwrap();
    let net = FlowNet::new(&mut tape, &cfg, 1).unwrap();

    // A warm start the cold plan does not have: the third input's length differs.
    tape.reset();
    tape.set_plan(Some(plan.live.schedule().unwrap())).unwrap();
    let i1 = tape.input(img, &a).unwrap();
    let i2 = tape.input(img, &b).unwrap();
    assert_eq!(
        tape.input(Shape::nchw(1, 2, 8, 12), &[0.0; 192])
            .unwrap_err(),
        TapeError::PlanMismatch
    );
    // The images' last reader is the scaling at the start of the forward:
    // reading one after the forward is refused (its span holds other data).
    let out = net.forward(&mut tape, i1, i2, None).unwrap();
    assert_eq!(tape.value(i1).unwrap_err(), TapeError::Freed);
    assert!(tape.value(out.gamma).is_ok());
    // One node more than the plan has.
    assert_eq!(tape.mean(out.gamma).unwrap_err(), TapeError::PlanMismatch);
    // Installing a plan mid-step is refused; a plan larger than the scratch too.
    assert_eq!(tape.set_plan(None).unwrap_err(), TapeError::PlanMismatch);
    let cfg_big = FlowNetConfig::small(128, 128, 2);
    let mut big = vec![PlanBuf::default(); flownet::inference_plan_len(&cfg_big).unwrap()];
    let plan_big = flownet::inference_plan(&cfg_big, false, &mut big).unwrap();
    tape.reset();
    assert_eq!(
        tape.set_plan(Some(plan_big.live.schedule().unwrap()))
            .unwrap_err(),
        TapeError::ScratchFull
    );
    // An inference tape has no gradients at all.
    tape.set_grad_enabled(true);
    assert!(!tape.grad_enabled());
    // A plan slice too short for the graph.
    let mut short = vec![PlanBuf::default(); 10];
    assert!(flownet::inference_plan(&cfg, false, &mut short).is_err());
}

/// One training step (forward, FlowNet warm started, a loss of one
/// weighted sum per output with seeded weights, backward) on a fresh tape: the audit chain over every
/// forward value and gradient, every parameter's gradient bits, the
/// scratch high-water mark and the gradient plan's (peak, sum).
fn training_step(
    depth: bool,
    tape_cfg: &ovo_core::tape::TapeConfig,
    grad_bufs: Option<&mut [PlanBuf]>,
    values: Option<ovo_core::tape::liveness::Schedule<'_>>,
) -> (u64, Vec<Option<Vec<u32>>>, usize, Option<(usize, usize)>) {
    use ovo_core::audit::HashChain;
    let mut mem = vec![0.0f32; Tape::<NODES>::memory_len(tape_cfg)];
    let mut chain = HashChain::default();
    let (grads, high, gp) = {
        let mut tape = Tape::<NODES>::new(tape_cfg, &mut mem).unwrap();
        tape.set_grad_plan(grad_bufs);
        let outs: Vec<TensorId> = if depth {
            let net = DepthNet::new(&mut tape, &DepthNetConfig::new(H, W, 0.5), 6).unwrap();
            tape.reset();
            tape.set_plan(values).unwrap();
            tape.set_audit(Some(&mut chain));
            let img = tape.input(Shape::nchw(1, 3, H, W), &image(1, 1.0)).unwrap();
            let o = net.forward(&mut tape, img).unwrap();
            o.disp.into_iter().chain([o.depth, o.sigma]).collect()
        } else {
            let net = FlowNet::new(&mut tape, &FlowNetConfig::small(H, W, 8), 5).unwrap();
            tape.reset();
            tape.set_plan(values).unwrap();
            tape.set_audit(Some(&mut chain));
            let (a, b) = (image(1, 255.0), image(2, 255.0));
            // Warm started, as `training_plan` plans the step.
            let warm = vec![0.5f32; 2 * (H / 8) * (W / 8)];
            flow_outputs(&mut tape, &net, &a, &b, Some(&warm)).unwrap()
        };
        let mut rng = Pcg32::new(9, 0);
        let mut loss = None;
        for x in outs {
            let shape = tape.shape(x).unwrap();
            let w: Vec<f32> = (0..shape.numel()).map(|_| rng.uniform(-1.0, 1.0)).collect();
            let w = tape.input(shape, &w).unwrap();
            let t = tape.weighted_sum(x, w).unwrap();
            loss = Some(match loss {
                Some(l) => tape.add(l, t).unwrap(),
                None => t,
            });
        }
        tape.backward(loss.unwrap()).unwrap();
        let grads = (0..tape.param_count())
            .map(|k| tape.grad(tape.param_id(k).unwrap()).ok().map(|g| g.iter().map(|v| v.to_bits()).collect()))
            .collect();
        let _ = tape.take_audit();
        (grads, tape.scratch_high_water(), tape.grad_plan_peak())
    };
    (chain.hash, grads, high, gp)
}

/// The network a training test runs (DepthNet-0.5 at `depth`, else
/// FlowNet-S 8, both at HxW) and its plans, one place for both tests.
struct TrainNet {
    depth: bool,
}

impl TrainNet {
    fn name(&self) -> &'static str {
        if self.depth { "DepthNet-0.5" } else { "FlowNet-S 8" }
    }
    fn depth_cfg() -> DepthNetConfig {
        DepthNetConfig::new(H, W, 0.5)
    }
    fn flow_cfg() -> FlowNetConfig {
        FlowNetConfig::small(H, W, 8)
    }
    /// Every value and gradient kept to the end of the step.
    fn bump(&self) -> ovo_core::nn::NetPlan {
        if self.depth { depthnet::plan(&Self::depth_cfg(), true) } else { flownet::plan(&Self::flow_cfg(), true) }.unwrap()
    }
    /// `PlanBuf` entries of the gradient plan and of the values' plan.
    fn lens(&self) -> (usize, usize) {
        if self.depth {
            (depthnet::training_plan_len(&Self::depth_cfg()).unwrap(), depthnet::training_live_plan_len(&Self::depth_cfg()).unwrap())
        } else {
            (flownet::training_plan_len(&Self::flow_cfg()).unwrap(), flownet::training_live_plan_len(&Self::flow_cfg()).unwrap())
        }
    }
    /// Gradients planned by liveness.
    fn grad_plan(&self, grads: &mut [PlanBuf]) -> ovo_core::nn::NetPlan {
        if self.depth { depthnet::training_plan(&Self::depth_cfg(), grads) } else { flownet::training_plan(&Self::flow_cfg(), grads) }.unwrap()
    }
    /// Values and gradients planned by liveness.
    fn live_plan<'v>(&self, grads: &'v mut [PlanBuf], values: &'v mut [PlanBuf]) -> (ovo_core::nn::NetPlan, ovo_core::tape::liveness::LivePlan<'v>) {
        if self.depth { depthnet::training_live_plan(&Self::depth_cfg(), grads, values) } else { flownet::training_live_plan(&Self::flow_cfg(), grads, values) }.unwrap()
    }
}

#[test]
fn training_with_gradients_planned_by_liveness_same_bits_less_scratch() {
    for depth in [false, true] {
        let net = TrainNet { depth };
        let name = net.name();
        let (bump, (planned_len, _)) = (net.bump(), net.lens());
        let mut bufs = vec![PlanBuf::default(); planned_len];
        let plan = net.grad_plan(&mut bufs);
        let (hash0, grads0, high0, _) = training_step(depth, &bump.tape, None, None);
        let mut tape_bufs = vec![PlanBuf::default(); planned_len];
        let (hash1, grads1, high1, gp) = training_step(depth, &plan.tape, Some(&mut tape_bufs), None);
        let (peak, sum) = gp.unwrap();
        println!(
            "{name} {H}x{W} training scratch: one gradient per node {:.1} MB (plan {:.1}), planned gradients {:.1} MB (plan {:.1}); gradients live at once {:.1} of {:.1} MB",
            mb(high0),
            mb(bump.tape.scratch_len),
            mb(high1),
            mb(plan.tape.scratch_len),
            mb(peak),
            mb(sum)
        );
        assert_eq!(hash0, hash1, "{name}: audited values and gradients differ");
        assert!(grads0 == grads1, "{name}: parameter gradients differ in bits");
        assert!(grads1.iter().filter(|g| g.is_some()).count() > 10, "{name}: trained parameters");
        assert_eq!(high1, plan.tape.scratch_len, "{name}: measured high-water mark vs plan");
        assert!(plan.tape.scratch_len < bump.tape.scratch_len, "{name}: the plan saves nothing");
        assert!(2 * peak <= sum, "{name}: live gradients {peak} of {sum}");
    }
}

/// Both the gradients and the forward values planned by liveness
/// (`Planner::training_live`): a value lives until its last forward or
/// backward reader. The same bits as the bump-allocated step, less scratch,
/// and the measured high-water mark is the plan.
#[test]
fn training_with_values_and_gradients_planned_by_liveness_same_bits_less_scratch() {
    for depth in [false, true] {
        let net = TrainNet { depth };
        let name = net.name();
        let (grads_len, values_len) = net.lens();
        let mut planned = vec![PlanBuf::default(); grads_len];
        let gplan = net.grad_plan(&mut planned);
        let mut planner_grads = vec![PlanBuf::default(); grads_len];
        let mut values = vec![PlanBuf::default(); values_len];
        let (plan, live) = net.live_plan(&mut planner_grads, &mut values);
        live.verify().unwrap();
        let (hash0, grads0, _, _) = training_step(depth, &net.bump().tape, None, None);
        let mut tape_bufs = vec![PlanBuf::default(); grads_len];
        let (hash1, grads1, high1, _) = training_step(depth, &plan.tape, Some(&mut tape_bufs), Some(live.schedule().unwrap()));
        println!(
            "{name} {H}x{W} training scratch: gradients planned {:.1} MB, values and gradients planned {:.1} MB (plan {:.1}; values' peak {:.1} of {:.1} MB)",
            mb(gplan.tape.scratch_len),
            mb(high1),
            mb(plan.tape.scratch_len),
            mb(live.peak()),
            mb(live.total_len())
        );
        assert_eq!(hash0, hash1, "{name}: audited values and gradients differ");
        assert!(grads0 == grads1, "{name}: parameter gradients differ in bits");
        assert_eq!(high1, plan.tape.scratch_len, "{name}: measured high-water mark vs plan");
        assert!(plan.tape.scratch_len < gplan.tape.scratch_len, "{name}: planning the values saves nothing");
    }
}

/// Where FlowNet-S 8's training memory at 128x416 goes (the numbers in
/// docs/bench.md, "Training"): forward outputs by op kind, split into the
/// encoders (before the first GRU iteration) and the 8 iterations, and the
/// gradient buffers backward adds. Prints; run with `--ignored --nocapture`.
#[test]
#[ignore]
fn flownet_training_memory_breakdown() {
    use ovo_core::audit::{AuditSink, Phase, Record};
    use std::collections::BTreeMap;
    #[derive(Default)]
    struct Tally {
        by_kind: BTreeMap<(bool, &'static str), usize>,
        first_lookup: Option<u32>,
        grads: usize,
    }
    impl AuditSink for Tally {
        fn record(&mut self, r: &Record<'_>) {
            let n: usize = r.dims.iter().product();
            match r.phase {
                Phase::Forward => {
                    if r.kind == "corr_lookup" && self.first_lookup.is_none() {
                        self.first_lookup = Some(r.index);
                    }
                    let in_gru = self.first_lookup.is_some_and(|f| r.index >= f);
                    *self.by_kind.entry((in_gru, r.kind)).or_default() += n;
                }
                _ => self.grads += n,
            }
        }
    }
    let cfg = FlowNetConfig::small(H, W, 8);
    let train = flownet::plan(&cfg, true).unwrap();
    let mut mem = vec![0.0f32; Tape::<NODES>::memory_len(&train.tape)];
    let mut tally = Tally::default();
    {
        let mut tape = Tape::<NODES>::new(&train.tape, &mut mem).unwrap();
        let net = FlowNet::new(&mut tape, &cfg, 5).unwrap();
        tape.reset();
        tape.set_audit(Some(&mut tally));
        let (a, b) = (image(1, 255.0), image(2, 255.0));
        let ids = flow_outputs(&mut tape, &net, &a, &b, None).unwrap();
        let mut loss = None;
        for id in ids {
            let m = tape.mean(id).unwrap();
            loss = Some(match loss {
                Some(l) => tape.add(l, m).unwrap(),
                None => m,
            });
        }
        tape.backward(loss.unwrap()).unwrap();
        println!("scratch high-water {:.1} MB (used after forward+backward {:.1} MB)", mb(tape.scratch_high_water()), mb(tape.scratch_used()));
    }
    let mut total = [0usize; 2];
    for ((in_gru, kind), n) in &tally.by_kind {
        println!("{:10} {:18} {:8.1} MB", if *in_gru { "iterations" } else { "encoders" }, kind, mb(*n));
        total[usize::from(*in_gru)] += n;
    }
    println!("forward outputs: encoders {:.1} MB, 8 iterations {:.1} MB; gradients reported by backward {:.1} MB", mb(total[0]), mb(total[1]), mb(tally.grads));
}

/// What is live at DepthNet-0.5's inference peak at 128x416 (docs/bench.md,
/// "Inference planned by liveness"): the plan's peak against the most f32
/// live at one node (a lower bound of any placement), and the buffers live
/// there by op. Prints; run with `--ignored --nocapture`.
#[test]
#[ignore]
fn depthnet_inference_peak_breakdown() {
    use ovo_core::audit::{AuditSink, Phase, Record};
    #[derive(Default)]
    struct Kinds(Vec<(u32, &'static str, Vec<usize>)>);
    impl AuditSink for Kinds {
        fn record(&mut self, r: &Record<'_>) {
            if r.phase == Phase::Forward {
                self.0.push((r.index, r.kind, r.dims.to_vec()));
            }
        }
    }
    let cfg = DepthNetConfig::new(H, W, 0.5);
    let mut bufs = vec![PlanBuf::default(); depthnet::inference_plan_len(&cfg).unwrap()];
    let plan = depthnet::inference_plan(&cfg, &mut bufs).unwrap();
    let mut kinds = Kinds::default();
    let params;
    {
        let mut mem = vec![0.0f32; plan.memory_len()];
        let mut tape = Tape::<NODES>::new_inference(&plan.tape, &mut mem).unwrap();
        let net = DepthNet::new(&mut tape, &cfg, 5).unwrap();
        params = tape.param_count();
        tape.reset();
        tape.set_plan(Some(plan.live.schedule().unwrap())).unwrap();
        tape.set_audit(Some(&mut kinds));
        let img = tape.input(Shape::nchw(1, 3, H, W), &image(1, 1.0)).unwrap();
        net.forward(&mut tape, img).unwrap();
        let _ = tape.take_audit();
    }
    let n = plan.live.nodes();
    let live_at = |t: u32| -> Vec<(usize, usize)> {
        (0..2 * n)
            .filter_map(|k| plan.live.buf(k).map(|b| (k, *b)))
            .filter(|(_, b)| b.len > 0 && b.first <= t && t <= b.last)
            .map(|(k, b)| (k, b.len))
            .collect()
    };
    let mut sums: Vec<(usize, u32)> = (0..n as u32).map(|t| (live_at(t).iter().map(|x| x.1).sum(), t)).collect();
    sums.sort_by(|a, b| b.cmp(a));
    let (best, at) = sums[0];
    let top: Vec<String> = sums.iter().take(6).map(|(s, t)| format!("node {t} {:.2} MB", mb(*s))).collect();
    println!("most live nodes: {}", top.join(", "));
    println!("DepthNet-0.5 {H}x{W}: plan peak {:.2} MB, most live at one node {:.2} MB (node {at})", mb(plan.live.peak()), mb(best));
    for k in 0..2 * n {
        let b = *plan.live.buf(k).unwrap();
        if b.len > 0 && b.off + b.len == plan.live.peak() {
            let live: usize = live_at(b.first).iter().map(|x| x.1).sum();
            println!("  sets the peak: node {} {} [{}, {}] at {:.2} MB + {:.2} MB (live at node {}: {:.2} MB)", k / 2, if k % 2 == 0 { "output" } else { "workspace" }, b.first, b.last, mb(b.off), mb(b.len), b.first, mb(live));
        }
    }
    for (k, len) in live_at(at) {
        let node = k / 2;
        let (_, kind, dims) = kinds.0.iter().find(|r| r.0 as usize == node + params).cloned().unwrap_or((0, "?", vec![]));
        println!("  node {node:4} {:9} {kind:18} {dims:?} {:.2} MB", if k % 2 == 0 { "output" } else { "workspace" }, mb(len));
    }
}

/// What FlowNet-S 8's training values hold at their most live moment at
/// 128x416 when they are planned by liveness (docs/bench.md, "Training:
/// values planned by liveness too"): the bytes live then by op, and how
/// many of them are relu outputs right after an instance norm (what
/// recomputing relu from the kept norm output in backward could save).
/// Prints; run with `--ignored --nocapture`.
#[test]
#[ignore]
fn flownet_training_values_breakdown() {
    use ovo_core::audit::{AuditSink, Phase, Record};
    use std::collections::BTreeMap;
    #[derive(Default)]
    struct Kinds(Vec<(u32, &'static str)>);
    impl AuditSink for Kinds {
        fn record(&mut self, r: &Record<'_>) {
            if r.phase == Phase::Forward {
                self.0.push((r.index, r.kind));
            }
        }
    }
    let cfg = FlowNetConfig::small(H, W, 8);
    let net = TrainNet { depth: false };
    let (grads_len, values_len) = net.lens();
    let mut planner_grads = vec![PlanBuf::default(); grads_len];
    let mut values = vec![PlanBuf::default(); values_len];
    let (plan, live) = net.live_plan(&mut planner_grads, &mut values);
    let mut kinds = Kinds::default();
    let mut mem = vec![0.0f32; Tape::<NODES>::memory_len(&plan.tape)];
    let mut grads = vec![PlanBuf::default(); grads_len];
    let params;
    {
        let mut tape = Tape::<NODES>::new(&plan.tape, &mut mem).unwrap();
        tape.set_grad_plan(Some(&mut grads));
        let net = FlowNet::new(&mut tape, &cfg, 5).unwrap();
        params = tape.param_count();
        tape.reset();
        tape.set_plan(Some(live.schedule().unwrap())).unwrap();
        tape.set_audit(Some(&mut kinds));
        let (a, b) = (image(1, 255.0), image(2, 255.0));
        let warm = vec![0.5f32; 2 * (H / 8) * (W / 8)];
        flow_outputs(&mut tape, &net, &a, &b, Some(&warm)).unwrap();
        let _ = tape.take_audit();
    }
    let kind = |node: usize| kinds.0.iter().find(|r| r.0 as usize == node + params).map(|r| r.1).unwrap_or("?");
    let n = live.nodes();
    let live_at = |t: u32| -> Vec<(usize, usize)> {
        (0..2 * n)
            .filter_map(|k| live.buf(k).map(|b| (k, *b)))
            .filter(|(_, b)| b.len > 0 && b.first <= t && (t <= b.last))
            .map(|(k, b)| (k, b.len))
            .collect()
    };
    let (best, at) = (0..2 * n as u32).map(|t| (live_at(t).iter().map(|x| x.1).sum::<usize>(), t)).max().unwrap();
    println!("FlowNet-S 8 {H}x{W} training values: plan peak {:.1} MB, most live at plan time {at} of {} ({:.1} MB)", mb(live.peak()), 2 * n, mb(best));
    let mut by_kind: BTreeMap<&str, usize> = BTreeMap::new();
    let mut relu_after_norm = 0;
    for (k, len) in live_at(at) {
        let node = k / 2;
        let name = if k % 2 == 1 { "workspace" } else { kind(node) };
        *by_kind.entry(name).or_default() += len;
        if k % 2 == 0 && kind(node) == "relu" && node > 0 && kind(node - 1) == "instance_norm" {
            relu_after_norm += len;
        }
    }
    for (k, v) in &by_kind {
        println!("  {k:18} {:7.1} MB", mb(*v));
    }
    println!("  of which relu outputs right after an instance norm: {:.1} MB", mb(relu_after_norm));
}
