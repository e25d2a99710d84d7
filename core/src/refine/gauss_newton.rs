//! The differentiable Gauss-Newton layer (METHOD.md step 12): a few
//! unrolled Gauss-Newton iterations over the poses of all frames between two
//! keyframes and the keyframe's per-pixel inverse depths, built from tape
//! ops so that a loss after it is differentiable with respect to Gamma, the
//! initial inverse depth and the initial poses.
//!
//! # The problem
//!
//! Conventions are those of [`crate::refine::photometric`]: camera
//! `(fx, fy, cx, cy)` in pixels (centres at integers), pose of the keyframe
//! in frame f as row-major `[R | t]` (`X_f = R X_k + t`), increments
//! left-multiplied, `T <- exp(xi^) T` with `xi = (v, w)`, translation first,
//! and `Gamma` indexed by the KEYFRAME pixel (one `H x W` plane per frame).
//! One intensity channel (as DSO). For keyframe pixel `p` with inverse depth
//! `rho_p` and frame `f`:
//!
//! `r_fp = (I_f(p'_fp) - I_k(p)) / Gamma_fp`,
//! `p'_fp = pi(R_f (K^-1 p) / rho_p + t_f)`,
//!
//! and each iteration takes one Gauss-Newton step on `sum r^2` with the
//! Jacobians `J = dr / d(xi_f, rho_p)` of the photometric module, except
//! that the image gradient at `p'` is the bilinear interpolation of the
//! central-difference gradient image (as DSO and LSD-SLAM) instead of the
//! gradient of the bilinear surface: the latter is piecewise constant in
//! `p'`, so a step built from it would be a discontinuous function of the
//! pose and depth, and the layer's gradients would carry no information
//! from the Jacobians. Central differences use clamped neighbours at the
//! image border: `gx(u) = (I(min(u+1, W-1)) - I(max(u-1, 0))) / 2`.
//!
//! # The step (block-arrow normal equations, Schur complement)
//!
//! Pose parameters of all frames `x_p` (6F), depths `x_d` (one per pixel).
//! Each depth touches only its own residuals (F of them), so
//! `H = [[Hpp, Hpd], [Hpd^T, Hdd]]` has a block-diagonal `Hpp` (one 6x6 per
//! frame) and a DIAGONAL `Hdd`. Damping (Marquardt with a floor, applied to
//! the full system before elimination): every diagonal entry `h` becomes
//! `(1 + lambda) h + epsilon`. Then
//!
//! `S = Hpp - Hpd Hdd^-1 Hpd^T` (6F x 6F, dense: frames couple through the
//! shared depths), `S dx_p = -(g_p - Hpd Hdd^-1 g_d)`,
//! `dx_d = -Hdd^-1 (g_d + Hpd^T dx_p)`,
//!
//! solved with the engine's dense solve (n <= 24, so F <= 4 frames). The
//! reduction and the back-substitution are the fused `schur_reduce` and
//! `back_substitute` tape ops (`crate::kernels::schur`): one pass over the
//! pixels each, instead of a dozen `[6F, HW]` intermediates and two
//! `[6F, HW] x [HW, 6F]` products (4x faster and 40% less tape memory
//! at 192x256 x 4 frames than the unfused graph).
//!
//! Damping (a documented choice): `epsilon` (default 1e-4, Levenberg-style,
//! absolute) keeps the depth of a pixel without texture (all its Jacobians
//! 0, or all its residuals masked) at a zero step instead of a division by
//! zero, and the pose system invertible for a frame that sees nothing.
//! `lambda` (Marquardt, relative to the diagonal) defaults to 0, i.e. the
//! paper's undamped `delta = -(J^T J)^-1 J^T r`: measured on the synthetic
//! plane (core/tests/gauss_newton_synthetic.rs, exact depth, 4 frames,
//! 2.5 degrees and 10% translation off), 3 iterations bring the summed
//! rotation error from 10 to 0.04 degrees with `lambda = 0` but only to 3.8
//! with `lambda = 0.1` and 1.4 with `0.01`: relative damping slows the step
//! along the rotation-translation valley more than it stabilises it. The
//! damping is fixed, not adapted per iteration (no accept/reject), so the
//! unrolled layer is one smooth function of its inputs (away from mask
//! changes).
//!
//! # The inverse-depth prior
//!
//! With free per-pixel depths, the first step from a pose a few degrees off
//! lets every depth absorb its own epipolar residual, and the depths never
//! recover (measured there: mean relative depth error 5% -> 35% in 3
//! iterations). The optional prior `w_p (rho_p - rho0_p)^2` around the
//! INITIAL inverse depth (the filter's or DepthNet's estimate, `w = 1 /
//! sigma^2` from their uncertainty) adds `w_p` to `Hdd` and
//! `w_p (rho_p - rho0_p)` to the depth gradient; it is part of the
//! differentiable cost (gradients reach `w` and `rho0`). The tests use
//! `sigma = 0.3 rho0`.
//!
//! # Masks
//!
//! Per (frame, pixel), as the photometric module (same order and the same
//! [`EDGE_SLACK`]): the inverse depth must be finite and `> 0`,
//! `Z > min_depth`, `p'` inside the image, Gamma finite and `> 0`, the
//! keyframe value finite, and every tap `p'` reads (of the frame and of its
//! gradient images, as `Taps::sample` sees them) finite. Non-finite frame
//! values are replaced by 0 before sampling (a NaN tap would make the
//! coordinate gradient NaN even at weight 0). A masked residual and its
//! Jacobian are exactly 0 (through the `select` op, so a NaN or infinity
//! behind a mask never reaches a value or a gradient). Masks are piecewise
//! constant and carry no gradient (as in the PyTorch reference).
//!
//! # Memory
//!
//! [`GaussNewton::memory_len`] f32 of workspace (constants and masks are
//! built there, then copied onto the tape); the tape itself needs scratch
//! for about 100 tensors of `F x H x W` per iteration, and about as much
//! again for their gradients: measure it with `Tape::scratch_high_water`.
//! The benchmark (`core/tests/gauss_newton_bench.rs`) measured, at 192x256
//! with 4 frames: one iteration 20.5M f32 forward, 38.6M with backward; the
//! 3-iteration layer 56.6M and 110M; about 110 nodes per iteration.

use crate::kernels::linalg::MAX_SOLVE;
use crate::kernels::sample::{SamplePadding, Taps};
use crate::refine::photometric::{Camera, EDGE_SLACK};
use crate::tape::{Shape, Tape, TapeError, TensorId};

/// Most iterations of one layer.
pub const MAX_ITERATIONS: usize = 8;

/// Most frames: the reduced pose system (6 per frame) must fit the solve.
pub const MAX_FRAMES: usize = MAX_SOLVE / 6;

/// Shapes and damping of the layer.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GaussNewtonConfig {
    /// Frames between the two keyframes, `1..=MAX_FRAMES`.
    pub frames: usize,
    /// Keyframe (and frame) height.
    pub height: usize,
    /// Keyframe (and frame) width.
    pub width: usize,
    /// Unrolled iterations, `1..=MAX_ITERATIONS` (3 in the paper).
    pub iterations: usize,
    /// Marquardt damping of the diagonal (module docs), finite, `>= 0`.
    pub lambda: f32,
    /// Floor added to the diagonal, finite, `> 0`.
    pub epsilon: f32,
    /// Points with `Z <= min_depth` in a frame are masked, finite, `>= 0`.
    pub min_depth: f32,
}

impl GaussNewtonConfig {
    /// The defaults: 3 iterations, `lambda = 0`, `epsilon = 1e-4`,
    /// `min_depth = 1e-3` (module docs).
    pub fn new(frames: usize, height: usize, width: usize) -> Self {
        GaussNewtonConfig { frames, height, width, iterations: 3, lambda: 0.0, epsilon: 1e-4, min_depth: 1e-3 }
    }

    fn check(&self) -> Result<usize, GaussNewtonError> {
        if self.frames == 0 || self.frames > MAX_FRAMES {
            return Err(GaussNewtonError::BadFrames);
        }
        if self.iterations == 0 || self.iterations > MAX_ITERATIONS {
            return Err(GaussNewtonError::BadIterations);
        }
        let finite_nonneg = |v: f32| v.is_finite() && v >= 0.0;
        if !(finite_nonneg(self.lambda) && finite_nonneg(self.min_depth) && self.epsilon.is_finite() && self.epsilon > 0.0) {
            return Err(GaussNewtonError::BadDamping);
        }
        if self.height == 0 || self.width == 0 {
            return Err(GaussNewtonError::ZeroSize);
        }
        self.height.checked_mul(self.width).filter(|hw| hw.checked_mul(8 * MAX_FRAMES).is_some()).ok_or(GaussNewtonError::Overflow)
    }
}

/// Why the layer refused to run or stopped.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum GaussNewtonError {
    /// `frames` is 0 or above [`MAX_FRAMES`].
    BadFrames,
    /// `iterations` is 0 or above [`MAX_ITERATIONS`].
    BadIterations,
    /// `lambda`, `epsilon` or `min_depth` out of range.
    BadDamping,
    /// Height or width is 0.
    ZeroSize,
    /// A size product overflows.
    Overflow,
    /// The workspace given to `new` is shorter than `memory_len`.
    MemoryTooSmall { needed: usize, got: usize },
    /// An input tensor does not have the shape the config implies.
    ShapeMismatch,
    /// `fx`, `fy` not finite and `> 0`, or `cx`, `cy` not finite.
    BadCamera,
    /// A tape op failed (out of nodes or scratch, a singular system, ...).
    Tape(TapeError),
}

impl From<TapeError> for GaussNewtonError {
    fn from(e: TapeError) -> Self {
        GaussNewtonError::Tape(e)
    }
}

/// The layer's inputs, tensors on the caller's tape.
#[derive(Clone, Copy, Debug)]
pub struct GaussNewtonInputs {
    /// Keyframe intensity, `H * W` elements (any shape).
    pub image_k: TensorId,
    /// The frames' intensities, `[F, 1, H, W]` (treated as constants by
    /// the gradient images; the residual's sampling passes gradients on).
    pub frames: TensorId,
    /// Photometric uncertainty, `F * H * W` elements (frame-major, each
    /// plane on the keyframe grid).
    pub gamma: TensorId,
    /// Initial keyframe inverse depth, `H * W` elements.
    pub inv_depth: TensorId,
    /// Initial poses of the keyframe in each frame, `[F, 12]`.
    pub pose: TensorId,
    /// Optional Gaussian prior on the inverse depth around its INITIAL value,
    /// `H * W` weights `1 / sigma^2` (in squared-residual units, `>= 0`):
    /// adds `w (rho - rho_0)^2` to the cost (module docs).
    pub prior_weight: Option<TensorId>,
}

/// One state of the iteration: the poses `[F, 12]` and inverse depth `[H*W]`.
#[derive(Clone, Copy, Debug)]
pub struct GaussNewtonState {
    pub pose: TensorId,
    pub inv_depth: TensorId,
}

/// Every state from the initial one (index 0) to the final one.
#[derive(Clone, Debug)]
pub struct GaussNewtonOutput {
    pub states: heapless::Vec<GaussNewtonState, { MAX_ITERATIONS + 1 }>,
    /// Residuals `[F, H*W]` of each iteration's linearisation point
    /// (state `i` for entry `i`; 0 where masked).
    pub residuals: heapless::Vec<TensorId, MAX_ITERATIONS>,
}

impl GaussNewtonOutput {
    /// The final state.
    pub fn last(&self) -> Option<GaussNewtonState> {
        self.states.last().copied()
    }
}

/// The layer: a config and its workspace.
pub struct GaussNewton<'m> {
    cfg: GaussNewtonConfig,
    work: &'m mut [f32],
}

/// Constants of one run, on the tape.
struct Consts {
    /// `[4, HW]`: rows `xn, yn, 1, 0` (normalised keyframe rays).
    rays: TensorId,
    /// `[4, HW]`: rows `0, 0, 0, 1`.
    e4: TensorId,
    ones_v: TensorId,
    ones_fhw: TensorId,
    ones_f: TensorId,
    /// The frames with non-finite values replaced by 0 (`select`, so the
    /// gradient still reaches the finite values).
    frames: TensorId,
    grad_x: TensorId,
    grad_y: TensorId,
    /// `[F, 1, H, W]`: NaN where a frame or one of its gradient images is
    /// not finite, 0 elsewhere. Sampling it with the photometric module's
    /// taps flags exactly the pixels that read a bad value.
    bad: TensorId,
}

impl<'m> GaussNewton<'m> {
    /// Workspace f32 `new` needs for `cfg`.
    pub fn memory_len(cfg: &GaussNewtonConfig) -> Result<usize, GaussNewtonError> {
        let hw = cfg.check()?;
        let six = 6 * cfg.frames;
        Ok((hw * cfg.frames.max(4)).max(six * six))
    }

    /// Takes the workspace (at least `memory_len` long).
    pub fn new(cfg: &GaussNewtonConfig, memory: &'m mut [f32]) -> Result<Self, GaussNewtonError> {
        let needed = Self::memory_len(cfg)?;
        if memory.len() < needed {
            return Err(GaussNewtonError::MemoryTooSmall { needed, got: memory.len() });
        }
        let (work, _) = memory.split_at_mut(needed);
        Ok(GaussNewton { cfg: *cfg, work })
    }

    pub fn config(&self) -> &GaussNewtonConfig {
        &self.cfg
    }

    /// Records `cfg.iterations` Gauss-Newton iterations on `tape`, starting
    /// from `inputs`. Fails without a usable result when a tape op fails
    /// (e.g. `NodesFull`, `ScratchFull`: size the tape with one run).
    pub fn run<const N: usize>(&mut self, tape: &mut Tape<'_, N>, cam: &Camera, inputs: &GaussNewtonInputs) -> Result<GaussNewtonOutput, GaussNewtonError> {
        let cfg = self.cfg;
        let hw = cfg.check()?;
        let f = cfg.frames;
        let ok = |v: f32| v.is_finite() && v > 0.0;
        if !(ok(cam.fx) && ok(cam.fy) && cam.cx.is_finite() && cam.cy.is_finite()) {
            return Err(GaussNewtonError::BadCamera);
        }
        let numel = |t: &Tape<'_, N>, id: TensorId| -> Result<usize, GaussNewtonError> { Ok(t.shape(id)?.numel()) };
        if inputs.prior_weight.map(|p| numel(tape, p)).transpose()?.is_some_and(|n| n != hw) {
            return Err(GaussNewtonError::ShapeMismatch);
        }
        if numel(tape, inputs.image_k)? != hw
            || tape.shape(inputs.frames)?.dims() != [f, 1, cfg.height, cfg.width]
            || numel(tape, inputs.gamma)? != f * hw
            || numel(tape, inputs.inv_depth)? != hw
            || tape.shape(inputs.pose)?.dims() != [f, 12]
        {
            return Err(GaussNewtonError::ShapeMismatch);
        }
        let c = self.constants(tape, cam, inputs.frames)?;
        let image_k = tape.reshape(inputs.image_k, Shape::vector(hw))?;
        let gamma = tape.reshape(inputs.gamma, Shape::matrix(f, hw))?;
        let rho = tape.reshape(inputs.inv_depth, Shape::vector(hw))?;
        let prior = match inputs.prior_weight {
            Some(p) => Some(Prior { weight: tape.reshape(p, Shape::vector(hw))?, mean: rho }),
            None => None,
        };
        let mut out = GaussNewtonOutput { states: heapless::Vec::new(), residuals: heapless::Vec::new() };
        let mut state = GaussNewtonState { pose: inputs.pose, inv_depth: rho };
        out.states.push(state).map_err(|_| GaussNewtonError::BadIterations)?;
        for _ in 0..cfg.iterations {
            let (next, r) = self.iteration(tape, cam, &c, image_k, gamma, prior, state)?;
            state = next;
            out.states.push(state).map_err(|_| GaussNewtonError::BadIterations)?;
            out.residuals.push(r).map_err(|_| GaussNewtonError::BadIterations)?;
        }
        Ok(out)
    }

    /// Copies the first `len` workspace values onto the tape as a constant.
    fn constant<const N: usize>(&mut self, tape: &mut Tape<'_, N>, shape: Shape, fill: impl Fn(&mut [f32])) -> Result<TensorId, GaussNewtonError> {
        let w = self.work.get_mut(..shape.numel()).ok_or(GaussNewtonError::Overflow)?;
        fill(w);
        Ok(tape.input(shape, w)?)
    }

    fn constants<const N: usize>(&mut self, tape: &mut Tape<'_, N>, cam: &Camera, frames: TensorId) -> Result<Consts, GaussNewtonError> {
        let cfg = self.cfg;
        let (h, w, f) = (cfg.height, cfg.width, cfg.frames);
        let hw = h * w;
        let rays = self.constant(tape, Shape::matrix(4, hw), |d| {
            for (k, v) in d.iter_mut().enumerate() {
                let (row, p) = (k / hw, k % hw);
                *v = match row {
                    0 => ((p % w) as f32 - cam.cx) / cam.fx,
                    1 => ((p / w) as f32 - cam.cy) / cam.fy,
                    2 => 1.0,
                    _ => 0.0,
                };
            }
        })?;
        let e4 = self.constant(tape, Shape::matrix(4, hw), |d| {
            for (k, v) in d.iter_mut().enumerate() {
                *v = if k / hw == 3 { 1.0 } else { 0.0 };
            }
        })?;
        let ones_v = self.constant(tape, Shape::vector(hw), |d| d.fill(1.0))?;
        let ones_fhw = self.constant(tape, Shape::matrix(f, hw), |d| d.fill(1.0))?;
        let ones_f = self.constant(tape, Shape::matrix(1, f), |d| d.fill(1.0))?;
        let shape = Shape::nchw(f, 1, h, w);
        let fhw = f * h * w;
        // Sanitised frames and the bad-value map: a NaN sampled anywhere,
        // even with weight 0, would make the coordinate gradient NaN.
        let ok = self.mask(tape, shape, |t, d| {
            for (o, v) in d.iter_mut().zip(t.value(frames)?) {
                *o = if v.is_finite() { 1.0 } else { 0.0 };
            }
            Ok(())
        })?;
        let bad = self.mask(tape, shape, |t, d| {
            for (o, &m) in d.iter_mut().zip(t.value(ok)?) {
                *o = if m != 0.0 { 0.0 } else { f32::NAN };
            }
            Ok(())
        })?;
        let frames_s = tape.select(frames, ok, 0.0)?;
        let mut grads = [None, None];
        for (axis, slot) in grads.iter_mut().enumerate() {
            let img = tape.value(frames)?;
            let d = self.work.get_mut(..fhw).ok_or(GaussNewtonError::Overflow)?;
            central_difference(img, f, h, w, axis == 1, d)?;
            let flags = tape.value_mut(bad)?;
            for (g, b) in d.iter_mut().zip(flags.iter_mut()) {
                if !g.is_finite() {
                    *g = 0.0;
                    *b = f32::NAN;
                }
            }
            *slot = Some(tape.input(shape, d)?);
        }
        let [Some(grad_x), Some(grad_y)] = grads else { return Err(GaussNewtonError::Tape(TapeError::Internal)) };
        Ok(Consts { rays, e4, ones_v, ones_fhw, ones_f, frames: frames_s, grad_x, grad_y, bad })
    }

    /// A mask input built by `rule(k)` for each of `len` entries.
    fn mask<const N: usize>(
        &mut self,
        tape: &mut Tape<'_, N>,
        shape: Shape,
        rule: impl Fn(&Tape<'_, N>, &mut [f32]) -> Result<(), TapeError>,
    ) -> Result<TensorId, GaussNewtonError> {
        let w = self.work.get_mut(..shape.numel()).ok_or(GaussNewtonError::Overflow)?;
        rule(tape, w)?;
        Ok(tape.input(shape, w)?)
    }

    /// One Gauss-Newton iteration from `s`; returns the next state and the
    /// residuals at `s`.
    #[allow(clippy::too_many_arguments)]
    fn iteration<const N: usize>(
        &mut self,
        t: &mut Tape<'_, N>,
        cam: &Camera,
        c: &Consts,
        image_k: TensorId,
        gamma: TensorId,
        prior: Option<Prior>,
        s: GaussNewtonState,
    ) -> Result<(GaussNewtonState, TensorId), GaussNewtonError> {
        let cfg = self.cfg;
        let (h, w, f) = (cfg.height, cfg.width, cfg.frames);
        let hw = h * w;
        let fhw = Shape::matrix(f, hw);
        let rho = s.inv_depth;

        // Inverse depth: valid where finite and > 0.
        let m_rho = self.mask(t, Shape::vector(hw), |t, d| {
            for (o, &r) in d.iter_mut().zip(t.value(rho)?) {
                *o = if r.is_finite() && r > 0.0 { 1.0 } else { 0.0 };
            }
            Ok(())
        })?;
        let rho_s = t.select(rho, m_rho, 1.0)?;
        let inv = t.div(c.ones_v, rho_s)?;

        // X_f = R_f (ray / rho) + t_f for every frame: row i of every pose
        // ([F, 4]) @ [4, HW], one product per coordinate.
        let q = t.mul(c.rays, inv)?;
        let q = t.add(q, c.e4)?;
        let rows = pose_rows(t, s.pose, f)?;
        let mut planes = [q; 6];
        for (i, &row) in rows.iter().enumerate() {
            planes[i] = t.matmul(row, q)?;
            planes[3 + i] = t.matmul(row, c.rays)?;
        }
        let [xx, yy, zz, rx, ry, rz] = planes;

        let min_depth = cfg.min_depth;
        let m_z = self.mask(t, fhw, |t, d| {
            let (z, mr) = (t.value(zz)?, t.value(m_rho)?);
            for (k, o) in d.iter_mut().enumerate() {
                let zk = z.get(k).copied().unwrap_or(f32::NAN);
                let ok = mr.get(k % hw).is_some_and(|&m| m != 0.0) && zk > min_depth;
                *o = if ok { 1.0 } else { 0.0 };
            }
            Ok(())
        })?;
        let z_s = t.select(zz, m_z, 1.0)?;
        let iz = t.div(c.ones_fhw, z_s)?;
        let x = t.mul(xx, iz)?;
        let y = t.mul(yy, iz)?;
        // p' directly in the [F, 1, HW] layout the coordinates need.
        let x3 = t.reshape(x, Shape::new(&[f, 1, hw])?)?;
        let y3 = t.reshape(y, Shape::new(&[f, 1, hw])?)?;
        let u3 = t.mul_scalar(x3, cam.fx)?;
        let u3 = t.add_scalar(u3, cam.cx)?;
        let v3 = t.mul_scalar(y3, cam.fy)?;
        let v3 = t.add_scalar(v3, cam.cy)?;
        let (u, v) = (u3, v3);

        // Sample the frames and their gradient images at p'.
        let uv = t.concat(&[u3, v3])?;
        let coords = t.reshape(uv, Shape::nchw(f, 2, h, w))?;
        let mut sampled = [None; 3];
        for (slot, img) in sampled.iter_mut().zip([c.frames, c.grad_x, c.grad_y]) {
            let smp = t.grid_sample(img, coords, SamplePadding::Border)?;
            *slot = Some(t.reshape(smp, fhw)?);
        }
        let [Some(i_s), Some(gx_s), Some(gy_s)] = sampled else { return Err(GaussNewtonError::Tape(TapeError::Internal)) };

        let (umax, vmax) = ((w - 1) as f32 + EDGE_SLACK, (h - 1) as f32 + EDGE_SLACK);
        let m = self.mask(t, fhw, |t, d| {
            let (mz, uu, vv, gm, is, gx, gy, ik) =
                (t.value(m_z)?, t.value(u)?, t.value(v)?, t.value(gamma)?, t.value(i_s)?, t.value(gx_s)?, t.value(gy_s)?, t.value(image_k)?);
            let bad = t.value(c.bad)?;
            for (k, o) in d.iter_mut().enumerate() {
                let at = |s: &[f32], i: usize| s.get(i).copied().unwrap_or(f32::NAN);
                let (pu, pv, g) = (at(uu, k), at(vv, k), at(gm, k));
                let ok = at(mz, k) != 0.0
                    && pu >= -EDGE_SLACK
                    && pu <= umax
                    && pv >= -EDGE_SLACK
                    && pv <= vmax
                    && g.is_finite()
                    && g > 0.0
                    && at(is, k).is_finite()
                    && at(gx, k).is_finite()
                    && at(gy, k).is_finite()
                    && at(ik, k % hw).is_finite()
                    && Taps::new(h, w, pu, pv, SamplePadding::Border).sample(bad.get((k / hw) * hw..(k / hw + 1) * hw).unwrap_or(&[])).is_finite();
                *o = if ok { 1.0 } else { 0.0 };
            }
            Ok(())
        })?;

        // Residuals and Jacobians (module docs; the photometric module's formulas).
        let gam = t.select(gamma, m, 1.0)?;
        let diff = t.sub(i_s, image_k)?;
        let r = t.div(diff, gam)?;
        let r = t.select(r, m, 0.0)?;
        let gxm = t.select(gx_s, m, 0.0)?;
        let gym = t.select(gy_s, m, 0.0)?;
        let gu = t.mul_scalar(gxm, cam.fx)?;
        let gu = t.div(gu, gam)?;
        let gv = t.mul_scalar(gym, cam.fy)?;
        let gv = t.div(gv, gam)?;
        let j0 = t.mul(gu, iz)?;
        let j1 = t.mul(gv, iz)?;
        let sx = t.mul(gu, x)?;
        let sy = t.mul(gv, y)?;
        let sxy = t.add(sx, sy)?;
        let j2 = t.mul(sxy, iz)?;
        let j2 = t.mul_scalar(j2, -1.0)?;
        let j3 = t.mul(sxy, y)?;
        let j3 = t.add(j3, gv)?;
        let j3 = t.mul_scalar(j3, -1.0)?;
        let j4 = t.mul(sxy, x)?;
        let j4 = t.add(j4, gu)?;
        let j5a = t.mul(gv, x)?;
        let j5b = t.mul(gu, y)?;
        let j5 = t.sub(j5a, j5b)?;
        // d X_f / d rho = -R_f ray / rho^2.
        let d0 = t.mul(j0, rx)?;
        let d1 = t.mul(j1, ry)?;
        let d2 = t.mul(j2, rz)?;
        let d01 = t.add(d0, d1)?;
        let dsum = t.add(d01, d2)?;
        let inv2 = t.square(inv)?;
        let inv2 = t.mul_scalar(inv2, -1.0)?;
        let j6 = t.mul(dsum, inv2)?;

        // Depth block (diagonal) and depth gradient.
        let j6sq = t.square(j6)?;
        let hdd = t.matmul(c.ones_f, j6sq)?;
        let mut hdd = t.reshape(hdd, Shape::vector(hw))?;
        let j6r = t.mul(j6, r)?;
        let gd = t.matmul(c.ones_f, j6r)?;
        let mut gd = t.reshape(gd, Shape::vector(hw))?;
        if let Some(p) = prior {
            // w (rho - rho_0)^2: Hessian w, gradient w (rho - rho_0), on
            // pixels with a valid inverse depth only.
            let wgt = t.select(p.weight, m_rho, 0.0)?;
            hdd = t.add(hdd, wgt)?;
            let dev = t.sub(rho, p.mean)?;
            let dev = t.select(dev, m_rho, 0.0)?;
            let dev = t.mul(dev, wgt)?;
            gd = t.add(gd, dev)?;
        }
        let hdd = t.mul_scalar(hdd, 1.0 + cfg.lambda)?;
        let hdd = t.add_scalar(hdd, cfg.epsilon)?;

        // The Jacobian stack [8, F, HW] (J_0..J_5, depth, residual), the
        // fused Schur reduction [S | g] and the reduced pose system.
        let mut parts = [r; 8];
        for (o, &p) in parts.iter_mut().zip(&[j0, j1, j2, j3, j4, j5, j6, r]) {
            *o = t.reshape(p, Shape::new(&[1, f, hw])?)?;
        }
        let first = t.concat(&parts[..4])?;
        let second = t.concat(&parts[4..])?;
        let jac = t.concat(&[first, second])?;
        let six = 6 * f;
        let reduced = t.schur_reduce(jac, hdd, gd, f, cfg.lambda, cfg.epsilon)?;
        let schur = t.slice_channels(reduced, 0, six)?;
        let g_red = t.slice_channels(reduced, six, 1)?;
        let rhs = t.mul_scalar(g_red, -1.0)?;
        let dx = t.solve(schur, rhs)?;

        // Back-substitution for the depths.
        let back = t.back_substitute(jac, hdd, gd, dx, f)?;
        let rho_next = t.add(rho, back)?;

        // Pose update T <- exp(xi^) T.
        let xi = t.reshape(dx, Shape::matrix(6, f))?;
        let xi = t.transpose(xi)?;
        let pose_next = t.se3_left_update(xi, s.pose)?;
        Ok((GaussNewtonState { pose: pose_next, inv_depth: rho_next }, r))
    }
}

/// The inverse-depth prior: weights and the initial inverse depth.
#[derive(Clone, Copy)]
struct Prior {
    weight: TensorId,
    mean: TensorId,
}

/// Row `i` (0, 1, 2) of every pose `[F, 12]` as three `[F, 4]` matrices.
fn pose_rows<const N: usize>(t: &mut Tape<'_, N>, pose: TensorId, f: usize) -> Result<[TensorId; 3], GaussNewtonError> {
    let p3 = t.reshape(pose, Shape::new(&[f, 3, 4])?)?;
    let mut out = [p3; 3];
    for (i, o) in out.iter_mut().enumerate() {
        let s = t.slice_channels(p3, i, 1)?;
        *o = t.reshape(s, Shape::matrix(f, 4))?;
    }
    Ok(out)
}

/// Central-difference gradient of `f` planes `h x w` along x (`vertical =
/// false`) or y, clamped at the border (module docs), into `out`.
pub fn central_difference(img: &[f32], f: usize, h: usize, w: usize, vertical: bool, out: &mut [f32]) -> Result<(), GaussNewtonError> {
    let hw = h * w;
    if img.len() != f * hw || out.len() != f * hw || hw == 0 {
        return Err(GaussNewtonError::ShapeMismatch);
    }
    for (plane, o) in img.chunks_exact(hw).zip(out.chunks_exact_mut(hw)) {
        for (k, d) in o.iter_mut().enumerate() {
            let (row, col) = (k / w, k % w);
            let (a, b) = if vertical {
                ((row + 1).min(h - 1) * w + col, row.saturating_sub(1) * w + col)
            } else {
                (row * w + (col + 1).min(w - 1), row * w + col.saturating_sub(1))
            };
            let at = |i: usize| plane.get(i).copied().unwrap_or(f32::NAN);
            *d = (at(a) - at(b)) * 0.5;
        }
    }
    Ok(())
}
