//! The two-view pose a user asks for (`ovo pose2`): the essential-matrix
//! pose, checked against a homography by GRIC. When the homography wins and
//! is a rotation (`H ~ R`), the motion is rotation-only / low parallax: the
//! rotation comes from H and the model says so; the unit translation is the
//! essential matrix's and must not be trusted (METHOD.md: fall back to PnP).
//! When the essential matrix fails outright (no parallax: cheirality or no
//! model) but a rotation homography explains the matches, the result is that
//! rotation with `t = 0` (the translation is unobservable, not unit).

use super::essential::{self, EssentialConfig, EssentialEstimate};
use super::gric::{gric, Model};
use super::homography::{self, HomographyConfig};
use super::se3::Se3;
use super::GeometryError;

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TwoViewConfig {
    pub essential: EssentialConfig,
    /// GRIC noise level in normalised units (DF-VO: 0.8 px / focal).
    pub gric_sigma: f64,
    /// Relative spread of H's singular values accepted as a rotation.
    pub rotation_tolerance: f64,
    /// RANSAC cap for the homography: GRIC only needs the best H to be
    /// roughly right, and a general scene never lets H's RANSAC stop early.
    pub homography_max_iterations: u32,
}

impl TwoViewConfig {
    pub fn with_pixel_threshold(threshold_px: f64, mean_focal: f64) -> Self {
        TwoViewConfig {
            essential: EssentialConfig::with_pixel_threshold(threshold_px, mean_focal),
            gric_sigma: 0.8 / mean_focal,
            rotation_tolerance: 0.02,
            homography_max_iterations: 200,
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TwoViewModel {
    Essential,
    HomographyRotation,
}

impl TwoViewModel {
    pub fn name(self) -> &'static str {
        match self {
            TwoViewModel::Essential => "essential",
            TwoViewModel::HomographyRotation => "homography-rotation",
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TwoViewEstimate {
    pub pose: Se3,
    pub model: TwoViewModel,
    pub inliers: usize,
    pub gric_essential: f64,
    pub gric_homography: f64,
    /// `None` when only the rotation homography succeeded.
    pub essential: Option<EssentialEstimate>,
}

pub fn estimate(x0: &[[f64; 2]], x1: &[[f64; 2]], cfg: &TwoViewConfig, mask: &mut [bool]) -> Result<TwoViewEstimate, GeometryError> {
    if !(cfg.gric_sigma > 0.0) {
        return Err(GeometryError::BadConfig);
    }
    let hcfg = HomographyConfig {
        threshold: cfg.essential.threshold,
        confidence: cfg.essential.confidence,
        max_iterations: cfg.essential.max_iterations.min(cfg.homography_max_iterations),
        seed: cfg.essential.seed ^ 0x4848,
    };
    let est = match essential::estimate(x0, x1, &cfg.essential, mask) {
        Ok(e) => e,
        Err(err @ (GeometryError::Cheirality | GeometryError::NoModel)) => {
            let h = homography::estimate(x0, x1, &hcfg).map_err(|_| err)?;
            let r = homography::as_rotation(&h.h, cfg.rotation_tolerance).ok_or(err)?;
            if 5 * h.inliers < x0.len() || h.inliers < 8 {
                return Err(err);
            }
            for (m, (a, b)) in mask.iter_mut().zip(x0.iter().zip(x1)) {
                *m = homography::sampson_sq(&h.h, *a, *b) <= hcfg.threshold * hcfg.threshold;
            }
            let g_h = gric(x0.iter().zip(x1).map(|(a, b)| homography::sampson_sq(&h.h, *a, *b)), cfg.gric_sigma, Model::Homography);
            return Ok(TwoViewEstimate {
                pose: Se3 { r, t: [0.0; 3] },
                model: TwoViewModel::HomographyRotation,
                inliers: h.inliers,
                gric_essential: f64::INFINITY,
                gric_homography: g_h,
                essential: None,
            });
        }
        Err(e) => return Err(e),
    };
    let g_e = gric(x0.iter().zip(x1).map(|(a, b)| essential::sampson_sq(&est.e, *a, *b)), cfg.gric_sigma, Model::Essential);
    let mut out = TwoViewEstimate {
        pose: est.pose,
        model: TwoViewModel::Essential,
        inliers: est.inliers,
        gric_essential: g_e,
        gric_homography: f64::INFINITY,
        essential: Some(est),
    };
    let Ok(h) = homography::estimate(x0, x1, &hcfg) else { return Ok(out) };
    let g_h = gric(x0.iter().zip(x1).map(|(a, b)| homography::sampson_sq(&h.h, *a, *b)), cfg.gric_sigma, Model::Homography);
    out.gric_homography = g_h;
    if g_h < g_e {
        if let Some(r) = homography::as_rotation(&h.h, cfg.rotation_tolerance) {
            out.pose = Se3 { r, t: est.pose.t };
            out.model = TwoViewModel::HomographyRotation;
            out.inliers = h.inliers;
        }
    }
    Ok(out)
}
