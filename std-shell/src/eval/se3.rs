//! Rigid and similarity transforms in f64 for evaluation and datasets.
//!
//! The shell is not the golden path, so f64 and `std` maths are used freely
//! here; evaluation must agree with evo/numpy to 1e-6 relative, which needs
//! f64 throughout. Nothing here panics: degenerate inputs give `None`.

// `!(x > 0.0)` is deliberate throughout: NaN must fail these checks.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

/// 3x3 matrix, row-major.
pub type Mat3 = [[f64; 3]; 3];
/// 3-vector.
pub type Vec3 = [f64; 3];

/// Identity 3x3.
pub const IDENTITY3: Mat3 = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];

/// A rigid transform `x -> r x + t`. In datasets it is `T_w_c`
/// (camera-to-world: camera coordinates in, world coordinates out).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pose {
    pub r: Mat3,
    pub t: Vec3,
}

impl Pose {
    pub const IDENTITY: Pose = Pose {
        r: IDENTITY3,
        t: [0.0; 3],
    };

    /// From the 12 numbers of a KITTI line (row-major 3x4).
    pub fn from_3x4(v: &[f64; 12]) -> Pose {
        Pose {
            r: [[v[0], v[1], v[2]], [v[4], v[5], v[6]], [v[8], v[9], v[10]]],
            t: [v[3], v[7], v[11]],
        }
    }

    /// The 12 numbers of a KITTI line (row-major 3x4).
    pub fn to_3x4(&self) -> [f64; 12] {
        let (r, t) = (&self.r, &self.t);
        [
            r[0][0], r[0][1], r[0][2], t[0], r[1][0], r[1][1], r[1][2], t[1], r[2][0], r[2][1],
            r[2][2], t[2],
        ]
    }

    /// `self * other` (apply `other` first).
    pub fn compose(&self, other: &Pose) -> Pose {
        let r = mat_mul(&self.r, &other.r);
        let rt = mat_vec(&self.r, &other.t);
        Pose {
            r,
            t: [rt[0] + self.t[0], rt[1] + self.t[1], rt[2] + self.t[2]],
        }
    }

    /// Inverse assuming `r` is a rotation (transpose), as evo's
    /// `se3_inverse` does.
    pub fn inverse(&self) -> Pose {
        let rt = transpose(&self.r);
        let t = mat_vec(&rt, &self.t);
        Pose {
            r: rt,
            t: [-t[0], -t[1], -t[2]],
        }
    }

    /// The exact inverse of the affine map, for matrices that are not
    /// quite orthonormal (KITTI's 7-digit poses): what `numpy.linalg.inv`
    /// computes, as the KITTI devkit and TUM's scripts use. `None` if
    /// singular.
    pub fn inverse_general(&self) -> Option<Pose> {
        let m = &self.r;
        let d = det(m);
        if !(d.is_finite() && d.abs() > 1e-300) {
            return None;
        }
        let c = |a: usize, b: usize, e: usize, f: usize| m[a][b] * m[e][f] - m[a][f] * m[e][b];
        let inv = [
            [c(1, 1, 2, 2) / d, -c(0, 1, 2, 2) / d, c(0, 1, 1, 2) / d],
            [-c(1, 0, 2, 2) / d, c(0, 0, 2, 2) / d, -c(0, 0, 1, 2) / d],
            [c(1, 0, 2, 1) / d, -c(0, 0, 2, 1) / d, c(0, 0, 1, 1) / d],
        ];
        let t = mat_vec(&inv, &self.t);
        Some(Pose {
            r: inv,
            t: [-t[0], -t[1], -t[2]],
        })
    }

    /// `self^-1 * other` with the exact inverse (see `inverse_general`).
    pub fn relative_general(&self, other: &Pose) -> Option<Pose> {
        Some(self.inverse_general()?.compose(other))
    }

    /// `self^-1 * other`: the motion from `self` to `other`.
    pub fn relative(&self, other: &Pose) -> Pose {
        self.inverse().compose(other)
    }

    /// Applies the transform to a point.
    pub fn apply(&self, p: &Vec3) -> Vec3 {
        let q = mat_vec(&self.r, p);
        [q[0] + self.t[0], q[1] + self.t[1], q[2] + self.t[2]]
    }

    /// Whether every entry is finite.
    pub fn is_finite(&self) -> bool {
        self.r
            .iter()
            .flatten()
            .chain(self.t.iter())
            .all(|v| v.is_finite())
    }

    /// From a TUM quaternion (qx qy qz qw, normalised here as evo does) and
    /// a translation. `None` for a zero or non-finite quaternion.
    pub fn from_tum(t: Vec3, q: [f64; 4]) -> Option<Pose> {
        let n = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
        if !(n.is_finite() && n > 1e-12) {
            return None;
        }
        let (x, y, z, w) = (q[0] / n, q[1] / n, q[2] / n, q[3] / n);
        let r = [
            [
                1.0 - 2.0 * (y * y + z * z),
                2.0 * (x * y - z * w),
                2.0 * (x * z + y * w),
            ],
            [
                2.0 * (x * y + z * w),
                1.0 - 2.0 * (x * x + z * z),
                2.0 * (y * z - x * w),
            ],
            [
                2.0 * (x * z - y * w),
                2.0 * (y * z + x * w),
                1.0 - 2.0 * (x * x + y * y),
            ],
        ];
        Some(Pose { r, t })
    }

    /// The unit quaternion (qx, qy, qz, qw) of `r`, with qw >= 0
    /// (Shepperd's method, stable for every rotation).
    pub fn quaternion(&self) -> [f64; 4] {
        let m = &self.r;
        let tr = m[0][0] + m[1][1] + m[2][2];
        let q = if tr > 0.0 {
            let s = (tr + 1.0).sqrt() * 2.0;
            [
                (m[2][1] - m[1][2]) / s,
                (m[0][2] - m[2][0]) / s,
                (m[1][0] - m[0][1]) / s,
                0.25 * s,
            ]
        } else if m[0][0] > m[1][1] && m[0][0] > m[2][2] {
            let s = (1.0 + m[0][0] - m[1][1] - m[2][2]).sqrt() * 2.0;
            [
                0.25 * s,
                (m[0][1] + m[1][0]) / s,
                (m[0][2] + m[2][0]) / s,
                (m[2][1] - m[1][2]) / s,
            ]
        } else if m[1][1] > m[2][2] {
            let s = (1.0 + m[1][1] - m[0][0] - m[2][2]).sqrt() * 2.0;
            [
                (m[0][1] + m[1][0]) / s,
                0.25 * s,
                (m[1][2] + m[2][1]) / s,
                (m[0][2] - m[2][0]) / s,
            ]
        } else {
            let s = (1.0 + m[2][2] - m[0][0] - m[1][1]).sqrt() * 2.0;
            [
                (m[0][2] + m[2][0]) / s,
                (m[1][2] + m[2][1]) / s,
                0.25 * s,
                (m[1][0] - m[0][1]) / s,
            ]
        };
        let n = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
        let sign = if q[3] < 0.0 { -1.0 } else { 1.0 };
        [
            sign * q[0] / n,
            sign * q[1] / n,
            sign * q[2] / n,
            sign * q[3] / n,
        ]
    }

    /// Length of the translation.
    pub fn translation_norm(&self) -> f64 {
        norm(&self.t)
    }
}

/// Rotation angle in radians as `arccos((trace - 1) / 2)`, clamped: the
/// definition used by the TUM benchmark scripts and the KITTI devkit.
pub fn rotation_angle_acos(r: &Mat3) -> f64 {
    let c = 0.5 * (r[0][0] + r[1][1] + r[2][2] - 1.0);
    c.clamp(-1.0, 1.0).acos()
}

/// Rotation angle in radians, accurate for every angle (atan2 of the sine
/// and cosine parts); what evo's rotation-vector norm computes.
pub fn rotation_angle(r: &Mat3) -> f64 {
    let c = 0.5 * (r[0][0] + r[1][1] + r[2][2] - 1.0);
    let v = [r[2][1] - r[1][2], r[0][2] - r[2][0], r[1][0] - r[0][1]];
    let s = 0.5 * norm(&v);
    s.atan2(c)
}

pub fn mat_mul(a: &Mat3, b: &Mat3) -> Mat3 {
    let mut c = [[0.0; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            c[i][j] = a[i][0] * b[0][j] + a[i][1] * b[1][j] + a[i][2] * b[2][j];
        }
    }
    c
}

pub fn mat_vec(a: &Mat3, v: &Vec3) -> Vec3 {
    [
        a[0][0] * v[0] + a[0][1] * v[1] + a[0][2] * v[2],
        a[1][0] * v[0] + a[1][1] * v[1] + a[1][2] * v[2],
        a[2][0] * v[0] + a[2][1] * v[1] + a[2][2] * v[2],
    ]
}

pub fn transpose(a: &Mat3) -> Mat3 {
    [
        [a[0][0], a[1][0], a[2][0]],
        [a[0][1], a[1][1], a[2][1]],
        [a[0][2], a[1][2], a[2][2]],
    ]
}

pub fn det(a: &Mat3) -> f64 {
    a[0][0] * (a[1][1] * a[2][2] - a[1][2] * a[2][1])
        - a[0][1] * (a[1][0] * a[2][2] - a[1][2] * a[2][0])
        + a[0][2] * (a[1][0] * a[2][1] - a[1][1] * a[2][0])
}

pub fn norm(v: &Vec3) -> f64 {
    (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()
}

fn cross(a: &Vec3, b: &Vec3) -> Vec3 {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

/// Singular value decomposition `a = u diag(s) v^T` with `s` descending,
/// by one-sided Jacobi rotations (accurate to machine precision, unlike the
/// eigen-decomposition of `a^T a`). `None` if `a` is not finite or has rank
/// below 2 (then `u` is not determined up to sign by `a`).
pub fn svd3(a: &Mat3) -> Option<(Mat3, Vec3, Mat3)> {
    if !a.iter().flatten().all(|v| v.is_finite()) {
        return None;
    }
    let mut w = *a; // columns are rotated in place
    let mut v = IDENTITY3;
    for _sweep in 0..60 {
        let mut rotated = false;
        for (p, q) in [(0usize, 1usize), (0, 2), (1, 2)] {
            let (mut alpha, mut beta, mut gamma) = (0.0, 0.0, 0.0);
            for row in &w {
                alpha += row[p] * row[p];
                beta += row[q] * row[q];
                gamma += row[p] * row[q];
            }
            if gamma == 0.0
                || gamma.abs() <= 1e-300
                || gamma.abs() <= f64::EPSILON * (alpha * beta).sqrt()
            {
                continue;
            }
            rotated = true;
            let zeta = (beta - alpha) / (2.0 * gamma);
            let t = zeta.signum() / (zeta.abs() + (1.0 + zeta * zeta).sqrt());
            let c = 1.0 / (1.0 + t * t).sqrt();
            let s = c * t;
            for m in [&mut w, &mut v] {
                for row in m.iter_mut() {
                    let (xp, xq) = (row[p], row[q]);
                    row[p] = c * xp - s * xq;
                    row[q] = s * xp + c * xq;
                }
            }
        }
        if !rotated {
            break;
        }
    }
    let sig = [0, 1, 2].map(|j| (w[0][j] * w[0][j] + w[1][j] * w[1][j] + w[2][j] * w[2][j]).sqrt());
    let mut order = [0usize, 1, 2];
    order.sort_by(|&i, &j| sig[j].total_cmp(&sig[i]).then(i.cmp(&j)));
    let s = order.map(|j| sig[j]);
    if !(s[1] > s[0] * 1e-14 && s[1] > 0.0) {
        return None;
    }
    let mut u = [[0.0; 3]; 3];
    let mut vs = [[0.0; 3]; 3];
    for (k, &j) in order.iter().enumerate() {
        for i in 0..3 {
            vs[i][k] = v[i][j];
            if k < 2 || s[2] > s[0] * 1e-14 {
                u[i][k] = w[i][j] / s[k];
            }
        }
    }
    if !(s[2] > s[0] * 1e-14) {
        // Rank 2: complete u with the cross product of its first columns.
        let c = cross(&[u[0][0], u[1][0], u[2][0]], &[u[0][1], u[1][1], u[2][1]]);
        for i in 0..3 {
            u[i][2] = c[i];
        }
    }
    Some((u, s, vs))
}

/// The rotation nearest to `m` in the Frobenius norm (`u diag(1,1,det) v^T`).
/// `None` if `m` is degenerate.
pub fn project_to_so3(m: &Mat3) -> Option<Mat3> {
    let (u, _s, v) = svd3(m)?;
    let d = if det(&u) * det(&v) < 0.0 { -1.0 } else { 1.0 };
    let mut r = [[0.0; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            r[i][j] = u[i][0] * v[j][0] + u[i][1] * v[j][1] + d * u[i][2] * v[j][2];
        }
    }
    Some(r)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn max_abs_diff(a: &Mat3, b: &Mat3) -> f64 {
        a.iter()
            .flatten()
            .zip(b.iter().flatten())
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f64::max)
    }

    #[test]
    fn svd_reconstructs_its_input() {
        let a = [[2.0, -1.0, 0.5], [0.3, 4.0, 1.0], [-1.5, 0.2, 0.7]];
        let (u, s, v) = svd3(&a).unwrap();
        let mut r = [[0.0; 3]; 3];
        for i in 0..3 {
            for j in 0..3 {
                r[i][j] = (0..3).map(|k| u[i][k] * s[k] * v[j][k]).sum();
            }
        }
        assert!(max_abs_diff(&a, &r) < 1e-13);
        assert!(s[0] >= s[1] && s[1] >= s[2]);
        assert!(max_abs_diff(&mat_mul(&transpose(&u), &u), &IDENTITY3) < 1e-13);
    }

    #[test]
    fn general_inverse_inverts_a_non_orthonormal_matrix() {
        let p = Pose {
            r: [[1.0, 0.2, 0.0], [0.0, 0.9, 0.1], [0.3, 0.0, 1.1]],
            t: [1.0, -2.0, 0.5],
        };
        let q = p.compose(&p.inverse_general().unwrap());
        assert!(max_abs_diff(&q.r, &IDENTITY3) < 1e-14);
        assert!(norm(&q.t) < 1e-14);
    }

    #[test]
    fn quaternion_round_trip() {
        let p = Pose::from_tum([1.0, 2.0, 3.0], [0.6656, 0.5927, -0.2820, -0.3552]).unwrap();
        let q = p.quaternion();
        let p2 = Pose::from_tum(p.t, q).unwrap();
        assert!(max_abs_diff(&p.r, &p2.r) < 1e-14);
        assert!((det(&p.r) - 1.0).abs() < 1e-12);
    }

    #[test]
    fn rotation_angles_agree() {
        let p = Pose::from_tum([0.0; 3], [0.1, -0.2, 0.05, 0.97]).unwrap();
        assert!((rotation_angle(&p.r) - rotation_angle_acos(&p.r)).abs() < 1e-12);
    }
}
