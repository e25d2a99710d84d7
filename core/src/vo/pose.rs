//! The two pose solvers of one frame, on the odometry's fixed buffers:
//! 2D-2D (essential + GRIC + triangulation scale) and PnP on the keyframe
//! points lifted with the keyframe's filtered depth.
//!
//! Poses here are keyframe-to-frame, `X_t = R X_k + t` (the geometry
//! module's convention), metric in the units of the depth prior.

use heapless::Vec;

use super::config::{OdometryConfig, MAX_POINTS};
use super::track::{finite_pose, Failure};
use crate::geometry::correspondences::Correspondence;
use crate::geometry::essential::{self, EssentialConfig, EssentialEstimate};
use crate::geometry::gric::{gric, Model};
use crate::exec::{for_each_part, Executor};
use crate::geometry::homography::{self, HomographyConfig, HomographyEstimate};
use crate::geometry::linalg::{Mat3, Vec3};
use crate::geometry::pnp::{self, PnpConfig};
use crate::geometry::scale::{median_scale, robust_scale, ScaleConfig};
use crate::geometry::se3::Se3;
use crate::geometry::triangulation::triangulate_pair;
use crate::geometry::GeometryError;
use crate::refine::filter::PatchPoint;

/// Essential RANSAC runs solved side by side at most; more runs go in
/// groups of this many, in order.
pub(crate) const RUN_SLOTS: usize = 5;

/// What one task of the 2D-2D solver's RANSAC stage found: an essential
/// run (into its own mask) or the homography.
#[derive(Clone, Copy, Debug)]
pub(crate) enum RunOut {
    NotRun,
    Essential(Result<EssentialEstimate, GeometryError>),
    Homography(Option<HomographyEstimate>),
}

/// One task's buffers in the RANSAC stage: its result and its inliers.
pub(crate) struct RunSlot {
    pub out: RunOut,
    pub mask: [bool; MAX_POINTS],
}

/// Per-frame buffers, sized once. `x0`/`x1` hold the normalised
/// correspondences, `best` the 2D-2D inliers; `world`/`obs`/`src` the PnP
/// problem (lifted keyframe points, their observations, and which
/// correspondence each came from), `mask` its inliers; `runs` the result
/// and inliers of each essential run of a group (and the homography's
/// result, whose mask is unused).
pub(crate) struct Scratch {
    pub corr: Vec<Correspondence, MAX_POINTS>,
    pub x0: [[f64; 2]; MAX_POINTS],
    pub x1: [[f64; 2]; MAX_POINTS],
    pub mask: [bool; MAX_POINTS],
    pub runs: [RunSlot; RUN_SLOTS + 1],
    pub best: [bool; MAX_POINTS],
    pub world: [Vec3; MAX_POINTS],
    pub obs: [[f64; 2]; MAX_POINTS],
    pub src: [usize; MAX_POINTS],
    pub tri: [f64; MAX_POINTS],
    pub reference: [f64; MAX_POINTS],
    pub ratios: [f64; MAX_POINTS],
    pub patch: Vec<PatchPoint, MAX_POINTS>,
}

impl Scratch {
    pub fn new() -> Self {
        Scratch {
            corr: Vec::new(),
            x0: [[0.0; 2]; MAX_POINTS],
            x1: [[0.0; 2]; MAX_POINTS],
            mask: [false; MAX_POINTS],
            runs: core::array::from_fn(|_| RunSlot { out: RunOut::NotRun, mask: [false; MAX_POINTS] }),
            best: [false; MAX_POINTS],
            world: [[0.0; 3]; MAX_POINTS],
            obs: [[0.0; 2]; MAX_POINTS],
            src: [0; MAX_POINTS],
            tri: [0.0; MAX_POINTS],
            reference: [0.0; MAX_POINTS],
            ratios: [0.0; MAX_POINTS],
            patch: Vec::new(),
        }
    }

    /// Normalises the selected correspondences into `x0`/`x1`; returns their count.
    pub fn normalise(&mut self, cfg: &OdometryConfig) -> usize {
        let n = self.corr.len().min(MAX_POINTS);
        for (k, c) in self.corr.iter().take(n).enumerate() {
            if let (Some(a), Some(b)) = (self.x0.get_mut(k), self.x1.get_mut(k)) {
                *a = cfg.camera.normalize([c.p0[0] as f64, c.p0[1] as f64]);
                *b = cfg.camera.normalize([c.p1[0] as f64, c.p1[1] as f64]);
            }
        }
        n
    }
}

/// The keyframe's depth at an integer keyframe pixel from the filter's
/// inverse-depth plane; `None` outside or where it is not usable.
pub(crate) fn depth_at(inv_depth: &[f32], width: usize, p: [f32; 2]) -> Option<f64> {
    if !(p[0] >= 0.0 && p[1] >= 0.0) {
        return None;
    }
    let (x, y) = (p[0] as usize, p[1] as usize);
    if x >= width {
        return None;
    }
    let inv = *inv_depth.get(y.checked_mul(width)?.checked_add(x)?)? as f64;
    let d = 1.0 / inv;
    if inv > 0.0 && d.is_finite() {
        Some(d)
    } else {
        None
    }
}

/// Metric keyframe depth (z) of a keyframe pixel, as the last measured
/// frame triangulated it: the chain a frame's scale is measured against
/// while it tracks the same keyframe. Sorted by pixel index.
pub(crate) type Chain = Vec<(u32, f64), MAX_POINTS>;

/// How far (pixels, square rings) [`chained_depth`] looks around a
/// keyframe pixel that has no chain point itself: a point moved into a new
/// keyframe lands near, not on, the corner detected there.
pub(crate) const CHAIN_RADIUS: i64 = 6;

/// The chained depth at keyframe pixel `p` (integer), or at the nearest
/// pixel (ring by ring, each ring in a fixed order) within
/// [`CHAIN_RADIUS`] that has one.
pub(crate) fn chained_depth(chain: &[(u32, f64)], width: usize, p: [f32; 2]) -> Option<f64> {
    if !(p[0] >= 0.0 && p[1] >= 0.0) || p[0] as usize >= width {
        return None;
    }
    let (x, y) = (p[0] as i64, p[1] as i64);
    let at = |cx: i64, cy: i64| -> Option<f64> {
        if cx < 0 || cy < 0 || cx >= width as i64 {
            return None;
        }
        let index = u32::try_from(cy.checked_mul(width as i64)?.checked_add(cx)?).ok()?;
        let k = chain.binary_search_by_key(&index, |e| e.0).ok()?;
        chain.get(k).map(|e| e.1)
    };
    if let Some(d) = at(x, y) {
        return Some(d);
    }
    for r in 1..=CHAIN_RADIUS {
        for dy in -r..=r {
            for dx in -r..=r {
                if dx.abs().max(dy.abs()) == r {
                    if let Some(d) = at(x + dx, y + dy) {
                        return Some(d);
                    }
                }
            }
        }
    }
    None
}

/// What the 2D-2D solver found.
#[derive(Clone, Copy, Debug)]
pub(crate) struct TwoView {
    /// Metric keyframe-to-frame pose, when 2D-2D succeeded.
    pub pose: Result<Se3, Failure>,
    pub inliers: usize,
    pub scale: f64,
    pub scale_inliers: usize,
    /// The scale came from the chain, not the keyframe's depth.
    pub scale_chained: bool,
    /// The rotation of a rotation homography, when GRIC detected one.
    pub rotation: Option<Mat3>,
    pub gric_essential: f64,
    pub gric_homography: f64,
}

/// Essential RANSAC (best of `essential_runs` seeded runs), GRIC against a
/// homography, then the scale from triangulated inliers against the
/// keyframe depth. The 2D-2D inliers are left in `s.best[..n]`.
pub(crate) fn two_view(cfg: &OdometryConfig, exec: &dyn Executor, s: &mut Scratch, n: usize, inv_depth: &[f32], chain: &[(u32, f64)], seed: u64) -> TwoView {
    let focal = cfg.camera.mean_focal();
    let mut out = TwoView {
        pose: Err(Failure::Essential(GeometryError::NoModel)),
        inliers: 0,
        scale: 0.0,
        scale_inliers: 0,
        scale_chained: false,
        rotation: None,
        gric_essential: f64::INFINITY,
        gric_homography: f64::INFINITY,
    };
    let (Some(x0), Some(x1)) = (s.x0.get(..n), s.x1.get(..n)) else { return out };
    let mut ecfg = EssentialConfig::with_pixel_threshold(cfg.essential_threshold_px, focal);
    ecfg.confidence = cfg.essential_confidence;
    ecfg.max_iterations = cfg.essential_max_iterations;
    ecfg.min_front_fraction = cfg.min_front_fraction;
    let mut best: Option<EssentialEstimate> = None;
    let mut last_err = GeometryError::NoModel;
    // GRIC: a homography that explains the matches at least as well and is a
    // rotation means rotation-only / low parallax.
    let hcfg = HomographyConfig {
        threshold: ecfg.threshold,
        confidence: ecfg.confidence,
        max_iterations: ecfg.max_iterations.min(200),
        seed: seed ^ 0x4848,
    };
    // The seeded runs and the homography are independent: each is a task
    // of its own (a run into its own mask), and the best run is picked
    // below in run order, so the result is the sequential one on any
    // executor.
    let mut h = None;
    let runs = cfg.essential_runs as usize;
    let mut first = 0;
    while first < runs {
        let count = (runs - first).min(RUN_SLOTS);
        let with_h = first == 0;
        let tasks = count + usize::from(with_h);
        let Some(slots) = s.runs.get_mut(..tasks) else { return out };
        for_each_part(exec, slots, 1, &|i, slot, _| {
            let Some(RunSlot { out: found, mask }) = slot.first_mut() else { return };
            let Some(mask) = mask.get_mut(..n) else {
                *found = RunOut::NotRun;
                return;
            };
            *found = if i < count {
                let mut c = ecfg;
                c.seed = seed.wrapping_add(0x9e37_79b9_7f4a_7c15u64.wrapping_mul((first + i) as u64 + 1));
                RunOut::Essential(essential::estimate(x0, x1, &c, mask))
            } else {
                RunOut::Homography(homography::estimate(x0, x1, &hcfg).ok())
            };
        });
        for i in 0..tasks {
            let Some(o) = s.runs.get(i).map(|r| r.out) else { return out };
            match o {
                RunOut::Essential(Ok(e)) if finite_pose(&e.pose) => {
                    if best.is_none_or(|b| e.inliers > b.inliers) {
                        best = Some(e);
                        if let (Some(dst), Some(src)) = (s.best.get_mut(..n), s.runs.get(i).and_then(|r| r.mask.get(..n))) {
                            dst.copy_from_slice(src);
                        }
                    }
                }
                RunOut::Essential(Ok(_)) => last_err = GeometryError::NonFinite,
                RunOut::Essential(Err(e)) => last_err = e,
                RunOut::Homography(found) => h = found,
                RunOut::NotRun => return out,
            }
        }
        first += count;
    }
    let sigma = cfg.gric_sigma_px / focal;
    if let Some(h) = &h {
        out.gric_homography = gric(x0.iter().zip(x1).map(|(a, b)| homography::sampson_sq(&h.h, *a, *b)), sigma, Model::Homography);
    }
    let Some(e) = best else {
        // No essential matrix (no parallax): rotation-only if H is a rotation
        // explaining a fifth of the matches.
        if let Some(h) = &h {
            if 5 * h.inliers >= n && h.inliers >= 8 {
                out.rotation = homography::as_rotation(&h.h, cfg.rotation_tolerance);
            }
        }
        out.pose = Err(if out.rotation.is_some() { Failure::RotationOnly } else { Failure::Essential(last_err) });
        return out;
    };
    out.gric_essential = gric(x0.iter().zip(x1).map(|(a, b)| essential::sampson_sq(&e.e, *a, *b)), sigma, Model::Essential);
    out.inliers = e.inliers;
    if let Some(h) = &h {
        if out.gric_homography < out.gric_essential {
            out.rotation = homography::as_rotation(&h.h, cfg.rotation_tolerance);
        }
    }
    if out.rotation.is_some() {
        out.pose = Err(Failure::RotationOnly);
        return out;
    }
    // Scale: triangulate the inliers with the unit-baseline pose and compare
    // their depth with the chain's, where enough of them are chained, else
    // with the keyframe's (DF-VO's RANSAC over depth ratios, or their median).
    let chained = cfg.chain_scale && chain.len() >= cfg.chain_min_points;
    let m_chain = if chained { scale_pairs(s, n, &e.pose, |c| chained_depth(chain, cfg.width, c.p0)) } else { 0 };
    let use_chain = chained && m_chain >= cfg.chain_min_points;
    let m = if use_chain { m_chain } else { scale_pairs(s, n, &e.pose, |c| depth_at(inv_depth, cfg.width, c.p0)) };
    let scfg = ScaleConfig { threshold: cfg.scale_threshold, trials: cfg.scale_trials, min_points: cfg.scale_min_points, seed: seed ^ 0x5ca1e };
    let (Some(tri), Some(reference)) = (s.tri.get(..m), s.reference.get(..m)) else { return out };
    let estimate = if use_chain || cfg.scale_median { median_scale(tri, reference, cfg.scale_min_points, &mut s.ratios) } else { robust_scale(tri, reference, &scfg) };
    match estimate {
        Ok(sc) if sc.scale > 0.0 && sc.scale.is_finite() => {
            let pose = Se3 { r: e.pose.r, t: [e.pose.t[0] * sc.scale, e.pose.t[1] * sc.scale, e.pose.t[2] * sc.scale] };
            out.scale = sc.scale;
            out.scale_inliers = sc.inliers;
            out.scale_chained = use_chain;
            out.pose = if finite_pose(&pose) { Ok(pose) } else { Err(Failure::NonFinitePose) };
        }
        Ok(_) => out.pose = Err(Failure::Scale(GeometryError::Degenerate)),
        Err(err) => out.pose = Err(Failure::Scale(err)),
    }
    out
}

/// Triangulates the 2D-2D inliers (`s.best[..n]`) with the unit-baseline
/// `pose` into `s.tri`, their reference depth from `reference` into
/// `s.reference`, for those that have one; returns how many.
fn scale_pairs(s: &mut Scratch, n: usize, pose: &Se3, reference: impl Fn(&Correspondence) -> Option<f64>) -> usize {
    let mut m = 0usize;
    for k in 0..n {
        if !s.best.get(k).copied().unwrap_or(false) {
            continue;
        }
        let (Some(a), Some(b), Some(c)) = (s.x0.get(k), s.x1.get(k), s.corr.get(k)) else { continue };
        let Some(r) = reference(c) else { continue };
        let Ok(p) = triangulate_pair(*a, *b, pose) else { continue };
        if let (Some(t), Some(slot)) = (s.tri.get_mut(m), s.reference.get_mut(m)) {
            *t = p[2];
            *slot = r;
            m += 1;
        }
    }
    m
}

/// PnP: every correspondence whose keyframe pixel has a usable depth is
/// lifted (`world`), observed at its normalised frame point (`obs`);
/// RANSAC + refinement. Returns the pose, the inlier count and the size of
/// the packed problem (`s.mask[..m]` marks the inliers, `s.src` maps back)
/// and whether the points were the chain's.
pub(crate) fn pnp(cfg: &OdometryConfig, s: &mut Scratch, n: usize, inv_depth: &[f32], chain: &[(u32, f64)], seed: u64) -> Result<(Se3, usize, usize, bool), Failure> {
    // The chain's points where enough correspondences have one (the scale
    // then continues the last measured frame's), else the keyframe's depth.
    let hits = if cfg.chain_scale && chain.len() >= cfg.chain_min_points { s.corr.iter().take(n).filter(|c| chained_depth(chain, cfg.width, c.p0).is_some()).count() } else { 0 };
    let use_chain = hits >= cfg.chain_min_points.max(cfg.pnp_min_inliers);
    let mut m = 0usize;
    for k in 0..n {
        let (Some(c), Some(b)) = (s.corr.get(k), s.x1.get(k)) else { continue };
        let d = if use_chain { chained_depth(chain, cfg.width, c.p0) } else { depth_at(inv_depth, cfg.width, c.p0) };
        let Some(d) = d else { continue };
        let x = cfg.camera.backproject([c.p0[0] as f64, c.p0[1] as f64], d);
        if let (Some(w), Some(o), Some(src)) = (s.world.get_mut(m), s.obs.get_mut(m), s.src.get_mut(m)) {
            *w = x;
            *o = *b;
            *src = k;
            m += 1;
        }
    }
    let mut pcfg = PnpConfig::with_pixel_threshold(cfg.pnp_threshold_px, cfg.camera.mean_focal());
    pcfg.max_iterations = cfg.pnp_iterations;
    pcfg.seed = seed ^ 0x9e9;
    let (Some(world), Some(obs), Some(mask)) = (s.world.get(..m), s.obs.get(..m), s.mask.get_mut(..m)) else {
        return Err(Failure::Pnp(GeometryError::Capacity));
    };
    let est = pnp::estimate(world, obs, &pcfg, mask).map_err(Failure::Pnp)?;
    if est.inliers < cfg.pnp_min_inliers {
        return Err(Failure::Pnp(GeometryError::TooFewPoints));
    }
    if !finite_pose(&est.pose) {
        return Err(Failure::NonFinitePose);
    }
    Ok((est.pose, est.inliers, m, use_chain))
}
