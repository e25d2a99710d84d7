//! Small f64 linear algebra for the renderer: vectors, rotations, rigid poses.
//!
//! Transcendentals go through `libm` so that a seed renders the same bytes on
//! every platform (std's `sin`/`cos` may differ between C libraries).

use core::ops::{Add, Mul, Neg, Sub};

#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct V3 {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

pub const fn v3(x: f64, y: f64, z: f64) -> V3 {
    V3 { x, y, z }
}

impl V3 {
    pub fn dot(self, o: V3) -> f64 {
        self.x * o.x + self.y * o.y + self.z * o.z
    }
    pub fn cross(self, o: V3) -> V3 {
        v3(self.y * o.z - self.z * o.y, self.z * o.x - self.x * o.z, self.x * o.y - self.y * o.x)
    }
    pub fn norm(self) -> f64 {
        self.dot(self).sqrt()
    }
    pub fn normalized(self) -> V3 {
        let n = self.norm();
        if n > 0.0 {
            self * (1.0 / n)
        } else {
            self
        }
    }
    pub fn mul_elem(self, o: V3) -> V3 {
        v3(self.x * o.x, self.y * o.y, self.z * o.z)
    }
    pub fn get(self, axis: usize) -> f64 {
        match axis {
            0 => self.x,
            1 => self.y,
            _ => self.z,
        }
    }
    pub fn min(self, o: V3) -> V3 {
        v3(self.x.min(o.x), self.y.min(o.y), self.z.min(o.z))
    }
    pub fn max(self, o: V3) -> V3 {
        v3(self.x.max(o.x), self.y.max(o.y), self.z.max(o.z))
    }
}

impl Add for V3 {
    type Output = V3;
    fn add(self, o: V3) -> V3 {
        v3(self.x + o.x, self.y + o.y, self.z + o.z)
    }
}
impl Sub for V3 {
    type Output = V3;
    fn sub(self, o: V3) -> V3 {
        v3(self.x - o.x, self.y - o.y, self.z - o.z)
    }
}
impl Mul<f64> for V3 {
    type Output = V3;
    fn mul(self, s: f64) -> V3 {
        v3(self.x * s, self.y * s, self.z * s)
    }
}
impl Neg for V3 {
    type Output = V3;
    fn neg(self) -> V3 {
        v3(-self.x, -self.y, -self.z)
    }
}

/// Row-major 3x3 matrix (rotations).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct M3(pub [[f64; 3]; 3]);

impl M3 {
    pub const IDENTITY: M3 = M3([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]);

    pub fn mul_v(&self, v: V3) -> V3 {
        let m = &self.0;
        v3(
            m[0][0] * v.x + m[0][1] * v.y + m[0][2] * v.z,
            m[1][0] * v.x + m[1][1] * v.y + m[1][2] * v.z,
            m[2][0] * v.x + m[2][1] * v.y + m[2][2] * v.z,
        )
    }
    pub fn transpose(&self) -> M3 {
        let m = &self.0;
        M3([[m[0][0], m[1][0], m[2][0]], [m[0][1], m[1][1], m[2][1]], [m[0][2], m[1][2], m[2][2]]])
    }
    pub fn mul_m(&self, o: &M3) -> M3 {
        let mut r = [[0.0; 3]; 3];
        for (i, row) in r.iter_mut().enumerate() {
            for (j, cell) in row.iter_mut().enumerate() {
                *cell = self.0[i][0] * o.0[0][j] + self.0[i][1] * o.0[1][j] + self.0[i][2] * o.0[2][j];
            }
        }
        M3(r)
    }
    pub fn rot_x(a: f64) -> M3 {
        let (s, c) = (libm::sin(a), libm::cos(a));
        M3([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])
    }
    pub fn rot_y(a: f64) -> M3 {
        let (s, c) = (libm::sin(a), libm::cos(a));
        M3([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
    }
    pub fn rot_z(a: f64) -> M3 {
        let (s, c) = (libm::sin(a), libm::cos(a));
        M3([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    }
    /// Unit quaternion (x, y, z, w) of a rotation matrix, with w >= 0.
    pub fn to_quaternion(&self) -> [f64; 4] {
        let m = &self.0;
        let tr = m[0][0] + m[1][1] + m[2][2];
        let q = if tr > 0.0 {
            let s = (tr + 1.0).sqrt() * 2.0;
            [(m[2][1] - m[1][2]) / s, (m[0][2] - m[2][0]) / s, (m[1][0] - m[0][1]) / s, 0.25 * s]
        } else if m[0][0] > m[1][1] && m[0][0] > m[2][2] {
            let s = (1.0 + m[0][0] - m[1][1] - m[2][2]).sqrt() * 2.0;
            [0.25 * s, (m[0][1] + m[1][0]) / s, (m[0][2] + m[2][0]) / s, (m[2][1] - m[1][2]) / s]
        } else if m[1][1] > m[2][2] {
            let s = (1.0 + m[1][1] - m[0][0] - m[2][2]).sqrt() * 2.0;
            [(m[0][1] + m[1][0]) / s, 0.25 * s, (m[1][2] + m[2][1]) / s, (m[0][2] - m[2][0]) / s]
        } else {
            let s = (1.0 + m[2][2] - m[0][0] - m[1][1]).sqrt() * 2.0;
            [(m[0][2] + m[2][0]) / s, (m[1][2] + m[2][1]) / s, 0.25 * s, (m[1][0] - m[0][1]) / s]
        };
        let n = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
        let sign = if q[3] < 0.0 { -1.0 } else { 1.0 };
        [sign * q[0] / n, sign * q[1] / n, sign * q[2] / n, sign * q[3] / n]
    }
}

/// Rigid transform `p -> r * p + t` (e.g. camera-to-world T_w_c).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pose {
    pub r: M3,
    pub t: V3,
}

impl Pose {
    pub const IDENTITY: Pose = Pose { r: M3::IDENTITY, t: V3 { x: 0.0, y: 0.0, z: 0.0 } };

    pub fn new(r: M3, t: V3) -> Pose {
        Pose { r, t }
    }
    pub fn apply(&self, p: V3) -> V3 {
        self.r.mul_v(p) + self.t
    }
    pub fn rotate(&self, d: V3) -> V3 {
        self.r.mul_v(d)
    }
    pub fn inverse(&self) -> Pose {
        let rt = self.r.transpose();
        Pose { r: rt, t: -rt.mul_v(self.t) }
    }
    /// `self * o`: apply `o` first.
    pub fn compose(&self, o: &Pose) -> Pose {
        Pose { r: self.r.mul_m(&o.r), t: self.r.mul_v(o.t) + self.t }
    }
    /// Row-major 3x4 `[R | t]`.
    pub fn to_3x4(&self) -> [f64; 12] {
        let m = &self.r.0;
        [
            m[0][0], m[0][1], m[0][2], self.t.x, m[1][0], m[1][1], m[1][2], self.t.y, m[2][0], m[2][1], m[2][2],
            self.t.z,
        ]
    }
}

/// Smooth 0..1 ramp for `x` in `[0, 1]` (clamped outside).
pub fn smoothstep(x: f64) -> f64 {
    let x = x.clamp(0.0, 1.0);
    x * x * (3.0 - 2.0 * x)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: &M3, b: &M3) -> bool {
        (0..3).all(|i| (0..3).all(|j| (a.0[i][j] - b.0[i][j]).abs() < 1e-12))
    }

    fn from_quaternion(q: [f64; 4]) -> M3 {
        let [x, y, z, w] = q;
        M3([
            [1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - z * w), 2.0 * (x * z + y * w)],
            [2.0 * (x * y + z * w), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - x * w)],
            [2.0 * (x * z - y * w), 2.0 * (y * z + x * w), 1.0 - 2.0 * (x * x + y * y)],
        ])
    }

    #[test]
    fn quaternion_round_trips_in_every_branch() {
        // Rotations near 0, 90, 180 degrees about each axis hit all four
        // branches of the matrix-to-quaternion conversion.
        for a in [0.3, 1.6, 3.1, -2.9] {
            for r in [M3::rot_x(a), M3::rot_y(a), M3::rot_z(a), M3::rot_x(a).mul_m(&M3::rot_y(0.7)).mul_m(&M3::rot_z(-a))] {
                let q = r.to_quaternion();
                assert!(q[3] >= 0.0);
                assert!(close(&from_quaternion(q), &r), "angle {a}");
            }
        }
    }

    #[test]
    fn pose_inverse_undoes_pose() {
        let p = Pose::new(M3::rot_y(0.4).mul_m(&M3::rot_x(-0.2)), v3(1.0, -2.0, 3.5));
        let q = p.compose(&p.inverse());
        assert!(close(&q.r, &M3::IDENTITY) && q.t.norm() < 1e-12);
        let x = v3(0.3, 0.2, -0.1);
        assert!((p.inverse().apply(p.apply(x)) - x).norm() < 1e-12);
    }
}
