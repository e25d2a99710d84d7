//! Rigid motions SE(3) with the exponential and logarithm maps.
//!
//! Convention everywhere in ovo: a pose `T = (R, t)` maps points of frame A
//! into frame B, `X_B = R X_A + t` (OpenCV's `recoverPose` / `solvePnP`).
//! The tangent vector is `(rho, omega)`: translation part first.

use super::linalg::{self, Mat3, Vec3, IDENTITY};

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Se3 {
    pub r: Mat3,
    pub t: Vec3,
}

impl Se3 {
    pub const IDENTITY: Se3 = Se3 { r: IDENTITY, t: [0.0; 3] };

    pub fn transform(&self, x: &Vec3) -> Vec3 {
        linalg::add(&linalg::mat_vec(&self.r, x), &self.t)
    }

    /// `self * other`: first `other`, then `self`.
    pub fn compose(&self, other: &Se3) -> Se3 {
        Se3 { r: linalg::mat_mul(&self.r, &other.r), t: self.transform(&other.t) }
    }

    pub fn inverse(&self) -> Se3 {
        let rt = linalg::transpose(&self.r);
        let t = linalg::mat_vec(&rt, &self.t);
        Se3 { r: rt, t: [-t[0], -t[1], -t[2]] }
    }

    /// `exp([rho, omega])`, the motion after unit time at twist (rho, omega).
    pub fn exp(xi: &[f64; 6]) -> Se3 {
        let rho = [xi[0], xi[1], xi[2]];
        let omega = [xi[3], xi[4], xi[5]];
        let theta2 = linalg::dot(&omega, &omega);
        let theta = libm::sqrt(theta2);
        let w = linalg::skew(&omega);
        let w2 = linalg::mat_mul(&w, &w);
        // Taylor series below 1e-4 rad keep a, b, c accurate to f64.
        let (a, b, c) = if theta < 1e-4 {
            (1.0 - theta2 / 6.0, 0.5 - theta2 / 24.0, 1.0 / 6.0 - theta2 / 120.0)
        } else {
            let s = libm::sin(theta);
            let co = libm::cos(theta);
            (s / theta, (1.0 - co) / theta2, (theta - s) / (theta2 * theta))
        };
        let mut r = IDENTITY;
        let mut v = IDENTITY;
        for i in 0..3 {
            for j in 0..3 {
                r[i][j] += a * w[i][j] + b * w2[i][j];
                v[i][j] += b * w[i][j] + c * w2[i][j];
            }
        }
        Se3 { r, t: linalg::mat_vec(&v, &rho) }
    }

    /// The twist with `exp(log(T)) == T`, rotation angle in [0, pi].
    pub fn log(&self) -> [f64; 6] {
        let omega = so3_log(&self.r);
        let theta2 = linalg::dot(&omega, &omega);
        let theta = libm::sqrt(theta2);
        let w = linalg::skew(&omega);
        let w2 = linalg::mat_mul(&w, &w);
        // V^-1 = I - W/2 + k W^2, k = (1 - a / (2 b)) / theta^2.
        let k = if theta < 1e-4 {
            1.0 / 12.0 + theta2 / 720.0
        } else {
            let a = libm::sin(theta) / theta;
            let b = (1.0 - libm::cos(theta)) / theta2;
            (1.0 - a / (2.0 * b)) / theta2
        };
        let mut vinv = IDENTITY;
        for i in 0..3 {
            for j in 0..3 {
                vinv[i][j] += -0.5 * w[i][j] + k * w2[i][j];
            }
        }
        let rho = linalg::mat_vec(&vinv, &self.t);
        [rho[0], rho[1], rho[2], omega[0], omega[1], omega[2]]
    }
}

/// Rotation vector of `r` (axis * angle), robust near 0 and near pi.
pub fn so3_log(r: &Mat3) -> Vec3 {
    let tr = r[0][0] + r[1][1] + r[2][2];
    let cos_t = ((tr - 1.0) * 0.5).clamp(-1.0, 1.0);
    let v = [r[2][1] - r[1][2], r[0][2] - r[2][0], r[1][0] - r[0][1]];
    let sin_t = 0.5 * linalg::norm(&v);
    let theta = libm::atan2(sin_t, cos_t);
    if cos_t > -0.99 {
        let f = if sin_t < 1e-10 { 0.5 + theta * theta / 12.0 } else { 0.5 * theta / sin_t };
        return linalg::scale(&v, f);
    }
    // Near pi: the axis from the symmetric part, sign from the skew part.
    let mut k = 0;
    for i in 1..3 {
        if r[i][i] > r[k][k] {
            k = i;
        }
    }
    let mut axis = [0.0; 3];
    let d = libm::sqrt(((r[k][k] - cos_t) / (1.0 - cos_t)).max(0.0));
    axis[k] = d;
    for j in 0..3 {
        if j != k {
            axis[j] = (r[k][j] + r[j][k]) / (2.0 * (1.0 - cos_t) * d.max(1e-300));
        }
    }
    if linalg::dot(&axis, &v) < 0.0 {
        axis = linalg::scale(&axis, -1.0);
    }
    let axis = linalg::normalized(&axis).unwrap_or([1.0, 0.0, 0.0]);
    linalg::scale(&axis, theta)
}

/// `exp(omega)` for a rotation vector.
pub fn so3_exp(omega: &Vec3) -> Mat3 {
    Se3::exp(&[0.0, 0.0, 0.0, omega[0], omega[1], omega[2]]).r
}

/// Angle in degrees of the rotation `a^T b` (the usual rotation error).
pub fn rotation_angle_deg(a: &Mat3, b: &Mat3) -> f64 {
    let d = linalg::mat_mul(&linalg::transpose(a), b);
    linalg::norm(&so3_log(&d)).to_degrees()
}

/// Angle in degrees between two directions (0 when either is zero).
pub fn direction_angle_deg(a: &Vec3, b: &Vec3) -> f64 {
    let c = linalg::norm(&linalg::cross(a, b));
    let d = linalg::dot(a, b);
    libm::atan2(c, d).to_degrees()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn log_inverts_exp_including_near_pi() {
        for xi in [
            [0.1, -0.2, 0.3, 0.01, 0.02, -0.03],
            [1.0, 2.0, 3.0, 0.0, 0.0, 0.0],
            [0.5, 0.1, -0.4, 3.1, 0.05, 0.0],
            [0.0, 0.0, 1.0, 0.0, -1.5, 1.2],
        ] {
            let back = Se3::exp(&xi).log();
            for k in 0..6 {
                assert!(libm::fabs(back[k] - xi[k]) < 1e-9, "{xi:?} -> {back:?}");
            }
        }
    }

    #[test]
    fn compose_with_inverse_is_identity() {
        let t = Se3::exp(&[0.3, -0.1, 2.0, 0.2, -0.4, 0.1]);
        let i = t.compose(&t.inverse());
        for a in 0..3 {
            assert!(libm::fabs(i.t[a]) < 1e-12);
            for b in 0..3 {
                assert!(libm::fabs(i.r[a][b] - IDENTITY[a][b]) < 1e-12);
            }
        }
    }
}
