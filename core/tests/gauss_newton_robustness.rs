//! Bad input to the Gauss-Newton layer: NaN / infinite / non-positive
//! inverse depths, Gamma 0 or NaN, NaN image values must be masked (never a
//! NaN pose or gradient), and wrong configs or shapes are errors, not panics.

mod gauss_newton_support;

use gauss_newton_support::*;
use ovo_core::refine::gauss_newton::*;
use ovo_core::refine::photometric::Camera;
use ovo_core::tape::{Shape, Tape, TapeConfig, TapeError};

const H: usize = 24;
const W: usize = 32;
const F: usize = 2;

#[test]
fn bad_pixels_are_masked_and_never_reach_the_poses_or_the_gradients() {
    let mut sc = scene(H, W, F);
    let hw = H * W;
    let pose0: Vec<f32> = sc.poses.iter().flat_map(|p| compose(&exp_se3(&[0.005, -0.004, 0.003, 0.01, -0.01, 0.005]), p).map(|v| v as f32)).collect();
    let mut rho0: Vec<f32> = sc.inv_depth.iter().map(|&r| r as f32).collect();
    let mut gamma = vec![0.1f32; F * hw];
    let bad_rho = [100, 101, 102, 103];
    for (&k, v) in bad_rho.iter().zip([f32::NAN, f32::INFINITY, 0.0, -1.0]) {
        rho0[k] = v;
    }
    gamma[200] = 0.0;
    gamma[hw + 201] = f32::NAN;
    gamma[hw + 202] = -1.0;
    sc.image_k[300] = f32::NAN;
    sc.images[hw + 305] = f32::NAN;
    sc.images[400] = f32::INFINITY;

    let cfg = GaussNewtonConfig::new(F, H, W);
    let tc = TapeConfig { persistent_len: 0, scratch_len: 4_000_000 };
    let mut mem = vec![0.0f32; Tape::<MAX_NODES>::memory_len(&tc)];
    let mut tape = Tape::<MAX_NODES>::new(&tc, &mut mem).unwrap();
    let mut work = vec![0.0f32; GaussNewton::memory_len(&cfg).unwrap()];
    let mut gn = GaussNewton::new(&cfg, &mut work).unwrap();
    tape.reset();
    let prior: Vec<f32> = vec![25.0; hw];
    let inputs = GaussNewtonInputs {
        image_k: tape.input(Shape::nchw(1, 1, H, W), &sc.image_k).unwrap(),
        frames: tape.input(Shape::nchw(F, 1, H, W), &sc.images).unwrap(),
        gamma: tape.input_with_grad(Shape::nchw(1, F, H, W), &gamma).unwrap(),
        inv_depth: tape.input_with_grad(Shape::nchw(1, 1, H, W), &rho0).unwrap(),
        pose: tape.input_with_grad(Shape::matrix(F, 12), &pose0).unwrap(),
        prior_weight: Some(tape.input_with_grad(Shape::nchw(1, 1, H, W), &prior).unwrap()),
    };
    let out = gn.run(&mut tape, &sc.camera(), &inputs).unwrap();
    let last = out.last().unwrap();
    for s in &out.states {
        assert!(tape.value(s.pose).unwrap().iter().all(|v| v.is_finite()), "a pose went non-finite");
        let rho = tape.value(s.inv_depth).unwrap();
        for (k, &r) in rho.iter().enumerate() {
            if bad_rho.contains(&k) {
                // A masked inverse depth keeps its value (no step).
                assert!(r.to_bits() == rho0[k].to_bits(), "masked pixel {k}: {r} vs {}", rho0[k]);
            } else {
                assert!(r.is_finite(), "pixel {k} went non-finite");
            }
        }
    }
    for r in &out.residuals {
        assert!(tape.value(*r).unwrap().iter().all(|v| v.is_finite()));
    }
    let loss = tape.sum(last.pose).unwrap();
    tape.backward(loss).unwrap();
    for (name, id) in [("gamma", inputs.gamma), ("inv_depth", inputs.inv_depth), ("pose", inputs.pose), ("prior", inputs.prior_weight.unwrap())] {
        assert!(tape.grad(id).unwrap().iter().all(|g| g.is_finite()), "d loss / d {name} has a non-finite value");
    }
    // Residuals of masked entries are exactly 0.
    let r0 = tape.value(out.residuals[0]).unwrap();
    for k in [100, 101, 102, 103, 200, hw + 100, hw + 201, hw + 202, 300, hw + 300] {
        assert_eq!(r0[k], 0.0, "residual {k}");
    }
}

#[test]
fn bad_configs_shapes_and_short_memory_are_errors() {
    let ok = GaussNewtonConfig::new(F, H, W);
    assert_eq!(GaussNewton::memory_len(&GaussNewtonConfig { frames: 0, ..ok }).err(), Some(GaussNewtonError::BadFrames));
    assert_eq!(GaussNewton::memory_len(&GaussNewtonConfig { frames: MAX_FRAMES + 1, ..ok }).err(), Some(GaussNewtonError::BadFrames));
    assert_eq!(GaussNewton::memory_len(&GaussNewtonConfig { iterations: 0, ..ok }).err(), Some(GaussNewtonError::BadIterations));
    assert_eq!(GaussNewton::memory_len(&GaussNewtonConfig { iterations: MAX_ITERATIONS + 1, ..ok }).err(), Some(GaussNewtonError::BadIterations));
    assert_eq!(GaussNewton::memory_len(&GaussNewtonConfig { epsilon: 0.0, ..ok }).err(), Some(GaussNewtonError::BadDamping));
    assert_eq!(GaussNewton::memory_len(&GaussNewtonConfig { lambda: f32::NAN, ..ok }).err(), Some(GaussNewtonError::BadDamping));
    assert_eq!(GaussNewton::memory_len(&GaussNewtonConfig { width: 0, ..ok }).err(), Some(GaussNewtonError::ZeroSize));
    assert_eq!(GaussNewton::memory_len(&GaussNewtonConfig { height: usize::MAX, ..ok }).err(), Some(GaussNewtonError::Overflow));
    let need = GaussNewton::memory_len(&ok).unwrap();
    let mut short = vec![0.0f32; need - 1];
    assert_eq!(GaussNewton::new(&ok, &mut short).err(), Some(GaussNewtonError::MemoryTooSmall { needed: need, got: need - 1 }));

    let sc = scene(H, W, F);
    let mut work = vec![0.0f32; need];
    let mut gn = GaussNewton::new(&ok, &mut work).unwrap();
    let tc = TapeConfig { persistent_len: 0, scratch_len: 1_000_000 };
    let mut mem = vec![0.0f32; Tape::<MAX_NODES>::memory_len(&tc)];
    let mut tape = Tape::<MAX_NODES>::new(&tc, &mut mem).unwrap();
    tape.reset();
    let rho: Vec<f32> = sc.inv_depth.iter().map(|&r| r as f32).collect();
    let pose: Vec<f32> = sc.poses.iter().flat_map(|p| p.map(|v| v as f32)).collect();
    let inputs = GaussNewtonInputs {
        image_k: tape.input(Shape::nchw(1, 1, H, W), &sc.image_k).unwrap(),
        frames: tape.input(Shape::nchw(F, 1, H, W), &sc.images).unwrap(),
        gamma: tape.input(Shape::nchw(1, F, H, W), &vec![0.1; F * H * W]).unwrap(),
        inv_depth: tape.input(Shape::nchw(1, 1, H, W), &rho).unwrap(),
        pose: tape.input(Shape::matrix(F, 12), &pose).unwrap(),
        prior_weight: None,
    };
    let wrong_frames = tape.input(Shape::nchw(F, 1, W, H), &sc.images).unwrap();
    assert_eq!(gn.run(&mut tape, &sc.camera(), &GaussNewtonInputs { frames: wrong_frames, ..inputs }).err(), Some(GaussNewtonError::ShapeMismatch));
    let short_gamma = tape.input(Shape::vector(H * W), &rho).unwrap();
    assert_eq!(gn.run(&mut tape, &sc.camera(), &GaussNewtonInputs { gamma: short_gamma, ..inputs }).err(), Some(GaussNewtonError::ShapeMismatch));
    assert_eq!(gn.run(&mut tape, &sc.camera(), &GaussNewtonInputs { prior_weight: Some(short_gamma), ..inputs }).ok().map(|_| ()), Some(()));
    let bad_prior = tape.input(Shape::vector(3), &[1.0; 3]).unwrap();
    assert_eq!(gn.run(&mut tape, &sc.camera(), &GaussNewtonInputs { prior_weight: Some(bad_prior), ..inputs }).err(), Some(GaussNewtonError::ShapeMismatch));
    let bad_cam = Camera { fx: f32::NAN, ..sc.camera() };
    assert_eq!(gn.run(&mut tape, &bad_cam, &inputs).err(), Some(GaussNewtonError::BadCamera));
    // A tape too small for the layer reports it as a value.
    let tc = TapeConfig { persistent_len: 0, scratch_len: 200_000 };
    let mut mem = vec![0.0f32; Tape::<MAX_NODES>::memory_len(&tc)];
    let mut small = Tape::<MAX_NODES>::new(&tc, &mut mem).unwrap();
    small.reset();
    let inputs = GaussNewtonInputs {
        image_k: small.input(Shape::nchw(1, 1, H, W), &sc.image_k).unwrap(),
        frames: small.input(Shape::nchw(F, 1, H, W), &sc.images).unwrap(),
        gamma: small.input(Shape::nchw(1, F, H, W), &vec![0.1; F * H * W]).unwrap(),
        inv_depth: small.input(Shape::nchw(1, 1, H, W), &rho).unwrap(),
        pose: small.input(Shape::matrix(F, 12), &pose).unwrap(),
        prior_weight: None,
    };
    assert_eq!(gn.run(&mut small, &sc.camera(), &inputs).err(), Some(GaussNewtonError::Tape(TapeError::ScratchFull)));
}
