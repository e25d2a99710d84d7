//! The online loss's terms are written against `Graph`, so a `Planner`
//! follows them: for one step of all four terms (photometric NLL, depth
//! NLL, both smoothness terms, flow L1) and its backward with gradients
//! planned by liveness, the planner's scratch must be the tape's measured
//! high-water mark, and its node count the tape's. A planner op whose
//! memory drifts from the tape's op fails here before it makes the front
//! end's plan (`vo::adapt`) a guess again.

use ovo_core::learn::losses::{LossConfig, Losses};
use ovo_core::nn::graph::{Graph, Planner};
use ovo_core::rng::Pcg32;
use ovo_core::tape::liveness::{GradPlan, PlanBuf};
use ovo_core::tape::{Shape, Tape, TapeConfig};

const H: usize = 24;
const W: usize = 32;
const MAX_NODES: usize = 512;

/// The network outputs the loss reads, `[1, c, H, W]` maps made as
/// parameters so they take gradients: inverse depth, Sigma, flow, Gamma.
fn maps<G: Graph>(g: &mut G) -> [G::Id; 4] {
    let (s1, s2) = (Shape::nchw(1, 1, H, W), Shape::nchw(1, 2, H, W));
    [s1, s1, s2, s1].map(|s| g.param(s).expect("param"))
}

/// Records the four terms and runs backward.
fn step<G: Graph>(g: &mut G, losses: &mut Losses<'_>, [inv_depth, sigma, flow, gamma]: [G::Id; 4]) {
    let (s1, s2, s3) = (Shape::nchw(1, 1, H, W), Shape::nchw(1, 2, H, W), Shape::nchw(1, 3, H, W));
    let uniform = |seed: u64, lo: f32, hi: f32| {
        let mut r = Pcg32::new(seed, 0);
        move |v: &mut [f32]| v.iter_mut().for_each(|x| *x = r.uniform(lo, hi))
    };
    let image_k = g.input_with(s3, uniform(1, 0.0, 1.0)).expect("input");
    let image_t = g.input_with(s3, uniform(2, 0.0, 1.0)).expect("input");
    let target = g.input_with(s1, uniform(3, 0.2, 0.6)).expect("input");
    let mask = g.input_with(s1, |v| v.iter_mut().enumerate().for_each(|(i, x)| *x = if i % 3 == 0 { 0.0 } else { 1.0 })).expect("input");
    let target_flow = g.input_with(s2, uniform(4, -3.0, 3.0)).expect("input");
    let pho = losses.photometric_nll(g, image_k, image_t, flow, gamma, None).expect("photometric");
    let dep = losses.depth_nll(g, inv_depth, sigma, target, mask).expect("depth nll");
    let sd = losses.smoothness(g, inv_depth, image_k, true).expect("depth smoothness");
    let fl = losses.flow_l1(g, flow, target_flow, mask).expect("flow l1");
    let sf = losses.smoothness(g, flow, image_k, false).expect("flow smoothness");
    let mut total = pho;
    for t in [dep, sd, fl, sf] {
        total = g.add(total, t).expect("add");
    }
    g.backward(total).expect("backward");
}

#[test]
fn planner_follows_the_online_loss_to_the_tapes_high_water_mark() {
    let cfg = LossConfig { batch: 1, channels: 3, height: H, width: W };
    // The plan: no workspace, no values.
    let mut plan_bufs = vec![PlanBuf::default(); GradPlan::buffers_for(MAX_NODES)];
    let mut planner = Planner::training(GradPlan::new(&mut plan_bufs));
    let ids = maps(&mut planner);
    step(&mut planner, &mut Losses::planning(&cfg).expect("planning losses"), ids);
    let (scratch_len, nodes, persistent_len) = (planner.scratch_len(), planner.nodes(), planner.persistent_len());
    assert_eq!(persistent_len, 2 * 5 * H * W, "the maps and their gradients");

    // The step on a tape of exactly that size, its gradients planned the same way.
    let config = TapeConfig { persistent_len, scratch_len };
    let mut mem = vec![0.0f32; Tape::<MAX_NODES>::memory_len(&config)];
    let mut work = vec![0.0f32; Losses::memory_len(&cfg).expect("memory_len")];
    let mut tape_bufs = vec![PlanBuf::default(); GradPlan::buffers_for(MAX_NODES)];
    let mut tape = Tape::<MAX_NODES>::new(&config, &mut mem).expect("tape");
    tape.set_grad_plan(Some(&mut tape_bufs));
    let mut losses = Losses::new(&cfg, &mut work).expect("losses");
    let ids = maps(&mut tape);
    // Parameters start at zero: give the maps values the losses accept.
    for k in 0..tape.param_count() {
        let mut r = Pcg32::new(11, k as u64);
        let (v, _) = tape.param_value_grad_mut(k).expect("param");
        v.iter_mut().for_each(|x| *x = r.uniform(0.2, 1.0));
    }
    step(&mut tape, &mut losses, ids);
    assert_eq!(tape.len(), nodes, "node count");
    assert_eq!(tape.scratch_high_water(), scratch_len, "measured high-water mark vs plan");
    for k in 0..tape.param_count() {
        let id = tape.param_id(k).expect("param");
        assert!(tape.grad(id).expect("gradient").iter().all(|v| v.is_finite()), "parameter {k}'s gradient is finite");
    }
}

#[test]
fn a_planner_has_no_values_and_planning_losses_no_workspace() {
    let mut p = Planner::new(false);
    let x = p.input_with(Shape::vector(4), |_| {}).expect("input");
    assert!(p.values(x).is_err());
    // On a tape, a planning `Losses` cannot build a constant: an error, not a panic.
    let cfg = LossConfig { batch: 1, channels: 3, height: H, width: W };
    let config = TapeConfig { persistent_len: 0, scratch_len: 1 << 16 };
    let mut mem = vec![0.0f32; Tape::<MAX_NODES>::memory_len(&config)];
    let mut tape = Tape::<MAX_NODES>::new(&config, &mut mem).expect("tape");
    let g = tape.input_with(Shape::nchw(1, 1, H, W), |v| v.fill(0.5)).expect("input");
    let img = tape.input_with(Shape::nchw(1, 3, H, W), |v| v.fill(0.5)).expect("input");
    let mut planning = Losses::planning(&cfg).expect("planning losses");
    assert!(matches!(planning.smoothness(&mut tape, g, img, true), Err(ovo_core::learn::losses::LossError::MemoryTooSmall { .. })));
}
