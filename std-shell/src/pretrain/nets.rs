//! One training step and one validation pass per network, on a tape set up
//! once (see `mod.rs`); the losses are `ovo_core::learn::losses`.
//!
//! FlowNet: RAFT's sequence loss (gamma 0.8, MAX_FLOW 400, valid mask) of
//! every iteration's flow against the ground-truth flow, plus the
//! photometric Laplacian NLL of image 2 warped to image 1 by the
//! GROUND-TRUTH flow with the predicted Gamma (weight 1). The warp is a
//! constant, so that term trains Gamma (and, through the GRU state Gamma is
//! read from, the trunk) to predict the residual a perfect flow leaves:
//! occlusions, the image border, lighting. Images enter the loss in [0, 1]
//! (the network sees [0, 255]).
//!
//! DepthNet: the depth NLL `|rho_gt - rho| / Sigma + log Sigma` on the
//! inverse depth `rho = 1 / D` where the ground truth lies in the network's
//! range, plus Monodepth2's edge-aware smoothness of the mean-normalised
//! `rho` with weight 1e-3. It is an L1 on inverse depth (scale-aware: the
//! ground truth is metric) whose weight 1 / Sigma the network learns, the
//! same term the online loss uses with the refined depth as target.
//!
//! Self-supervised (`targets.rs`: no ground truth, targets from the
//! odometry's own geometry): the online loss of `vo::adapt`, split by
//! network (its targets are constants, so the split changes no gradient).
//! FlowNet, cold-started on `(I_k, I_t)`: the Gamma-weighted photometric
//! NLL of `I_t` warped by its own last flow + L1 to the rigid flow `F'` +
//! flow smoothness (weights 1, 1, 1). DepthNet on `I_k`: the depth NLL
//! against the filter's `1 / D'_k` + 1e-3 x smoothness of the normalised
//! inverse depth.

use anyhow::{anyhow, Result};
use ovo_core::learn::losses::{Losses, RAFT_GAMMA, RAFT_MAX_FLOW};
use ovo_core::nn::depthnet::DepthNet;
use ovo_core::nn::flownet::FlowNet;
use ovo_core::tape::{Shape, Tape, TensorId};

use crate::eval::depth::{evaluate_image, Crop, DepthEvalOptions};

/// Tape nodes of the training tape.
pub const NODES: usize = 4096;

/// Weight of the inverse-depth smoothness (Monodepth2's `disparity_smoothness`).
pub const DEPTH_SMOOTHNESS: f32 = 1e-3;

/// The network being trained (boxed: the layer handles are large).
pub enum Built {
    Flow(Box<FlowNet<TensorId>>),
    Depth(Box<DepthNet<TensorId>>),
}

/// The scalar terms of one step.
#[derive(Clone, Copy, Debug, Default)]
pub struct StepLoss {
    pub total: f32,
    /// Flow: the sequence loss; depth: the depth NLL.
    pub main: f32,
    /// Flow: the photometric NLL; depth: the smoothness.
    pub aux: f32,
}

/// The preallocated buffers a step reads (filled by the sampler).
pub struct Batch {
    pub img1: Vec<f32>,
    pub img2: Vec<f32>,
    pub flow: Vec<f32>,
    pub valid: Vec<f32>,
    pub depth: Vec<f32>,
    /// Depth target `1 / D` and its mask, derived from `depth` (or, when
    /// self-supervised, the filter's inverse depth and its mask).
    pub inv_depth: Vec<f32>,
    pub depth_mask: Vec<f32>,
    /// Self-supervised: the rigid-flow target `[2, H, W]` and its mask.
    pub target_flow: Vec<f32>,
    pub flow_mask: Vec<f32>,
    /// FlowNet's warm start of this sample (`warm.rs`; `warm.on` false: cold).
    pub warm: super::warm::WarmBuffers,
    /// `[H, W]` scratch (the photometric augmentation's blur).
    pub tmp: Vec<f32>,
}

impl Batch {
    pub fn new(h: usize, w: usize) -> Batch {
        let hw = h * w;
        Batch { img1: vec![0.0; 3 * hw], img2: vec![0.0; 3 * hw], flow: vec![0.0; 2 * hw], valid: vec![0.0; hw], depth: vec![0.0; hw], inv_depth: vec![0.0; hw], depth_mask: vec![0.0; hw], target_flow: vec![0.0; 2 * hw], flow_mask: vec![0.0; hw], warm: super::warm::WarmBuffers::new(h, w), tmp: vec![0.0; hw] }
    }
}

fn e<E: core::fmt::Debug>(what: &'static str) -> impl Fn(E) -> anyhow::Error {
    move |err| anyhow!("{what}: {err:?}")
}

fn value<const N: usize>(tape: &Tape<'_, N>, id: TensorId) -> Result<f32> {
    tape.value(id).map_err(e("loss value"))?.first().copied().ok_or_else(|| anyhow!("empty loss"))
}

impl Built {
    /// Records forward, loss and backward of one sample (the caller resets
    /// the tape and steps Adam). Returns the loss terms.
    pub fn train_step<const N: usize>(&self, tape: &mut Tape<'_, N>, losses: &mut Losses<'_>, b: &mut Batch, h: usize, w: usize) -> Result<StepLoss> {
        tape.set_grad_enabled(true);
        let img = Shape::nchw(1, 3, h, w);
        let map = Shape::nchw(1, 1, h, w);
        match self {
            Built::Flow(net) => {
                let i1 = tape.input_with(img, |v| scale255(v, &b.img1)).map_err(e("input"))?;
                let i2 = tape.input_with(img, |v| scale255(v, &b.img2)).map_err(e("input"))?;
                let init = if b.warm.on { Some(tape.input(Shape::nchw(1, 2, h / 8, w / 8), &b.warm.init).map_err(e("input"))?) } else { None };
                let out = net.forward(tape, i1, i2, init).map_err(e("FlowNet forward"))?;
                let gt = tape.input(Shape::nchw(1, 2, h, w), &b.flow).map_err(e("input"))?;
                let valid = tape.input(map, &b.valid).map_err(e("input"))?;
                let seq = losses.sequence_loss(tape, &out.flows, gt, valid, RAFT_GAMMA, RAFT_MAX_FLOW).map_err(e("sequence loss"))?;
                let k = tape.input(img, &b.img1).map_err(e("input"))?;
                let t = tape.input(img, &b.img2).map_err(e("input"))?;
                let pho = losses.photometric_nll(tape, k, t, gt, out.gamma, Some(valid)).map_err(e("photometric loss"))?;
                let total = tape.add(seq, pho).map_err(e("loss"))?;
                tape.backward(total).map_err(e("backward"))?;
                Ok(StepLoss { total: value(tape, total)?, main: value(tape, seq)?, aux: value(tape, pho)? })
            }
            Built::Depth(net) => {
                fill_depth_target(b, net.config.min_depth, net.config.max_depth);
                depth_step(net, tape, losses, b, h, w)
            }
        }
    }

    /// The self-supervised step (module docs): `img1` = `I_k`, `img2` =
    /// `I_t`, targets in `inv_depth`/`depth_mask` and `target_flow`/`flow_mask`.
    pub fn train_step_self_supervised<const N: usize>(&self, tape: &mut Tape<'_, N>, losses: &mut Losses<'_>, b: &mut Batch, h: usize, w: usize) -> Result<StepLoss> {
        tape.set_grad_enabled(true);
        let img = Shape::nchw(1, 3, h, w);
        let map = Shape::nchw(1, 1, h, w);
        let wts = ovo_core::learn::losses::OnlineWeights::default();
        match self {
            Built::Flow(net) => {
                let i1 = tape.input_with(img, |v| scale255(v, &b.img1)).map_err(e("input"))?;
                let i2 = tape.input_with(img, |v| scale255(v, &b.img2)).map_err(e("input"))?;
                let out = net.forward(tape, i1, i2, None).map_err(e("FlowNet forward"))?;
                let flow = *out.flows.last().ok_or_else(|| anyhow!("FlowNet returned no flow"))?;
                let k = tape.input(img, &b.img1).map_err(e("input"))?;
                let t = tape.input(img, &b.img2).map_err(e("input"))?;
                let pho = losses.photometric_nll(tape, k, t, flow, out.gamma, None).map_err(e("photometric loss"))?;
                let target = tape.input(Shape::nchw(1, 2, h, w), &b.target_flow).map_err(e("input"))?;
                let mask = tape.input(map, &b.flow_mask).map_err(e("input"))?;
                let l1 = losses.flow_l1(tape, flow, target, mask).map_err(e("flow L1"))?;
                let sm = losses.smoothness(tape, flow, k, false).map_err(e("flow smoothness"))?;
                let a = tape.mul_scalar(pho, wts.photometric).map_err(e("loss"))?;
                let b1 = tape.mul_scalar(l1, wts.flow).map_err(e("loss"))?;
                let c = tape.mul_scalar(sm, wts.flow * wts.flow_smoothness).map_err(e("loss"))?;
                let aux = tape.add(b1, c).map_err(e("loss"))?;
                let total = tape.add(a, aux).map_err(e("loss"))?;
                tape.backward(total).map_err(e("backward"))?;
                Ok(StepLoss { total: value(tape, total)?, main: value(tape, pho)?, aux: value(tape, aux)? })
            }
            // The online loss's depth terms with its default weights (1 and
            // 1e-3, the supervised ones): only the target differs.
            Built::Depth(net) => depth_step(net, tape, losses, b, h, w),
        }
    }

    /// Validation of one sample without gradients: flow EPE (mean over the
    /// valid pixels of the final iteration's flow) or depth abs_rel (no
    /// median scaling: the network is trained to metric depth). Returns
    /// `(metric, valid pixels)`.
    pub fn validate<const N: usize>(&self, tape: &mut Tape<'_, N>, b: &mut Batch, h: usize, w: usize) -> Result<(f64, usize)> {
        tape.reset();
        tape.set_grad_enabled(false);
        let img = Shape::nchw(1, 3, h, w);
        let hw = h * w;
        let r = match self {
            Built::Flow(net) => {
                let i1 = tape.input_with(img, |v| scale255(v, &b.img1)).map_err(e("input"))?;
                let i2 = tape.input_with(img, |v| scale255(v, &b.img2)).map_err(e("input"))?;
                let out = net.forward(tape, i1, i2, None).map_err(e("FlowNet forward"))?;
                let last = *out.flows.last().ok_or_else(|| anyhow!("FlowNet returned no flow"))?;
                let f = tape.value(last).map_err(e("flow"))?;
                let (mut sum, mut n) = (0.0f64, 0usize);
                for p in 0..hw {
                    if b.valid[p] != 0.0 {
                        let du = (f[p] - b.flow[p]) as f64;
                        let dv = (f[hw + p] - b.flow[hw + p]) as f64;
                        sum += (du * du + dv * dv).sqrt();
                        n += 1;
                    }
                }
                if n == 0 {
                    return Err(anyhow!("validation pair has no valid ground-truth flow"));
                }
                (sum / n as f64, n)
            }
            Built::Depth(net) => {
                let cfg = net.config;
                let x = tape.input(img, &b.img1).map_err(e("input"))?;
                let out = net.forward(tape, x).map_err(e("DepthNet forward"))?;
                let d = tape.value(out.depth).map_err(e("depth"))?;
                let opts = DepthEvalOptions { min_depth: cfg.min_depth as f64, max_depth: cfg.max_depth as f64, crop: Crop::None, median_scaling: false };
                let res = evaluate_image(&b.depth, d, h, w, &opts)?;
                (res.metrics.abs_rel, res.pixels)
            }
        };
        tape.set_grad_enabled(true);
        Ok(r)
    }
}

/// DepthNet's step, supervised or self-supervised (the target is already
/// in `inv_depth`/`depth_mask`): depth NLL + 1e-3 x smoothness of the
/// normalised inverse depth.
fn depth_step<const N: usize>(net: &DepthNet<TensorId>, tape: &mut Tape<'_, N>, losses: &mut Losses<'_>, b: &Batch, h: usize, w: usize) -> Result<StepLoss> {
    let cfg = net.config;
    let x = tape.input(Shape::nchw(1, 3, h, w), &b.img1).map_err(e("input"))?;
    let out = net.forward(tape, x).map_err(e("DepthNet forward"))?;
    let rho = inverse_depth(tape, out.disp[0], cfg.min_depth, cfg.max_depth)?;
    let map = Shape::nchw(1, 1, h, w);
    let target = tape.input(map, &b.inv_depth).map_err(e("input"))?;
    let mask = tape.input(map, &b.depth_mask).map_err(e("input"))?;
    let nll = losses.depth_nll(tape, rho, out.sigma, target, mask).map_err(e("depth loss"))?;
    let sm = losses.smoothness(tape, rho, x, true).map_err(e("smoothness"))?;
    let smw = tape.mul_scalar(sm, DEPTH_SMOOTHNESS).map_err(e("loss"))?;
    let total = tape.add(nll, smw).map_err(e("loss"))?;
    tape.backward(total).map_err(e("backward"))?;
    Ok(StepLoss { total: value(tape, total)?, main: value(tape, nll)?, aux: value(tape, sm)? })
}

/// `rho = 1/max + (1/min - 1/max) disp` (Monodepth2's scaled disparity).
fn inverse_depth<const N: usize>(tape: &mut Tape<'_, N>, disp: TensorId, min_depth: f32, max_depth: f32) -> Result<TensorId> {
    let (lo, hi) = (1.0 / max_depth, 1.0 / min_depth);
    let s = tape.mul_scalar(disp, hi - lo).map_err(e("inverse depth"))?;
    tape.add_scalar(s, lo).map_err(e("inverse depth"))
}

/// `1 / D` where the ground truth is inside `[min, max]`, and the mask.
fn fill_depth_target(b: &mut Batch, min_depth: f32, max_depth: f32) {
    for ((t, m), &d) in b.inv_depth.iter_mut().zip(b.depth_mask.iter_mut()).zip(&b.depth) {
        let ok = d.is_finite() && d >= min_depth && d <= max_depth;
        *t = if ok { 1.0 / d } else { 0.0 };
        *m = if ok { 1.0 } else { 0.0 };
    }
}

fn scale255(dst: &mut [f32], src: &[f32]) {
    for (o, &x) in dst.iter_mut().zip(src) {
        *o = x * 255.0;
    }
}
