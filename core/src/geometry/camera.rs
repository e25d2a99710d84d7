//! Pinhole camera: pixels to normalised image coordinates and back.
//!
//! Normalised coordinates are `((u - cx) / fx, (v - cy) / fy)`: the ray
//! `(x, y, 1)` of the pixel. Everything in the two-view solvers works on
//! them, so a threshold in pixels becomes `px / focal` there.

use super::linalg::Vec3;
use super::GeometryError;

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pinhole {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
}

impl Pinhole {
    /// A camera from intrinsics; errors unless both focals are positive and
    /// every value is finite.
    pub fn new(fx: f64, fy: f64, cx: f64, cy: f64) -> Result<Self, GeometryError> {
        let finite = fx.is_finite() && fy.is_finite() && cx.is_finite() && cy.is_finite();
        if !finite || fx <= 0.0 || fy <= 0.0 {
            return Err(GeometryError::BadIntrinsics);
        }
        Ok(Pinhole { fx, fy, cx, cy })
    }

    /// The same camera for an image resized by `sx` horizontally and `sy`
    /// vertically (pixel centres at half-integers, as OpenCV's `resize`):
    /// `f' = f s`, `c' = (c + 0.5) s - 0.5`.
    pub fn scaled(&self, sx: f64, sy: f64) -> Result<Self, GeometryError> {
        Pinhole::new(self.fx * sx, self.fy * sy, (self.cx + 0.5) * sx - 0.5, (self.cy + 0.5) * sy - 0.5)
    }

    /// Mean focal length: converts a pixel threshold to normalised units.
    pub fn mean_focal(&self) -> f64 {
        0.5 * (self.fx + self.fy)
    }

    pub fn normalize(&self, px: [f64; 2]) -> [f64; 2] {
        [(px[0] - self.cx) / self.fx, (px[1] - self.cy) / self.fy]
    }

    pub fn denormalize(&self, n: [f64; 2]) -> [f64; 2] {
        [n[0] * self.fx + self.cx, n[1] * self.fy + self.cy]
    }

    /// Projects a camera-frame point; `None` when it is not in front (z <= 0).
    pub fn project(&self, x: &Vec3) -> Option<[f64; 2]> {
        if x[2] > 0.0 && x[2].is_finite() {
            Some(self.denormalize([x[0] / x[2], x[1] / x[2]]))
        } else {
            None
        }
    }

    /// The point at depth `z` (along the optical axis) seen at pixel `px`.
    pub fn backproject(&self, px: [f64; 2], z: f64) -> Vec3 {
        let n = self.normalize(px);
        [n[0] * z, n[1] * z, z]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn project_inverts_backproject() {
        let cam = Pinhole::new(718.0, 719.0, 607.0, 185.0).unwrap();
        let p = cam.backproject([100.0, 50.0], 7.5);
        let q = cam.project(&p).unwrap();
        assert!(libm::fabs(q[0] - 100.0) < 1e-9 && libm::fabs(q[1] - 50.0) < 1e-9);
    }

    #[test]
    fn halving_the_image_halves_the_focal_and_keeps_the_centre_pixel() {
        let cam = Pinhole::new(500.0, 500.0, 319.5, 239.5).unwrap();
        let half = cam.scaled(0.5, 0.5).unwrap();
        assert_eq!(half.fx, 250.0);
        assert_eq!(half.cx, 159.5);
    }

    #[test]
    fn rejects_bad_intrinsics() {
        assert_eq!(Pinhole::new(0.0, 1.0, 0.0, 0.0), Err(GeometryError::BadIntrinsics));
        assert_eq!(Pinhole::new(f64::NAN, 1.0, 0.0, 0.0), Err(GeometryError::BadIntrinsics));
    }
}
