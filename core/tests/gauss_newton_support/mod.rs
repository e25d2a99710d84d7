//! Shared by the Gauss-Newton tests: a textured slanted plane rendered
//! (exactly, by ray-plane intersection) in a keyframe and a few frames with
//! known poses, and a runner that records the layer on a tape.
#![allow(dead_code)]

use ovo_core::refine::gauss_newton::*;
use ovo_core::refine::photometric::Camera;
use ovo_core::tape::{Shape, Tape, TapeConfig};

#[path = "../common/rigid_f64.rs"]
#[allow(dead_code)]
mod rigid;
pub use rigid::{compose, exp_se3};

/// Plane `n . X = D` in keyframe coordinates.
const N: [f64; 3] = [0.08, -0.12, 1.0];
const D: f64 = 2.0;

/// One-channel texture on the plane (keyframe `X, Y`), periods of roughly
/// 10 to 30 pixels at the test focal length and depth.
pub fn texture(x: f64, y: f64) -> f64 {
    0.5 + 0.18 * (9.0 * x + 0.7).sin() * (7.0 * y - 0.3).cos() + 0.12 * (5.0 * x - 8.0 * y).sin() + 0.08 * (13.0 * y + 2.0 * x).cos()
}

/// Rotation angle (degrees) and translation distance between two poses.
pub fn pose_error(a: &[f64], b: &[f64]) -> (f64, f64) {
    // tr(Ra^T Rb) = 1 + 2 cos(angle).
    let mut tr = 0.0;
    for i in 0..3 {
        for j in 0..3 {
            tr += a[4 * i + j] * b[4 * i + j];
        }
    }
    let angle = ((tr - 1.0) / 2.0).clamp(-1.0, 1.0).acos().to_degrees();
    let dt = (0..3).map(|i| (a[4 * i + 3] - b[4 * i + 3]).powi(2)).sum::<f64>().sqrt();
    (angle, dt)
}

pub struct Scene {
    pub h: usize,
    pub w: usize,
    pub frames: usize,
    pub cam: [f64; 4],
    pub image_k: Vec<f32>,
    /// `[F, H, W]`.
    pub images: Vec<f32>,
    pub inv_depth: Vec<f64>,
    pub poses: Vec<[f64; 12]>,
}

impl Scene {
    pub fn camera(&self) -> Camera {
        Camera { fx: self.cam[0] as f32, fy: self.cam[1] as f32, cx: self.cam[2] as f32, cy: self.cam[3] as f32 }
    }

    /// The keyframe (X, Y) seen at keyframe pixel `k` and its inverse depth.
    fn keyframe_point(&self, k: usize) -> ([f64; 3], f64) {
        let f = [((k % self.w) as f64 - self.cam[2]) / self.cam[0], ((k / self.w) as f64 - self.cam[3]) / self.cam[1], 1.0];
        let lambda = D / (N[0] * f[0] + N[1] * f[1] + N[2] * f[2]);
        ([lambda * f[0], lambda * f[1], lambda], 1.0 / lambda)
    }
}

/// Renders the plane seen by a keyframe and by `frames` frames moving
/// sideways and forward with small rotations (poses of the keyframe in
/// each frame).
pub fn scene(h: usize, w: usize, frames: usize) -> Scene {
    let cam = [0.8 * w as f64, 0.8 * w as f64, (w as f64 - 1.0) / 2.0, (h as f64 - 1.0) / 2.0];
    let poses: Vec<[f64; 12]> = (1..=frames)
        .map(|i| {
            let s = i as f64;
            exp_se3(&[-0.06 * s, 0.025 * s, -0.04 * s, 0.006 * s, 0.012 * s, -0.004 * s])
        })
        .collect();
    let mut sc = Scene { h, w, frames, cam, image_k: vec![0.0; h * w], images: vec![0.0; frames * h * w], inv_depth: vec![0.0; h * w], poses };
    for k in 0..h * w {
        let (p, rho) = sc.keyframe_point(k);
        sc.image_k[k] = texture(p[0], p[1]) as f32;
        sc.inv_depth[k] = rho;
    }
    for (fi, pose) in sc.poses.clone().iter().enumerate() {
        // A frame-t ray: X_k = R^T (lambda f - t), on the plane: lambda = (D + (R n) . t) / ((R n) . f).
        let rn = [0, 1, 2].map(|i| (0..3).map(|j| pose[4 * i + j] * N[j]).sum::<f64>());
        let t = [pose[3], pose[7], pose[11]];
        let rnt: f64 = (0..3).map(|i| rn[i] * t[i]).sum();
        for k in 0..h * w {
            let f = [((k % w) as f64 - cam[2]) / cam[0], ((k / w) as f64 - cam[3]) / cam[1], 1.0];
            let lambda = (D + rnt) / (0..3).map(|i| rn[i] * f[i]).sum::<f64>();
            let a = [lambda * f[0] - t[0], lambda * f[1] - t[1], lambda * f[2] - t[2]];
            let xk = [0, 1, 2].map(|j| (0..3).map(|i| pose[4 * i + j] * a[i]).sum::<f64>());
            sc.images[fi * h * w + k] = texture(xk[0], xk[1]) as f32;
        }
    }
    sc
}

/// Values of every state of one run, and what the tape needed.
pub struct Run {
    /// Per state: poses `[F * 12]` and inverse depth `[H * W]`.
    pub poses: Vec<Vec<f32>>,
    pub inv_depths: Vec<Vec<f32>>,
    pub scratch: usize,
    pub nodes: usize,
}

pub const MAX_NODES: usize = 2048;

/// Runs the layer once (no backward) from `pose0` / `rho0` with `gamma`.
pub fn run(sc: &Scene, cfg: &GaussNewtonConfig, pose0: &[f32], rho0: &[f32], gamma: &[f32], prior: Option<&[f32]>, scratch_len: usize) -> Run {
    let tc = TapeConfig { persistent_len: 0, scratch_len };
    let mut mem = vec![0.0f32; Tape::<MAX_NODES>::memory_len(&tc)];
    let mut tape = Tape::<MAX_NODES>::new(&tc, &mut mem).unwrap();
    let mut work = vec![0.0f32; GaussNewton::memory_len(cfg).unwrap()];
    let mut gn = GaussNewton::new(cfg, &mut work).unwrap();
    tape.reset();
    let (h, w, f) = (sc.h, sc.w, sc.frames);
    let inputs = GaussNewtonInputs {
        image_k: tape.input(Shape::nchw(1, 1, h, w), &sc.image_k).unwrap(),
        frames: tape.input(Shape::nchw(f, 1, h, w), &sc.images).unwrap(),
        gamma: tape.input_with_grad(Shape::nchw(1, f, h, w), gamma).unwrap(),
        inv_depth: tape.input_with_grad(Shape::nchw(1, 1, h, w), rho0).unwrap(),
        pose: tape.input_with_grad(Shape::matrix(f, 12), pose0).unwrap(),
        prior_weight: prior.map(|p| tape.input(Shape::nchw(1, 1, h, w), p).unwrap()),
    };
    let out = gn.run(&mut tape, &sc.camera(), &inputs).unwrap();
    let poses = out.states.iter().map(|s| tape.value(s.pose).unwrap().to_vec()).collect();
    let inv_depths = out.states.iter().map(|s| tape.value(s.inv_depth).unwrap().to_vec()).collect();
    Run { poses, inv_depths, scratch: tape.scratch_high_water(), nodes: tape.len() }
}
