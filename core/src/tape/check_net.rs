//! A small fixed network that exercises every op family of the tape, from a
//! seeded initialisation: the subject of the bit-exact self-golden
//! (`core/tests/self_golden.rs`) and the workload of the shell's
//! no-allocation test.
//!
//! It is a miniature RAFT step on a 16x20 image pair: a shared conv encoder
//! (reflect and zero padding, stride 2, instance norm, a per-channel gain),
//! a context branch, the correlation pyramid and two refinement iterations
//! of a convolutional GRU (sigmoid/tanh gates, `1 - z`) that look up the
//! correlation windows and update the coordinates, bilinear and nearest
//! upsampling of the flow, warping of the second image by bilinear
//! sampling, and a loss mixing a Charbonnier photometric term, a
//! smoothness term through average pooling, an uncertainty term (elu,
//! softplus, log), and a small damped linear system built from the pooled
//! hidden state (reshape, matmul, a 6x6 solve, exp).

use super::ops::conv::ConvOptions;
use super::{Shape, Tape, TapeConfig, TapeError, TensorId};
use crate::kernels::gemm::PACK_LEN;
use crate::kernels::im2col::Padding;
use crate::kernels::sample::SamplePadding;
use crate::rng::Pcg32;

/// Image height and width of the network's input pair.
pub const H: usize = 16;
pub const W: usize = 20;
/// f32 elements of one `[1, 3, H, W]` image.
pub const IMAGE_LEN: usize = 3 * H * W;
/// Feature resolution (stride 2).
const FH: usize = H / 2;
const FW: usize = W / 2;
const FEAT: usize = 8;
const HIDDEN: usize = 8;
const LEVELS: usize = 2;
const RADIUS: usize = 1;
const CORR: usize = LEVELS * (2 * RADIUS + 1) * (2 * RADIUS + 1);
/// GRU iterations per step.
pub const ITERATIONS: usize = 2;

/// `(cout, cin, k, stride, pad, padding)` of each convolution.
const CONVS: [(usize, usize, usize, usize, usize, Padding); 9] = [
    (FEAT, 3, 3, 2, 1, Padding::Reflect),                          // encoder 1
    (FEAT, FEAT, 3, 1, 1, Padding::Zeros),                         // encoder 2
    (2 * HIDDEN, 3, 3, 2, 1, Padding::Zeros),                      // context
    (HIDDEN, HIDDEN + CORR + 2 + HIDDEN, 3, 1, 1, Padding::Zeros), // z gate
    (HIDDEN, HIDDEN + CORR + 2 + HIDDEN, 3, 1, 1, Padding::Zeros), // r gate
    (HIDDEN, HIDDEN + CORR + 2 + HIDDEN, 3, 1, 1, Padding::Zeros), // candidate
    (16, HIDDEN, 3, 1, 1, Padding::Zeros),                         // flow head 1
    (2, 16, 3, 1, 1, Padding::Zeros),                              // flow head 2
    (1, HIDDEN, 1, 1, 0, Padding::Zeros),                          // uncertainty
];

const fn conv_params(i: usize) -> usize {
    let (co, ci, k, ..) = CONVS[i];
    co * ci * k * k + co
}

/// Total parameter elements (what Adam's moments cover).
pub const PARAM_LEN: usize = conv_params(0)
    + conv_params(1)
    + conv_params(2)
    + conv_params(3)
    + conv_params(4)
    + conv_params(5)
    + conv_params(6)
    + conv_params(7)
    + conv_params(8)
    + FEAT;

/// Nodes of one training step, parameters included, with room to spare.
pub const MAX_NODES: usize = 256;

/// Scratch one step needs (forward, backward and kernel workspace): a
/// margin over the measured high-water mark of the tensors and im2col
/// columns (168 372 f32 when written), plus the GEMM's packing buffer,
/// which sits transiently on top during each product.
pub const SCRATCH_LEN: usize = 192 * 1024 + PACK_LEN;

#[derive(Clone, Copy, Debug)]
struct Conv {
    w: TensorId,
    b: TensorId,
    opt: ConvOptions,
}

/// The network's parameters (ids on the tape they were made on).
#[derive(Clone, Copy, Debug)]
pub struct CheckNet {
    convs: [Conv; 9],
    gain: TensorId,
}

impl CheckNet {
    /// The tape memory the network needs for one training step.
    pub fn tape_config() -> TapeConfig {
        TapeConfig { persistent_len: 2 * PARAM_LEN, scratch_len: SCRATCH_LEN }
    }

    /// Makes the parameters on `tape` (which must hold no activations yet)
    /// and fills them from `Pcg32::new(seed, 0)`: weights and biases
    /// uniform in `±1/sqrt(fan_in)`, channel gains uniform in `[0.5, 1.5)`.
    pub fn new<const N: usize>(tape: &mut Tape<'_, N>, seed: u64) -> Result<CheckNet, TapeError> {
        let mut rng = Pcg32::new(seed, 0);
        let mut convs = [None; 9];
        for (slot, &(co, ci, k, stride, pad, padding)) in convs.iter_mut().zip(CONVS.iter()) {
            let w = tape.param(Shape::nchw(co, ci, k, k))?;
            let b = tape.param(Shape::vector(co))?;
            let bound = 1.0 / libm::sqrtf((ci * k * k) as f32);
            for v in tape.value_mut(w)?.iter_mut() {
                *v = rng.uniform(-bound, bound);
            }
            for v in tape.value_mut(b)?.iter_mut() {
                *v = rng.uniform(-bound, bound);
            }
            *slot = Some(Conv { w, b, opt: ConvOptions { stride, pad, padding } });
        }
        let gain = tape.param(Shape::vector(FEAT))?;
        for v in tape.value_mut(gain)?.iter_mut() {
            *v = rng.uniform(0.5, 1.5);
        }
        let mut out = [convs[0].ok_or(TapeError::Internal)?; 9];
        for (o, c) in out.iter_mut().zip(convs) {
            *o = c.ok_or(TapeError::Internal)?;
        }
        Ok(CheckNet { convs: out, gain })
    }

    /// A deterministic image pair: smooth stripes plus seeded noise, the
    /// second shifted by (1.5, 0.5) pixels.
    pub fn images(seed: u64) -> ([f32; IMAGE_LEN], [f32; IMAGE_LEN]) {
        let mut rng = Pcg32::new(seed, 1);
        let mut a = [0.0f32; IMAGE_LEN];
        let mut b = [0.0f32; IMAGE_LEN];
        let pattern = |c: usize, x: f32, y: f32| libm::sinf(0.45 * x + 0.3 * y + c as f32) * libm::cosf(0.2 * x - 0.35 * y);
        for c in 0..3 {
            for y in 0..H {
                for x in 0..W {
                    let i = (c * H + y) * W + x;
                    let (fx, fy) = (x as f32, y as f32);
                    a[i] = pattern(c, fx, fy) + 0.05 * rng.uniform(-1.0, 1.0);
                    b[i] = pattern(c, fx - 1.5, fy - 0.5) + 0.05 * rng.uniform(-1.0, 1.0);
                }
            }
        }
        (a, b)
    }

    fn conv<const N: usize>(&self, tape: &mut Tape<'_, N>, i: usize, x: TensorId) -> Result<TensorId, TapeError> {
        let c = self.convs.get(i).ok_or(TapeError::Internal)?;
        tape.conv2d(x, c.w, Some(c.b), c.opt)
    }

    fn encode<const N: usize>(&self, tape: &mut Tape<'_, N>, img: TensorId) -> Result<TensorId, TapeError> {
        let x = self.conv(tape, 0, img)?;
        let x = tape.relu(x)?;
        let x = self.conv(tape, 1, x)?;
        let x = tape.instance_norm(x, 1e-5)?;
        tape.mul(x, self.gain)
    }

    /// Pixel coordinates `[1, 2, h, w]` (x then y) as a constant input.
    fn grid<const N: usize>(tape: &mut Tape<'_, N>, h: usize, w: usize) -> Result<TensorId, TapeError> {
        let id = tape.input(Shape::nchw(1, 2, h, w), &[0.0; 2 * H * W][..2 * h * w])?;
        let v = tape.value_mut(id)?;
        for y in 0..h {
            for x in 0..w {
                if let Some(e) = v.get_mut(y * w + x) {
                    *e = x as f32;
                }
                if let Some(e) = v.get_mut(h * w + y * w + x) {
                    *e = y as f32;
                }
            }
        }
        Ok(id)
    }

    /// Records one forward pass on `tape` (after `reset`) and returns the
    /// scalar loss.
    pub fn loss<const N: usize>(&self, tape: &mut Tape<'_, N>, img1: &[f32], img2: &[f32]) -> Result<TensorId, TapeError> {
        let shape = Shape::nchw(1, 3, H, W);
        let i1 = tape.input(shape, img1)?;
        let i2 = tape.input(shape, img2)?;
        let f1 = self.encode(tape, i1)?;
        let f2 = self.encode(tape, i2)?;
        let ctx = self.conv(tape, 2, i1)?;
        let h0 = tape.slice_channels(ctx, 0, HIDDEN)?;
        let mut h = tape.tanh(h0)?;
        let inp = tape.slice_channels(ctx, HIDDEN, HIDDEN)?;
        let inp = tape.relu(inp)?;
        let pyramid = tape.corr_pyramid(f1, f2, LEVELS)?;
        let base = Self::grid(tape, FH, FW)?;
        let mut coords = base;
        for _ in 0..ITERATIONS {
            let corr = tape.corr_lookup(pyramid, coords, RADIUS)?;
            let flow = tape.sub(coords, base)?;
            let x = tape.concat(&[corr, flow, inp])?;
            let hx = tape.concat(&[h, x])?;
            let z = self.conv(tape, 3, hx)?;
            let z = tape.sigmoid(z)?;
            let r = self.conv(tape, 4, hx)?;
            let r = tape.sigmoid(r)?;
            let rh = tape.mul(r, h)?;
            let rhx = tape.concat(&[rh, x])?;
            let q = self.conv(tape, 5, rhx)?;
            let q = tape.tanh(q)?;
            let keep = tape.one_minus(z)?;
            let keep = tape.mul(keep, h)?;
            let upd = tape.mul(z, q)?;
            h = tape.add(keep, upd)?;
            let d = self.conv(tape, 6, h)?;
            let d = tape.relu(d)?;
            let delta = self.conv(tape, 7, d)?;
            coords = tape.add(coords, delta)?;
        }
        // Flow at full resolution (pixels double): bilinear + nearest, each half.
        let flow = tape.sub(coords, base)?;
        let up_b = tape.resize_bilinear(flow, H, W, true)?;
        let up_n = tape.upsample_nearest2(flow)?;
        let up = tape.add(up_b, up_n)?;
        let full = Self::grid(tape, H, W)?;
        let at = tape.add(full, up)?;
        let warped = tape.grid_sample(i2, at, SamplePadding::Border)?;
        let diff = tape.sub(warped, i1)?;
        let sq = tape.square(diff)?;
        let sq = tape.add_scalar(sq, 1e-3)?;
        let charb = tape.sqrt(sq)?;
        let photo = tape.mean(charb)?;
        let coarse = tape.avg_pool2(up)?;
        let coarse = tape.upsample_nearest2(coarse)?;
        let rough = tape.sub(up, coarse)?;
        let rough = tape.abs(rough)?;
        let smooth = tape.mean(rough)?;
        let e = tape.elu(h)?;
        let u = self.conv(tape, 8, e)?;
        let u = tape.softplus(u)?;
        let u = tape.add_scalar(u, 0.1)?;
        let u = tape.log(u)?;
        let unc = tape.mean(u)?;
        let solve = Self::damped_solve(tape, h)?;
        let smooth = tape.mul_scalar(smooth, 0.1)?;
        let unc = tape.mul_scalar(unc, 0.01)?;
        let solve = tape.mul_scalar(solve, 0.01)?;
        let l = tape.add(photo, smooth)?;
        let l = tape.add(l, unc)?;
        tape.add(l, solve)
    }

    /// `mean(exp(-x^2))` for `x = (P Q + 4 I)^{-1} P r`, with `P [6, 20]`,
    /// `Q [20, 6]` and `r [20, 1]` reshaped from channels of the pooled
    /// hidden state `[1, 8, 4, 5]` (a stand-in for a Gauss-Newton step).
    fn damped_solve<const N: usize>(tape: &mut Tape<'_, N>, h: TensorId) -> Result<TensorId, TapeError> {
        const K: usize = (FH / 2) * (FW / 2);
        let pooled = tape.avg_pool2(h)?;
        let p = tape.slice_channels(pooled, 0, 6)?;
        let p = tape.reshape(p, Shape::matrix(6, K))?;
        let q = tape.slice_channels(pooled, 2, 6)?;
        let q = tape.reshape(q, Shape::matrix(K, 6))?;
        let r = tape.slice_channels(pooled, 7, 1)?;
        let r = tape.reshape(r, Shape::matrix(K, 1))?;
        let mut eye = [0.0f32; 36];
        for i in 0..6 {
            if let Some(e) = eye.get_mut(i * 7) {
                *e = 4.0;
            }
        }
        let damping = tape.input(Shape::matrix(6, 6), &eye)?;
        let g = tape.matmul(p, q)?;
        let g = tape.add(g, damping)?;
        let rhs = tape.matmul(p, r)?;
        let x = tape.solve(g, rhs)?;
        let x = tape.square(x)?;
        let x = tape.mul_scalar(x, -1.0)?;
        let x = tape.exp(x)?;
        tape.mean(x)
    }
}
