//! GRIC model selection (Torr's Geometric Robust Information Criterion, as
//! DF-VO uses it): essential matrix against homography. A lower GRIC wins;
//! the homography winning flags rotation-only or low-parallax motion, where
//! the essential matrix (and its translation) cannot be trusted.
//!
//! `GRIC = sum_i min(e_i^2 / sigma^2, 2 (r - d)) + n d ln r + k ln (r n)`
//! with r = 4 (two 2-D points), d = 3, k = 5 for E and d = 2, k = 8 for H.

/// The two models GRIC compares.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Model {
    Essential,
    Homography,
}

impl Model {
    fn dims(self) -> (f64, f64) {
        match self {
            Model::Essential => (3.0, 5.0),
            Model::Homography => (2.0, 8.0),
        }
    }
}

/// GRIC from squared residuals `res2` (same units as `sigma`).
pub fn gric(res2: impl Iterator<Item = f64>, sigma: f64, model: Model) -> f64 {
    const R: f64 = 4.0;
    let (d, k) = model.dims();
    let cap = 2.0 * (R - d);
    let inv = 1.0 / (sigma * sigma);
    let mut sum = 0.0;
    let mut n = 0usize;
    for r in res2 {
        let v = r * inv;
        sum += if v <= cap { v } else { cap };
        n += 1;
    }
    let nf = n as f64;
    sum + nf * d * libm::log(R) + k * libm::log(R * nf.max(1.0))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn perfect_fits_prefer_the_model_with_fewer_dimensions_per_point() {
        // Zero residuals: H pays n*2*ln4 + 8 ln(4n) < E's n*3*ln4 + 5 ln(4n).
        let zeros = || core::iter::repeat_n(0.0, 100);
        assert!(gric(zeros(), 1.0, Model::Homography) < gric(zeros(), 1.0, Model::Essential));
        // Residuals H cannot explain make E win.
        let big = || core::iter::repeat_n(100.0, 100);
        assert!(gric(zeros(), 1.0, Model::Essential) < gric(big(), 1.0, Model::Homography));
    }
}
