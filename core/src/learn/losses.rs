//! The losses of online adaptation (METHOD.md step 13, paper Sec. 3.6) and
//! RAFT's supervised sequence loss, recorded as tape ops so that gradients
//! reach the network outputs they are built from.
//!
//! Every loss is a scalar tensor on the caller's tape. Targets (refined
//! inverse depth, rigid flow, ground-truth flow) and masks are tape inputs
//! without gradient; a mask entry is valid when it is `!= 0`. Masked values
//! only ever pass through `select` (never `x * 0`), so a NaN or infinity
//! behind a mask reaches neither a value nor a gradient.
//!
//! # The terms
//!
//! - [`Losses::smoothness`]: Monodepth2's `get_smooth_loss`,
//!   `mean |dx G| e^{-|dx I|} + mean |dy G| e^{-|dy I|}`, with `|d I|`
//!   averaged over the image channels and each mean taken over all entries
//!   of its difference map (every channel of `G`: 1 for a disparity, 2 for
//!   a flow). Optionally `G` is first divided by its per-plane mean
//!   (`G / (mean_hw G + 1e-7)`, Monodepth2's `norm_disp`, not detached).
//! - [`Losses::depth_nll`]: `mean_valid |rho' - rho| / Sigma + log Sigma`,
//!   `rho = 1 / D_k` (the network's inverse depth), `rho' = 1 / D'_k` the
//!   refined target (a constant).
//! - [`Losses::flow_l1`]: `mean_valid |F - F'|`, the mean over the valid
//!   (pixel, channel) entries, i.e. half the per-pixel `|du| + |dv|` (the
//!   per-element scale of RAFT's loss, so pretraining and online learning
//!   weigh flow errors alike).
//! - [`Losses::photometric_nll`]: the Laplacian NLL
//!   `mean_valid |I_t(p + F(p)) - I_k(p)| / Gamma(p) + log Gamma(p)` with
//!   the conventions and mask rule of [`crate::refine::photometric`]
//!   (bilinear, border padding, `Gamma` indexed at the keyframe pixel, mean
//!   over valid (pixel, channel) terms, `p + F` inside the image grown by
//!   [`EDGE_SLACK`]). With `F` the rigid flow of a depth and pose it is that
//!   module's `laplacian_nll`, differentiable on the tape.
//! - [`Losses::rigid_flow`] (tape) and [`rigid_flow`] (slices): the flow
//!   `F'(p) = pi(R (K^-1 p) / rho_p + t) - p` of an inverse depth and a pose
//!   `[R | t]` (`X_t = R X_k + t`), valid where `rho` is finite and `> 0`
//!   and `Z > min_depth`; 0 elsewhere. No image-bounds test (a flow target
//!   may leave the image).
//! - [`Losses::sequence_loss`]: RAFT's `sequence_loss`,
//!   `sum_i gamma^(n - i - 1) mean(valid * |f_i - f_gt|)`, where a pixel is
//!   valid when `valid >= 0.5` and `|f_gt| < max_flow` (RAFT's `MAX_FLOW`
//!   400) and, as in RAFT, the mean runs over ALL `N * 2 * H * W` entries
//!   (invalid ones count as 0).
//! - [`Losses::online`]: `L = w_pho L_pho + w_d (L_d + s_d smooth(rho))
//!   + w_f (L_flow + s_f smooth(F))` ([`OnlineWeights`]).
//!
//! # Weights (documented choices)
//!
//! The paper sums the three terms with weight 1 and writes each smoothness
//! term with weight 1. Monodepth2, whose depth network and smoothness the
//! paper adopts, smooths the mean-normalised disparity with weight 1e-3
//! (`disparity_smoothness`); that is the default for `smooth(rho)` (on
//! `rho = 1 / D_k`, normalised). The flow smoothness keeps the paper's
//! weight 1 on the raw flow in pixels (no reference gives another value).
//! Single scale (full resolution) only; the images are expected in [0, 1]
//! (the edge weights `e^{-|dI|}` depend on the intensity scale).
//!
//! # Masks and counts
//!
//! A mean over valid entries divides the sum of the selected terms by the
//! count of valid entries (`mul_scalar(1 / count)`); a loss with no valid
//! entry is [`LossError::NoValidPixels`] (there is nothing to learn from,
//! and a constant 0 would have no gradient). Masks are piecewise constant
//! and carry no gradient.
//!
//! # Memory
//!
//! [`Losses::memory_len`] f32 of workspace, where constants (pixel grids,
//! rays, ones) and masks are built before being copied onto the tape. The
//! tape needs scratch for a few dozen tensors of the map sizes. The terms
//! of the online loss (`photometric_nll`, `depth_nll`, `smoothness`,
//! `flow_l1`) are written against [`Graph`], so a
//! [`Planner`](crate::nn::graph::Planner) follows them (with
//! [`Losses::planning`], which has no workspace) and the front end's plan
//! is exact; the others (`rigid_flow`, `sequence_loss`, `online`) run on a
//! tape only: measure them with `Tape::scratch_high_water`.

use crate::kernels::diff::DiffAxis;
use crate::kernels::sample::SamplePadding;
use crate::nn::graph::Graph;
use crate::refine::photometric::{warp_point, Camera, Pose, EDGE_SLACK};
use crate::tape::{Shape, Tape, TapeError, TensorId, MAX_CONCAT};

/// Monodepth2's `1e-7` added to the mean before normalising a disparity.
pub const NORMALISE_EPS: f32 = 1e-7;

/// RAFT's `MAX_FLOW`: ground-truth flow at least this long (pixels) is
/// left out of the sequence loss.
pub const RAFT_MAX_FLOW: f32 = 400.0;

/// RAFT's `gamma`: the weight of prediction `i` of `n` is `gamma^(n-i-1)`.
pub const RAFT_GAMMA: f32 = 0.8;

/// Why a loss could not be built.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LossError {
    /// A size in the config is 0.
    ZeroSize,
    /// A size product overflows.
    Overflow,
    /// The workspace given to `new` is shorter than `memory_len`.
    MemoryTooSmall { needed: usize, got: usize },
    /// A tensor does not have the shape the loss (or the config) implies.
    ShapeMismatch,
    /// No entry of the mask is valid.
    NoValidPixels,
    /// `fx`, `fy` not finite and `> 0`, or `cx`, `cy` not finite.
    BadCamera,
    /// A parameter is out of range (`min_depth`, `gamma`, `max_flow`, an
    /// empty prediction list, a weight that is not finite).
    BadParam,
    /// The image to be sampled holds a NaN or infinity (its sampling
    /// gradient would be NaN even where masked).
    NonFiniteImage,
    /// A tape op failed (out of nodes or scratch, ...).
    Tape(TapeError),
}

impl From<TapeError> for LossError {
    fn from(e: TapeError) -> Self {
        LossError::Tape(e)
    }
}

/// The largest maps the losses will see.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct LossConfig {
    /// Images (or frames) per batch: `N` of `[N, C, H, W]`.
    pub batch: usize,
    /// Image channels `C` (1 to 4).
    pub channels: usize,
    /// Map height.
    pub height: usize,
    /// Map width.
    pub width: usize,
}

impl LossConfig {
    fn check(&self) -> Result<usize, LossError> {
        if self.batch == 0 || self.channels == 0 || self.height == 0 || self.width == 0 {
            return Err(LossError::ZeroSize);
        }
        if self.channels > MAX_CONCAT {
            return Err(LossError::BadParam);
        }
        let hw = self.height.checked_mul(self.width).ok_or(LossError::Overflow)?;
        let planes = self.batch.checked_mul(self.channels.max(2)).ok_or(LossError::Overflow)?;
        planes.max(4).checked_mul(hw).ok_or(LossError::Overflow)
    }
}

/// The rigid flow on the tape and where it is defined.
#[derive(Clone, Copy, Debug)]
pub struct RigidFlow {
    /// `[F, 2, H, W]` (u then v, pixels), 0 where invalid.
    pub flow: TensorId,
    /// `[F, 1, H, W]`, 1 where valid, 0 elsewhere (a constant).
    pub mask: TensorId,
}

/// Weights of [`Losses::online`] (module docs: the choices).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OnlineWeights {
    /// `L_pho`.
    pub photometric: f32,
    /// `L_d` (the depth NLL and its smoothness).
    pub depth: f32,
    /// `L_flow` (the flow L1 and its smoothness).
    pub flow: f32,
    /// Smoothness of the mean-normalised inverse depth inside `L_d`.
    pub depth_smoothness: f32,
    /// Smoothness of the flow inside `L_flow`.
    pub flow_smoothness: f32,
}

impl Default for OnlineWeights {
    /// Paper weights (1) for the terms, Monodepth2's 1e-3 for the
    /// normalised inverse-depth smoothness, the paper's 1 for the flow's.
    fn default() -> Self {
        OnlineWeights { photometric: 1.0, depth: 1.0, flow: 1.0, depth_smoothness: 1e-3, flow_smoothness: 1.0 }
    }
}

/// The tensors of one online-learning step (batch 1 or `N`, one shape).
#[derive(Clone, Copy, Debug)]
pub struct OnlineInputs {
    /// Keyframe image `I_k`, `[N, C, H, W]` in [0, 1] (edges of both
    /// smoothness terms, reference of the photometric term).
    pub image_k: TensorId,
    /// Current image `I_t`, `[N, C, H, W]`, finite.
    pub image_t: TensorId,
    /// DepthNet's inverse depth `1 / D_k`, `[N, 1, H, W]`.
    pub inv_depth: TensorId,
    /// DepthNet's uncertainty `Sigma_k`, `[N, 1, H, W]`, `> 0`.
    pub sigma: TensorId,
    /// FlowNet's `F(k, t)`, `[N, 2, H, W]`.
    pub flow: TensorId,
    /// FlowNet's `Gamma_t`, `[N, 1, H, W]` or `[N, C, H, W]`.
    pub gamma: TensorId,
    /// Refined inverse depth `1 / D'_k` (constant), `[N, 1, H, W]`.
    pub target_inv_depth: TensorId,
    /// Where the refined depth supervises, `[N, 1, H, W]`.
    pub depth_mask: TensorId,
    /// Rigid flow `F'(k, t)` of the refined depth and pose, `[N, 2, H, W]`.
    pub target_flow: TensorId,
    /// Where the rigid flow supervises, `[N, 1, H, W]`.
    pub flow_mask: TensorId,
    /// The flow that synthesises `I_hat_t` for `L_pho`: the rigid flow of
    /// the optimised depth and pose (e.g. [`Losses::rigid_flow`] of the
    /// Gauss-Newton layer's last state, so `L_pho` reaches Gamma through
    /// the layer) or FlowNet's own flow.
    pub warp_flow: TensorId,
    /// Extra validity of `warp_flow` (e.g. [`RigidFlow::mask`]), `[N, 1, H, W]`.
    pub warp_mask: Option<TensorId>,
}

/// Every term of [`Losses::online`], each a scalar tensor, weights applied
/// only in `total`.
#[derive(Clone, Copy, Debug)]
pub struct OnlineTerms {
    pub total: TensorId,
    pub photometric: TensorId,
    pub depth_nll: TensorId,
    pub depth_smoothness: TensorId,
    pub flow_l1: TensorId,
    pub flow_smoothness: TensorId,
}

/// The losses and their workspace.
pub struct Losses<'m> {
    cfg: LossConfig,
    work: &'m mut [f32],
}

/// `[n, c, h, w]` of a tensor.
fn nchw<G: Graph>(t: &G, id: G::Id) -> Result<[usize; 4], LossError> {
    t.shape_of(id)?.as_nchw().map_err(|_| LossError::ShapeMismatch)
}

/// `1 / count` of a count a tape made, or 1 on a planner (which knows no
/// count, and whose step has the same shapes whatever the count is).
fn inverse_count_of<G: Graph>(count: usize) -> Result<f32, LossError> {
    if G::COMPUTES {
        inverse_count(count)
    } else {
        Ok(1.0)
    }
}

/// `1 / count` of the valid entries of `mask`, or `NoValidPixels`.
fn inverse_count(count: usize) -> Result<f32, LossError> {
    if count == 0 {
        Err(LossError::NoValidPixels)
    } else {
        Ok(1.0 / count as f32)
    }
}

impl<'m> Losses<'m> {
    /// Workspace f32 `new` needs for `cfg`: `max(4, N max(C, 2)) H W`.
    pub fn memory_len(cfg: &LossConfig) -> Result<usize, LossError> {
        cfg.check()
    }

    /// Takes the workspace (at least `memory_len` long).
    pub fn new(cfg: &LossConfig, memory: &'m mut [f32]) -> Result<Self, LossError> {
        let needed = Self::memory_len(cfg)?;
        if memory.len() < needed {
            return Err(LossError::MemoryTooSmall { needed, got: memory.len() });
        }
        let (work, _) = memory.split_at_mut(needed);
        Ok(Losses { cfg: *cfg, work })
    }

    /// Losses without workspace, for a [`Planner`](crate::nn::graph::Planner)
    /// to follow: it records the constants as inputs and never builds them.
    /// On a tape, a constant from these losses is `MemoryTooSmall`.
    pub fn planning(cfg: &LossConfig) -> Result<Losses<'static>, LossError> {
        Self::memory_len(cfg)?;
        Ok(Losses { cfg: *cfg, work: &mut [] })
    }

    pub fn config(&self) -> &LossConfig {
        &self.cfg
    }

    /// A constant built in the workspace by `fill`, then copied onto the
    /// tape; a planner records the input without building it (nor needs
    /// the workspace).
    fn constant<G: Graph>(&mut self, tape: &mut G, shape: Shape, fill: impl FnOnce(&G, &mut [f32]) -> Result<(), LossError>) -> Result<G::Id, LossError> {
        if !G::COMPUTES {
            return Ok(tape.input_with(shape, |_| {})?);
        }
        let got = self.work.len();
        let w = self.work.get_mut(..shape.numel()).ok_or(LossError::MemoryTooSmall { needed: shape.numel(), got })?;
        fill(tape, w)?;
        Ok(tape.input(shape, w)?)
    }

    /// Checks `n, h, w` against the config (`channels` maps may exceed it
    /// only up to the workspace).
    fn fits(&self, n: usize, h: usize, w: usize) -> Result<(), LossError> {
        if n == 0 || n > self.cfg.batch || h != self.cfg.height || w != self.cfg.width {
            return Err(LossError::ShapeMismatch);
        }
        Ok(())
    }

    /// Repeats a one-channel `[n, 1, h, w]` map `c` times along the channels
    /// (`c <= 4`); a `c`-channel map passes unchanged.
    fn repeat_channels<G: Graph>(tape: &mut G, x: G::Id, c: usize) -> Result<G::Id, LossError> {
        let [_, cx, _, _] = nchw(tape, x)?;
        if cx == c {
            return Ok(x);
        }
        if cx != 1 || c > MAX_CONCAT || c == 0 {
            return Err(LossError::ShapeMismatch);
        }
        let parts = [x; MAX_CONCAT];
        Ok(tape.concat(parts.get(..c).ok_or(LossError::ShapeMismatch)?)?)
    }

    /// Edge-aware smoothness of `g [n, cg, h, w]` (`cg <= 4`) against the
    /// edges of `image [n, ci, h, w]` (module docs), optionally of
    /// `g / (mean_hw g + 1e-7)`. Needs `h, w >= 2`.
    pub fn smoothness<G: Graph>(&mut self, tape: &mut G, g: G::Id, image: G::Id, normalise: bool) -> Result<G::Id, LossError> {
        let [n, cg, h, w] = nchw(tape, g)?;
        let [ni, ci, hi, wi] = nchw(tape, image)?;
        if ni != n || hi != h || wi != w || cg == 0 || cg > MAX_CONCAT || ci == 0 || ci > MAX_CONCAT || h < 2 || w < 2 {
            return Err(LossError::ShapeMismatch);
        }
        self.fits(n, h, w)?;
        let hw = h * w;
        let g = if normalise {
            let planes = n * cg;
            let ones = self.constant(tape, Shape::matrix(hw, 1), |_, d| {
                d.fill(1.0);
                Ok(())
            })?;
            let flat = tape.reshape(g, Shape::matrix(planes, hw))?;
            let sums = tape.matmul(flat, ones)?;
            let mean = tape.mul_scalar(sums, 1.0 / hw as f32)?;
            let mean = tape.add_scalar(mean, NORMALISE_EPS)?;
            let mean = tape.reshape(mean, Shape::vector(planes))?;
            let rows = tape.reshape(g, Shape::new(&[1, planes, hw])?)?;
            let normed = tape.div(rows, mean)?;
            tape.reshape(normed, Shape::nchw(n, cg, h, w))?
        } else {
            g
        };
        let mut total = None;
        for axis in [DiffAxis::X, DiffAxis::Y] {
            // Edge weight e^{-mean_c |d I|}, [n, 1, ., .], repeated over g's channels.
            let di = tape.diff(image, axis)?;
            let adi = tape.abs(di)?;
            let mut acc = tape.slice_channels(adi, 0, 1)?;
            for c in 1..ci {
                let s = tape.slice_channels(adi, c, 1)?;
                acc = tape.add(acc, s)?;
            }
            if ci > 1 {
                acc = tape.mul_scalar(acc, 1.0 / ci as f32)?;
            }
            let neg = tape.mul_scalar(acc, -1.0)?;
            let weight = tape.exp(neg)?;
            let weight = Self::repeat_channels(tape, weight, cg)?;
            let dg = tape.diff(g, axis)?;
            let adg = tape.abs(dg)?;
            let weighted = tape.mul(adg, weight)?;
            let term = tape.mean(weighted)?;
            total = Some(match total {
                None => term,
                Some(t) => tape.add(t, term)?,
            });
        }
        total.ok_or(LossError::Tape(TapeError::Internal))
    }

    /// Valid entries of a mask tensor (0 on a planner).
    fn count<G: Graph>(tape: &G, mask: G::Id) -> Result<usize, LossError> {
        if !G::COMPUTES {
            return Ok(0);
        }
        Ok(tape.values(mask)?.iter().filter(|&&m| m != 0.0).count())
    }

    /// `mean_valid |target - inv_depth| / sigma + log sigma` over the pixels
    /// where `mask != 0`; all four `[n, 1, h, w]` (one shape).
    pub fn depth_nll<G: Graph>(&mut self, tape: &mut G, inv_depth: G::Id, sigma: G::Id, target: G::Id, mask: G::Id) -> Result<G::Id, LossError> {
        let s = tape.shape_of(inv_depth)?;
        if tape.shape_of(sigma)? != s || tape.shape_of(target)? != s || tape.shape_of(mask)? != s {
            return Err(LossError::ShapeMismatch);
        }
        let scale = inverse_count_of::<G>(Self::count(tape, mask)?)?;
        let rho = tape.select(inv_depth, mask, 0.0)?;
        let tgt = tape.select(target, mask, 0.0)?;
        // Masked entries: |0 - 0| / 1 + log 1 = 0 exactly.
        let sig = tape.select(sigma, mask, 1.0)?;
        let diff = tape.sub(tgt, rho)?;
        let a = tape.abs(diff)?;
        let q = tape.div(a, sig)?;
        let l = tape.log(sig)?;
        let terms = tape.add(q, l)?;
        let sum = tape.sum(terms)?;
        Ok(tape.mul_scalar(sum, scale)?)
    }

    /// `mean_valid |flow - target|` over the (pixel, channel) entries of
    /// the pixels where `mask [n, 1, h, w] != 0`; `flow` and `target`
    /// `[n, 2, h, w]`.
    pub fn flow_l1<G: Graph>(&mut self, tape: &mut G, flow: G::Id, target: G::Id, mask: G::Id) -> Result<G::Id, LossError> {
        let [n, c, h, w] = nchw(tape, flow)?;
        if c != 2 || nchw(tape, target)? != [n, 2, h, w] || nchw(tape, mask)? != [n, 1, h, w] {
            return Err(LossError::ShapeMismatch);
        }
        let scale = inverse_count_of::<G>(2 * Self::count(tape, mask)?)?;
        let mask2 = tape.concat(&[mask, mask])?;
        let f = tape.select(flow, mask2, 0.0)?;
        let t = tape.select(target, mask2, 0.0)?;
        let d = tape.sub(f, t)?;
        let a = tape.abs(d)?;
        let sum = tape.sum(a)?;
        Ok(tape.mul_scalar(sum, scale)?)
    }

    /// Pixel coordinates `[n, 2, h, w]` (x plane then y plane per image).
    fn pixel_grid<G: Graph>(&mut self, tape: &mut G, n: usize, h: usize, w: usize) -> Result<G::Id, LossError> {
        self.constant(tape, Shape::nchw(n, 2, h, w), |_, d| {
            let hw = h * w;
            for (k, v) in d.iter_mut().enumerate() {
                let (plane, p) = (k / hw, k % hw);
                *v = if plane % 2 == 0 { (p % w) as f32 } else { (p / w) as f32 };
            }
            Ok(())
        })
    }

    /// The Laplacian NLL of `I_t` sampled at `p + flow(p)` against `I_k(p)`
    /// with `gamma` (module docs). `image_k`, `image_t [n, c, h, w]`,
    /// `flow [n, 2, h, w]`, `gamma [n, 1 or c, h, w]`, `extra_mask
    /// [n, 1, h, w]`. A pixel is valid when `extra_mask != 0`, `p + flow`
    /// is finite and inside the image grown by [`EDGE_SLACK`], and in
    /// every channel `I_k` is finite and Gamma finite and `> 0`.
    pub fn photometric_nll<G: Graph>(&mut self, tape: &mut G, image_k: G::Id, image_t: G::Id, flow: G::Id, gamma: G::Id, extra_mask: Option<G::Id>) -> Result<G::Id, LossError> {
        let [n, c, h, w] = nchw(tape, image_k)?;
        let [_, cg, _, _] = nchw(tape, gamma)?;
        if nchw(tape, image_t)? != [n, c, h, w] || nchw(tape, flow)? != [n, 2, h, w] || nchw(tape, gamma)? != [n, cg, h, w] || !(cg == 1 || cg == c) {
            return Err(LossError::ShapeMismatch);
        }
        if extra_mask.map(|m| nchw(tape, m)).transpose()?.is_some_and(|s| s != [n, 1, h, w]) {
            return Err(LossError::ShapeMismatch);
        }
        if c == 0 || c > MAX_CONCAT {
            return Err(LossError::ShapeMismatch);
        }
        self.fits(n, h, w)?;
        if G::COMPUTES && !tape.values(image_t)?.iter().all(|v| v.is_finite()) {
            return Err(LossError::NonFiniteImage);
        }
        let hw = h * w;
        let grid = self.pixel_grid(tape, n, h, w)?;
        let coords = tape.add(flow, grid)?;
        let (umax, vmax) = ((w - 1) as f32 + EDGE_SLACK, (h - 1) as f32 + EDGE_SLACK);
        // Per-pixel validity, written once per channel of the images.
        let mut valid = 0usize;
        let mask_c = self.constant(tape, Shape::nchw(n, c, h, w), |t, d| {
            let (cv, ik, gm) = (t.values(coords)?, t.values(image_k)?, t.values(gamma)?);
            let extra = match extra_mask {
                Some(m) => Some(t.values(m)?),
                None => None,
            };
            let at = |s: &[f32], i: usize| s.get(i).copied().unwrap_or(f32::NAN);
            for b in 0..n {
                for k in 0..hw {
                    let (pu, pv) = (at(cv, (2 * b) * hw + k), at(cv, (2 * b + 1) * hw + k));
                    let mut ok = extra.is_none_or(|e| e.get(b * hw + k).is_some_and(|&m| m != 0.0))
                        && pu >= -EDGE_SLACK
                        && pu <= umax
                        && pv >= -EDGE_SLACK
                        && pv <= vmax;
                    for ch in 0..c {
                        let g = at(gm, (b * cg + ch.min(cg - 1)) * hw + k);
                        ok = ok && at(ik, (b * c + ch) * hw + k).is_finite() && g.is_finite() && g > 0.0;
                    }
                    valid += usize::from(ok);
                    for ch in 0..c {
                        if let Some(o) = d.get_mut((b * c + ch) * hw + k) {
                            *o = if ok { 1.0 } else { 0.0 };
                        }
                    }
                }
            }
            Ok(())
        })?;
        let scale = inverse_count_of::<G>(valid * c)?;
        // Sample at sanitised coordinates (masked pixels read (0, 0)).
        let first = tape.slice_channels(mask_c, 0, 1)?;
        let mask2 = tape.concat(&[first, first])?;
        let coords_s = tape.select(coords, mask2, 0.0)?;
        let sampled = tape.grid_sample(image_t, coords_s, SamplePadding::Border)?;
        let gamma_c = Self::repeat_channels(tape, gamma, c)?;
        let gam = tape.select(gamma_c, mask_c, 1.0)?;
        let ik = tape.select(image_k, mask_c, 0.0)?;
        let is = tape.select(sampled, mask_c, 0.0)?;
        let diff = tape.sub(is, ik)?;
        let a = tape.abs(diff)?;
        let q = tape.div(a, gam)?;
        let l = tape.log(gam)?;
        let terms = tape.add(q, l)?;
        let sum = tape.sum(terms)?;
        Ok(tape.mul_scalar(sum, scale)?)
    }

    /// The rigid flow of `inv_depth` (`H * W` elements, any shape) under
    /// each pose of `pose [F, 12]` (row-major `[R | t]`, keyframe to frame),
    /// differentiable with respect to both (module docs). `F <= batch`.
    pub fn rigid_flow<const N: usize>(&mut self, tape: &mut Tape<'_, N>, cam: &Camera, inv_depth: TensorId, pose: TensorId, min_depth: f32) -> Result<RigidFlow, LossError> {
        let (h, w) = (self.cfg.height, self.cfg.width);
        let hw = h * w;
        let ok = |v: f32| v.is_finite() && v > 0.0;
        if !(ok(cam.fx) && ok(cam.fy) && cam.cx.is_finite() && cam.cy.is_finite()) {
            return Err(LossError::BadCamera);
        }
        if !(min_depth.is_finite() && min_depth >= 0.0) {
            return Err(LossError::BadParam);
        }
        let [f, twelve] = tape.shape(pose)?.as_matrix().map_err(|_| LossError::ShapeMismatch)?;
        if twelve != 12 || tape.shape(inv_depth)?.numel() != hw {
            return Err(LossError::ShapeMismatch);
        }
        self.fits(f, h, w)?;
        let fhw = Shape::matrix(f, hw);
        let rho = tape.reshape(inv_depth, Shape::vector(hw))?;
        let m_rho = self.constant(tape, Shape::vector(hw), |t, d| {
            for (o, &r) in d.iter_mut().zip(t.value(rho)?) {
                *o = if r.is_finite() && r > 0.0 { 1.0 } else { 0.0 };
            }
            Ok(())
        })?;
        let ones = self.constant(tape, Shape::vector(hw), |_, d| {
            d.fill(1.0);
            Ok(())
        })?;
        // Rays (xn, yn, 1, 0) and e4 = (0, 0, 0, 1), [4, HW].
        let rays = self.constant(tape, Shape::matrix(4, hw), |_, d| {
            for (k, v) in d.iter_mut().enumerate() {
                let (row, p) = (k / hw, k % hw);
                *v = match row {
                    0 => ((p % w) as f32 - cam.cx) / cam.fx,
                    1 => ((p / w) as f32 - cam.cy) / cam.fy,
                    2 => 1.0,
                    _ => 0.0,
                };
            }
            Ok(())
        })?;
        let e4 = self.constant(tape, Shape::matrix(4, hw), |_, d| {
            for (k, v) in d.iter_mut().enumerate() {
                *v = if k / hw == 3 { 1.0 } else { 0.0 };
            }
            Ok(())
        })?;
        let rho_s = tape.select(rho, m_rho, 1.0)?;
        let inv = tape.div(ones, rho_s)?;
        let q = tape.mul(rays, inv)?;
        let q = tape.add(q, e4)?;
        // X, Y, Z of every frame: row i of every pose ([F, 4]) @ [4, HW].
        let p3 = tape.reshape(pose, Shape::new(&[f, 3, 4])?)?;
        let mut xyz = [q; 3];
        for (i, o) in xyz.iter_mut().enumerate() {
            let row = tape.slice_channels(p3, i, 1)?;
            let row = tape.reshape(row, Shape::matrix(f, 4))?;
            *o = tape.matmul(row, q)?;
        }
        let [xx, yy, zz] = xyz;
        let m = self.constant(tape, fhw, |t, d| {
            let (z, mr) = (t.value(zz)?, t.value(m_rho)?);
            for (k, o) in d.iter_mut().enumerate() {
                let zk = z.get(k).copied().unwrap_or(f32::NAN);
                let valid = mr.get(k % hw).is_some_and(|&m| m != 0.0) && zk > min_depth;
                *o = if valid { 1.0 } else { 0.0 };
            }
            Ok(())
        })?;
        let ones_f = self.constant(tape, fhw, |_, d| {
            d.fill(1.0);
            Ok(())
        })?;
        let z_s = tape.select(zz, m, 1.0)?;
        let iz = tape.div(ones_f, z_s)?;
        let mut comps = [m; 2];
        for (axis, o) in comps.iter_mut().enumerate() {
            let (num, focal, centre) = if axis == 0 { (xx, cam.fx, cam.cx) } else { (yy, cam.fy, cam.cy) };
            let grid = self.constant(tape, Shape::vector(hw), |_, d| {
                for (k, v) in d.iter_mut().enumerate() {
                    *v = if axis == 0 { (k % w) as f32 } else { (k / w) as f32 };
                }
                Ok(())
            })?;
            let x = tape.mul(num, iz)?;
            let u = tape.mul_scalar(x, focal)?;
            let u = tape.add_scalar(u, centre)?;
            let du = tape.sub(u, grid)?;
            let du = tape.select(du, m, 0.0)?;
            *o = tape.reshape(du, Shape::new(&[f, 1, hw])?)?;
        }
        let uv = tape.concat(&comps)?;
        let flow = tape.reshape(uv, Shape::nchw(f, 2, h, w))?;
        let mask = tape.reshape(m, Shape::nchw(f, 1, h, w))?;
        Ok(RigidFlow { flow, mask })
    }

    /// RAFT's sequence loss of the predictions `preds` (each `[n, 2, h, w]`,
    /// first to last) against `gt [n, 2, h, w]` with `valid [n, 1, h, w]`
    /// (module docs; RAFT uses `gamma = 0.8`, `max_flow = 400`).
    pub fn sequence_loss<const N: usize>(
        &mut self,
        tape: &mut Tape<'_, N>,
        preds: &[TensorId],
        gt: TensorId,
        valid: TensorId,
        gamma: f32,
        max_flow: f32,
    ) -> Result<TensorId, LossError> {
        if preds.is_empty() || !(gamma.is_finite() && gamma > 0.0) || max_flow.is_nan() {
            return Err(LossError::BadParam);
        }
        let [n, c, h, w] = nchw(tape, gt)?;
        if c != 2 || nchw(tape, valid)? != [n, 1, h, w] {
            return Err(LossError::ShapeMismatch);
        }
        for &p in preds {
            if nchw(tape, p)? != [n, 2, h, w] {
                return Err(LossError::ShapeMismatch);
            }
        }
        self.fits(n, h, w)?;
        let hw = h * w;
        let mask = self.constant(tape, Shape::nchw(n, 2, h, w), |t, d| {
            let (g, v) = (t.value(gt)?, t.value(valid)?);
            let at = |s: &[f32], i: usize| s.get(i).copied().unwrap_or(f32::NAN);
            for b in 0..n {
                for k in 0..hw {
                    let (gu, gv) = (at(g, 2 * b * hw + k), at(g, (2 * b + 1) * hw + k));
                    let mag = libm::sqrtf(gu * gu + gv * gv);
                    let ok = at(v, b * hw + k) >= 0.5 && mag < max_flow;
                    for ch in 0..2 {
                        if let Some(o) = d.get_mut((2 * b + ch) * hw + k) {
                            *o = if ok { 1.0 } else { 0.0 };
                        }
                    }
                }
            }
            Ok(())
        })?;
        let target = tape.select(gt, mask, 0.0)?;
        let count = preds.len();
        let mut total = None;
        for (i, &p) in preds.iter().enumerate() {
            // gamma^(count - i - 1) by repeated multiplication in f64.
            let weight = (0..count - i - 1).fold(1.0f64, |acc, _| acc * gamma as f64) as f32;
            let ps = tape.select(p, mask, 0.0)?;
            let d = tape.sub(ps, target)?;
            let a = tape.abs(d)?;
            let m = tape.mean(a)?;
            let term = tape.mul_scalar(m, weight)?;
            total = Some(match total {
                None => term,
                Some(t) => tape.add(t, term)?,
            });
        }
        total.ok_or(LossError::BadParam)
    }

    /// The total online loss `L = L_pho + L_d + L_flow` with the smoothness
    /// terms (module docs), every term reported.
    pub fn online<const N: usize>(&mut self, tape: &mut Tape<'_, N>, inp: &OnlineInputs, wts: &OnlineWeights) -> Result<OnlineTerms, LossError> {
        let all = [wts.photometric, wts.depth, wts.flow, wts.depth_smoothness, wts.flow_smoothness];
        if !all.iter().all(|v| v.is_finite()) {
            return Err(LossError::BadParam);
        }
        let photometric = self.photometric_nll(tape, inp.image_k, inp.image_t, inp.warp_flow, inp.gamma, inp.warp_mask)?;
        let depth_nll = self.depth_nll(tape, inp.inv_depth, inp.sigma, inp.target_inv_depth, inp.depth_mask)?;
        let depth_smoothness = self.smoothness(tape, inp.inv_depth, inp.image_k, true)?;
        let flow_l1 = self.flow_l1(tape, inp.flow, inp.target_flow, inp.flow_mask)?;
        let flow_smoothness = self.smoothness(tape, inp.flow, inp.image_k, false)?;
        let lp = tape.mul_scalar(photometric, wts.photometric)?;
        let sd = tape.mul_scalar(depth_smoothness, wts.depth_smoothness)?;
        let ld = tape.add(depth_nll, sd)?;
        let ld = tape.mul_scalar(ld, wts.depth)?;
        let sf = tape.mul_scalar(flow_smoothness, wts.flow_smoothness)?;
        let lf = tape.add(flow_l1, sf)?;
        let lf = tape.mul_scalar(lf, wts.flow)?;
        let total = tape.add(lp, ld)?;
        let total = tape.add(total, lf)?;
        Ok(OnlineTerms { total, photometric, depth_nll, depth_smoothness, flow_l1, flow_smoothness })
    }
}

/// The rigid flow of `inv_depth [H, W]` under `pose` (keyframe to frame t)
/// into `flow [2, H, W]` and `valid [H, W]` (1 / 0); returns the valid
/// count. Through [`warp_point`] of the photometric module (its
/// conventions and arithmetic); invalid pixels (module docs) get flow 0.
/// Usable to build the flow target `F'` outside the tape.
#[allow(clippy::too_many_arguments)]
pub fn rigid_flow(cam: &Camera, pose: &Pose, height: usize, width: usize, min_depth: f32, inv_depth: &[f32], flow: &mut [f32], valid: &mut [f32]) -> Result<usize, LossError> {
    let ok = |v: f32| v.is_finite() && v > 0.0;
    if !(ok(cam.fx) && ok(cam.fy) && cam.cx.is_finite() && cam.cy.is_finite()) {
        return Err(LossError::BadCamera);
    }
    if !(min_depth.is_finite() && min_depth >= 0.0) {
        return Err(LossError::BadParam);
    }
    let hw = height.checked_mul(width).ok_or(LossError::Overflow)?;
    if hw == 0 {
        return Err(LossError::ZeroSize);
    }
    if inv_depth.len() != hw || valid.len() != hw || flow.len() != 2 * hw {
        return Err(LossError::ShapeMismatch);
    }
    let (fu, fv) = flow.split_at_mut(hw);
    let mut count = 0;
    for (k, ((du, dv), m)) in fu.iter_mut().zip(fv.iter_mut()).zip(valid.iter_mut()).enumerate() {
        let (u, v) = ((k % width) as f32, (k / width) as f32);
        let rho = inv_depth.get(k).copied().unwrap_or(f32::NAN);
        let d = match warp_point(cam, pose, u, v, rho, min_depth) {
            Ok(wp) => Some((wp.uv[0] - u, wp.uv[1] - v)).filter(|(a, b)| a.is_finite() && b.is_finite()),
            Err(_) => None,
        };
        (*du, *dv, *m) = match d {
            Some((a, b)) => {
                count += 1;
                (a, b, 1.0)
            }
            None => (0.0, 0.0, 0.0),
        };
    }
    Ok(count)
}
