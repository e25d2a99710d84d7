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
//! pose included); `p'` is not finite or outside `[0, W - 1] x [0, H - 1]`;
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
        if !(pu >= 0.0 && pu <= (w - 1) as f32 && pv >= 0.0 && pv <= (h - 1) as f32) {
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
            if !(r.is_finite() && libm::logf(gamma).is_finite() && j.iter().all(|v| v.is_finite())) {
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
