//! The building blocks both networks share: a convolution with its
//! parameters, eval-mode batch norm, RAFT's bottleneck block, torchvision's
//! basic block and the convolutional GRU. Each block registers its tensors
//! under PyTorch's names when built and records its ops when applied.

use super::graph::Graph;
use super::registry::{join, Init, Kind, Registry};
use super::NnError;
use crate::kernels::im2col::Padding;
use crate::tape::ops::conv::ConvOptions;
use crate::tape::{Shape, TapeError};

/// `nn.Conv2d(cin, cout, k, stride, padding)` with the given padding mode.
#[derive(Clone, Copy, Debug)]
pub struct Conv<Id> {
    pub w: Id,
    pub b: Option<Id>,
    pub opt: ConvOptions,
}

/// How a convolution is shaped and initialised.
#[derive(Clone, Copy, Debug)]
pub struct ConvSpec {
    pub cin: usize,
    pub cout: usize,
    pub k: usize,
    pub stride: usize,
    pub pad: usize,
    pub padding: Padding,
    pub bias: bool,
    /// `KaimingNormalFanOut` (RAFT encoders, ResNet) or `DefaultWeight`.
    pub init: Init,
}

impl ConvSpec {
    /// A zero-padded convolution with bias and PyTorch's default init.
    pub const fn new(cin: usize, cout: usize, k: usize, stride: usize, pad: usize) -> ConvSpec {
        ConvSpec { cin, cout, k, stride, pad, padding: Padding::Zeros, bias: true, init: Init::DefaultWeight }
    }
    pub const fn kaiming(mut self) -> ConvSpec {
        self.init = Init::KaimingNormalFanOut;
        self
    }
    pub const fn no_bias(mut self) -> ConvSpec {
        self.bias = false;
        self
    }
    pub const fn reflect(mut self) -> ConvSpec {
        self.padding = Padding::Reflect;
        self
    }
}

impl<Id: Copy> Conv<Id> {
    /// Registers `prefix.weight` (and `prefix.bias`).
    pub fn build<G: Graph<Id = Id>>(g: &mut G, reg: &mut Registry<Id>, prefix: &str, s: ConvSpec) -> Result<Conv<Id>, NnError> {
        let w = reg.add(g, prefix, "weight", Shape::nchw(s.cout, s.cin, s.k, s.k), Kind::Param, s.init)?;
        let b = if s.bias { Some(reg.add(g, prefix, "bias", Shape::vector(s.cout), Kind::Param, Init::DefaultBias { fan_in: s.cin * s.k * s.k })?) } else { None };
        Ok(Conv { w, b, opt: ConvOptions { stride: s.stride, pad: s.pad, padding: s.padding } })
    }

    pub fn apply<G: Graph<Id = Id>>(&self, g: &mut G, x: Id) -> Result<Id, TapeError> {
        g.conv2d(x, self.w, self.b, self.opt)
    }

    /// `self.apply(g, concat([a, b]))`, to the bit, without the
    /// concatenated tensor: `a`'s convolution reads the weight's first
    /// channels and starts from the bias, `b`'s reads the rest in place and
    /// continues each sum where it stopped (`Graph::conv2d_onto`).
    /// A U-Net decoder concatenates a full-resolution skip feature; not
    /// materialising the concatenation is what keeps DepthNet's inference
    /// peak low (docs/bench.md).
    pub fn apply_cat<G: Graph<Id = Id>>(&self, g: &mut G, a: Id, b: Id) -> Result<Id, TapeError> {
        let ca = g.shape_of(a)?.as_nchw()?[1];
        let cb = g.shape_of(b)?.as_nchw()?[1];
        if ca + cb != g.shape_of(self.w)?.as_nchw()?[1] {
            return Err(TapeError::ShapeMismatch);
        }
        let y = g.conv2d_part(a, self.w, 0, self.b, self.opt)?;
        g.conv2d_onto(y, b, self.w, ca, self.opt)
    }
}

/// `BatchNorm2d` in eval mode: `(x - mean) / sqrt(var + eps) * weight + bias`
/// with frozen running statistics, computed as `x * scale + shift`,
/// `scale = weight / sqrt(var + eps)`, `shift = bias - mean * scale`.
#[derive(Clone, Copy, Debug)]
pub struct BatchNorm<Id> {
    pub weight: Id,
    pub bias: Id,
    pub mean: Id,
    pub var: Id,
}

/// PyTorch's batch-norm epsilon.
pub const BN_EPS: f32 = 1e-5;

impl<Id: Copy> BatchNorm<Id> {
    /// Registers `prefix.{weight, bias, running_mean, running_var}` (the
    /// `state_dict` order).
    pub fn build<G: Graph<Id = Id>>(g: &mut G, reg: &mut Registry<Id>, prefix: &str, c: usize) -> Result<BatchNorm<Id>, NnError> {
        let v = Shape::vector(c);
        Ok(BatchNorm {
            weight: reg.add(g, prefix, "weight", v, Kind::Param, Init::Ones)?,
            bias: reg.add(g, prefix, "bias", v, Kind::Param, Init::Zeros)?,
            mean: reg.add(g, prefix, "running_mean", v, Kind::Buffer, Init::Zeros)?,
            var: reg.add(g, prefix, "running_var", v, Kind::Buffer, Init::Ones)?,
        })
    }

    pub fn apply<G: Graph<Id = Id>>(&self, g: &mut G, x: Id) -> Result<Id, TapeError> {
        let var = g.add_scalar(self.var, BN_EPS)?;
        let std = g.sqrt(var)?;
        let scale = g.div(self.weight, std)?;
        let ms = g.mul(self.mean, scale)?;
        let shift = g.sub(self.bias, ms)?;
        let y = g.mul(x, scale)?;
        g.add(y, shift)
    }
}

/// RAFT's `BottleneckBlock` (1x1 to planes/4, 3x3 with the stride, 1x1 to
/// planes; instance norm + relu after each when `norm`; a strided 1x1
/// shortcut (+ norm) when the stride is not 1), then `relu(x + y)`.
#[derive(Clone, Copy, Debug)]
pub struct Bottleneck<Id> {
    pub conv1: Conv<Id>,
    pub conv2: Conv<Id>,
    pub conv3: Conv<Id>,
    pub downsample: Option<Conv<Id>>,
    pub norm: bool,
}

/// Instance norm's epsilon (`F.instance_norm`'s default).
pub const IN_EPS: f32 = 1e-5;

impl<Id: Copy> Bottleneck<Id> {
    pub fn build<G: Graph<Id = Id>>(g: &mut G, reg: &mut Registry<Id>, prefix: &str, cin: usize, planes: usize, stride: usize, norm: bool) -> Result<Bottleneck<Id>, NnError> {
        let q = planes / 4;
        let conv1 = Conv::build(g, reg, &join(prefix, "conv1")?, ConvSpec::new(cin, q, 1, 1, 0).kaiming())?;
        let conv2 = Conv::build(g, reg, &join(prefix, "conv2")?, ConvSpec::new(q, q, 3, stride, 1).kaiming())?;
        let conv3 = Conv::build(g, reg, &join(prefix, "conv3")?, ConvSpec::new(q, planes, 1, 1, 0).kaiming())?;
        let downsample = if stride != 1 { Some(Conv::build(g, reg, &join(prefix, "downsample.0")?, ConvSpec::new(cin, planes, 1, stride, 0).kaiming())?) } else { None };
        Ok(Bottleneck { conv1, conv2, conv3, downsample, norm })
    }

    fn n<G: Graph<Id = Id>>(&self, g: &mut G, x: Id) -> Result<Id, TapeError> {
        if self.norm {
            g.instance_norm(x, IN_EPS)
        } else {
            Ok(x)
        }
    }

    pub fn apply<G: Graph<Id = Id>>(&self, g: &mut G, x: Id) -> Result<Id, TapeError> {
        let mut y = x;
        for c in [&self.conv1, &self.conv2, &self.conv3] {
            y = c.apply(g, y)?;
            y = self.n(g, y)?;
            y = g.relu(y)?;
        }
        let short = match &self.downsample {
            Some(d) => {
                let s = d.apply(g, x)?;
                self.n(g, s)?
            }
            None => x,
        };
        let sum = g.add(short, y)?;
        g.relu(sum)
    }
}

/// torchvision's `BasicBlock`: `relu(bn1(conv1(x)))`, `bn2(conv2(.))`, a
/// 1x1 conv + bn shortcut when the shape changes, then `relu(x + y)`.
#[derive(Clone, Copy, Debug)]
pub struct BasicBlock<Id> {
    pub conv1: Conv<Id>,
    pub bn1: BatchNorm<Id>,
    pub conv2: Conv<Id>,
    pub bn2: BatchNorm<Id>,
    pub downsample: Option<(Conv<Id>, BatchNorm<Id>)>,
}

impl<Id: Copy> BasicBlock<Id> {
    pub fn build<G: Graph<Id = Id>>(g: &mut G, reg: &mut Registry<Id>, prefix: &str, cin: usize, planes: usize, stride: usize) -> Result<BasicBlock<Id>, NnError> {
        let conv1 = Conv::build(g, reg, &join(prefix, "conv1")?, ConvSpec::new(cin, planes, 3, stride, 1).kaiming().no_bias())?;
        let bn1 = BatchNorm::build(g, reg, &join(prefix, "bn1")?, planes)?;
        let conv2 = Conv::build(g, reg, &join(prefix, "conv2")?, ConvSpec::new(planes, planes, 3, 1, 1).kaiming().no_bias())?;
        let bn2 = BatchNorm::build(g, reg, &join(prefix, "bn2")?, planes)?;
        let downsample = if stride != 1 || cin != planes {
            let c = Conv::build(g, reg, &join(prefix, "downsample.0")?, ConvSpec::new(cin, planes, 1, stride, 0).kaiming().no_bias())?;
            Some((c, BatchNorm::build(g, reg, &join(prefix, "downsample.1")?, planes)?))
        } else {
            None
        };
        Ok(BasicBlock { conv1, bn1, conv2, bn2, downsample })
    }

    pub fn apply<G: Graph<Id = Id>>(&self, g: &mut G, x: Id) -> Result<Id, TapeError> {
        let y = self.conv1.apply(g, x)?;
        let y = self.bn1.apply(g, y)?;
        let y = g.relu(y)?;
        let y = self.conv2.apply(g, y)?;
        let y = self.bn2.apply(g, y)?;
        let short = match &self.downsample {
            Some((c, bn)) => {
                let s = c.apply(g, x)?;
                bn.apply(g, s)?
            }
            None => x,
        };
        let sum = g.add(short, y)?;
        g.relu(sum)
    }
}

/// The z and r gate weights stacked along the output channels.
#[derive(Clone, Copy, Debug)]
pub struct FusedGates<Id> {
    pub w: Id,
    pub b: Option<Id>,
}

/// `[a; b]` along dim 0 (same shapes), through a flat `[1, n]` view.
fn stack<G: Graph>(g: &mut G, a: G::Id, b: G::Id) -> Result<G::Id, TapeError> {
    let s = g.shape_of(a)?;
    if g.shape_of(b)? != s {
        return Err(TapeError::ShapeMismatch);
    }
    let n = s.numel();
    let fa = g.reshape(a, Shape::matrix(1, n))?;
    let fb = g.reshape(b, Shape::matrix(1, n))?;
    let both = g.concat(&[fa, fb])?;
    let mut dims = [0usize; 4];
    dims[..s.rank()].copy_from_slice(s.dims());
    if let Some(d0) = dims.first_mut() {
        *d0 *= 2;
    }
    g.reshape(both, Shape::new(&dims[..s.rank()])?)
}

/// RAFT's `ConvGRU` (3x3 gates, hidden state first in every concat):
/// `z = sig(convz[h, x])`, `r = sig(convr[h, x])`,
/// `q = tanh(convq[r h, x])`, `h' = (1 - z) h + z q`, where
/// `x = [context, rest]` and the context does not change between steps.
#[derive(Clone, Copy, Debug)]
pub struct ConvGru<Id> {
    pub convz: Conv<Id>,
    pub convr: Conv<Id>,
    pub convq: Conv<Id>,
}

/// Every gate's bias plus its sum over the context channels, made once per
/// forward pass by [`ConvGru::context_terms`]. The context is a quarter of
/// the gates' input channels (64 of RAFT-small's 242) and the same in every
/// iteration, so convolving it once saves that share of the GRU's
/// multiply-adds in every iteration after the first; in backward, its
/// gradients from all iterations are summed before one weight-gradient and
/// one input-gradient product.
#[derive(Clone, Copy, Debug)]
pub struct GruContext<Id> {
    /// `[1, 2 hidden, h, w]`: the z and r gates' share.
    pub zr: Id,
    /// `[1, hidden, h, w]`: the candidate's share.
    pub q: Id,
    /// The first input channel after the context (where `rest` starts).
    pub rest_first: usize,
}

impl<Id: Copy> ConvGru<Id> {
    pub fn build<G: Graph<Id = Id>>(g: &mut G, reg: &mut Registry<Id>, prefix: &str, hidden: usize, input: usize) -> Result<ConvGru<Id>, NnError> {
        let s = ConvSpec::new(hidden + input, hidden, 3, 1, 1);
        Ok(ConvGru {
            convz: Conv::build(g, reg, &join(prefix, "convz")?, s)?,
            convr: Conv::build(g, reg, &join(prefix, "convr")?, s)?,
            convq: Conv::build(g, reg, &join(prefix, "convq")?, s)?,
        })
    }

    /// The z and r gates as one convolution of `2 hidden` outputs (their
    /// weights and biases stacked, made once per forward pass): one im2col
    /// and one wider GEMM instead of two. Each output channel's sum is the
    /// same as in its own convolution.
    pub fn fuse_gates<G: Graph<Id = Id>>(&self, g: &mut G) -> Result<FusedGates<Id>, TapeError> {
        let b = match (self.convz.b, self.convr.b) {
            (Some(bz), Some(br)) => Some(stack(g, bz, br)?),
            _ => None,
        };
        Ok(FusedGates { w: stack(g, self.convz.w, self.convr.w)?, b })
    }

    /// The gates' context terms for `ctx [1, c, h, w]`, the input channels
    /// right after the hidden state's.
    pub fn context_terms<G: Graph<Id = Id>>(&self, g: &mut G, gates: &FusedGates<Id>, ctx: Id) -> Result<GruContext<Id>, TapeError> {
        let hidden = g.shape_of(self.convq.w)?.as_nchw()?[0];
        let c = g.shape_of(ctx)?.as_nchw()?[1];
        let zr = g.conv2d_part(ctx, gates.w, hidden, gates.b, self.convz.opt)?;
        let q = g.conv2d_part(ctx, self.convq.w, hidden, self.convq.b, self.convq.opt)?;
        Ok(GruContext { zr, q, rest_first: hidden + c })
    }

    /// One GRU step from the hidden state `h` and the input channels after
    /// the context, `rest` (with the gates from [`ConvGru::fuse_gates`] and
    /// the context terms from [`ConvGru::context_terms`]). Each gate's sum
    /// runs bias, context, hidden state, rest: the terms PyTorch sums, in
    /// another order.
    pub fn apply<G: Graph<Id = Id>>(&self, g: &mut G, gates: &FusedGates<Id>, ctx: &GruContext<Id>, h: Id, rest: Id) -> Result<Id, TapeError> {
        let zr = g.conv2d_onto(ctx.zr, h, gates.w, 0, self.convz.opt)?;
        let zr = g.conv2d_onto(zr, rest, gates.w, ctx.rest_first, self.convz.opt)?;
        let zr = g.sigmoid(zr)?;
        let hidden = g.shape_of(h)?.dims().get(1).copied().ok_or(TapeError::ShapeMismatch)?;
        let z = g.slice_channels(zr, 0, hidden)?;
        let r = g.slice_channels(zr, hidden, hidden)?;
        let rh = g.mul(r, h)?;
        let q = g.conv2d_onto(ctx.q, rh, self.convq.w, 0, self.convq.opt)?;
        let q = g.conv2d_onto(q, rest, self.convq.w, ctx.rest_first, self.convq.opt)?;
        let q = g.tanh(q)?;
        // (1 - z) * h + z * q, as PyTorch evaluates it.
        let nz = g.mul_scalar(z, -1.0)?;
        let keep = g.add_scalar(nz, 1.0)?;
        let keep = g.mul(keep, h)?;
        let upd = g.mul(z, q)?;
        g.add(keep, upd)
    }
}
