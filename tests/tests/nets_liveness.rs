//! Inference planned by liveness (`ovo_core::tape::liveness`): FlowNet-S
//! (8 iterations, warm started and cold) and DepthNet-0.5 at 128x416 give
//! the same output bits with the liveness plan on an inference tape as
//! today's bump-allocated tape does, in at most a quarter of its arena; the
//! tape's measured high-water mark equals the plan's peak; and a graph
//! that differs from its plan is an error value.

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
