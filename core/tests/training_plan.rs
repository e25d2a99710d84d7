//! A training step whose values are planned by liveness
//! (`Planner::training_live`): values that no backward reads are gone once
//! their last forward reader has run (reading one is `Freed`, not whatever
//! took its span), values a backward reads live into the reverse pass, the
//! gradients are the same bits as on a bump-allocated tape, and the
//! measured high-water mark is the plan.

use ovo_core::nn::graph::{Graph, Planner};
use ovo_core::tape::liveness::{GradPlan, LivePlan, PlanBuf};
use ovo_core::tape::{Shape, Tape, TapeConfig, TapeError};

const MAX_NODES: usize = 64;
/// Every map of the step.
fn s() -> Shape {
    Shape::nchw(1, 2, 8, 8)
}

/// `loss = mean(relu(p + a) * b) + mean(sigmoid(p))`, `p` a parameter: the
/// sum `p + a` is read by relu's forward only (relu differentiates from its
/// output), the product's operands by its backward. Returns (sum, relu,
/// loss); the loss is kept for the caller.
fn step<G: Graph>(g: &mut G, p: G::Id) -> (G::Id, G::Id, G::Id) {
    let a = g.input_with(s(), |v| v.iter_mut().enumerate().for_each(|(i, x)| *x = (i % 7) as f32 * 0.3 - 0.9)).expect("input");
    let b = g.input_with(s(), |v| v.iter_mut().enumerate().for_each(|(i, x)| *x = (i % 5) as f32 * 0.25)).expect("input");
    let sum = g.add(p, a).expect("add");
    let r = g.relu(sum).expect("relu");
    let prod = g.mul(r, b).expect("mul");
    let m = g.mean(prod).expect("mean");
    let s = g.sigmoid(p).expect("sigmoid");
    let ms = g.mean(s).expect("mean");
    let loss = g.add(m, ms).expect("add");
    g.output(loss).expect("output");
    g.backward(loss).expect("backward");
    (sum, r, loss)
}

fn fill_param(tape: &mut Tape<'_, MAX_NODES>) {
    let (v, _) = tape.param_value_grad_mut(0).expect("param");
    v.iter_mut().enumerate().for_each(|(i, x)| *x = (i % 11) as f32 * 0.2 - 1.0);
}

#[test]
fn values_no_backward_reads_are_freed_and_gradients_keep_their_bits() {
    // Bump-allocated reference.
    let bump = TapeConfig { persistent_len: 2 * s().numel(), scratch_len: 1 << 14 };
    let mut mem = vec![0.0f32; Tape::<MAX_NODES>::memory_len(&bump)];
    let mut tape = Tape::<MAX_NODES>::new(&bump, &mut mem).expect("tape");
    let p = tape.param(s()).expect("param");
    fill_param(&mut tape);
    tape.reset();
    tape.set_grad_enabled(true);
    step(&mut tape, p);
    let want: Vec<u32> = tape.grad(p).expect("grad").iter().map(|x| x.to_bits()).collect();

    // The plan.
    let mut planner_grads = vec![PlanBuf::default(); GradPlan::buffers_for(MAX_NODES)];
    let mut values = vec![PlanBuf::default(); LivePlan::buffers_for(MAX_NODES)];
    let mut planner = Planner::training_live(GradPlan::new(&mut planner_grads), LivePlan::training(&mut values)).expect("planner");
    let pp = planner.param(s()).expect("param");
    step(&mut planner, pp);
    let cfg = TapeConfig { persistent_len: planner.persistent_len(), scratch_len: planner.scratch_len() };
    let live = planner.finish().expect("finish");
    live.verify().expect("no two live buffers overlap");
    assert!(live.peak() < live.total_len(), "the plan reuses nothing: peak {} of {}", live.peak(), live.total_len());

    // The tape following it.
    let mut mem = vec![0.0f32; Tape::<MAX_NODES>::memory_len(&cfg)];
    let mut grads = vec![PlanBuf::default(); GradPlan::buffers_for(MAX_NODES)];
    let mut tape = Tape::<MAX_NODES>::new(&cfg, &mut mem).expect("tape");
    let p = tape.param(s()).expect("param");
    fill_param(&mut tape);
    tape.reset();
    tape.set_grad_plan(Some(&mut grads));
    tape.set_plan(Some(live.schedule().expect("schedule"))).expect("plan");
    tape.set_grad_enabled(true);
    let (sum, r, loss) = step(&mut tape, p);
    let got: Vec<u32> = tape.grad(p).expect("grad").iter().map(|x| x.to_bits()).collect();
    assert_eq!(got, want, "parameter gradient bits");
    assert_eq!(tape.scratch_high_water(), cfg.scratch_len, "measured high-water mark vs plan");
    assert!(tape.value(loss).is_ok(), "a kept output stays readable");
    assert_eq!(tape.value(sum).unwrap_err(), TapeError::Freed, "read by no backward: gone after relu");
    assert_eq!(tape.value(r).unwrap_err(), TapeError::Freed, "read by backward: gone once the reverse pass is past it");
}

#[test]
fn a_training_plan_is_refused_where_an_inference_plan_is_expected_and_back() {
    let mut a = vec![PlanBuf::default(); 8];
    let mut b = vec![PlanBuf::default(); 8];
    assert!(Planner::training_live(GradPlan::new(&mut a), LivePlan::new(&mut b)).is_err());
    let mut c = vec![PlanBuf::default(); 8];
    assert!(Planner::training_values(LivePlan::new(&mut c)).is_err());
    // A backward reader before the value's own node is a plan error, not a panic.
    let mut d = vec![PlanBuf::default(); 8];
    let mut plan = LivePlan::training(&mut d);
    plan.record(0, 4, 0).expect("record");
    plan.record(1, 4, 0).expect("record");
    assert_eq!(plan.read_back(1, 0).unwrap_err(), TapeError::PlanMismatch);
    assert_eq!(plan.read_back(2, 2).unwrap_err(), TapeError::PlanMismatch);
}
