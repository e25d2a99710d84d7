//! DepthNet: Monodepth2's ResNet-18 encoder and depth decoder with a width
//! multiplier, plus the depth-uncertainty head Sigma
//! (`tools/reference/models.py`; the fixtures pin it).
//!
//! The image `[1, 3, H, W]` in `[0, 1]` is normalised `(x - 0.45) / 0.225`;
//! the encoder (batch norm in eval mode: frozen running statistics) gives
//! features at 1/2 .. 1/32; the decoder upsamples (nearest x2) with skip
//! connections through reflect-padded 3x3 convs + ELU, and emits a sigmoid
//! disparity at scales 0..3; depth = 1 / (1/max + (1/min - 1/max) disp0)
//! (Monodepth2 `disp_to_depth`); Sigma = softplus(5x5 reflect-padded conv
//! of the final decoder features).

use super::graph::{Graph, Planner};
use super::layers::{BasicBlock, BatchNorm, Conv, ConvSpec};
use super::registry::{join_index, name, Registry};
use super::{finish_inference, InferencePlan, NetPlan, NnError};
use crate::tape::liveness::{GradPlan, LivePlan, PlanBuf};
use crate::tape::{Shape, Tape, TensorId};

/// Size and shape of a DepthNet.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DepthNetConfig {
    /// Image height and width: multiples of 32, at least 32.
    pub height: usize,
    pub width: usize,
    /// Channel multiplier (1.0 = Monodepth2, 0.5 = the CPU default).
    pub width_mult: f32,
    /// `disp_to_depth` range in metres (outdoor 0.1 .. 100).
    pub min_depth: f32,
    pub max_depth: f32,
}

impl DepthNetConfig {
    /// Outdoor range (0.1 .. 100 m).
    pub const fn new(height: usize, width: usize, width_mult: f32) -> DepthNetConfig {
        DepthNetConfig { height, width, width_mult, min_depth: 0.1, max_depth: 100.0 }
    }

    fn check(&self) -> Result<(), NnError> {
        if !self.height.is_multiple_of(32) || !self.width.is_multiple_of(32) || self.height < 32 || self.width < 32 {
            return Err(NnError::BadConfig("DepthNet needs height and width multiples of 32, at least 32"));
        }
        if !(self.width_mult > 0.0 && self.width_mult <= 4.0) {
            return Err(NnError::BadConfig("DepthNet width multiplier must be in (0, 4]"));
        }
        if !(self.min_depth > 0.0 && self.max_depth > self.min_depth && self.max_depth.is_finite()) {
            return Err(NnError::BadConfig("DepthNet needs 0 < min_depth < max_depth"));
        }
        Ok(())
    }

    /// `max(1, round(c * width_mult))` (Python's round: halves to even).
    pub fn scaled(&self, c: usize) -> usize {
        let x = c as f32 * self.width_mult;
        let f = libm::floorf(x);
        let r = if x - f > 0.5 || (x - f == 0.5 && (f as usize) % 2 == 1) { f + 1.0 } else { f };
        (r as usize).max(1)
    }

    /// Encoder channels `[64, 64, 128, 256, 512] * w`.
    pub fn enc_channels(&self) -> [usize; 5] {
        let s = |c| self.scaled(c);
        [s(64), s(64), s(128), s(256), s(512)]
    }
    /// Decoder channels `[16, 32, 64, 128, 256] * w`.
    pub fn dec_channels(&self) -> [usize; 5] {
        let s = |c| self.scaled(c);
        [s(16), s(32), s(64), s(128), s(256)]
    }
}

/// What one forward pass returns.
#[derive(Clone, Copy, Debug)]
pub struct DepthOutputs<Id> {
    /// Sigmoid disparity `[1, 1, H / 2^s, W / 2^s]` at scales s = 0..3.
    pub disp: [Id; 4],
    /// `disp_to_depth(disp[0])` depth, `[1, 1, H, W]`.
    pub depth: Id,
    /// Inverse-depth uncertainty `[1, 1, H, W]`, > 0.
    pub sigma: Id,
}

/// The network: registry and layers.
#[derive(Clone, Debug)]
pub struct DepthNet<Id> {
    pub config: DepthNetConfig,
    pub registry: Registry<Id>,
    conv1: Conv<Id>,
    bn1: BatchNorm<Id>,
    blocks: [BasicBlock<Id>; 8],
    /// `decoder.0..9`: upconv (4,0), (4,1), (3,0), ..., (0,1).
    upconv: [Conv<Id>; 10],
    /// `decoder.10..13`: dispconv at scales 0..3.
    dispconv: [Conv<Id>; 4],
    sigma: Conv<Id>,
}

impl<Id: Copy> DepthNet<Id> {
    /// Registers every tensor on `g` (before any input), in `state_dict` order.
    pub fn build<G: Graph<Id = Id>>(g: &mut G, config: &DepthNetConfig) -> Result<Self, NnError> {
        config.check()?;
        let c = *config;
        let enc = c.enc_channels();
        let dec = c.dec_channels();
        let mut reg = Registry::default();
        let conv1 = Conv::build(g, &mut reg, "encoder.conv1", ConvSpec::new(3, enc[0], 7, 2, 3).kaiming().no_bias())?;
        let bn1 = BatchNorm::build(g, &mut reg, "encoder.bn1", enc[0])?;
        let mut blocks = heapless::Vec::<BasicBlock<Id>, 8>::new();
        let mut cin = enc[0];
        for (i, stride) in [1usize, 2, 2, 2].into_iter().enumerate() {
            let planes = enc[i + 1];
            for (j, s) in [stride, 1].into_iter().enumerate() {
                let b = BasicBlock::build(g, &mut reg, &name(format_args!("encoder.layer{}.{j}", i + 1))?, cin, planes, s)?;
                blocks.push(b).map_err(|_| NnError::TooManyTensors)?;
                cin = planes;
            }
        }
        let mut upconv = heapless::Vec::<Conv<Id>, 10>::new();
        for (j, i) in (0..5usize).rev().enumerate() {
            let cin0 = if i == 4 { enc[4] } else { dec[i + 1] };
            let cin1 = dec[i] + if i > 0 { enc[i - 1] } else { 0 };
            for (k, ci) in [cin0, cin1].into_iter().enumerate() {
                let conv = Conv::build(g, &mut reg, &name(format_args!("decoder.{}.conv.conv", 2 * j + k))?, ConvSpec::new(ci, dec[i], 3, 1, 1).reflect())?;
                upconv.push(conv).map_err(|_| NnError::TooManyTensors)?;
            }
        }
        let mut dispconv = heapless::Vec::<Conv<Id>, 4>::new();
        for (s, &c) in dec.iter().take(4).enumerate() {
            let conv = Conv::build(g, &mut reg, &name(format_args!("{}.conv", join_index("decoder", 10 + s)?))?, ConvSpec::new(c, 1, 3, 1, 1).reflect())?;
            dispconv.push(conv).map_err(|_| NnError::TooManyTensors)?;
        }
        let sigma = Conv::build(g, &mut reg, "sigma_head", ConvSpec::new(dec[0], 1, 5, 1, 2).reflect())?;
        Ok(DepthNet {
            config: c,
            registry: reg,
            conv1,
            bn1,
            blocks: blocks.into_array().map_err(|_| NnError::TooManyTensors)?,
            upconv: upconv.into_array().map_err(|_| NnError::TooManyTensors)?,
            dispconv: dispconv.into_array().map_err(|_| NnError::TooManyTensors)?,
            sigma,
        })
    }

    /// Records one forward pass of `image` `[1, 3, H, W]` in `[0, 1]`.
    pub fn forward<G: Graph<Id = Id>>(&self, g: &mut G, image: Id) -> Result<DepthOutputs<Id>, NnError> {
        let c = &self.config;
        if g.shape_of(image)? != Shape::nchw(1, 3, c.height, c.width) {
            return Err(NnError::InputShape);
        }
        let x = g.add_scalar(image, -0.45)?;
        let x = g.mul_scalar(x, 1.0 / 0.225)?;
        let x = self.conv1.apply(g, x)?;
        let x = self.bn1.apply(g, x)?;
        let f0 = g.relu(x)?;
        let mut feats = [f0; 5];
        let mut x = g.max_pool2d(f0, 3, 2, 1)?;
        for (i, pair) in self.blocks.chunks_exact(2).enumerate() {
            for b in pair {
                x = b.apply(g, x)?;
            }
            if let Some(f) = feats.get_mut(i + 1) {
                *f = x;
            }
        }
        let mut x = feats[4];
        let mut disp = [x; 4];
        for (j, i) in (0..5usize).rev().enumerate() {
            let y = self.upconv[2 * j].apply(g, x)?;
            let y = g.elu(y)?;
            let y = g.upsample_nearest2(y)?;
            // Monodepth2 concatenates the skip feature; the convolution is
            // taken over both parts without building the concatenation.
            let y = if i > 0 { self.upconv[2 * j + 1].apply_cat(g, y, feats[i - 1])? } else { self.upconv[2 * j + 1].apply(g, y)? };
            x = g.elu(y)?;
            if i < 4 {
                let d = self.dispconv[i].apply(g, x)?;
                disp[i] = g.sigmoid(d)?;
            }
        }
        let s = self.sigma.apply(g, x)?;
        let sigma = g.softplus(s)?;
        let (min_disp, max_disp) = (1.0 / c.max_depth, 1.0 / c.min_depth);
        let sc = g.mul_scalar(disp[0], max_disp - min_disp)?;
        let sc = g.add_scalar(sc, min_disp)?;
        let ones = g.input_with(g.shape_of(sc)?, |v| v.fill(1.0))?;
        let depth = g.div(ones, sc)?;
        for &d in disp.iter().chain([&depth, &sigma]) {
            g.output(d)?;
        }
        Ok(DepthOutputs { disp, depth, sigma })
    }
}

impl DepthNet<TensorId> {
    /// Builds the network on `tape` and draws fresh weights from `seed`.
    pub fn new<const N: usize>(tape: &mut Tape<'_, N>, config: &DepthNetConfig, seed: u64) -> Result<Self, NnError> {
        let net = Self::build(tape, config)?;
        net.registry.initialise(tape, seed)?;
        Ok(net)
    }
}

/// The memory of a DepthNet step (inference, or a training step with one
/// weighted sum per output as the loss; see `flownet::plan`).
pub fn plan(config: &DepthNetConfig, training: bool) -> Result<NetPlan, NnError> {
    plan_on(Planner::new(training), config, training)
}

/// A training step (as [`plan`]) on a tape whose gradients are planned by
/// liveness (`Tape::set_grad_plan`): its scratch holds the peak of live
/// gradients instead of one per node. The plan is recorded into `grads`
/// (at least [`training_plan_len`] entries).
pub fn training_plan(config: &DepthNetConfig, grads: &mut [PlanBuf]) -> Result<NetPlan, NnError> {
    plan_on(Planner::training(GradPlan::new(grads)), config, true)
}

/// Entries of the `PlanBuf` slice [`training_plan`] (and the tape's
/// gradient plan for the same step) needs.
pub fn training_plan_len(config: &DepthNetConfig) -> Result<usize, NnError> {
    Ok(GradPlan::buffers_for(plan(config, true)?.nodes))
}

fn plan_on(mut p: Planner<'_>, config: &DepthNetConfig, training: bool) -> Result<NetPlan, NnError> {
    record_plan(&mut p, config, training)?;
    Ok(super::net_plan(&p))
}

/// A training step (as [`plan`]) whose gradients and forward values are
/// both placed by liveness ([`Planner::training_live`]): `grads` and
/// `values` at least [`training_plan_len`] and [`training_live_plan_len`]
/// entries. The returned plan is placed; a tape follows it with
/// `Tape::set_plan(Some(plan.schedule()?))` and a gradient plan of its own.
pub fn training_live_plan<'v>(config: &DepthNetConfig, grads: &'v mut [PlanBuf], values: &'v mut [PlanBuf]) -> Result<(NetPlan, LivePlan<'v>), NnError> {
    super::training_live_plan_with(grads, values, |p| record_plan(p, config, true))
}

/// Entries of the `values` slice of [`training_live_plan`].
pub fn training_live_plan_len(config: &DepthNetConfig) -> Result<usize, NnError> {
    Ok(LivePlan::buffers_for(plan(config, true)?.nodes))
}

fn record_plan(p: &mut Planner<'_>, config: &DepthNetConfig, training: bool) -> Result<(), NnError> {
    let net = DepthNet::build(p, config)?;
    let img = p.input_with(Shape::nchw(1, 3, config.height, config.width), |_| {})?;
    let out = net.forward(p, img)?;
    if training {
        let mut loss = None;
        for x in out.disp.into_iter().chain([out.depth, out.sigma]) {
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

/// f32 elements a tape for one DepthNet step needs (see [`plan`]).
pub fn memory_len(config: &DepthNetConfig, training: bool) -> Result<usize, NnError> {
    let p = plan(config, training)?;
    Ok(p.tape.persistent_len.saturating_add(p.tape.scratch_len))
}

/// Entries of the caller's `PlanBuf` slice [`inference_plan`] needs.
pub fn inference_plan_len(config: &DepthNetConfig) -> Result<usize, NnError> {
    Ok(LivePlan::buffers_for(plan(config, false)?.nodes))
}

/// The inference step planned by liveness, in `bufs` (at least
/// [`inference_plan_len`] entries): the image input (`input` or
/// `input_with`), then [`DepthNet::forward`], on a tape from
/// `Tape::new_inference` with the plan installed. Every output of
/// `DepthOutputs` stays readable after the step.
pub fn inference_plan<'p>(config: &DepthNetConfig, bufs: &'p mut [PlanBuf]) -> Result<InferencePlan<'p>, NnError> {
    let mut p = Planner::inference(LivePlan::new(bufs));
    let net = DepthNet::build(&mut p, config)?;
    let img = p.input_with(Shape::nchw(1, 3, config.height, config.width), |_| {})?;
    net.forward(&mut p, img)?;
    finish_inference(p)
}
