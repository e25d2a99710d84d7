//! Bayesian inverse-depth filter: one seed per keyframe pixel (METHOD.md
//! steps 9 and 10; SVO's `DepthFilter`, after Vogiatzis and Hernandez 2011).
//!
//! A seed models the keyframe inverse depth `z` of its pixel and the
//! probability `rho` that a measurement of it is an inlier by
//! `Beta(rho | a, b) N(z | mu, sigma2)`. A measurement is an inlier
//! `N(x | z, tau2)` with probability `rho`, otherwise uniform over the seed's
//! inverse-depth range `z_range`.
//!
//! # Initialisation from DepthNet (METHOD.md step 10, paper eq. init)
//!
//! `mu = 1 / d0`, `sigma = Sigma`, `sigma2 = Sigma^2`,
//! `z_max = mu + sigma`, `z_min = max(mu - sigma, 1e-6)`,
//! `z_range = z_max - z_min`, `a = b = 10`.
//!
//! `sigma2 = Sigma^2` because the paper writes `sigma_i^0 in Sigma_k`, i.e. the
//! DepthNet output *is* the seed's standard deviation `sigma` in inverse-depth
//! units, and the seed's Gaussian is `N(z | mu, sigma^2)`; the same `sigma`
//! spans the range `[mu - sigma, mu + sigma]`. (The depth loss reads `Sigma` as
//! the scale of a Laplacian, whose variance would be `2 Sigma^2`; we follow the
//! filter's own equation, which is the one that defines the seed.) SVO instead
//! sets `sigma2 = z_range^2 / 36` from a scene-wide range; here the network's
//! per-pixel uncertainty replaces that.
//!
//! A consequence of this initialisation worth knowing: `z_range = 2 sigma`
//! (unless clamped), so at first the uniform outlier density `1 / z_range =
//! 0.5 / sigma` exceeds the Gaussian's peak `0.4 / sigma`, and even a perfect
//! measurement lowers the expected inlier ratio `a / (a + b)`; only once
//! `sigma` has shrunk against `z_range` do inliers raise it. (SVO's
//! `sigma = z_range / 6` does not have this.) Outliers drawn from the prior
//! range are therefore hard to tell from inliers early on: a seed fed only
//! such outliers is flagged after a few hundred of them, not dozens.
//!
//! # Measurements (SVO `computeTau`)
//!
//! The measurement variance comes from a one-pixel error on the keyframe ray:
//! `px_error_angle = 2 atan(1 / (2 f))`, the triangle (keyframe centre,
//! current centre, point) is re-solved with the angle at the current camera
//! grown by that angle (law of sines), giving `tau` in depth units; it becomes
//! an inverse-depth standard deviation `0.5 (1/max(1e-7, d - tau) - 1/(d + tau))`
//! as in SVO. ovo's depths are z-depths (Monodepth), SVO's are ranges along
//! the unit bearing; [`Measurement::from_triangulation`] converts (range =
//! z-depth / f_z, tau_z = tau_range * f_z) so that the inverse-depth variance
//! refers to the same z-depth as the seed.
//!
//! # Numerics: f32 storage, f64 update
//!
//! Seeds are stored as f32 (like SVO's `Seed`), but every update is evaluated
//! in f64 from the stored f32 values and rounded to f32 once at the end.
//! Evaluated in f32, SVO's formulas cancel catastrophically:
//! `sigma2' = C1 (s2 + m^2) + C2 (sigma2 + mu^2) - mu'^2` subtracts numbers of
//! size `mu^2` to get one of size `sigma2` (a converged seed has
//! `sigma2 / mu^2 ~ 1e-4..1e-6`, so f32 keeps 1-3 digits), and
//! `a' = (e - f) / (f - e/f)` divides by a variance of the inlier ratio that
//! shrinks like `1/(a+b)`. `tools/reference/svo_filter.py --f32-study`
//! measures it on the golden sequences: one update in f32 arithmetic from the
//! same stored state is off by up to 3e-3 relative on `sigma2` and 2e-5 on
//! `a` and `b` (mu: 2e-7); over a sequence the drift reaches 3.6e-3
//! (`sigma2`), 1.2e-4 (`a`, `b`) and 1.5e-5 (`mu`). In f64 the same
//! cancellation costs at most ~1e-10 relative, below f32's rounding, and the
//! golden replay is bit-identical to the reference on x86_64 and aarch64.
//! The price is software f64 on targets whose FPU is single precision only,
//! such as Cortex-M4F; on a desktop core an update costs ~55 ns.
//! No multiply-add is fused anywhere here: every `a * b + c` is two roundings,
//! exactly as the CPython reference evaluates it; transcendentals are `libm`'s
//! f64 functions (`exp`, `sqrt`, `acos`, `sin`, `atan`).
//!
//! # Guards (a seed never becomes NaN)
//!
//! A measurement must have a finite positive inverse depth and a finite
//! variance of at least `f32::MIN_POSITIVE` ([`Measurement::new`]). An update
//! whose result (rounded to f32) is not finite, has `sigma2 <
//! f32::MIN_POSITIVE`, or has `a`, `b` or `mu` not strictly positive is
//! rejected and the seed keeps its previous state
//! ([`UpdateRejected::Numerical`]). Converged and diverged seeds are settled:
//! like SVO (which retires converged seeds) and REMODE (which skips
//! converged and diverged ones) they receive no further updates.
//!
//! # Densification (METHOD.md step 9)
//!
//! Each sparse triangulated point is applied to the 3x3 patch around its
//! pixel with the same measurement (the patch is clipped at the image
//! border). Patches of nearby points overlap; every pixel receives at most one
//! measurement per frame, so correlated copies of a point never count twice:
//! a pixel's own point wins over a neighbour's, and among equals the first
//! point in the caller's order wins.

use core::f64::consts::PI;

/// `sqrt(2 pi)`, the normalisation of the Gaussian density.
const SQRT_2PI: f64 = 2.5066282746310002;
/// Floor of `z_min` when `mu - sigma` is not positive (paper eq. init).
const Z_MIN_FLOOR: f64 = 1e-6;
/// Floor of `d - tau` in the inverse-depth conversion of `tau` (SVO).
const TAU_DEPTH_FLOOR: f64 = 1e-7;
/// f32 planes per pixel: a, b, mu, sigma2, z_range, and the densified
/// measurement map (inverse depth, variance).
const PLANES: usize = 7;

/// Tunable constants of the filter; [`FilterParams::default`] gives the
/// published values.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FilterParams {
    /// Beta prior of a new seed (METHOD.md: a = b = 10).
    pub prior_a: f32,
    pub prior_b: f32,
    /// Converged when `sqrt(sigma2) < z_range / convergence_ratio` (SVO: 200).
    pub convergence_ratio: f32,
    /// Diverged (flagged as an outlier pixel) when the expected inlier ratio
    /// `a / (a + b)` falls below this. The prior's mean is 0.5; each pure
    /// outlier adds about one to `b`, so from `a = b = 10` it takes about 80
    /// outliers to reach 0.1. REMODE uses 0.05 on the Beta mode; 0.1 on the
    /// mean flags a persistently contradicted pixel sooner.
    pub eta_outlier: f32,
    /// Half-size of the patch each triangulated point updates (METHOD.md
    /// step 9: 1, the 3x3 patch), at most [`MAX_PATCH_RADIUS`]. A sparse
    /// front end's few hundred points cover a few percent of the keyframe
    /// with 3x3 patches; a larger patch spreads each measurement further.
    pub patch_radius: usize,
}

/// Largest [`FilterParams::patch_radius`] (a 17x17 patch).
pub const MAX_PATCH_RADIUS: usize = 8;

impl Default for FilterParams {
    fn default() -> Self {
        FilterParams { prior_a: 10.0, prior_b: 10.0, convergence_ratio: 200.0, eta_outlier: 0.1, patch_radius: 1 }
    }
}

/// Size of the keyframe and the filter's constants.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FilterConfig {
    pub width: usize,
    pub height: usize,
    pub params: FilterParams,
}

/// Why the filter refused a call (nothing was changed then).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FilterError {
    /// Width or height is zero, or their product overflows.
    BadSize,
    /// A parameter is not finite or out of its domain (priors and ratios must
    /// be positive, `eta_outlier` in `[0, 1)`).
    BadParams,
    /// The memory handed to [`DepthFilter::new`] is shorter than
    /// [`DepthFilter::memory_len`].
    MemoryTooSmall { needed: usize, got: usize },
    /// An input or output slice does not have one entry per pixel.
    LengthMismatch { expected: usize, got: usize },
    /// DepthNet's prior at this pixel is unusable: depth or `Sigma` not
    /// finite and positive, or their seed would under/overflow f32.
    BadPrior { index: usize },
    /// A pixel outside the keyframe was addressed.
    OutOfImage { col: usize, row: usize },
    /// An update or output was asked for before [`DepthFilter::init_from_prior`].
    NotInitialised,
}

/// Why one measurement was not fused into a seed (the seed is unchanged).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum UpdateRejected {
    /// The seed has converged or diverged and takes no more updates.
    Settled,
    /// The update would leave a non-finite or degenerate seed.
    Numerical,
}

/// Why a triangulated point could not become a measurement.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MeasurementError {
    /// An input is NaN or infinite.
    NonFinite,
    /// Depth not positive, or the ray does not point forward (`v_z <= 0`).
    BehindCamera,
    /// No baseline: the two camera centres coincide.
    NoBaseline,
    /// The one-pixel error leaves the triangle open (point near infinity or
    /// on the baseline) or the variance is not representable in f32.
    Degenerate,
}

/// Where a seed stands.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SeedStatus {
    /// Still taking measurements.
    Updating,
    /// `sqrt(sigma2) < z_range / convergence_ratio` with an acceptable inlier ratio.
    Converged,
    /// Expected inlier ratio below `eta_outlier`: the pixel is an outlier.
    Diverged,
}

/// One inverse-depth measurement and its variance, both validated.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Measurement {
    inv_depth: f32,
    tau2: f32,
}

impl Measurement {
    /// A measurement of inverse depth `inv_depth` with variance `tau2`.
    /// Returns `None` unless `inv_depth` is finite and positive and `tau2` is
    /// finite and at least `f32::MIN_POSITIVE`.
    pub fn new(inv_depth: f32, tau2: f32) -> Option<Measurement> {
        let ok = inv_depth.is_finite() && inv_depth > 0.0 && tau2.is_finite() && tau2 >= f32::MIN_POSITIVE;
        if ok {
            Some(Measurement { inv_depth, tau2 })
        } else {
            None
        }
    }

    /// The measurement for a point triangulated at z-depth `depth` on the
    /// keyframe ray `ray` (any positive multiple of `K^-1 [u, v, 1]`), with the
    /// current camera centre at `t_ref_cur` in keyframe coordinates (the
    /// translation of `T_ref_cur`), and `px_error_angle` from
    /// [`px_error_angle`]. Inverse depth `1 / depth`; variance from SVO's
    /// `computeTau` on the range along the ray, converted to z-depth (see the
    /// module docs).
    pub fn from_triangulation(
        ray: [f32; 3],
        depth: f32,
        t_ref_cur: [f32; 3],
        px_error_angle: f64,
    ) -> Result<Measurement, MeasurementError> {
        let finite = ray.iter().chain(t_ref_cur.iter()).all(|v| v.is_finite()) && depth.is_finite();
        if !finite || !px_error_angle.is_finite() {
            return Err(MeasurementError::NonFinite);
        }
        if depth <= 0.0 || ray[2] <= 0.0 {
            return Err(MeasurementError::BehindCamera);
        }
        let t = [t_ref_cur[0] as f64, t_ref_cur[1] as f64, t_ref_cur[2] as f64];
        if dot(t, t) == 0.0 {
            return Err(MeasurementError::NoBaseline);
        }
        let v = [ray[0] as f64, ray[1] as f64, ray[2] as f64];
        let n = libm::sqrt(dot(v, v));
        let f = [v[0] / n, v[1] / n, v[2] / n];
        let d = depth as f64;
        let range = d / f[2];
        let tau_range = compute_tau(t, f, range, px_error_angle);
        if !(tau_range.is_finite() && tau_range > 0.0) {
            return Err(MeasurementError::Degenerate);
        }
        let tau = tau_range * f[2];
        let near = if d - tau > TAU_DEPTH_FLOOR { d - tau } else { TAU_DEPTH_FLOOR };
        let tau_inv = 0.5 * (1.0 / near - 1.0 / (d + tau));
        let tau2 = (tau_inv * tau_inv) as f32;
        let inv_depth = (1.0 / d) as f32;
        Measurement::new(inv_depth, tau2).ok_or(MeasurementError::Degenerate)
    }

    /// [`Self::from_triangulation`] for a triangulated point `x_ref` given in
    /// keyframe camera coordinates (its own ray, its z as depth).
    pub fn from_point(
        x_ref: [f32; 3],
        t_ref_cur: [f32; 3],
        px_error_angle: f64,
    ) -> Result<Measurement, MeasurementError> {
        Measurement::from_triangulation(x_ref, x_ref[2], t_ref_cur, px_error_angle)
    }

    pub fn inv_depth(&self) -> f32 {
        self.inv_depth
    }

    pub fn tau2(&self) -> f32 {
        self.tau2
    }
}

/// SVO's angular size of one pixel error: `2 atan(1 / (2 f))` for a focal
/// length of `focal_px` pixels (chord of one pixel seen from the centre).
/// SVO passes `|fx|` for a pinhole camera; so should callers.
pub fn px_error_angle(focal_px: f32) -> f64 {
    2.0 * libm::atan(1.0 / (2.0 * focal_px as f64))
}

/// SVO `computeTau`: the depth error, along the unit keyframe bearing `f`, of
/// a point at range `range` when the current camera (centre `t` in keyframe
/// coordinates) sees it one pixel (`px_error_angle`) off. Returns NaN or a
/// non-positive value when the geometry is degenerate (the caller rejects it).
pub fn compute_tau(t: [f64; 3], f: [f64; 3], range: f64, px_error_angle: f64) -> f64 {
    let a = [f[0] * range - t[0], f[1] * range - t[1], f[2] * range - t[2]];
    let t_norm = libm::sqrt(dot(t, t));
    let a_norm = libm::sqrt(dot(a, a));
    let alpha = libm::acos(dot(f, t) / t_norm);
    let minus_t = [-t[0], -t[1], -t[2]];
    let beta = libm::acos(dot(a, minus_t) / (t_norm * a_norm));
    let beta_plus = beta + px_error_angle;
    let gamma_plus = PI - alpha - beta_plus;
    if gamma_plus.is_nan() || gamma_plus <= 0.0 {
        return f64::NAN;
    }
    let z_plus = t_norm * libm::sin(beta_plus) / libm::sin(gamma_plus);
    z_plus - range
}

/// Left-to-right dot product (fixed order, unfused).
fn dot(u: [f64; 3], v: [f64; 3]) -> f64 {
    u[0] * v[0] + u[1] * v[1] + u[2] * v[2]
}

/// One pixel's belief: `Beta(rho | a, b) N(z | mu, sigma2)` over inverse depth
/// `z` in a range of width `z_range`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Seed {
    pub a: f32,
    pub b: f32,
    pub mu: f32,
    pub sigma2: f32,
    pub z_range: f32,
}

impl Seed {
    /// The seed for DepthNet depth `depth` and inverse-depth uncertainty
    /// `sigma` (module docs). `None` when either is not finite and positive
    /// or the seed would not be representable (e.g. `sigma^2` underflows).
    pub fn from_prior(depth: f32, sigma: f32, params: &FilterParams) -> Option<Seed> {
        if !(depth.is_finite() && depth > 0.0 && sigma.is_finite() && sigma > 0.0) {
            return None;
        }
        let mu = (1.0 / depth as f64) as f32;
        let s = sigma as f64;
        let z_max = mu as f64 + s;
        let z_min = if mu as f64 - s > Z_MIN_FLOOR { mu as f64 - s } else { Z_MIN_FLOOR };
        let seed =
            Seed { a: params.prior_a, b: params.prior_b, mu, sigma2: (s * s) as f32, z_range: (z_max - z_min) as f32 };
        if seed.is_valid() {
            Some(seed)
        } else {
            None
        }
    }

    /// Every field finite and positive, `sigma2` a normal f32.
    fn is_valid(&self) -> bool {
        let all = [self.a, self.b, self.mu, self.sigma2, self.z_range];
        all.iter().all(|v| v.is_finite() && *v > 0.0) && self.sigma2 >= f32::MIN_POSITIVE
    }

    /// Where this seed stands under `params`.
    pub fn status(&self, params: &FilterParams) -> SeedStatus {
        let a = self.a as f64;
        let b = self.b as f64;
        if a / (a + b) < params.eta_outlier as f64 {
            return SeedStatus::Diverged;
        }
        if libm::sqrt(self.sigma2 as f64) < self.z_range as f64 / params.convergence_ratio as f64 {
            return SeedStatus::Converged;
        }
        SeedStatus::Updating
    }

    /// Fuses one measurement (SVO `updateSeed`, evaluated in f64 in SVO's
    /// order of operations). Settled seeds and degenerate results are refused
    /// and leave the seed unchanged.
    pub fn update(&mut self, m: Measurement, params: &FilterParams) -> Result<(), UpdateRejected> {
        if self.status(params) != SeedStatus::Updating {
            return Err(UpdateRejected::Settled);
        }
        let next = self.fused(m).ok_or(UpdateRejected::Numerical)?;
        *self = next;
        Ok(())
    }

    /// The Gaussian x Beta posterior after `m`, moment-matched back to
    /// Gaussian x Beta; `None` if the result is not a valid seed.
    fn fused(&self, m: Measurement) -> Option<Seed> {
        let (a, b, mu, sigma2, z_range) =
            (self.a as f64, self.b as f64, self.mu as f64, self.sigma2 as f64, self.z_range as f64);
        let x = m.inv_depth as f64;
        let tau2 = m.tau2 as f64;

        // Density of x under the inlier model, N(x | mu, sigma2 + tau2).
        let norm_var = sigma2 + tau2;
        let norm_scale = libm::sqrt(norm_var);
        let dx = x - mu;
        let pdf = libm::exp(-0.5 * (dx * dx) / norm_var) / (norm_scale * SQRT_2PI);

        // Gaussian product of the prior and an inlier measurement.
        let s2 = 1.0 / (1.0 / sigma2 + 1.0 / tau2);
        let mean = s2 * (mu / sigma2 + x / tau2);

        // Posterior weights of "inlier" and "outlier".
        let mut c1 = a / (a + b) * pdf;
        let mut c2 = b / (a + b) * (1.0 / z_range);
        let norm = c1 + c2;
        c1 /= norm;
        c2 /= norm;

        // First and second moments of the inlier ratio.
        let f = c1 * (a + 1.0) / (a + b + 1.0) + c2 * a / (a + b + 1.0);
        let e = c1 * (a + 1.0) * (a + 2.0) / ((a + b + 1.0) * (a + b + 2.0))
            + c2 * a * (a + 1.0) / ((a + b + 1.0) * (a + b + 2.0));

        let mu_new = c1 * mean + c2 * mu;
        let sigma2_new = c1 * (s2 + mean * mean) + c2 * (sigma2 + mu * mu) - mu_new * mu_new;
        let a_new = (e - f) / (f - e / f);
        let b_new = a_new * (1.0 - f) / f;

        let next = Seed {
            a: a_new as f32,
            b: b_new as f32,
            mu: mu_new as f32,
            sigma2: sigma2_new as f32,
            z_range: self.z_range,
        };
        if next.is_valid() {
            Some(next)
        } else {
            None
        }
    }
}

/// A sparse triangulated point at keyframe pixel (`col`, `row`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PatchPoint {
    pub col: usize,
    pub row: usize,
    pub measurement: Measurement,
}

/// What one call of [`DepthFilter::update_from_points`] did, pixel by pixel.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct UpdateStats {
    /// Points whose pixel lies outside the keyframe (ignored).
    pub points_outside: usize,
    /// Pixels that received a measurement (after densification).
    pub measured: usize,
    /// Of those, seeds that fused it.
    pub updated: usize,
    /// Seeds that were already converged or diverged.
    pub settled: usize,
    /// Updates refused as numerically degenerate.
    pub numerical: usize,
}

/// The seeds of one keyframe, in caller-owned memory (structure of arrays,
/// row-major pixels).
pub struct DepthFilter<'m> {
    width: usize,
    height: usize,
    params: FilterParams,
    a: &'m mut [f32],
    b: &'m mut [f32],
    mu: &'m mut [f32],
    sigma2: &'m mut [f32],
    z_range: &'m mut [f32],
    /// Densified measurements of the current update (NaN = none).
    meas_x: &'m mut [f32],
    meas_tau2: &'m mut [f32],
    initialised: bool,
}

impl<'m> DepthFilter<'m> {
    /// Number of f32 the filter needs for `config`: seven per pixel (five seed
    /// fields and the two planes of the densified measurement map).
    pub fn memory_len(config: &FilterConfig) -> Result<usize, FilterError> {
        let pixels = pixel_count(config)?;
        pixels.checked_mul(PLANES).ok_or(FilterError::BadSize)
    }

    /// Carves the filter out of `memory` (at least [`Self::memory_len`] f32;
    /// the rest is left untouched). Seeds are not usable until
    /// [`Self::init_from_prior`].
    pub fn new(config: &FilterConfig, memory: &'m mut [f32]) -> Result<DepthFilter<'m>, FilterError> {
        check_params(&config.params)?;
        let needed = Self::memory_len(config)?;
        if memory.len() < needed {
            return Err(FilterError::MemoryTooSmall { needed, got: memory.len() });
        }
        let n = needed / PLANES;
        let (used, _) = memory.split_at_mut(needed);
        used.fill(0.0);
        let (a, rest) = used.split_at_mut(n);
        let (b, rest) = rest.split_at_mut(n);
        let (mu, rest) = rest.split_at_mut(n);
        let (sigma2, rest) = rest.split_at_mut(n);
        let (z_range, rest) = rest.split_at_mut(n);
        let (meas_x, meas_tau2) = rest.split_at_mut(n);
        Ok(DepthFilter {
            width: config.width,
            height: config.height,
            params: config.params,
            a,
            b,
            mu,
            sigma2,
            z_range,
            meas_x,
            meas_tau2,
            initialised: false,
        })
    }

    pub fn width(&self) -> usize {
        self.width
    }

    pub fn height(&self) -> usize {
        self.height
    }

    pub fn params(&self) -> &FilterParams {
        &self.params
    }

    /// Starts a new keyframe: one seed per pixel from DepthNet's depth `depth`
    /// and inverse-depth uncertainty `sigma` (row-major, one per pixel). On
    /// error nothing is changed and the error names the first bad pixel.
    pub fn init_from_prior(&mut self, depth: &[f32], sigma: &[f32]) -> Result<(), FilterError> {
        self.init_from_prior_scaled(depth, sigma, 1.0)
    }

    /// [`init_from_prior`](Self::init_from_prior) with every depth
    /// multiplied by `scale` (and so every inverse-depth spread divided by
    /// it): the prior brought to the scale of the trajectory so far.
    pub fn init_from_prior_scaled(&mut self, depth: &[f32], sigma: &[f32], scale: f32) -> Result<(), FilterError> {
        if !(scale > 0.0 && scale.is_finite()) {
            return Err(FilterError::BadPrior { index: 0 });
        }
        let n = self.mu.len();
        for len in [depth.len(), sigma.len()] {
            if len != n {
                return Err(FilterError::LengthMismatch { expected: n, got: len });
            }
        }
        // Validate everything first so that a bad pixel changes nothing.
        for (index, (d, s)) in depth.iter().zip(sigma.iter()).enumerate() {
            if Seed::from_prior(*d * scale, *s / scale, &self.params).is_none() {
                return Err(FilterError::BadPrior { index });
            }
        }
        for (index, (d, s)) in depth.iter().zip(sigma.iter()).enumerate() {
            if let Some(seed) = Seed::from_prior(*d * scale, *s / scale, &self.params) {
                self.store(index, seed);
            }
        }
        self.initialised = true;
        Ok(())
    }

    /// The seed of pixel `index` (row-major), if initialised and in range.
    pub fn seed(&self, index: usize) -> Option<Seed> {
        if !self.initialised {
            return None;
        }
        Some(Seed {
            a: *self.a.get(index)?,
            b: *self.b.get(index)?,
            mu: *self.mu.get(index)?,
            sigma2: *self.sigma2.get(index)?,
            z_range: *self.z_range.get(index)?,
        })
    }

    fn store(&mut self, index: usize, seed: Seed) {
        let planes = [
            (&mut *self.a, seed.a),
            (&mut *self.b, seed.b),
            (&mut *self.mu, seed.mu),
            (&mut *self.sigma2, seed.sigma2),
            (&mut *self.z_range, seed.z_range),
        ];
        for (plane, value) in planes {
            if let Some(slot) = plane.get_mut(index) {
                *slot = value;
            }
        }
    }

    /// Fuses one measurement into the seed of pixel (`col`, `row`).
    /// `Ok(Err(_))` is a refused update (the seed is unchanged).
    pub fn update_pixel(
        &mut self,
        col: usize,
        row: usize,
        m: Measurement,
    ) -> Result<Result<(), UpdateRejected>, FilterError> {
        if !self.initialised {
            return Err(FilterError::NotInitialised);
        }
        if col >= self.width || row >= self.height {
            return Err(FilterError::OutOfImage { col, row });
        }
        Ok(self.update_index(row * self.width + col, m))
    }

    fn update_index(&mut self, index: usize, m: Measurement) -> Result<(), UpdateRejected> {
        let params = self.params;
        let mut seed = self.seed(index).ok_or(UpdateRejected::Numerical)?;
        seed.update(m, &params)?;
        self.store(index, seed);
        Ok(())
    }

    /// One frame's update: every sparse point densified to its 3x3 patch
    /// (module docs for overlaps and borders), then every measured pixel's
    /// seed updated once, in row-major order.
    pub fn update_from_points(&mut self, points: &[PatchPoint]) -> Result<UpdateStats, FilterError> {
        if !self.initialised {
            return Err(FilterError::NotInitialised);
        }
        let mut stats = UpdateStats::default();
        self.meas_x.fill(f32::NAN);
        self.meas_tau2.fill(f32::NAN);
        // Centres first, so a pixel's own point beats a neighbour's patch.
        for p in points {
            if p.col >= self.width || p.row >= self.height {
                stats.points_outside += 1;
                continue;
            }
            self.put_measurement(p.row * self.width + p.col, p.measurement);
        }
        for p in points {
            if p.col >= self.width || p.row >= self.height {
                continue;
            }
            let k = self.params.patch_radius;
            let rows = p.row.saturating_sub(k)..=(p.row + k).min(self.height - 1);
            for r in rows {
                let cols = p.col.saturating_sub(k)..=(p.col + k).min(self.width - 1);
                for c in cols {
                    self.put_measurement(r * self.width + c, p.measurement);
                }
            }
        }
        for index in 0..self.meas_x.len() {
            let (x, tau2) = match (self.meas_x.get(index), self.meas_tau2.get(index)) {
                (Some(x), Some(t)) => (*x, *t),
                _ => continue,
            };
            let Some(m) = Measurement::new(x, tau2) else { continue };
            stats.measured += 1;
            match self.update_index(index, m) {
                Ok(()) => stats.updated += 1,
                Err(UpdateRejected::Settled) => stats.settled += 1,
                Err(UpdateRejected::Numerical) => stats.numerical += 1,
            }
        }
        Ok(stats)
    }

    /// Writes `m` at `index` unless that pixel already has a measurement.
    fn put_measurement(&mut self, index: usize, m: Measurement) {
        if let (Some(x), Some(t)) = (self.meas_x.get_mut(index), self.meas_tau2.get_mut(index)) {
            if x.is_nan() {
                *x = m.inv_depth;
                *t = m.tau2;
            }
        }
    }

    /// MAP inverse depth per pixel (the Gaussian's mean), row-major.
    pub fn inv_depth(&self) -> Result<&[f32], FilterError> {
        self.ready(&*self.mu)
    }

    /// Variance of the MAP inverse depth per pixel, row-major.
    pub fn variance(&self) -> Result<&[f32], FilterError> {
        self.ready(&*self.sigma2)
    }

    fn ready<'s>(&self, plane: &'s [f32]) -> Result<&'s [f32], FilterError> {
        if self.initialised {
            Ok(plane)
        } else {
            Err(FilterError::NotInitialised)
        }
    }

    /// Status of pixel `index`, if initialised and in range.
    pub fn status(&self, index: usize) -> Option<SeedStatus> {
        self.seed(index).map(|s| s.status(&self.params))
    }

    /// Writes every pixel's status (row-major) into `out`.
    pub fn write_status(&self, out: &mut [SeedStatus]) -> Result<(), FilterError> {
        self.check_out(out.len())?;
        for (index, slot) in out.iter_mut().enumerate() {
            *slot = self.status(index).ok_or(FilterError::NotInitialised)?;
        }
        Ok(())
    }

    /// Writes the convergence mask (true where the seed has converged).
    pub fn write_convergence_mask(&self, out: &mut [bool]) -> Result<(), FilterError> {
        self.check_out(out.len())?;
        for (index, slot) in out.iter_mut().enumerate() {
            *slot = self.status(index).ok_or(FilterError::NotInitialised)? == SeedStatus::Converged;
        }
        Ok(())
    }

    fn check_out(&self, len: usize) -> Result<(), FilterError> {
        if !self.initialised {
            return Err(FilterError::NotInitialised);
        }
        let expected = self.mu.len();
        if len != expected {
            return Err(FilterError::LengthMismatch { expected, got: len });
        }
        Ok(())
    }
}

fn pixel_count(config: &FilterConfig) -> Result<usize, FilterError> {
    if config.width == 0 || config.height == 0 {
        return Err(FilterError::BadSize);
    }
    config.width.checked_mul(config.height).ok_or(FilterError::BadSize)
}

fn check_params(p: &FilterParams) -> Result<(), FilterError> {
    let positive = [p.prior_a, p.prior_b, p.convergence_ratio].iter().all(|v| v.is_finite() && *v > 0.0);
    let eta_ok = p.eta_outlier.is_finite() && p.eta_outlier >= 0.0 && p.eta_outlier < 1.0;
    if positive && eta_ok && p.patch_radius <= MAX_PATCH_RADIUS {
        Ok(())
    } else {
        Err(FilterError::BadParams)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const W: usize = 6;
    const H: usize = 4;

    fn config() -> FilterConfig {
        FilterConfig { width: W, height: H, params: FilterParams::default() }
    }

    fn meas(x: f32, tau2: f32) -> Measurement {
        Measurement::new(x, tau2).expect("valid measurement")
    }

    fn ready(memory: &mut [f32]) -> DepthFilter<'_> {
        let mut filter = DepthFilter::new(&config(), memory).expect("filter");
        filter.init_from_prior(&[2.0; W * H], &[0.1; W * H]).expect("prior");
        filter
    }

    #[test]
    fn memory_len_is_seven_planes_and_short_memory_is_refused() {
        let cfg = config();
        assert_eq!(DepthFilter::memory_len(&cfg), Ok(7 * W * H));
        let mut short = [0.0f32; 7 * W * H - 1];
        assert_eq!(
            DepthFilter::new(&cfg, &mut short).err(),
            Some(FilterError::MemoryTooSmall { needed: 7 * W * H, got: 7 * W * H - 1 })
        );
        let empty = FilterConfig { width: 0, ..cfg };
        assert_eq!(DepthFilter::memory_len(&empty), Err(FilterError::BadSize));
        let huge = FilterConfig { width: usize::MAX, height: 2, ..cfg };
        assert_eq!(DepthFilter::memory_len(&huge), Err(FilterError::BadSize));
        let mut memory = [0.0f32; 7 * W * H];
        for bad in [
            FilterParams { eta_outlier: 1.0, ..FilterParams::default() },
            FilterParams { prior_a: 0.0, ..FilterParams::default() },
            FilterParams { convergence_ratio: f32::NAN, ..FilterParams::default() },
            FilterParams { patch_radius: MAX_PATCH_RADIUS + 1, ..FilterParams::default() },
        ] {
            let cfg = FilterConfig { params: bad, ..config() };
            assert_eq!(DepthFilter::new(&cfg, &mut memory).err(), Some(FilterError::BadParams));
        }
    }

    #[test]
    fn nothing_works_before_a_prior_is_set() {
        let mut memory = [0.0f32; 7 * W * H];
        let mut filter = DepthFilter::new(&config(), &mut memory).expect("filter");
        assert_eq!(filter.inv_depth().err(), Some(FilterError::NotInitialised));
        assert_eq!(filter.update_pixel(0, 0, meas(0.5, 1e-4)), Err(FilterError::NotInitialised));
        assert_eq!(filter.update_from_points(&[]), Err(FilterError::NotInitialised));
        assert_eq!(filter.status(0), None);
    }

    #[test]
    fn prior_follows_method_step_10() {
        let p = FilterParams::default();
        let s = Seed::from_prior(2.0, 0.1, &p).expect("seed");
        assert_eq!((s.a, s.b), (10.0, 10.0));
        assert_eq!(s.mu, 0.5);
        // sigma2 = Sigma^2, squared in f64 and rounded once.
        assert_eq!(s.sigma2, ((0.1f32 as f64) * (0.1f32 as f64)) as f32);
        assert!((s.z_range - 0.2).abs() < 1e-7);
        // mu - sigma <= 0: z_min is clamped to 1e-6, so the range is mu + sigma - 1e-6.
        let c = Seed::from_prior(1.0, 1.5, &p).expect("seed");
        assert!(((c.z_range as f64) - (2.5 - 1e-6)).abs() < 1e-6);
    }

    #[test]
    fn bad_prior_pixel_is_named_and_changes_nothing() {
        let mut memory = [0.0f32; 7 * W * H];
        let mut filter = ready(&mut memory);
        let before = filter.seed(5);
        for (bad_depth, bad_sigma) in
            [(f32::NAN, 0.1), (0.0, 0.1), (-1.0, 0.1), (2.0, 0.0), (2.0, f32::INFINITY), (2.0, 1e-30)]
        {
            let mut depth = [3.0f32; W * H];
            let mut sigma = [0.2f32; W * H];
            depth[7] = bad_depth;
            sigma[7] = bad_sigma;
            assert_eq!(filter.init_from_prior(&depth, &sigma), Err(FilterError::BadPrior { index: 7 }));
            assert_eq!(filter.seed(5), before);
        }
        assert_eq!(
            filter.init_from_prior(&[1.0; 3], &[0.1; W * H]),
            Err(FilterError::LengthMismatch { expected: W * H, got: 3 })
        );
    }

    #[test]
    fn invalid_measurements_are_refused() {
        assert!(Measurement::new(f32::NAN, 1e-4).is_none());
        assert!(Measurement::new(0.0, 1e-4).is_none());
        assert!(Measurement::new(0.5, 0.0).is_none());
        assert!(Measurement::new(0.5, f32::INFINITY).is_none());
        assert!(Measurement::new(0.5, 1e-40).is_none());
        let angle = px_error_angle(200.0);
        let ray = [0.1, 0.0, 1.0];
        let t = [0.3, 0.0, 0.0];
        assert!(Measurement::from_triangulation(ray, 2.0, t, angle).is_ok());
        assert_eq!(Measurement::from_triangulation(ray, -2.0, t, angle), Err(MeasurementError::BehindCamera));
        assert_eq!(
            Measurement::from_triangulation([0.0, 0.0, -1.0], 2.0, t, angle),
            Err(MeasurementError::BehindCamera)
        );
        assert_eq!(Measurement::from_triangulation(ray, 2.0, [0.0; 3], angle), Err(MeasurementError::NoBaseline));
        assert_eq!(Measurement::from_triangulation(ray, f32::NAN, t, angle), Err(MeasurementError::NonFinite));
        // Moving straight along the ray: no parallax, the triangle never closes.
        assert_eq!(
            Measurement::from_triangulation([0.0, 0.0, 1.0], 2.0, [0.0, 0.0, 0.5], angle),
            Err(MeasurementError::Degenerate)
        );
        // A point much farther than baseline / px_error_angle: also open.
        assert_eq!(
            Measurement::from_triangulation(ray, 1e6, [0.01, 0.0, 0.0], angle),
            Err(MeasurementError::Degenerate)
        );
    }

    #[test]
    fn tau_is_one_pixel_of_disparity_for_a_fronto_parallel_stereo_pair() {
        // Centre pixel, sideways baseline B, depth d, focal f: disparity f B / d,
        // so one pixel moves the inverse depth by about 1 / (f B).
        let (f, baseline, d) = (200.0f32, 0.5f32, 4.0f32);
        let m = Measurement::from_triangulation([0.0, 0.0, 1.0], d, [baseline, 0.0, 0.0], px_error_angle(f))
            .expect("measurement");
        // SVO's symmetric depth error (0.5 (1/(d - tau) - 1/(d + tau))) and its
        // fixed angle per pixel make this ~6% larger here; more than 10% off
        // would mean a wrong angle or a wrong range/z-depth conversion.
        let expected_sd = 1.0 / (f as f64 * baseline as f64);
        let sd = libm::sqrt(m.tau2() as f64);
        assert!((sd / expected_sd - 1.0).abs() < 0.1, "sd {sd} vs {expected_sd}");
        assert_eq!(m.inv_depth(), 0.25);
    }

    #[test]
    fn a_point_in_keyframe_coordinates_is_its_own_ray_and_depth() {
        let angle = px_error_angle(200.0);
        let t = [0.3, 0.05, 0.0];
        let x = [0.4, -0.2, 2.0];
        let from_ray = Measurement::from_triangulation([0.2, -0.1, 1.0], 2.0, t, angle);
        assert_eq!(Measurement::from_point(x, t, angle), from_ray);
        assert_eq!(from_ray.map(|m| m.inv_depth()), Ok(0.5));
        assert_eq!(Measurement::from_point([0.1, 0.0, -2.0], t, angle), Err(MeasurementError::BehindCamera));
    }

    #[test]
    fn an_inlier_pulls_mu_and_shrinks_sigma() {
        let p = FilterParams::default();
        let mut s = Seed::from_prior(2.0, 0.1, &p).expect("seed");
        let before = s;
        s.update(meas(0.52, 1e-4), &p).expect("update");
        assert!(s.mu > before.mu && s.mu < 0.52);
        assert!(s.sigma2 < before.sigma2);
        // Straight from the prior the Gaussian's peak 0.4 / sigma is below the
        // uniform density 1 / z_range = 0.5 / sigma, so even a perfect inlier
        // lowers the inlier ratio; once sigma is small against z_range an
        // inlier raises it.
        assert!(s.a / (s.a + s.b) < 0.5);
        let mut confident = Seed { a: 10.0, b: 10.0, mu: 0.5, sigma2: 1e-4, z_range: 0.2 };
        confident.update(meas(0.505, 1e-4), &p).expect("update");
        assert!(confident.a > 10.0 && confident.a / (confident.a + confident.b) > 0.5);
    }

    #[test]
    fn a_far_outlier_only_raises_b() {
        let p = FilterParams::default();
        let mut s = Seed::from_prior(2.0, 0.01, &p).expect("seed");
        let before = s;
        s.update(meas(0.6, 1e-6), &p).expect("update");
        // N(x | mu, .) underflows: the update is the Beta posterior of an outlier.
        assert_eq!((s.mu, s.sigma2, s.a), (before.mu, before.sigma2, before.a));
        assert!((s.b - (before.b + 1.0)).abs() < 1e-5);
    }

    #[test]
    fn a_degenerate_update_is_refused_and_the_seed_never_becomes_nan() {
        let p = FilterParams::default();
        // sigma2 far below mu^2 * 1e-16: the f64 update cancels to sigma2 = 0.
        // (A range this narrow keeps the seed from counting as converged.)
        let mut s = Seed { a: 10.0, b: 10.0, mu: 1.0, sigma2: 1e-30, z_range: 1e-20 };
        assert_eq!(s.status(&p), SeedStatus::Updating);
        let before = s;
        assert_eq!(s.update(meas(2.0, 1e-4), &p), Err(UpdateRejected::Numerical));
        assert_eq!(s, before);
        // Extreme but valid measurements keep every field finite.
        let mut s = Seed::from_prior(2.0, 0.1, &p).expect("seed");
        for m in [meas(f32::MAX, f32::MAX), meas(f32::MIN_POSITIVE, f32::MIN_POSITIVE), meas(1e30, 1e-30)] {
            let _ = s.update(m, &p);
            for v in [s.a, s.b, s.mu, s.sigma2, s.z_range] {
                assert!(v.is_finite() && v > 0.0, "{s:?}");
            }
        }
    }

    #[test]
    fn settled_seeds_take_no_more_updates() {
        let p = FilterParams::default();
        let mut converged = Seed { a: 20.0, b: 5.0, mu: 0.5, sigma2: 1e-8, z_range: 0.2 };
        assert_eq!(converged.status(&p), SeedStatus::Converged);
        let before = converged;
        assert_eq!(converged.update(meas(0.5, 1e-6), &p), Err(UpdateRejected::Settled));
        assert_eq!(converged, before);
        let mut diverged = Seed { a: 1.0, b: 10.0, mu: 0.5, sigma2: 1e-2, z_range: 0.2 };
        assert_eq!(diverged.status(&p), SeedStatus::Diverged);
        assert_eq!(diverged.update(meas(0.5, 1e-6), &p), Err(UpdateRejected::Settled));
        // Low inlier ratio wins over a small sigma: an outlier pixel is not "converged".
        let both = Seed { a: 1.0, b: 10.0, mu: 0.5, sigma2: 1e-8, z_range: 0.2 };
        assert_eq!(both.status(&p), SeedStatus::Diverged);
    }

    fn measured_pixels(filter: &DepthFilter<'_>, prior: &[Option<Seed>]) -> [bool; W * H] {
        let mut changed = [false; W * H];
        for (i, c) in changed.iter_mut().enumerate() {
            *c = filter.seed(i) != prior[i];
        }
        changed
    }

    #[test]
    fn a_point_updates_its_3x3_patch_clipped_at_the_border() {
        let mut memory = [0.0f32; 7 * W * H];
        let mut filter = ready(&mut memory);
        let prior: [Option<Seed>; W * H] = core::array::from_fn(|i| filter.seed(i));
        let m = meas(0.52, 1e-4);
        let points = [
            PatchPoint { col: 0, row: 0, measurement: m },
            PatchPoint { col: 4, row: 2, measurement: m },
            PatchPoint { col: W, row: 0, measurement: m },
            PatchPoint { col: 0, row: usize::MAX, measurement: m },
        ];
        let stats = filter.update_from_points(&points).expect("update");
        assert_eq!(stats, UpdateStats { points_outside: 2, measured: 4 + 9, updated: 4 + 9, settled: 0, numerical: 0 });
        let changed = measured_pixels(&filter, &prior);
        for row in 0..H {
            for col in 0..W {
                let near_corner = row <= 1 && col <= 1;
                let near_point = (1..=3).contains(&row) && (3..=5).contains(&col);
                assert_eq!(changed[row * W + col], near_corner || near_point, "pixel ({col}, {row})");
            }
        }
        // Every patch pixel got the same measurement, hence the same seed.
        assert_eq!(filter.seed(0), filter.seed(W + 1));
    }

    #[test]
    fn a_larger_patch_radius_updates_the_whole_larger_patch() {
        let mut memory = [0.0f32; 7 * W * H];
        let cfg = FilterConfig { params: FilterParams { patch_radius: 2, ..FilterParams::default() }, ..config() };
        let mut filter = DepthFilter::new(&cfg, &mut memory).expect("filter");
        filter.init_from_prior(&[2.0; W * H], &[0.1; W * H]).expect("prior");
        let prior: [Option<Seed>; W * H] = core::array::from_fn(|i| filter.seed(i));
        let points = [PatchPoint { col: 4, row: 2, measurement: meas(0.52, 1e-4) }];
        let stats = filter.update_from_points(&points).expect("update");
        // Rows 0..=4 and columns 2..=6, clipped at the image border.
        let rows = (0..=4).filter(|r| *r < H).count();
        let cols = (2..=6).filter(|c| *c < W).count();
        assert_eq!(stats.updated, rows * cols);
        let changed = measured_pixels(&filter, &prior);
        for row in 0..H {
            for col in 0..W {
                assert_eq!(changed[row * W + col], row <= 4 && (2..=6).contains(&col), "pixel ({col}, {row})");
            }
        }
    }

    #[test]
    fn overlapping_patches_give_each_pixel_one_measurement_own_point_first() {
        let mut memory = [0.0f32; 7 * W * H];
        let mut filter = ready(&mut memory);
        let (near, far) = (meas(0.55, 1e-4), meas(0.45, 1e-4));
        // Two neighbouring points; the second is listed first, so shared
        // neighbours take its measurement, but each centre keeps its own.
        let points = [
            PatchPoint { col: 3, row: 1, measurement: far },
            PatchPoint { col: 2, row: 1, measurement: near },
            PatchPoint { col: 2, row: 1, measurement: far },
        ];
        let stats = filter.update_from_points(&points).expect("update");
        assert_eq!(stats.measured, 12);
        assert_eq!(stats.updated, 12);
        let p = FilterParams::default();
        let once = |m: Measurement| {
            let mut s = Seed::from_prior(2.0, 0.1, &p).expect("seed");
            s.update(m, &p).expect("update");
            Some(s)
        };
        assert_eq!(filter.seed(W + 2), once(near), "own centre, first duplicate wins");
        assert_eq!(filter.seed(W + 3), once(far), "own centre");
        assert_eq!(filter.seed(2), once(far), "shared neighbour: first point in order");
        assert_eq!(filter.seed(1), once(near), "only the (2, 1) patch covers it");
    }

    #[test]
    fn outputs_are_per_pixel_slices_and_masks() {
        let mut memory = [0.0f32; 7 * W * H];
        let mut filter = ready(&mut memory);
        assert_eq!(filter.inv_depth().map(|s| s.len()), Ok(W * H));
        assert!(filter.inv_depth().expect("mu").iter().all(|&v| v == 0.5));
        let prior_var = ((0.1f32 as f64) * (0.1f32 as f64)) as f32;
        assert!(filter.variance().expect("var").iter().all(|&v| v == prior_var));
        let mut mask = [true; W * H];
        filter.write_convergence_mask(&mut mask).expect("mask");
        assert!(mask.iter().all(|c| !c));
        let mut status = [SeedStatus::Converged; W * H];
        filter.write_status(&mut status).expect("status");
        assert!(status.iter().all(|s| *s == SeedStatus::Updating));
        assert_eq!(
            filter.write_convergence_mask(&mut [false; 2]),
            Err(FilterError::LengthMismatch { expected: W * H, got: 2 })
        );
        assert_eq!(filter.update_pixel(W, 0, meas(0.5, 1e-4)), Err(FilterError::OutOfImage { col: W, row: 0 }));
        assert_eq!(filter.update_pixel(1, 1, meas(0.52, 1e-4)), Ok(Ok(())));
        assert_ne!(filter.inv_depth().expect("mu")[W + 1], 0.5);
    }
}
