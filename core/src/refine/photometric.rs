//! Uncertainty-weighted photometric residuals between a keyframe and a frame
//! (METHOD.md step 11), with what the Gauss-Newton layer (step 12) needs:
//! per-pixel Jacobians of the residual with respect to a pose increment and
//! to the pixel's inverse depth, and the backward of the Laplacian NLL.
//!
//! Plain slice kernels: slices in, slices out, no tape, no allocation.
//!
//! # The warp
//!
//! Camera `K = (fx, fy, cx, cy)` (pixel coordinates, pixel centres at
//! integers, as `grid_sample(align_corners=True)`). Pose of the keyframe in
//! frame t: row-major `[R | t]`, 12 f32, `X_t = R X_k + t`. For keyframe pixel
//! `p = (u, v)` with inverse depth `rho > 0`:
//!
//! `f = ((u - cx) / fx, (v - cy) / fy, 1)`, `X_k = f / rho`,
//! `X_t = R X_k + t = (X, Y, Z)`, `p' = (fx X / Z + cx, fy Y / Z + cy)`.
//!
//! Image t is sampled at `p'` bilinearly with border padding
//! ([`crate::kernels::sample::Taps`]). Every multiply-add here is `a * b + c`
//! (two roundings, never fused); sums run left to right in the order written.
//!
//! # The residual and the loss
//!
//! Per keyframe pixel `p` and channel `c`:
//! `r_c(p) = (I_t,c(p') - I_k,c(p)) / Gamma_c(p)`.
//!
//! `Gamma` (FlowNet's photometric uncertainty `Gamma_t`, METHOD.md step 1) is
//! indexed by the KEYFRAME pixel `p`, not by `p'`: FlowNet predicts it with
//! the flow `F(k, t)`, which lives on the keyframe grid, and a residual is
//! defined at `p`. So `Gamma` is a per-residual weight that does not move with
//! the pose or depth (no sampling, no gradient through the warp). It has one
//! plane shared by all channels or one plane per channel ([`GammaLayout`]).
//!
//! Loss ([`laplacian_nll`]): the MEAN over valid (pixel, channel) terms of
//! `|r_c(p)| + log Gamma_c(p)`, i.e. `|I_hat - I| / Gamma + log Gamma`
//! (PyTorch's `.mean()` over the masked entries). Sums are f32, row-major
//! over pixels then channels; the count is `valid pixels * C`.
//!
//! # Masks ([`PixelStatus`])
//!
//! A pixel is valid unless, checked in this order: its inverse depth is not
//! finite or not `> 0`; `Z <= min_depth` (behind or too close to camera t, NaN
//! pose included); `p'` is not finite or outside `[0, W - 1] x [0, H - 1]`
//! grown by [`EDGE_SLACK`];
//! some value it reads or writes is not finite or `Gamma <= 0` (NaN images,
//! NaN Gamma, overflow). Invalid pixels get residual 0, Jacobian 0, and add
//! nothing to the loss or to any gradient: NaN inputs never reach an output.
//!
//! # The pose increment (what the Jacobians differentiate)
//!
//! `T(xi) = exp(xi^) T` (LEFT-multiplied increment, applied in frame t), with
//! `xi = (v, w)`, TRANSLATION FIRST, and `xi^ = [[w]x, v; 0, 0]`. Only the
//! derivative at `xi = 0` is taken, where `exp(xi^) = I + xi^ + O(|xi|^2)` for
//! any SE(3) exp, so the Jacobians do not depend on how the exp map is
//! written: `dX_t/dv = I`, `dX_t/dw = -[X_t]x`. With `x = X / Z`, `y = Y / Z`:
//!
//! `du'/dxi = (fx/Z, 0, -fx x/Z, -fx x y, fx (1 + x^2), -fx y)`,
//! `dv'/dxi = (0, fy/Z, -fy y/Z, -fy (1 + y^2), fy x y, fy x)` (as DSO),
//! `dX_t/drho = -R f / rho^2`.
//!
//! The residual Jacobian is `J_c = (g_c . dp'/d.) / Gamma_c(p)` with
//! `g_c = (d I_t,c / du, d I_t,c / dv)` at `p'`, the bilinear sampler's
//! coordinate gradient (the gradient of the bilinear surface, constant within
//! a cell; at exactly `u' = 0` or `W - 1` the border clip makes it 0, as in
//! PyTorch).
//!
//! Second derivatives (what a tape backward through a Gauss-Newton step would
//! need) are not provided here.

use crate::kernels::sample::{SamplePadding, Taps};

/// Camera intrinsics in pixels.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Camera {
    /// Focal length along x (pixels), finite and > 0.
    pub fx: f32,
    /// Focal length along y (pixels), finite and > 0.
    pub fy: f32,
    /// Principal point x (pixels), finite.
    pub cx: f32,
    /// Principal point y (pixels), finite.
    pub cy: f32,
}

/// Pose of the keyframe in frame t, row-major `[R | t]`: `X_t = R X_k + t`.
/// Entry `(i, j)` of `R` is `pose[4 i + j]`, `t_i` is `pose[4 i + 3]`.
pub type Pose = [f32; 12];

/// How far (pixels) `p'` may lie outside `[0, W - 1] x [0, H - 1]` and still
/// count as inside: f32 rounding carries the identity warp of an edge pixel
/// an ulp or so outside, and that pixel should keep its residual. Border
/// padding reads the edge there (coordinate gradient 0 across the edge).
pub const EDGE_SLACK: f32 = 1e-3;

/// Number of Jacobian entries per residual: 6 pose-increment (v, w) + 1 inverse depth.
pub const JACOBIAN_LEN: usize = 7;

/// How `Gamma` is laid out.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum GammaLayout {
    /// One `H x W` plane, shared by every channel.
    Shared,
    /// `C` planes `[C, H, W]`, one per image channel.
    PerChannel,
}

/// Shapes and thresholds of one keyframe/frame pair.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PhotometricParams {
    /// Image channels `C` (1 gray, 3 RGB, ...).
    pub channels: usize,
    /// Image height `H` (both images, and the inverse depth and Gamma planes).
    pub height: usize,
    /// Image width `W`.
    pub width: usize,
    /// Layout of `Gamma`.
    pub gamma: GammaLayout,
    /// A point with `Z <= min_depth` in frame t is masked (`BehindCamera`);
    /// finite and `>= 0`, in the units of `1 / rho`.
    pub min_depth: f32,
}

/// Why a pixel was left out (`Valid` when it was not).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u8)]
pub enum PixelStatus {
    /// The pixel has a residual.
    Valid = 0,
    /// Its inverse depth is not finite or not `> 0`.
    BadInverseDepth = 1,
    /// `Z <= min_depth` in frame t (or `Z` is NaN).
    BehindCamera = 2,
    /// `p'` is outside `[0, W - 1] x [0, H - 1]` (or not finite).
    OutsideImage = 3,
    /// An image value, Gamma (not finite or `<= 0`) or a result is not finite.
    BadValue = 4,
}

/// Why a call was refused (nothing is written then).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PhotometricError {
    /// A size is zero.
    ZeroSize,
    /// A size product overflows `usize`.
    Overflow,
    /// A slice does not have the length the shapes imply.
    LengthMismatch,
    /// `fx` or `fy` is not finite and `> 0`, or `cx`, `cy` is not finite.
    BadCamera,
    /// `min_depth` is not finite and `>= 0`.
    BadMinDepth,
}

/// Slice lengths implied by [`PhotometricParams`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Lengths {
    /// `H * W`: inverse depth, status.
    pub pixels: usize,
    /// `C * H * W`: each image, the residuals.
    pub image: usize,
    /// `H * W` or `C * H * W`.
    pub gamma: usize,
    /// `C * H * W * 7`: the Jacobians.
    pub jacobian: usize,
}

impl PhotometricParams {
    /// Lengths of every slice the kernels take (and checks the thresholds).
    pub fn lengths(&self) -> Result<Lengths, PhotometricError> {
        if self.channels == 0 || self.height == 0 || self.width == 0 {
            return Err(PhotometricError::ZeroSize);
        }
        if !(self.min_depth.is_finite() && self.min_depth >= 0.0) {
            return Err(PhotometricError::BadMinDepth);
        }
        let pixels = self.height.checked_mul(self.width).ok_or(PhotometricError::Overflow)?;
        let image = pixels.checked_mul(self.channels).ok_or(PhotometricError::Overflow)?;
        let jacobian = image.checked_mul(JACOBIAN_LEN).ok_or(PhotometricError::Overflow)?;
        let gamma = match self.gamma {
            GammaLayout::Shared => pixels,
            GammaLayout::PerChannel => image,
        };
        Ok(Lengths { pixels, image, gamma, jacobian })
    }
}

impl Camera {
    fn check(&self) -> Result<(), PhotometricError> {
        let focal_ok = |f: f32| f.is_finite() && f > 0.0;
        if focal_ok(self.fx) && focal_ok(self.fy) && self.cx.is_finite() && self.cy.is_finite() {
            Ok(())
        } else {
            Err(PhotometricError::BadCamera)
        }
    }
}

/// The keyframe image, frame t's image, the keyframe inverse depth and Gamma.
#[derive(Clone, Copy, Debug)]
pub struct PhotometricInputs<'a> {
    /// `I_k`, `[C, H, W]`.
    pub image_k: &'a [f32],
    /// `I_t`, `[C, H, W]`.
    pub image_t: &'a [f32],
    /// `rho`, `[H, W]`, on the keyframe grid.
    pub inv_depth: &'a [f32],
    /// `Gamma`, on the keyframe grid, laid out as [`PhotometricParams::gamma`].
    pub gamma: &'a [f32],
}

impl PhotometricInputs<'_> {
    fn check(&self, l: &Lengths) -> Result<(), PhotometricError> {
        if self.image_k.len() != l.image || self.image_t.len() != l.image || self.inv_depth.len() != l.pixels || self.gamma.len() != l.gamma {
            return Err(PhotometricError::LengthMismatch);
        }
        Ok(())
    }
}

/// One keyframe pixel carried into frame t, with the derivatives of `p'`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WarpedPoint {
    /// `X_t = R X_k + t`.
    pub point: [f32; 3],
    /// `p' = (u', v')`, pixels in frame t.
    pub uv: [f32; 2],
    /// `d u' / d xi` and `d v' / d xi` at `xi = 0` (module docs: `(v, w)`, left increment).
    pub duv_dxi: [[f32; 6]; 2],
    /// `d u' / d rho` and `d v' / d rho`.
    pub duv_drho: [f32; 2],
}

/// Carries keyframe pixel `(u, v)` with inverse depth `rho` into frame t.
///
/// Fails with `BadInverseDepth` (rho not finite or `<= 0`) or `BehindCamera`
/// (`Z <= min_depth` or NaN). Does not check image bounds; the derivatives
/// are finite whenever it succeeds with finite camera and pose (except on
/// overflow). The camera is not validated here (the slice kernels do it).
pub fn warp_point(cam: &Camera, pose: &Pose, u: f32, v: f32, rho: f32, min_depth: f32) -> Result<WarpedPoint, PixelStatus> {
    if !(rho.is_finite() && rho > 0.0) {
        return Err(PixelStatus::BadInverseDepth);
    }
    let f = [(u - cam.cx) / cam.fx, (v - cam.cy) / cam.fy, 1.0];
    let xk = [f[0] / rho, f[1] / rho, f[2] / rho];
    let row = |i: usize, a: &[f32; 3]| pose[4 * i] * a[0] + pose[4 * i + 1] * a[1] + pose[4 * i + 2] * a[2];
    let p = [row(0, &xk) + pose[3], row(1, &xk) + pose[7], row(2, &xk) + pose[11]];
    let z = p[2];
    // Written negated so that a NaN depth is masked too.
    #[allow(clippy::neg_cmp_op_on_partial_ord)]
    if !(z > min_depth) {
        return Err(PixelStatus::BehindCamera);
    }
    let (x, y) = (p[0] / z, p[1] / z);
    let uv = [cam.fx * x + cam.cx, cam.fy * y + cam.cy];
    // d p' / d X_t = [[fx/Z, 0, -fx x/Z], [0, fy/Z, -fy y/Z]].
    let (ax, ay) = (cam.fx / z, cam.fy / z);
    let duv_dxi = [
        [ax, 0.0, -(ax * x), -(cam.fx * x * y), cam.fx * (1.0 + x * x), -(cam.fx * y)],
        [0.0, ay, -(ay * y), -(cam.fy * (1.0 + y * y)), cam.fy * x * y, cam.fy * x],
    ];
    // d X_t / d rho = -R f / rho^2.
    let rho2 = rho * rho;
    let d = [-(row(0, &f) / rho2), -(row(1, &f) / rho2), -(row(2, &f) / rho2)];
    let duv_drho = [ax * d[0] - ax * x * d[2], ay * d[1] - ay * y * d[2]];
    Ok(WarpedPoint { point: p, uv, duv_dxi, duv_drho })
}

/// Everything one valid pixel needs, resolved once.
struct Pixel {
    warp: WarpedPoint,
    taps: Taps,
}

/// The shared context of one call: shapes, camera, pose and inputs, all checked.
struct Pair<'a> {
    p: PhotometricParams,
    l: Lengths,
    cam: Camera,
    pose: Pose,
    inp: PhotometricInputs<'a>,
}

impl<'a> Pair<'a> {
    fn new(p: &PhotometricParams, cam: &Camera, pose: &Pose, inp: &PhotometricInputs<'a>) -> Result<Self, PhotometricError> {
        let l = p.lengths()?;
        cam.check()?;
        inp.check(&l)?;
        Ok(Pair { p: *p, l, cam: *cam, pose: *pose, inp: *inp })
    }

    fn gamma_index(&self, c: usize, k: usize) -> usize {
        match self.p.gamma {
            GammaLayout::Shared => k,
            GammaLayout::PerChannel => c * self.l.pixels + k,
        }
    }

    /// Image t's plane of channel `c`.
    fn plane_t(&self, c: usize) -> &'a [f32] {
        let hw = self.l.pixels;
        self.inp.image_t.get(c * hw..(c + 1) * hw).unwrap_or(&[])
    }

    /// Channel `c` at pixel `k`: `(I_k, I_t(p'), Gamma, d I_t / d u', d I_t / d v')`.
    fn channel(&self, px: &Pixel, c: usize, k: usize) -> (f32, f32, f32, f32, f32) {
        let hw = self.l.pixels;
        let ik = self.inp.image_k.get(c * hw + k).copied().unwrap_or(f32::NAN);
        let gamma = self.inp.gamma.get(self.gamma_index(c, k)).copied().unwrap_or(f32::NAN);
        let plane = self.plane_t(c);
        let s = px.taps.sample(plane);
        let (gx, gy) = px.taps.coord_grad(plane, 1.0);
        let (gx, gy) = px.taps.finish_coord_grad(gx, gy);
        (ik, s, gamma, gx, gy)
    }

    /// Classifies pixel `k`; a `Valid` pixel has finite values, gradients,
    /// residuals and Jacobians in every channel, and `Gamma > 0`.
    fn pixel(&self, k: usize) -> Result<Pixel, PixelStatus> {
        let (w, h) = (self.p.width, self.p.height);
        let (u, v) = ((k % w) as f32, (k / w) as f32);
        let rho = self.inp.inv_depth.get(k).copied().unwrap_or(f32::NAN);
        let warp = warp_point(&self.cam, &self.pose, u, v, rho, self.p.min_depth)?;
        let [pu, pv] = warp.uv;
        let (umax, vmax) = ((w - 1) as f32 + EDGE_SLACK, (h - 1) as f32 + EDGE_SLACK);
        if !(pu >= -EDGE_SLACK && pu <= umax && pv >= -EDGE_SLACK && pv <= vmax) {
            return Err(PixelStatus::OutsideImage);
        }
        let finite = warp.duv_dxi[0].iter().chain(&warp.duv_dxi[1]).chain(&warp.duv_drho).all(|d| d.is_finite());
        if !finite {
            return Err(PixelStatus::BadValue);
        }
        let px = Pixel { warp, taps: Taps::new(h, w, pu, pv, SamplePadding::Border) };
        for c in 0..self.p.channels {
            let (ik, s, gamma, gx, gy) = self.channel(&px, c, k);
            if !(ik.is_finite() && s.is_finite() && gx.is_finite() && gy.is_finite() && gamma.is_finite() && gamma > 0.0) {
                return Err(PixelStatus::BadValue);
            }
            let r = (s - ik) / gamma;
            let j = jacobian(&px.warp, gx, gy, gamma);
            // (log Gamma is finite for any finite Gamma > 0, subnormals included.)
            if !(r.is_finite() && j.iter().all(|v| v.is_finite())) {
                return Err(PixelStatus::BadValue);
            }
        }
        Ok(px)
    }
}

/// `(g . dp'/dxi, g . dp'/drho) / gamma` for image gradient `g = (gx, gy)`.
fn jacobian(warp: &WarpedPoint, gx: f32, gy: f32, gamma: f32) -> [f32; JACOBIAN_LEN] {
    let mut j = [0.0; JACOBIAN_LEN];
    for (i, out) in j.iter_mut().take(6).enumerate() {
        *out = (gx * warp.duv_dxi[0][i] + gy * warp.duv_dxi[1][i]) / gamma;
    }
    j[6] = (gx * warp.duv_drho[0] + gy * warp.duv_drho[1]) / gamma;
    j
}

/// Per-pixel residuals `r_c(p)` (`[C, H, W]`), the status of each keyframe
/// pixel (`[H, W]`) and, if asked, the residual Jacobians
/// (`[C, H, W, 7]`: entry `((c * H * W + k) * 7 + j)`, `j < 6` the pose
/// increment `(v, w)`, `j = 6` the pixel's own inverse depth; the Jacobian of
/// `r_c(p)` with respect to any other pixel's inverse depth is 0).
/// Returns the number of valid pixels. Invalid pixels get 0 everywhere.
pub fn photometric_residuals(
    params: &PhotometricParams,
    cam: &Camera,
    pose: &Pose,
    inputs: &PhotometricInputs,
    residuals: &mut [f32],
    status: &mut [PixelStatus],
    mut jacobians: Option<&mut [f32]>,
) -> Result<usize, PhotometricError> {
    let pair = Pair::new(params, cam, pose, inputs)?;
    let l = pair.l;
    if residuals.len() != l.image || status.len() != l.pixels || jacobians.as_ref().is_some_and(|j| j.len() != l.jacobian) {
        return Err(PhotometricError::LengthMismatch);
    }
    let mut valid = 0;
    for (k, st) in status.iter_mut().enumerate() {
        let px = pair.pixel(k);
        *st = match &px {
            Ok(_) => PixelStatus::Valid,
            Err(s) => *s,
        };
        for c in 0..params.channels {
            let i = c * l.pixels + k;
            let (r, j) = match &px {
                Ok(px) => {
                    let (ik, s, gamma, gx, gy) = pair.channel(px, c, k);
                    ((s - ik) / gamma, jacobian(&px.warp, gx, gy, gamma))
                }
                Err(_) => (0.0, [0.0; JACOBIAN_LEN]),
            };
            if let Some(out) = residuals.get_mut(i) {
                *out = r;
            }
            if let Some(out) = jacobians.as_deref_mut().and_then(|js| js.get_mut(i * JACOBIAN_LEN..(i + 1) * JACOBIAN_LEN)) {
                out.copy_from_slice(&j);
            }
        }
        if px.is_ok() {
            valid += 1;
        }
    }
    Ok(valid)
}

/// The value of the Laplacian NLL.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct NllValue {
    /// Mean of `|r| + log Gamma` over valid (pixel, channel) terms; 0 when none is valid.
    pub mean: f32,
    /// Their sum (f32, row-major over pixels then channels).
    pub sum: f32,
    /// Valid keyframe pixels (terms = `valid_pixels * C`).
    pub valid_pixels: usize,
}

/// The Laplacian NLL `mean(|I_t(p') - I_k(p)| / Gamma + log Gamma)` over the
/// valid (pixel, channel) terms (module docs).
pub fn laplacian_nll(params: &PhotometricParams, cam: &Camera, pose: &Pose, inputs: &PhotometricInputs) -> Result<NllValue, PhotometricError> {
    let pair = Pair::new(params, cam, pose, inputs)?;
    let (mut sum, mut valid) = (0.0f32, 0usize);
    for k in 0..pair.l.pixels {
        if let Ok(px) = pair.pixel(k) {
            valid += 1;
            for c in 0..params.channels {
                let (ik, s, gamma, _, _) = pair.channel(&px, c, k);
                sum += libm::fabsf((s - ik) / gamma) + libm::logf(gamma);
            }
        }
    }
    let terms = valid * params.channels;
    let mean = if terms == 0 { 0.0 } else { sum / terms as f32 };
    Ok(NllValue { mean, sum, valid_pixels: valid })
}

/// Where [`laplacian_nll_backward`] adds its gradients; `None` skips one.
/// Gradients are ADDED to what the slices hold (shapes as the inputs).
#[derive(Debug, Default)]
pub struct NllGradients<'a> {
    /// `d L / d I_t`, `[C, H, W]` (through the bilinear sampling).
    pub image_t: Option<&'a mut [f32]>,
    /// `d L / d I_k`, `[C, H, W]`.
    pub image_k: Option<&'a mut [f32]>,
    /// `d L / d rho`, `[H, W]`.
    pub inv_depth: Option<&'a mut [f32]>,
    /// `d L / d Gamma`, laid out as Gamma.
    pub gamma: Option<&'a mut [f32]>,
    /// `d L / d xi` at `xi = 0` (module docs: `(v, w)`, left increment).
    pub pose: Option<&'a mut [f32; 6]>,
}

/// Adds `d_loss * d L / d (...)` of [`laplacian_nll`]'s mean to `grads`.
///
/// The mask and the count are held fixed (they are piecewise constant);
/// `d |x| / d x` at `x = 0` is 0 (as PyTorch). Per valid pixel, in row-major
/// order: channels in order; the pose gradient is summed in that order.
/// Returns the forward value as a by-product.
pub fn laplacian_nll_backward(
    params: &PhotometricParams,
    cam: &Camera,
    pose: &Pose,
    inputs: &PhotometricInputs,
    d_loss: f32,
    grads: NllGradients,
) -> Result<NllValue, PhotometricError> {
    let pair = Pair::new(params, cam, pose, inputs)?;
    let l = pair.l;
    let NllGradients { mut image_t, mut image_k, mut inv_depth, mut gamma, pose: mut d_pose } = grads;
    if image_t.as_ref().is_some_and(|g| g.len() != l.image)
        || image_k.as_ref().is_some_and(|g| g.len() != l.image)
        || inv_depth.as_ref().is_some_and(|g| g.len() != l.pixels)
        || gamma.as_ref().is_some_and(|g| g.len() != l.gamma)
    {
        return Err(PhotometricError::LengthMismatch);
    }
    let valid = (0..l.pixels).filter(|&k| pair.pixel(k).is_ok()).count();
    let terms = valid * params.channels;
    if terms == 0 {
        return Ok(NllValue { mean: 0.0, sum: 0.0, valid_pixels: 0 });
    }
    let scale = d_loss / terms as f32;
    let mut sum = 0.0f32;
    for k in 0..l.pixels {
        let Ok(px) = pair.pixel(k) else { continue };
        let (mut gu, mut gv) = (0.0f32, 0.0f32);
        for c in 0..params.channels {
            let (ik, s, g, _, _) = pair.channel(&px, c, k);
            let r = (s - ik) / g;
            sum += libm::fabsf(r) + libm::logf(g);
            let sign = if r > 0.0 {
                1.0
            } else if r < 0.0 {
                -1.0
            } else {
                0.0
            };
            // d L / d I_t(p') for this channel.
            let ds = scale * sign / g;
            let i = c * l.pixels + k;
            if let Some(d) = image_t.as_deref_mut().and_then(|d| d.get_mut(c * l.pixels..(c + 1) * l.pixels)) {
                px.taps.scatter(d, ds);
            }
            if let Some(d) = image_k.as_deref_mut().and_then(|d| d.get_mut(i)) {
                *d -= ds;
            }
            if let Some(d) = gamma.as_deref_mut().and_then(|d| d.get_mut(pair.gamma_index(c, k))) {
                *d += scale * (1.0 - libm::fabsf(r)) / g;
            }
            let (cu, cv) = px.taps.coord_grad(pair.plane_t(c), ds);
            gu += cu;
            gv += cv;
        }
        let (gu, gv) = px.taps.finish_coord_grad(gu, gv);
        let w = &px.warp;
        if let Some(d) = inv_depth.as_deref_mut().and_then(|d| d.get_mut(k)) {
            *d += gu * w.duv_drho[0] + gv * w.duv_drho[1];
        }
        if let Some(d) = d_pose.as_deref_mut() {
            for (i, out) in d.iter_mut().enumerate() {
                *out += gu * w.duv_dxi[0][i] + gv * w.duv_dxi[1][i];
            }
        }
    }
    Ok(NllValue { mean: sum / terms as f32, sum, valid_pixels: valid })
}

#[cfg(test)]
// Negated comparisons keep NaN out as in the kernels; index loops mirror the formulas.
#[allow(clippy::neg_cmp_op_on_partial_ord, clippy::needless_range_loop)]
mod tests {
    use super::*;
    use crate::kernels::im2col::testutil::*;

    #[allow(dead_code)]
    mod rigid {
        include!("../../tests/common/rigid_f64.rs");
    }

    /// `exp(xi^) T` in f64, `xi = (v, w)`.
    pub(crate) fn left_increment(xi: &[f64], pose: &[f64; 12]) -> [f64; 12] {
        let mut x = [0.0; 6];
        x.copy_from_slice(&xi[..6]);
        rigid::compose(&rigid::exp_se3(&x), pose)
    }

    /// Everything of one problem in f64.
    struct Problem {
        p: PhotometricParams,
        cam: [f64; 4],
        pose: [f64; 12],
        ik: Vec<f64>,
        it: Vec<f64>,
        rho: Vec<f64>,
        gamma: Vec<f64>,
    }

    /// Residuals (NaN where invalid) written independently in f64: explicit
    /// matrices, clamped bilinear reads.
    fn reference(pr: &Problem, xi: &[f64], rho: &[f64], it: &[f64], gamma: &[f64]) -> (Vec<f64>, Vec<f64>) {
        let (c, h, w) = (pr.p.channels, pr.p.height, pr.p.width);
        let hw = h * w;
        let t = left_increment(xi, &pr.pose);
        let [fx, fy, cx, cy] = pr.cam;
        let mut res = vec![f64::NAN; c * hw];
        let mut log_gamma = vec![f64::NAN; c * hw];
        for k in 0..hw {
            let (u, v) = ((k % w) as f64, (k / w) as f64);
            let r = rho[k];
            if !(r > 0.0) {
                continue;
            }
            let xk = [(u - cx) / fx / r, (v - cy) / fy / r, 1.0 / r];
            let xt: Vec<f64> = (0..3).map(|i| t[4 * i] * xk[0] + t[4 * i + 1] * xk[1] + t[4 * i + 2] * xk[2] + t[4 * i + 3]).collect();
            if !(xt[2] > pr.p.min_depth as f64) {
                continue;
            }
            let (pu, pv) = (fx * xt[0] / xt[2] + cx, fy * xt[1] / xt[2] + cy);
            let slack = EDGE_SLACK as f64;
            if !(pu >= -slack && pu <= (w - 1) as f64 + slack && pv >= -slack && pv <= (h - 1) as f64 + slack) {
                continue;
            }
            let (pu, pv) = (pu.clamp(0.0, (w - 1) as f64), pv.clamp(0.0, (h - 1) as f64));
            let (u0, v0) = (pu.floor(), pv.floor());
            let (a, b) = (pu - u0, pv - v0);
            for ch in 0..c {
                let at = |y: f64, x: f64| it[ch * hw + (y.min((h - 1) as f64) as usize) * w + x.min((w - 1) as f64) as usize];
                let s = (1.0 - b) * ((1.0 - a) * at(v0, u0) + a * at(v0, u0 + 1.0)) + b * ((1.0 - a) * at(v0 + 1.0, u0) + a * at(v0 + 1.0, u0 + 1.0));
                let g = match pr.p.gamma {
                    GammaLayout::Shared => gamma[k],
                    GammaLayout::PerChannel => gamma[ch * hw + k],
                };
                res[ch * hw + k] = (s - pr.ik[ch * hw + k]) / g;
                log_gamma[ch * hw + k] = libm::log(g);
            }
        }
        (res, log_gamma)
    }

    fn nll(pr: &Problem, xi: &[f64], rho: &[f64], it: &[f64], gamma: &[f64]) -> f64 {
        let (r, lg) = reference(pr, xi, rho, it, gamma);
        let terms: Vec<f64> = r.iter().zip(&lg).filter(|(r, _)| !r.is_nan()).map(|(r, l)| r.abs() + l).collect();
        terms.iter().sum::<f64>() / terms.len() as f64
    }

    fn narrow(x: &[f64]) -> Vec<f32> {
        x.iter().map(|&v| v as f32).collect()
    }

    /// A random textured problem whose pose moves some pixels out of the image.
    fn problem(c: usize, gamma: GammaLayout, seed: u64) -> Problem {
        let (h, w) = (8, 10);
        let p = PhotometricParams { channels: c, height: h, width: w, gamma, min_depth: 1e-3 };
        let l = p.lengths().unwrap();
        let base = [1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0];
        let pose = left_increment(&[0.12, -0.06, 0.09, 0.03, -0.05, 0.02], &base);
        // Round the pose to f32 so that both sides start from the same numbers.
        let pose: Vec<f64> = pose.iter().map(|&v| v as f32 as f64).collect();
        Problem {
            p,
            cam: [9.0, 8.5, 4.5, 3.5],
            pose: pose.try_into().unwrap(),
            ik: wide(&random(l.image, seed, 0.0, 1.0)),
            it: wide(&random(l.image, seed + 1, 0.0, 1.0)),
            rho: wide(&random(l.pixels, seed + 2, 0.3, 0.6)),
            gamma: wide(&random(l.gamma, seed + 3, 0.2, 1.0)),
        }
    }

    struct F32 {
        cam: Camera,
        pose: Pose,
        ik: Vec<f32>,
        it: Vec<f32>,
        rho: Vec<f32>,
        gamma: Vec<f32>,
    }

    fn f32s(pr: &Problem) -> F32 {
        F32 {
            cam: Camera { fx: pr.cam[0] as f32, fy: pr.cam[1] as f32, cx: pr.cam[2] as f32, cy: pr.cam[3] as f32 },
            pose: narrow(&pr.pose).try_into().unwrap(),
            ik: narrow(&pr.ik),
            it: narrow(&pr.it),
            rho: narrow(&pr.rho),
            gamma: narrow(&pr.gamma),
        }
    }

    impl F32 {
        fn inputs(&self) -> PhotometricInputs<'_> {
            PhotometricInputs { image_k: &self.ik, image_t: &self.it, inv_depth: &self.rho, gamma: &self.gamma }
        }
    }

    /// Whether `p'` of pixel `k` is at least `margin` from every integer (away
    /// from the kinks of bilinear sampling, where differences are one-sided).
    fn away_from_kinks(f: &F32, pr: &Problem, k: usize, margin: f32) -> bool {
        let w = pr.p.width;
        match warp_point(&f.cam, &f.pose, (k % w) as f32, (k / w) as f32, f.rho[k], pr.p.min_depth) {
            Ok(wp) => wp.uv.iter().all(|&c| {
                let fr = c - libm::floorf(c);
                fr > margin && fr < 1.0 - margin
            }),
            Err(_) => true,
        }
    }

    #[test]
    fn residuals_and_jacobians_match_f64_central_differences() {
        for (c, layout, seed) in [(1, GammaLayout::Shared, 10), (3, GammaLayout::Shared, 20), (2, GammaLayout::PerChannel, 30)] {
            let pr = problem(c, layout, seed);
            let f = f32s(&pr);
            let l = pr.p.lengths().unwrap();
            let mut res = vec![0.0; l.image];
            let mut st = vec![PixelStatus::Valid; l.pixels];
            let mut jac = vec![0.0; l.jacobian];
            let valid = photometric_residuals(&pr.p, &f.cam, &f.pose, &f.inputs(), &mut res, &mut st, Some(&mut jac)).unwrap();
            let (want, _) = reference(&pr, &[0.0; 6], &pr.rho, &pr.it, &pr.gamma);
            assert!(valid >= l.pixels / 2 && valid < l.pixels, "the test pose should move some pixels out: {valid} valid");
            let h = 1e-6;
            let mut compared = 0;
            for k in 0..l.pixels {
                assert_eq!(st[k] == PixelStatus::Valid, !want[k].is_nan(), "mask of pixel {k}");
                if st[k] != PixelStatus::Valid {
                    for ch in 0..c {
                        assert_eq!(res[ch * l.pixels + k], 0.0);
                    }
                    continue;
                }
                let kinkless = away_from_kinks(&f, &pr, k, 1e-3);
                compared += kinkless as usize;
                for ch in 0..c {
                    let i = ch * l.pixels + k;
                    assert_close(&format!("residual {i}"), &res[i..i + 1], &want[i..i + 1], 1e-5, 1e-5);
                    if !kinkless {
                        continue;
                    }
                    let mut fd = central_diff(&[0.0; 6], h, |xi| reference(&pr, xi, &pr.rho, &pr.it, &pr.gamma).0[i]);
                    let mut rho = pr.rho.clone();
                    fd.extend(central_diff(&[pr.rho[k]], h, |r| {
                        rho[k] = r[0];
                        reference(&pr, &[0.0; 6], &rho, &pr.it, &pr.gamma).0[i]
                    }));
                    let scale = fd.iter().fold(0.0f64, |m, v| m.max(v.abs()));
                    assert_close(&format!("jacobian of residual {i} (C={c})"), &jac[i * 7..i * 7 + 7], &fd, 1e-4 * scale + 1e-5, 1e-3);
                }
            }
            assert!(compared * 10 >= valid * 8, "too few pixels away from kinks: {compared} of {valid}");
        }
    }

    #[test]
    fn nll_and_its_gradients_match_f64_central_differences() {
        for (c, layout, seed) in [(1, GammaLayout::Shared, 40), (3, GammaLayout::Shared, 50), (2, GammaLayout::PerChannel, 60)] {
            let pr = problem(c, layout, seed);
            let f = f32s(&pr);
            let l = pr.p.lengths().unwrap();
            let v = laplacian_nll(&pr.p, &f.cam, &f.pose, &f.inputs()).unwrap();
            let want = nll(&pr, &[0.0; 6], &pr.rho, &pr.it, &pr.gamma);
            assert_close("nll", &[v.mean], &[want], 1e-6, 1e-5);
            let (mut dit, mut dik, mut drho, mut dg, mut dxi) = (vec![0.0; l.image], vec![0.0; l.image], vec![0.0; l.pixels], vec![0.0; l.gamma], [0.0f32; 6]);
            let d_loss = 0.7;
            let grads = NllGradients { image_t: Some(&mut dit), image_k: Some(&mut dik), inv_depth: Some(&mut drho), gamma: Some(&mut dg), pose: Some(&mut dxi) };
            let back = laplacian_nll_backward(&pr.p, &f.cam, &f.pose, &f.inputs(), d_loss, grads).unwrap();
            assert_eq!(back, v, "the backward's by-product is the forward value");
            let scaled = |g: Vec<f64>| -> Vec<f64> { g.into_iter().map(|x| x * d_loss as f64).collect() };
            let fd_xi = scaled(central_diff(&[0.0; 6], 1e-6, |xi| nll(&pr, xi, &pr.rho, &pr.it, &pr.gamma)));
            let s = fd_xi.iter().fold(0.0f64, |m, v| m.max(v.abs()));
            assert_close("d xi", &dxi, &fd_xi, 1e-4 * s, 1e-3);
            let fd_rho = scaled(central_diff(&pr.rho, 1e-6, |r| nll(&pr, &[0.0; 6], r, &pr.it, &pr.gamma)));
            let s = fd_rho.iter().fold(0.0f64, |m, v| m.max(v.abs()));
            assert_close("d rho", &drho, &fd_rho, 1e-4 * s, 1e-3);
            let fd_it = scaled(central_diff(&pr.it, 1e-6, |it| nll(&pr, &[0.0; 6], &pr.rho, it, &pr.gamma)));
            assert_close("d image_t", &dit, &fd_it, 1e-6, 1e-4);
            let fd_g = scaled(central_diff(&pr.gamma, 1e-7, |g| nll(&pr, &[0.0; 6], &pr.rho, &pr.it, g)));
            assert_close("d gamma", &dg, &fd_g, 1e-6, 1e-4);
            // d/d I_k is -(d/d I_t(p')): check it against the residual definition directly.
            let (r, _) = reference(&pr, &[0.0; 6], &pr.rho, &pr.it, &pr.gamma);
            let terms = (v.valid_pixels * c) as f64;
            let want_ik: Vec<f64> = (0..l.image)
                .map(|i| {
                    let g = match layout {
                        GammaLayout::Shared => pr.gamma[i % l.pixels],
                        GammaLayout::PerChannel => pr.gamma[i],
                    };
                    if r[i].is_nan() { 0.0 } else { -r[i].signum() / g / terms * d_loss as f64 }
                })
                .collect();
            assert_close("d image_k", &dik, &want_ik, 1e-7, 1e-5);
        }
    }

    #[test]
    fn identity_pose_gives_zero_residual_for_any_depth() {
        let pr = problem(3, GammaLayout::Shared, 70);
        let mut f = f32s(&pr);
        f.pose = [1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0];
        f.it = f.ik.clone();
        f.rho = random(80, 71, 1e-3, 50.0);
        let l = pr.p.lengths().unwrap();
        let (mut res, mut st) = (vec![1.0; l.image], vec![PixelStatus::BadValue; l.pixels]);
        let valid = photometric_residuals(&pr.p, &f.cam, &f.pose, &f.inputs(), &mut res, &mut st, None).unwrap();
        assert_eq!(valid, l.pixels);
        let worst = res.iter().fold(0.0f32, |m, r| m.max(libm::fabsf(*r)));
        assert!(worst < 1e-5, "identity pose residual {worst}");
    }

    #[test]
    fn pixels_shifted_past_the_border_are_masked_exactly() {
        // Pure x translation, fronto-parallel depth: u' = u + fx * tx * rho.
        let p = PhotometricParams { channels: 1, height: 4, width: 6, gamma: GammaLayout::Shared, min_depth: 1e-3 };
        let cam = Camera { fx: 10.0, fy: 10.0, cx: 2.5, cy: 1.5 };
        let pose = [1.0, 0.0, 0.0, 0.25, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0];
        let rho = vec![0.5f32; 24]; // shift 1.25 px to the right
        let img = random(24, 80, 0.0, 1.0);
        let gamma = vec![1.0f32; 24];
        let inp = PhotometricInputs { image_k: &img, image_t: &img, inv_depth: &rho, gamma: &gamma };
        let (mut res, mut st) = (vec![0.0; 24], vec![PixelStatus::Valid; 24]);
        let valid = photometric_residuals(&p, &cam, &pose, &inp, &mut res, &mut st, None).unwrap();
        for k in 0..24 {
            let want = if (k % 6) as f32 + 1.25 > 5.0 { PixelStatus::OutsideImage } else { PixelStatus::Valid };
            assert_eq!(st[k], want, "pixel {k}");
        }
        assert_eq!(valid, 4 * 4, "columns 4 and 5 leave the image");
    }

    #[test]
    fn points_behind_or_at_the_camera_are_masked() {
        // Frame t is 1 unit in front of the keyframe along its axis: X_t = X_k - (0, 0, 1).
        let p = PhotometricParams { channels: 1, height: 3, width: 3, gamma: GammaLayout::Shared, min_depth: 0.01 };
        let cam = Camera { fx: 2.0, fy: 2.0, cx: 1.0, cy: 1.0 };
        let pose = [1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, -1.0];
        // Depths 0.5 and 1.0 end behind / on the camera, 1.005 within min_depth;
        // the centre pixel at depth 100 stays in front.
        let rho = [2.0, 1.0, 1.0 / 1.005, 0.01, 0.01, 0.01, 0.01, 0.01, 0.01];
        let img = [0.5f32; 9];
        let gamma = [1.0f32; 9];
        let inp = PhotometricInputs { image_k: &img, image_t: &img, inv_depth: &rho, gamma: &gamma };
        let (mut res, mut st) = (vec![0.0; 9], vec![PixelStatus::Valid; 9]);
        photometric_residuals(&p, &cam, &pose, &inp, &mut res, &mut st, None).unwrap();
        assert_eq!(&st[..3], &[PixelStatus::BehindCamera; 3]);
        assert_eq!(st[4], PixelStatus::Valid);
    }

    /// Runs every kernel and checks that nothing it writes is NaN.
    fn all_outputs_finite(p: &PhotometricParams, cam: &Camera, pose: &Pose, inp: &PhotometricInputs) -> (Vec<PixelStatus>, NllValue) {
        let l = p.lengths().unwrap();
        let (mut res, mut st, mut jac) = (vec![0.0; l.image], vec![PixelStatus::Valid; l.pixels], vec![0.0; l.jacobian]);
        photometric_residuals(p, cam, pose, inp, &mut res, &mut st, Some(&mut jac)).unwrap();
        let v = laplacian_nll(p, cam, pose, inp).unwrap();
        let (mut dit, mut dik, mut drho, mut dg, mut dxi) = (vec![0.0; l.image], vec![0.0; l.image], vec![0.0; l.pixels], vec![0.0; l.gamma], [0.0f32; 6]);
        let grads = NllGradients { image_t: Some(&mut dit), image_k: Some(&mut dik), inv_depth: Some(&mut drho), gamma: Some(&mut dg), pose: Some(&mut dxi) };
        laplacian_nll_backward(p, cam, pose, inp, 1.0, grads).unwrap();
        for (name, xs) in [("residual", &res[..]), ("jacobian", &jac), ("d image_t", &dit), ("d image_k", &dik), ("d rho", &drho), ("d gamma", &dg), ("d xi", &dxi)] {
            assert!(xs.iter().all(|x| x.is_finite()), "{name} has a non-finite value");
        }
        assert!(v.mean.is_finite() && v.sum.is_finite());
        (st, v)
    }

    #[test]
    fn nan_inputs_give_masked_pixels_never_nan_outputs() {
        let pr = problem(2, GammaLayout::PerChannel, 90);
        let f = f32s(&pr);
        let l = pr.p.lengths().unwrap();
        let (clean, _) = all_outputs_finite(&pr.p, &f.cam, &f.pose, &f.inputs());
        let first_valid = clean.iter().position(|s| *s == PixelStatus::Valid).unwrap();

        let mut g = f32s(&pr);
        g.rho[first_valid] = f32::NAN;
        g.rho[first_valid + 1] = f32::INFINITY;
        g.rho[first_valid + 2] = -1.0;
        let (st, _) = all_outputs_finite(&pr.p, &g.cam, &g.pose, &g.inputs());
        assert!(st[first_valid..first_valid + 3].iter().all(|s| *s == PixelStatus::BadInverseDepth));

        let mut g = f32s(&pr);
        g.ik[l.pixels + first_valid] = f32::NAN; // channel 1 of the keyframe
        g.gamma[first_valid + 1] = f32::NAN;
        g.gamma[first_valid + 2] = 0.0;
        let (st, _) = all_outputs_finite(&pr.p, &g.cam, &g.pose, &g.inputs());
        for k in first_valid..first_valid + 3 {
            assert!(clean[k] != PixelStatus::Valid || st[k] == PixelStatus::BadValue, "pixel {k}: {:?}", st[k]);
        }

        // A NaN in image t masks the pixels whose 2x2 bilinear cell holds it, and no others.
        let mut g = f32s(&pr);
        g.it.iter_mut().step_by(7).for_each(|v| *v = f32::NAN);
        let (st, v) = all_outputs_finite(&pr.p, &g.cam, &g.pose, &g.inputs());
        assert!(st.contains(&PixelStatus::BadValue) && v.valid_pixels > 0);
        let (h, w) = (pr.p.height, pr.p.width);
        for k in (0..l.pixels).filter(|&k| clean[k] == PixelStatus::Valid) {
            let wp = warp_point(&g.cam, &g.pose, (k % w) as f32, (k / w) as f32, g.rho[k], pr.p.min_depth).unwrap();
            let (x0, y0) = (libm::floorf(wp.uv[0]) as usize, libm::floorf(wp.uv[1]) as usize);
            let cell_has_nan = (0..pr.p.channels).any(|c| {
                [(y0, x0), (y0, x0 + 1), (y0 + 1, x0), (y0 + 1, x0 + 1)]
                    .iter()
                    .any(|&(y, x)| y < h && x < w && g.it[c * l.pixels + y * w + x].is_nan())
            });
            let want = if cell_has_nan { PixelStatus::BadValue } else { PixelStatus::Valid };
            assert_eq!(st[k], want, "pixel {k} at {:?}", wp.uv);
        }

        // A NaN pose masks everything; the loss is 0 over no terms.
        let mut g = f32s(&pr);
        g.pose[5] = f32::NAN;
        let (st, v) = all_outputs_finite(&pr.p, &g.cam, &g.pose, &g.inputs());
        assert!(st.iter().all(|s| *s != PixelStatus::Valid));
        assert_eq!(v, NllValue { mean: 0.0, sum: 0.0, valid_pixels: 0 });
    }

    #[test]
    fn bad_shapes_and_cameras_are_errors() {
        let pr = problem(1, GammaLayout::Shared, 100);
        let f = f32s(&pr);
        let l = pr.p.lengths().unwrap();
        let (mut res, mut st) = (vec![0.0; l.image], vec![PixelStatus::Valid; l.pixels]);
        let bad_cam = Camera { fx: 0.0, ..f.cam };
        assert_eq!(photometric_residuals(&pr.p, &bad_cam, &f.pose, &f.inputs(), &mut res, &mut st, None), Err(PhotometricError::BadCamera));
        let nan_cam = Camera { cy: f32::NAN, ..f.cam };
        assert_eq!(laplacian_nll(&pr.p, &nan_cam, &f.pose, &f.inputs()), Err(PhotometricError::BadCamera));
        let short = PhotometricInputs { gamma: &f.gamma[1..], ..f.inputs() };
        assert_eq!(laplacian_nll(&pr.p, &f.cam, &f.pose, &short), Err(PhotometricError::LengthMismatch));
        assert_eq!(photometric_residuals(&pr.p, &f.cam, &f.pose, &f.inputs(), &mut res, &mut st, Some(&mut [0.0; 3])), Err(PhotometricError::LengthMismatch));
        let zero = PhotometricParams { width: 0, ..pr.p };
        assert_eq!(zero.lengths(), Err(PhotometricError::ZeroSize));
        let neg = PhotometricParams { min_depth: -1.0, ..pr.p };
        assert_eq!(neg.lengths(), Err(PhotometricError::BadMinDepth));
        let huge = PhotometricParams { height: usize::MAX, width: 2, ..pr.p };
        assert_eq!(huge.lengths(), Err(PhotometricError::Overflow));
        let mut dg = vec![0.0; l.gamma + 1];
        let grads = NllGradients { gamma: Some(&mut dg), ..Default::default() };
        assert_eq!(laplacian_nll_backward(&pr.p, &f.cam, &f.pose, &f.inputs(), 1.0, grads), Err(PhotometricError::LengthMismatch));
    }
}
