//! A renderable sequence: static geometry, moving objects with per-frame
//! poses, lights, the camera trajectory and the camera's exposure.
//!
//! Worlds are y-down (like a camera frame), so a camera with identity
//! rotation looks along +z with +x to the right.

use super::geometry::{Bvh, Prim, Ray};
use super::math::{Pose, V3};
use super::texture::{Material, Rgb, Surf};

/// Pinhole intrinsics in pixels; pixel centres at integer coordinates.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Intrinsics {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    pub width: usize,
    pub height: usize,
}

impl Intrinsics {
    /// These intrinsics rescaled to an `h x w` image (pixel centres map to
    /// pixel centres, each axis scaled on its own as when resizing images).
    pub fn scaled_to(&self, h: usize, w: usize) -> Intrinsics {
        let (sx, sy) = (w as f64 / self.width as f64, h as f64 / self.height as f64);
        Intrinsics {
            fx: self.fx * sx,
            fy: self.fy * sy,
            cx: (self.cx + 0.5) * sx - 0.5,
            cy: (self.cy + 0.5) * sy - 0.5,
            width: w,
            height: h,
        }
    }
}

/// A rigid object moving through the scene; `poses[i]` maps object to world
/// coordinates at frame `i`.
pub struct Mover {
    pub bvh: Bvh,
    pub poses: Vec<Pose>,
}

pub enum Lighting {
    /// Directional sun (`to_sun` unit) with a sky ambient term.
    Sun { to_sun: V3, sun: Rgb, ambient: Rgb },
    /// Point lamps (position, intensity) with an ambient term.
    Lamps { lamps: Vec<(V3, Rgb)>, ambient: Rgb },
}

pub struct Scene {
    pub materials: Vec<Material>,
    pub statics: Bvh,
    /// Large static primitives (room walls) tested before the BVH, whose
    /// boxes would otherwise overlap every node.
    pub shell: Vec<Prim>,
    /// Infinite ground plane at world `y` with a material.
    pub ground: Option<(f64, u32)>,
    pub movers: Vec<Mover>,
    pub light: Lighting,
    /// Sky colours at the horizon and zenith (rays that hit nothing).
    pub sky: Option<(Rgb, Rgb)>,
    /// Camera-to-world pose per frame.
    pub camera: Vec<Pose>,
    pub intrinsics: Intrinsics,
    /// Exposure gain per frame (auto-exposure of the camera).
    pub exposure: Vec<f64>,
    /// Per-channel gain of the camera's white balance.
    pub white_balance: Rgb,
    /// Seconds between frames.
    pub dt: f64,
}

/// Nearest hit of a ray in the scene at one frame.
#[derive(Clone, Copy, Debug)]
pub struct SceneHit {
    /// Ray parameter (the z-depth for camera rays with `d.z == 1`).
    pub t: f64,
    pub normal: V3,
    pub surf: Surf,
    pub mat: u32,
    /// 0 for static geometry, `k + 1` for mover `k`.
    pub object: u32,
    /// Hit point in the object's own frame.
    pub p_object: V3,
}

impl Scene {
    pub fn frames(&self) -> usize {
        self.camera.len()
    }

    /// Pose (object-to-world) of object `object` at `frame`.
    pub fn object_pose(&self, object: u32, frame: usize) -> Pose {
        match object.checked_sub(1).and_then(|k| self.movers.get(k as usize)) {
            Some(m) => m.poses.get(frame).copied().unwrap_or(Pose::IDENTITY),
            None => Pose::IDENTITY,
        }
    }

    pub fn trace(&self, frame: usize, r: &Ray) -> Option<SceneHit> {
        let mut best: Option<SceneHit> = None;
        let mut t_best = f64::INFINITY;
        if let Some((gy, mat)) = self.ground {
            if r.d.y.abs() > 1e-12 {
                let t = (gy - r.o.y) / r.d.y;
                if t > 1e-9 {
                    let p = r.o + r.d * t;
                    let surf = Surf { u: p.x, v: p.z, vertical: false, size_u: 0.0, size_v: 0.0 };
                    t_best = t;
                    best = Some(SceneHit { t, normal: super::math::v3(0.0, -1.0, 0.0), surf, mat, object: 0, p_object: p });
                }
            }
        }
        for p in &self.shell {
            if let Some(h) = p.intersect(r, t_best, &self.materials) {
                t_best = h.t;
                best = Some(SceneHit { t: h.t, normal: h.normal, surf: h.surf, mat: h.mat, object: 0, p_object: r.o + r.d * h.t });
            }
        }
        if let Some(h) = self.statics.intersect(r, t_best, &self.materials) {
            t_best = h.t;
            best = Some(SceneHit { t: h.t, normal: h.normal, surf: h.surf, mat: h.mat, object: 0, p_object: r.o + r.d * h.t });
        }
        for (k, m) in self.movers.iter().enumerate() {
            let pose = m.poses.get(frame).copied().unwrap_or(Pose::IDENTITY);
            let inv = pose.inverse();
            let lr = Ray { o: inv.apply(r.o), d: inv.rotate(r.d) };
            if let Some(h) = m.bvh.intersect(&lr, t_best, &self.materials) {
                t_best = h.t;
                best = Some(SceneHit {
                    t: h.t,
                    normal: pose.rotate(h.normal),
                    surf: h.surf,
                    mat: h.mat,
                    object: k as u32 + 1,
                    p_object: lr.o + lr.d * h.t,
                });
            }
        }
        best
    }

    /// Linear radiance along a ray (before exposure and white balance).
    pub fn radiance(&self, frame: usize, r: &Ray) -> Rgb {
        self.shade(r, self.trace(frame, r))
    }

    /// Linear radiance along `r` given its nearest hit (sky when none).
    pub fn shade(&self, r: &Ray, hit: Option<SceneHit>) -> Rgb {
        let Some(h) = hit else {
            return match self.sky {
                Some((horizon, zenith)) => {
                    let up = (-r.d.y / r.d.norm()).max(0.0).sqrt();
                    [0, 1, 2].map(|c| horizon[c] + (zenith[c] - horizon[c]) * up)
                }
                None => [0.0; 3],
            };
        };
        let albedo = self.materials.get(h.mat as usize).map(|m| m.albedo(&h.surf)).unwrap_or([1.0, 0.0, 1.0]);
        let mut n = h.normal.normalized();
        if n.dot(r.d) > 0.0 {
            n = -n;
        }
        let up = 0.75 - 0.25 * n.y;
        let irr: Rgb = match &self.light {
            Lighting::Sun { to_sun, sun, ambient } => {
                let k = n.dot(*to_sun).max(0.0);
                [0, 1, 2].map(|c| ambient[c] * up + sun[c] * k)
            }
            Lighting::Lamps { lamps, ambient } => {
                let p = r.o + r.d * h.t;
                let mut e = [0, 1, 2].map(|c| ambient[c] * up);
                for (pos, col) in lamps {
                    let l = *pos - p;
                    let d2 = l.dot(l);
                    let k = n.dot(l).max(0.0) / (d2.sqrt() * (d2 + 0.5));
                    for c in 0..3 {
                        e[c] += col[c] * k;
                    }
                }
                e
            }
        };
        [0, 1, 2].map(|c| albedo[c] * irr[c])
    }
}
