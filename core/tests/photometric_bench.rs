//! Timing of the photometric kernels on a 192x256 RGB keyframe/frame pair
//! (ignored by default; speed is measured, never asserted):
//!
//!     cargo test -p ovo-core --release --test photometric_bench -- --ignored --nocapture

use ovo_core::refine::photometric::*;
use ovo_core::rng::Pcg32;
use std::time::Instant;

const H: usize = 192;
const W: usize = 256;

/// Best and median of `reps` runs of `f`, in milliseconds.
fn time(reps: usize, mut f: impl FnMut()) -> (f64, f64) {
    let mut ms: Vec<f64> = (0..reps)
        .map(|_| {
            let t = Instant::now();
            f();
            t.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    ms.sort_by(f64::total_cmp);
    (ms[0], ms[reps / 2])
}

#[test]
#[ignore]
fn photometric_kernels_at_192x256_rgb() {
    let mut rng = Pcg32::new(5, 1);
    let p = PhotometricParams { channels: 3, height: H, width: W, gamma: GammaLayout::Shared, min_depth: 1e-3 };
    let l = p.lengths().unwrap();
    let mut draw = |n: usize, lo: f32, hi: f32| -> Vec<f32> { (0..n).map(|_| rng.uniform(lo, hi)).collect() };
    let (ik, it, rho, gamma) = (draw(l.image, 0.0, 1.0), draw(l.image, 0.0, 1.0), draw(l.pixels, 0.2, 0.5), draw(l.gamma, 0.1, 1.0));
    let cam = Camera { fx: 200.0, fy: 200.0, cx: 127.5, cy: 95.5 };
    let pose = [0.9998, -0.0175, 0.0, 0.05, 0.0175, 0.9998, 0.0, -0.02, 0.0, 0.0, 1.0, 0.03];
    let inp = PhotometricInputs { image_k: &ik, image_t: &it, inv_depth: &rho, gamma: &gamma };
    let (mut res, mut st, mut jac) = (vec![0.0; l.image], vec![PixelStatus::Valid; l.pixels], vec![0.0; l.jacobian]);
    let mut valid = 0;
    let (best, median) = time(15, || valid = photometric_residuals(&p, &cam, &pose, &inp, &mut res, &mut st, Some(&mut jac)).unwrap());
    eprintln!("residuals + jacobians: best {best:.2} ms, median {median:.2} ms ({valid} valid of {} pixels)", l.pixels);
    let (best, median) = time(15, || {
        laplacian_nll(&p, &cam, &pose, &inp).unwrap();
    });
    eprintln!("laplacian_nll: best {best:.2} ms, median {median:.2} ms");
    let (mut dit, mut drho, mut dg, mut dxi) = (vec![0.0; l.image], vec![0.0; l.pixels], vec![0.0; l.gamma], [0.0f32; 6]);
    let (best, median) = time(15, || {
        let grads = NllGradients { image_t: Some(&mut dit), image_k: None, inv_depth: Some(&mut drho), gamma: Some(&mut dg), pose: Some(&mut dxi) };
        laplacian_nll_backward(&p, &cam, &pose, &inp, 1.0, grads).unwrap();
    });
    eprintln!("laplacian_nll_backward: best {best:.2} ms, median {median:.2} ms");
}
