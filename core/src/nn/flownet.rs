//! FlowNet: RAFT-small with the photometric-uncertainty head Gamma
//! (`tools/reference/models.py`, whose docstring fixes every design
//! decision; the fixtures in `fixtures/golden/nets/` pin them).
//!
//! Images `[1, 3, H, W]` in `[0, 255]` are scaled to `2 I / 255 - 1`; two
//! `SmallEncoder`s (features with instance norm, context without) bring them
//! to 1/8 resolution; the all-pairs correlation pyramid (4 levels) is looked
//! up with radius 3 around the current coordinates, which are detached at
//! the start of every iteration (RAFT's gradient path); the motion encoder
//! and the ConvGRU update the hidden state, the flow head adds a delta, and
//! every iteration's flow is upsampled x8 (bilinear, align_corners) and
//! scaled by 8. Gamma = sigmoid(upsample8(conv5x5(final hidden state))).

use super::graph::{Graph, Planner};
use super::layers::{Bottleneck, Conv, ConvGru, ConvSpec};
use super::registry::{join, join_index, name, Registry};
use super::{finish_inference, InferencePlan, NetPlan, NnError};
use crate::tape::liveness::{GradPlan, LivePlan, PlanBuf};
use crate::tape::{Shape, Tape, TensorId};

/// Most GRU iterations one forward pass returns flows for.
pub const MAX_ITERS: usize = 32;

/// Size and shape of a FlowNet.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FlowNetConfig {
    /// Image height and width: multiples of 8, at least 8.
    pub height: usize,
    pub width: usize,
    /// GRU iterations per forward pass (1..=MAX_ITERS).
    pub iters: usize,
    /// Correlation pyramid levels and lookup radius (RAFT-small: 4, 3).
    pub corr_levels: usize,
    pub corr_radius: usize,
    /// GRU hidden channels and context channels (RAFT-small: 96, 64).
    pub hidden: usize,
    pub context: usize,
}

impl FlowNetConfig {
    /// RAFT-small at `height x width` with `iters` iterations.
    pub const fn small(height: usize, width: usize, iters: usize) -> FlowNetConfig {
        FlowNetConfig { height, width, iters, corr_levels: 4, corr_radius: 3, hidden: 96, context: 64 }
    }

    fn check(&self) -> Result<(), NnError> {
        if !self.height.is_multiple_of(8) || !self.width.is_multiple_of(8) || self.height < 8 || self.width < 8 {
            return Err(NnError::BadConfig("FlowNet needs height and width multiples of 8, at least 8"));
        }
        if self.iters == 0 || self.iters > MAX_ITERS {
            return Err(NnError::BadConfig("FlowNet iterations must be 1..=32"));
        }
        if self.corr_levels == 0 || self.hidden == 0 || self.context == 0 {
            return Err(NnError::BadConfig("FlowNet levels, hidden and context must be positive"));
        }
        Ok(())
    }

    /// Channels of the correlation features: `levels (2r + 1)^2`.
    pub fn corr_channels(&self) -> usize {
        self.corr_levels * (2 * self.corr_radius + 1) * (2 * self.corr_radius + 1)
    }
}

/// RAFT's `SmallEncoder`: 7x7/2 conv 3 -> 32 (+ norm, relu), bottleneck
/// stages 32, 64 (/2), 96 (/2) of two blocks each, 1x1 conv 96 -> out.
#[derive(Clone, Copy, Debug)]
pub struct SmallEncoder<Id> {
    pub conv1: Conv<Id>,
    pub blocks: [Bottleneck<Id>; 6],
    pub conv2: Conv<Id>,
    pub norm: bool,
}

impl<Id: Copy> SmallEncoder<Id> {
    fn build<G: Graph<Id = Id>>(g: &mut G, reg: &mut Registry<Id>, prefix: &str, out: usize, norm: bool) -> Result<Self, NnError> {
        let conv1 = Conv::build(g, reg, &join(prefix, "conv1")?, ConvSpec::new(3, 32, 7, 2, 3).kaiming())?;
        let mut blocks = heapless::Vec::<Bottleneck<Id>, 6>::new();
        let mut cin = 32;
        for (i, (planes, stride)) in [(32, 1), (64, 2), (96, 2)].into_iter().enumerate() {
            let layer = name(format_args!("{prefix}.layer{}", i + 1))?;
            for (j, s) in [stride, 1].into_iter().enumerate() {
                let b = Bottleneck::build(g, reg, &join_index(&layer, j)?, cin, planes, s, norm)?;
                blocks.push(b).map_err(|_| NnError::TooManyTensors)?;
                cin = planes;
            }
        }
        let conv2 = Conv::build(g, reg, &join(prefix, "conv2")?, ConvSpec::new(96, out, 1, 1, 0).kaiming())?;
        let blocks = blocks.into_array().map_err(|_| NnError::TooManyTensors)?;
        Ok(SmallEncoder { conv1, blocks, conv2, norm })
    }

    fn apply<G: Graph<Id = Id>>(&self, g: &mut G, x: Id) -> Result<Id, NnError> {
        let mut x = self.conv1.apply(g, x)?;
        if self.norm {
            x = g.instance_norm(x, super::layers::IN_EPS)?;
        }
        x = g.relu(x)?;
        for b in &self.blocks {
            x = b.apply(g, x)?;
        }
        Ok(self.conv2.apply(g, x)?)
    }
}

/// What one forward pass returns (handles on the graph it ran on).
#[derive(Clone, Debug)]
pub struct FlowOutputs<Id> {
    /// Every iteration's `[1, 2, H, W]` flow in full-resolution pixels.
    pub flows: heapless::Vec<Id, MAX_ITERS>,
    /// The final `[1, 2, H/8, W/8]` flow (the next pair's warm start).
    pub flow_low: Id,
    /// `[1, 1, H, W]` photometric uncertainty in (0, 1).
    pub gamma: Id,
}

/// The network: its registry (names, shapes, order) and its layers.
#[derive(Clone, Debug)]
pub struct FlowNet<Id> {
    pub config: FlowNetConfig,
    pub registry: Registry<Id>,
    fnet: SmallEncoder<Id>,
    cnet: SmallEncoder<Id>,
    convc1: Conv<Id>,
    convf1: Conv<Id>,
    convf2: Conv<Id>,
    conv: Conv<Id>,
    gru: ConvGru<Id>,
    head1: Conv<Id>,
    head2: Conv<Id>,
    gamma: Conv<Id>,
}

impl<Id: Copy> FlowNet<Id> {
    /// Registers every parameter on `g` (before any input), in `state_dict` order.
    pub fn build<G: Graph<Id = Id>>(g: &mut G, config: &FlowNetConfig) -> Result<Self, NnError> {
        config.check()?;
        let c = *config;
        let mut reg = Registry::default();
        let fnet = SmallEncoder::build(g, &mut reg, "fnet", 128, true)?;
        let cnet = SmallEncoder::build(g, &mut reg, "cnet", c.hidden + c.context, false)?;
        let p = "update_block.encoder";
        let convc1 = Conv::build(g, &mut reg, &join(p, "convc1")?, ConvSpec::new(c.corr_channels(), 96, 1, 1, 0))?;
        let convf1 = Conv::build(g, &mut reg, &join(p, "convf1")?, ConvSpec::new(2, 64, 7, 1, 3))?;
        let convf2 = Conv::build(g, &mut reg, &join(p, "convf2")?, ConvSpec::new(64, 32, 3, 1, 1))?;
        let conv = Conv::build(g, &mut reg, &join(p, "conv")?, ConvSpec::new(128, 80, 3, 1, 1))?;
        let gru = ConvGru::build(g, &mut reg, "update_block.gru", c.hidden, 82 + c.context)?;
        let head1 = Conv::build(g, &mut reg, "update_block.flow_head.conv1", ConvSpec::new(c.hidden, 128, 3, 1, 1))?;
        let head2 = Conv::build(g, &mut reg, "update_block.flow_head.conv2", ConvSpec::new(128, 2, 3, 1, 1))?;
        let gamma = Conv::build(g, &mut reg, "gamma_head", ConvSpec::new(c.hidden, 1, 5, 1, 2))?;
        Ok(FlowNet { config: c, registry: reg, fnet, cnet, convc1, convf1, convf2, conv, gru, head1, head2, gamma })
    }

    /// Records one forward pass: `image1`, `image2` `[1, 3, H, W]` in
    /// `[0, 255]`, `flow_init` an optional `[1, 2, H/8, W/8]` warm start in
    /// 1/8-resolution pixels.
    pub fn forward<G: Graph<Id = Id>>(&self, g: &mut G, image1: Id, image2: Id, flow_init: Option<Id>) -> Result<FlowOutputs<Id>, NnError> {
        let c = &self.config;
        let shape = Shape::nchw(1, 3, c.height, c.width);
        if g.shape_of(image1)? != shape || g.shape_of(image2)? != shape {
            return Err(NnError::InputShape);
        }
        let (h8, w8) = (c.height / 8, c.width / 8);
        let low = Shape::nchw(1, 2, h8, w8);
        if let Some(f) = flow_init {
            if g.shape_of(f)? != low {
                return Err(NnError::InputShape);
            }
        }
        let scale = |g: &mut G, x: Id| -> Result<Id, NnError> {
            let s = g.mul_scalar(x, 2.0 / 255.0)?;
            Ok(g.add_scalar(s, -1.0)?)
        };
        let i1 = scale(g, image1)?;
        let i2 = scale(g, image2)?;
        let f1 = self.fnet.apply(g, i1)?;
        let f2 = self.fnet.apply(g, i2)?;
        let pyramid = g.corr_pyramid(f1, f2, c.corr_levels)?;
        let ctx = self.cnet.apply(g, i1)?;
        let net0 = g.slice_channels(ctx, 0, c.hidden)?;
        let mut net = g.tanh(net0)?;
        let inp = g.slice_channels(ctx, c.hidden, c.context)?;
        let inp = g.relu(inp)?;
        let coords0 = g.input_with(low, |v| {
            let (plane_x, plane_y) = v.split_at_mut(h8 * w8);
            for (i, (x, y)) in plane_x.iter_mut().zip(plane_y.iter_mut()).enumerate() {
                *x = (i % w8) as f32;
                *y = (i / w8) as f32;
            }
        })?;
        let mut coords1 = match flow_init {
            Some(f) => g.add(coords0, f)?,
            None => coords0,
        };
        let gates = self.gru.fuse_gates(g)?;
        let context = self.gru.context_terms(g, &gates, inp)?;
        let mut flows = heapless::Vec::new();
        let mut flow_low = coords0;
        for _ in 0..c.iters {
            let c1 = g.detach(coords1)?;
            let corr = g.corr_lookup(pyramid, c1, c.corr_radius)?;
            let flow = g.sub(c1, coords0)?;
            // Motion encoder.
            let cf = self.convc1.apply(g, corr)?;
            let cf = g.relu(cf)?;
            let ff = self.convf1.apply(g, flow)?;
            let ff = g.relu(ff)?;
            let ff = self.convf2.apply(g, ff)?;
            let ff = g.relu(ff)?;
            let cat = g.concat(&[cf, ff])?;
            let m = self.conv.apply(g, cat)?;
            let m = g.relu(m)?;
            // GRU input = [context, motion features, flow]; the context's
            // share is `context`.
            let rest = g.concat(&[m, flow])?;
            net = self.gru.apply(g, &gates, &context, net, rest)?;
            let d = self.head1.apply(g, net)?;
            let d = g.relu(d)?;
            let delta = self.head2.apply(g, d)?;
            coords1 = g.add(c1, delta)?;
            flow_low = g.sub(coords1, coords0)?;
            let up = g.resize_bilinear(flow_low, c.height, c.width, true)?;
            let up = g.mul_scalar(up, 8.0)?;
            flows.push(up).map_err(|_| NnError::BadConfig("FlowNet iterations must be 1..=32"))?;
        }
        let logit = self.gamma.apply(g, net)?;
        let logit = g.resize_bilinear(logit, c.height, c.width, true)?;
        let gamma = g.sigmoid(logit)?;
        for &f in &flows {
            g.output(f)?;
        }
        g.output(flow_low)?;
        g.output(gamma)?;
        Ok(FlowOutputs { flows, flow_low, gamma })
    }
}

impl FlowNet<TensorId> {
    /// Builds the network on `tape` and draws fresh weights from `seed`
    /// (PyTorch's init distributions, see `registry::Init`).
    pub fn new<const N: usize>(tape: &mut Tape<'_, N>, config: &FlowNetConfig, seed: u64) -> Result<Self, NnError> {
        let net = Self::build(tape, config)?;
        net.registry.initialise(tape, seed)?;
        Ok(net)
    }
}

/// The memory of a FlowNet step: inference (no gradients) or one training
/// step = forward with gradients, a scalar loss made of one weighted sum
/// per output (as the fixtures' loss), and backward. A caller whose loss
/// needs more adds its own scratch on top.
pub fn plan(config: &FlowNetConfig, training: bool) -> Result<NetPlan, NnError> {
    plan_on(Planner::new(training), config, training)
}

/// A training step (as [`plan`]) on a tape whose gradients are planned by
/// liveness (`Tape::set_grad_plan`): its scratch holds the peak of live
/// gradients instead of one per node. The plan is recorded into `grads`
/// (at least [`training_plan_len`] entries).
pub fn training_plan(config: &FlowNetConfig, grads: &mut [PlanBuf]) -> Result<NetPlan, NnError> {
    plan_on(Planner::training(GradPlan::new(grads)), config, true)
}

/// Entries of the `PlanBuf` slice [`training_plan`] (and the tape's
/// gradient plan for the same step) needs.
pub fn training_plan_len(config: &FlowNetConfig) -> Result<usize, NnError> {
    Ok(GradPlan::buffers_for(plan(config, true)?.nodes))
}

fn plan_on(mut p: Planner<'_>, config: &FlowNetConfig, training: bool) -> Result<NetPlan, NnError> {
    record_plan(&mut p, config, training)?;
    Ok(super::net_plan(&p))
}

/// A training step (as [`plan`]) whose gradients and forward values are
/// both placed by liveness ([`Planner::training_live`]): `grads` and
/// `values` at least [`training_plan_len`] and [`training_live_plan_len`]
/// entries. The returned plan is placed; a tape follows it with
/// `Tape::set_plan(Some(plan.schedule()?))` and a gradient plan of its own.
pub fn training_live_plan<'v>(config: &FlowNetConfig, grads: &'v mut [PlanBuf], values: &'v mut [PlanBuf]) -> Result<(NetPlan, LivePlan<'v>), NnError> {
    super::training_live_plan_with(grads, values, |p| record_plan(p, config, true))
}

/// Entries of the `values` slice of [`training_live_plan`].
pub fn training_live_plan_len(config: &FlowNetConfig) -> Result<usize, NnError> {
    Ok(LivePlan::buffers_for(plan(config, true)?.nodes))
}

fn record_plan(p: &mut Planner<'_>, config: &FlowNetConfig, training: bool) -> Result<(), NnError> {
    let net = FlowNet::build(p, config)?;
    let img = Shape::nchw(1, 3, config.height, config.width);
    let i1 = p.input_with(img, |_| {})?;
    let i2 = p.input_with(img, |_| {})?;
    let fi = p.input_with(Shape::nchw(1, 2, config.height / 8, config.width / 8), |_| {})?;
    let out = net.forward(p, i1, i2, Some(fi))?;
    if training {
        let mut parts = heapless::Vec::<_, { MAX_ITERS + 2 }>::new();
        parts.extend(out.flows.iter().copied());
        let _ = parts.push(out.flow_low);
        let _ = parts.push(out.gamma);
        let mut loss = None;
        for x in parts {
            let w = p.input_with(p.shape_of(x)?, |_| {})?;
            let term = p.weighted_sum(x, w)?;
            loss = Some(match loss {
                Some(l) => p.add(l, term)?,
                None => term,
            });
        }
        p.backward(loss.ok_or(NnError::InputShape)?)?;
    }
    Ok(())
}

/// f32 elements a tape for one FlowNet step needs (see [`plan`]).
pub fn memory_len(config: &FlowNetConfig, training: bool) -> Result<usize, NnError> {
    let p = plan(config, training)?;
    Ok(p.tape.persistent_len.saturating_add(p.tape.scratch_len))
}

/// Entries of the caller's `PlanBuf` slice [`inference_plan`] needs.
pub fn inference_plan_len(config: &FlowNetConfig) -> Result<usize, NnError> {
    Ok(LivePlan::buffers_for(plan(config, false)?.nodes))
}

/// The inference step planned by liveness, in `bufs` (at least
/// [`inference_plan_len`] entries): the graph a caller records on a tape
/// from `Tape::new_inference` with the plan installed, in this order: the
/// two images (`input` or `input_with`), with `warm_start` the
/// `[1, 2, H/8, W/8]` flow_init input, then [`FlowNet::forward`]. Every
/// output of `FlowOutputs` stays readable after the step.
pub fn inference_plan<'p>(config: &FlowNetConfig, warm_start: bool, bufs: &'p mut [PlanBuf]) -> Result<InferencePlan<'p>, NnError> {
    let mut p = Planner::inference(LivePlan::new(bufs));
    let net = FlowNet::build(&mut p, config)?;
    let img = Shape::nchw(1, 3, config.height, config.width);
    let i1 = p.input_with(img, |_| {})?;
    let i2 = p.input_with(img, |_| {})?;
    let fi = if warm_start { Some(p.input_with(Shape::nchw(1, 2, config.height / 8, config.width / 8), |_| {})?) } else { None };
    net.forward(&mut p, i1, i2, fi)?;
    finish_inference(p)
}
