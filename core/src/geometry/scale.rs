//! Scale recovery (METHOD.md step 6): the unit-baseline triangulated depths
//! are aligned with a reference depth (DepthNet or the filtered keyframe
//! depth) by a robust ratio, as DF-VO does with RANSAC over depth ratios.
//!
//! Each trial takes one ratio `s_i = ref_i / tri_i` as the hypothesis; the
//! ratios within `threshold` *relative* to it (`|s_j / s - 1| < threshold`)
//! are its inliers. The scale is the mean of the best hypothesis' inliers.
//! (DF-VO thresholds the ratio absolutely at 0.1, which assumes metres and
//! ~1 m baselines; relative keeps it meaningful for indoor motion.)

use super::GeometryError;
use crate::rng::Pcg32;

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ScaleConfig {
    pub threshold: f64,
    pub trials: u32,
    /// Fewest valid ratios accepted.
    pub min_points: usize,
    pub seed: u64,
}

impl Default for ScaleConfig {
    fn default() -> Self {
        ScaleConfig { threshold: 0.1, trials: 100, min_points: 10, seed: 0 }
    }
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ScaleEstimate {
    pub scale: f64,
    pub inliers: usize,
}

fn ratio(tri: f64, reference: f64) -> Option<f64> {
    let r = reference / tri;
    if tri > 0.0 && reference > 0.0 && r.is_finite() {
        Some(r)
    } else {
        None
    }
}

/// Robust `reference / triangulated` scale. Pairs where either depth is not
/// positive and finite are ignored; errors when fewer than `min_points`
/// remain or the slices differ in length.
pub fn robust_scale(tri: &[f64], reference: &[f64], cfg: &ScaleConfig) -> Result<ScaleEstimate, GeometryError> {
    if tri.len() != reference.len() {
        return Err(GeometryError::LengthMismatch);
    }
    if !(cfg.threshold > 0.0) || cfg.trials == 0 {
        return Err(GeometryError::BadConfig);
    }
    let valid = tri.iter().zip(reference).filter(|(t, r)| ratio(**t, **r).is_some()).count();
    if valid < cfg.min_points.max(1) {
        return Err(GeometryError::TooFewPoints);
    }
    let mut rng = Pcg32::new(cfg.seed, 0x5ca1e);
    let score = |s: f64| -> (usize, f64) {
        let mut n = 0;
        let mut sum = 0.0;
        for (t, r) in tri.iter().zip(reference) {
            if let Some(q) = ratio(*t, *r) {
                if libm::fabs(q / s - 1.0) < cfg.threshold {
                    n += 1;
                    sum += q;
                }
            }
        }
        (n, sum)
    };
    let mut best = (0usize, 0.0f64);
    for _ in 0..cfg.trials {
        // The k-th valid ratio, k uniform.
        let k = rng.below(valid as u32) as usize;
        let Some(s) = tri.iter().zip(reference).filter_map(|(t, r)| ratio(*t, *r)).nth(k) else { continue };
        let cand = score(s);
        if cand.0 > best.0 {
            best = cand;
        }
    }
    if best.0 == 0 {
        return Err(GeometryError::NoModel);
    }
    let scale = best.1 / best.0 as f64;
    Ok(ScaleEstimate { scale, inliers: best.0 })
}

/// The median of the valid `reference / triangulated` ratios, written
/// into `ratios` (the caller's scratch, at least as long as `tri`) and
/// sorted there; `inliers` is the count of valid ratios. Where the
/// reference depth's error is not a common factor but differs from point
/// to point (a network's depth on images it was not trained for), the
/// RANSAC mode of [`robust_scale`] follows whichever cluster of ratios is
/// largest in this frame's points, while the median moves only with the
/// whole distribution.
pub fn median_scale(tri: &[f64], reference: &[f64], min_points: usize, ratios: &mut [f64]) -> Result<ScaleEstimate, GeometryError> {
    if tri.len() != reference.len() || ratios.len() < tri.len() {
        return Err(GeometryError::LengthMismatch);
    }
    let mut n = 0;
    for (t, r) in tri.iter().zip(reference) {
        if let (Some(q), Some(slot)) = (ratio(*t, *r), ratios.get_mut(n)) {
            *slot = q;
            n += 1;
        }
    }
    if n < min_points.max(1) {
        return Err(GeometryError::TooFewPoints);
    }
    let valid = ratios.get_mut(..n).ok_or(GeometryError::LengthMismatch)?;
    valid.sort_unstable_by(f64::total_cmp);
    let (lo, hi) = (valid.get((n - 1) / 2).copied(), valid.get(n / 2).copied());
    let (Some(lo), Some(hi)) = (lo, hi) else { return Err(GeometryError::NoModel) };
    Ok(ScaleEstimate { scale: 0.5 * (lo + hi), inliers: n })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ignores_outlier_ratios() {
        let mut tri = [0.0; 100];
        let mut reference = [0.0; 100];
        let mut rng = Pcg32::new(1, 1);
        for k in 0..100 {
            tri[k] = 2.0 + 10.0 * rng.next_f32() as f64;
            let noise = 1.0 + 0.01 * (rng.next_f32() as f64 - 0.5);
            reference[k] = if k % 4 == 0 { 0.3 * tri[k] } else { 1.7 * tri[k] * noise };
        }
        let est = robust_scale(&tri, &reference, &ScaleConfig::default()).unwrap();
        assert!(libm::fabs(est.scale - 1.7) < 0.01, "{est:?}");
        assert_eq!(est.inliers, 75);
    }

    #[test]
    fn median_ignores_invalid_ratios_and_averages_the_middle_pair() {
        // Ratios 1, 2, 3, 10 (and a NaN and a negative depth left out).
        let tri = [1.0, 1.0, 2.0, 1.0, f64::NAN, -1.0];
        let reference = [1.0, 2.0, 6.0, 10.0, 1.0, 1.0];
        let mut ratios = [0.0; 6];
        let est = median_scale(&tri, &reference, 4, &mut ratios).unwrap();
        assert_eq!((est.scale, est.inliers), (2.5, 4));
        assert_eq!(median_scale(&tri, &reference, 5, &mut ratios).err(), Some(GeometryError::TooFewPoints));
        assert_eq!(median_scale(&tri, &reference, 1, &mut ratios[..5]).err(), Some(GeometryError::LengthMismatch));
    }

    #[test]
    fn invalid_depths_are_errors_not_panics() {
        let tri = [f64::NAN, -1.0, 0.0];
        let r = [1.0, 1.0, 1.0];
        assert_eq!(robust_scale(&tri, &r, &ScaleConfig::default()).err(), Some(GeometryError::TooFewPoints));
        assert_eq!(robust_scale(&tri, &r[..2], &ScaleConfig::default()).err(), Some(GeometryError::LengthMismatch));
    }
}
