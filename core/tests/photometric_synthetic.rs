//! A textured slanted plane seen from two known poses: the photometric
//! residual must single out the true pose and inverse depth, and its
//! Jacobians must drive a Gauss-Newton pose step towards the truth.

use ovo_core::refine::photometric::*;

#[path = "common/rigid_f64.rs"]
#[allow(dead_code)]
mod rigid;
use rigid::{compose, exp_se3};

const H: usize = 48;
const W: usize = 64;
const CAM: [f64; 4] = [50.0, 52.0, 31.5, 23.5];
/// Plane `n . X = D` in keyframe coordinates (n not normalised: only the ratio matters).
const N: [f64; 3] = [0.1, -0.15, 1.0];
const D: f64 = 2.0;

/// Three-channel texture on the plane, indexed by keyframe `X, Y`; periods of
/// about 16 to 40 pixels at this depth and focal length.
fn texture(x: f64, y: f64) -> [f64; 3] {
    [
        0.5 + 0.25 * (7.0 * x + 1.0).sin() * (5.5 * y).cos(),
        0.5 + 0.2 * (4.5 * x - 6.5 * y).sin(),
        0.4 + 0.2 * (8.5 * y + 0.5).sin() + 0.1 * (3.5 * x).cos(),
    ]
}

fn ray(u: f64, v: f64) -> [f64; 3] {
    [(u - CAM[2]) / CAM[0], (v - CAM[3]) / CAM[1], 1.0]
}

fn dot(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

struct Scene {
    image_k: Vec<f32>,
    image_t: Vec<f32>,
    inv_depth: Vec<f32>,
    pose: [f64; 12],
}

/// Renders the plane in the keyframe and in frame t (`X_t = R X_k + t`).
fn scene() -> Scene {
    let pose = exp_se3(&[0.12, -0.05, 0.1, 0.02, -0.03, 0.015]);
    let (mut image_k, mut image_t, mut inv_depth) = (vec![0.0f32; 3 * H * W], vec![0.0f32; 3 * H * W], vec![0.0f32; H * W]);
    // Keyframe: X = lambda f with n . X = D; rho = 1 / Z = n . f / D.
    for k in 0..H * W {
        let f = ray((k % W) as f64, (k / W) as f64);
        let lambda = D / dot(&N, &f);
        inv_depth[k] = (1.0 / lambda) as f32;
        for (c, v) in texture(lambda * f[0], lambda * f[1]).iter().enumerate() {
            image_k[c * H * W + k] = *v as f32;
        }
    }
    // Frame t: X_k = R^T (lambda f_t - t) on the plane.
    let rt = |a: &[f64; 3]| -> [f64; 3] { [0, 1, 2].map(|j| (0..3).map(|i| pose[4 * i + j] * a[i]).sum()) };
    let t = [pose[3], pose[7], pose[11]];
    // n . R^T a = (R n) . a, so lambda = (D + (R n) . t) / ((R n) . f_t).
    let rn = [0, 1, 2].map(|i| (0..3).map(|j| pose[4 * i + j] * N[j]).sum::<f64>());
    for k in 0..H * W {
        let f = ray((k % W) as f64, (k / W) as f64);
        let lambda = (D + dot(&rn, &t)) / dot(&rn, &f);
        let xk = rt(&[lambda * f[0] - t[0], lambda * f[1] - t[1], lambda * f[2] - t[2]]);
        for (c, v) in texture(xk[0], xk[1]).iter().enumerate() {
            image_t[c * H * W + k] = *v as f32;
        }
    }
    Scene { image_k, image_t, inv_depth, pose }
}

fn params() -> PhotometricParams {
    PhotometricParams { channels: 3, height: H, width: W, gamma: GammaLayout::Shared, min_depth: 1e-3 }
}

fn camera() -> Camera {
    Camera { fx: CAM[0] as f32, fy: CAM[1] as f32, cx: CAM[2] as f32, cy: CAM[3] as f32 }
}

fn to_f32(p: &[f64; 12]) -> Pose {
    p.map(|v| v as f32)
}

/// Mean |r| over valid residuals, the valid count, and the residuals and Jacobians.
fn evaluate(s: &Scene, pose: &[f64; 12], inv_depth: &[f32], gamma: &[f32]) -> (f64, usize, Vec<f32>, Vec<f32>) {
    let p = params();
    let l = p.lengths().unwrap();
    let inp = PhotometricInputs { image_k: &s.image_k, image_t: &s.image_t, inv_depth, gamma };
    let (mut r, mut st, mut j) = (vec![0.0; l.image], vec![PixelStatus::Valid; l.pixels], vec![0.0; l.jacobian]);
    let valid = photometric_residuals(&p, &camera(), &to_f32(pose), &inp, &mut r, &mut st, Some(&mut j)).unwrap();
    let mean = r.iter().map(|v| v.abs() as f64).sum::<f64>() / (valid * 3) as f64;
    (mean, valid, r, j)
}

#[test]
fn true_pose_and_depth_give_near_zero_residual_and_perturbed_ones_a_larger_one() {
    let s = scene();
    let gamma = vec![0.1f32; H * W];
    let (truth, valid, _, _) = evaluate(&s, &s.pose, &s.inv_depth, &gamma);
    assert!(valid > H * W * 3 / 4, "most of the plane stays in view: {valid}");
    // Texture values are in [0, 1], Gamma 0.1: a residual of 1 is 0.1 of intensity.
    eprintln!("true pose and depth: mean |r| {truth}, {valid} valid pixels");
    assert!(truth < 0.02, "true pose and depth: mean |r| {truth}");
    let perturbed_poses = [
        compose(&exp_se3(&[0.02, 0.0, 0.0, 0.0, 0.0, 0.0]), &s.pose),
        compose(&exp_se3(&[0.0, 0.0, 0.0, 0.0, 0.0175, 0.0]), &s.pose),
        compose(&exp_se3(&[0.0, 0.0, 0.0, 0.0, 0.0, 0.0175]), &s.pose),
    ];
    for (i, pose) in perturbed_poses.iter().enumerate() {
        let (m, _, _, _) = evaluate(&s, pose, &s.inv_depth, &gamma);
        eprintln!("perturbed pose {i}: mean |r| {m}");
        assert!(m > 3.0 * truth, "perturbed pose {i}: mean |r| {m} vs true {truth}");
    }
    let far: Vec<f32> = s.inv_depth.iter().map(|r| r * 0.9).collect();
    let (m, _, _, _) = evaluate(&s, &s.pose, &far, &gamma);
    eprintln!("inverse depth x 0.9: mean |r| {m}");
    assert!(m > 3.0 * truth, "inverse depth x 0.9: mean |r| {m} vs true {truth}");
    // The NLL ranks them the same way.
    let nll = |pose: &[f64; 12], rho: &[f32]| {
        let inp = PhotometricInputs { image_k: &s.image_k, image_t: &s.image_t, inv_depth: rho, gamma: &gamma };
        laplacian_nll(&params(), &camera(), &to_f32(pose), &inp).unwrap().mean
    };
    assert!(nll(&s.pose, &s.inv_depth) < nll(&perturbed_poses[0], &s.inv_depth));
    assert!(nll(&s.pose, &s.inv_depth) < nll(&s.pose, &far));
}

/// Solves the 6x6 system `a x = b` by Gaussian elimination with partial pivoting.
fn solve6(mut a: [[f64; 6]; 6], mut b: [f64; 6]) -> [f64; 6] {
    for col in 0..6 {
        let piv = (col..6).max_by(|&i, &j| a[i][col].abs().total_cmp(&a[j][col].abs())).unwrap();
        a.swap(col, piv);
        b.swap(col, piv);
        for row in col + 1..6 {
            let f = a[row][col] / a[col][col];
            for k in col..6 {
                a[row][k] -= f * a[col][k];
            }
            b[row] -= f * b[col];
        }
    }
    let mut x = [0.0; 6];
    for row in (0..6).rev() {
        let s: f64 = (row + 1..6).map(|k| a[row][k] * x[k]).sum();
        x[row] = (b[row] - s) / a[row][row];
    }
    x
}

/// Distance between two poses: |translation difference| + |rotation difference| (Frobenius).
fn pose_error(a: &[f64; 12], b: &[f64; 12]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum::<f64>().sqrt()
}

#[test]
fn jacobians_drive_gauss_newton_pose_steps_to_the_true_pose() {
    let s = scene();
    let gamma = vec![0.1f32; H * W];
    // A few degrees and ~10% of the translation off.
    let mut pose = compose(&exp_se3(&[0.01, -0.008, 0.012, 0.02, -0.015, 0.025]), &s.pose);
    let start_err = pose_error(&pose, &s.pose);
    let (mut last, _, _, _) = evaluate(&s, &pose, &s.inv_depth, &gamma);
    for it in 0..3 {
        let (_, _, r, j) = evaluate(&s, &pose, &s.inv_depth, &gamma);
        let (mut jtj, mut jtr) = ([[0.0f64; 6]; 6], [0.0f64; 6]);
        for (ri, ji) in r.iter().zip(j.chunks_exact(JACOBIAN_LEN)) {
            for a in 0..6 {
                jtr[a] += ji[a] as f64 * *ri as f64;
                for b in 0..6 {
                    jtj[a][b] += ji[a] as f64 * ji[b] as f64;
                }
            }
        }
        let delta = solve6(jtj, jtr.map(|v| -v));
        pose = compose(&exp_se3(&delta), &pose);
        let (m, _, _, _) = evaluate(&s, &pose, &s.inv_depth, &gamma);
        eprintln!("Gauss-Newton iteration {it}: mean |r| {last} -> {m}, pose error {}", pose_error(&pose, &s.pose));
        assert!(m < last, "iteration {it}: mean |r| {m} did not drop below {last}");
        last = m;
    }
    let end_err = pose_error(&pose, &s.pose);
    assert!(end_err < 0.05 * start_err, "pose error {start_err} -> {end_err}");
}
