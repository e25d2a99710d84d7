//! Properties of `learn::losses` that the PyTorch golden does not cover:
//! agreement with the photometric kernels it must equal, the slice and
//! tape rigid flows, NaN behind masks, errors, and bit-reproducibility.

use ovo_core::learn::losses::*;
use ovo_core::refine::photometric::*;
use ovo_core::rng::Pcg32;
use ovo_core::tape::{Shape, Tape, TapeConfig, TensorId};

const MAX_NODES: usize = 512;
const CONFIG: TapeConfig = TapeConfig { persistent_len: 0, scratch_len: 1 << 21 };
const H: usize = 12;
const W: usize = 16;
const HW: usize = H * W;
const CAM: Camera = Camera { fx: 14.0, fy: 13.0, cx: 7.5, cy: 5.5 };
/// A small rotation about y and z with a translation (row-major `[R | t]`),
/// so that some pixels leave the image.
const POSE: Pose = [0.9988, -0.0349, 0.0349, 0.12, 0.0355, 0.9993, -0.0105, -0.05, -0.0345, 0.0117, 0.9993, 0.04];

fn draw(rng: &mut Pcg32, n: usize, lo: f32, hi: f32) -> Vec<f32> {
    (0..n).map(|_| rng.uniform(lo, hi)).collect()
}

fn losses_for(batch: usize, channels: usize) -> (LossConfig, Vec<f32>) {
    let cfg = LossConfig { batch, channels, height: H, width: W };
    let len = Losses::memory_len(&cfg).unwrap();
    (cfg, vec![0.0; len])
}

/// Asserts `|got - want| <= tol * max(1, max|want|)` elementwise.
fn close(what: &str, got: &[f32], want: &[f32], tol: f32) {
    assert_eq!(got.len(), want.len(), "{what}: lengths");
    let scale = want.iter().fold(1.0f32, |m, v| m.max(v.abs()));
    for (i, (g, w)) in got.iter().zip(want).enumerate() {
        assert!((g - w).abs() <= tol * scale, "{what}[{i}]: {g} vs {w} (tolerance {} )", tol * scale);
    }
}

#[test]
fn photometric_nll_of_the_rigid_flow_equals_the_photometric_kernel() {
    let mut rng = Pcg32::new(11, 3);
    let c = 3;
    let (ik, it) = (draw(&mut rng, c * HW, 0.0, 1.0), draw(&mut rng, c * HW, 0.0, 1.0));
    let mut rho = draw(&mut rng, HW, 0.3, 0.6);
    rho[7] = -0.2; // a bad inverse depth, masked on both sides
    let gamma = draw(&mut rng, HW, 0.2, 1.0);

    // The kernel: value and gradients.
    let p = PhotometricParams { channels: c, height: H, width: W, gamma: GammaLayout::Shared, min_depth: 1e-3 };
    let inp = PhotometricInputs { image_k: &ik, image_t: &it, inv_depth: &rho, gamma: &gamma };
    let want = laplacian_nll(&p, &CAM, &POSE, &inp).unwrap();
    assert!(want.valid_pixels > HW / 2 && want.valid_pixels < HW, "some pixels leave the image: {}", want.valid_pixels);
    let (mut d_it, mut d_ik, mut d_rho, mut d_gamma, mut d_xi) = (vec![0.0; c * HW], vec![0.0; c * HW], vec![0.0; HW], vec![0.0; HW], [0.0f32; 6]);
    let grads = NllGradients { image_t: Some(&mut d_it), image_k: Some(&mut d_ik), inv_depth: Some(&mut d_rho), gamma: Some(&mut d_gamma), pose: Some(&mut d_xi) };
    laplacian_nll_backward(&p, &CAM, &POSE, &inp, 1.0, grads).unwrap();

    // The tape: rigid flow of exp(xi^) T at xi = 0, then the flow-warp NLL.
    let mut mem = vec![0.0f32; Tape::<MAX_NODES>::memory_len(&CONFIG)];
    let mut tape = Tape::<MAX_NODES>::new(&CONFIG, &mut mem).unwrap();
    let (cfg, mut work) = losses_for(1, c);
    let mut losses = Losses::new(&cfg, &mut work).unwrap();
    let t_ik = tape.input_with_grad(Shape::nchw(1, c, H, W), &ik).unwrap();
    let t_it = tape.input_with_grad(Shape::nchw(1, c, H, W), &it).unwrap();
    let t_rho = tape.input_with_grad(Shape::nchw(1, 1, H, W), &rho).unwrap();
    let t_gamma = tape.input_with_grad(Shape::nchw(1, 1, H, W), &gamma).unwrap();
    let t_xi = tape.input_with_grad(Shape::matrix(1, 6), &[0.0; 6]).unwrap();
    let t_pose = tape.input(Shape::matrix(1, 12), &POSE).unwrap();
    let moved = tape.se3_left_update(t_xi, t_pose).unwrap();
    let rigid = losses.rigid_flow(&mut tape, &CAM, t_rho, moved, 1e-3).unwrap();
    let loss = losses.photometric_nll(&mut tape, t_ik, t_it, rigid.flow, t_gamma, Some(rigid.mask)).unwrap();
    let got = tape.value(loss).unwrap()[0];
    assert!((got - want.mean).abs() <= 1e-5 * want.mean.abs().max(1.0), "value {got} vs kernel {}", want.mean);
    tape.backward(loss).unwrap();
    close("d image_t", tape.grad(t_it).unwrap(), &d_it, 1e-5);
    close("d image_k", tape.grad(t_ik).unwrap(), &d_ik, 1e-5);
    close("d gamma", tape.grad(t_gamma).unwrap(), &d_gamma, 1e-5);
    close("d rho", tape.grad(t_rho).unwrap(), &d_rho, 1e-3);
    close("d xi", tape.grad(t_xi).unwrap(), &d_xi, 1e-3);
}

#[test]
fn rigid_flow_on_slices_and_on_the_tape_agree() {
    let mut rng = Pcg32::new(12, 1);
    let mut rho = draw(&mut rng, HW, 0.2, 0.6);
    rho[3] = f32::NAN;
    rho[20] = 0.0;
    rho[31] = -1.0;
    // A pose that puts some points behind the camera: a large translation along -z.
    let behind: Pose = [1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, -3.0];
    for pose in [POSE, behind] {
        let (mut flow, mut valid) = (vec![0.0; 2 * HW], vec![0.0; HW]);
        let count = rigid_flow(&CAM, &pose, H, W, 1e-3, &rho, &mut flow, &mut valid).unwrap();
        assert!(count < HW - 2, "masked pixels are not counted");
        let mut mem = vec![0.0f32; Tape::<MAX_NODES>::memory_len(&CONFIG)];
        let mut tape = Tape::<MAX_NODES>::new(&CONFIG, &mut mem).unwrap();
        let (cfg, mut work) = losses_for(1, 1);
        let mut losses = Losses::new(&cfg, &mut work).unwrap();
        let t_rho = tape.input_with_grad(Shape::nchw(1, 1, H, W), &rho).unwrap();
        let t_pose = tape.input_with_grad(Shape::matrix(1, 12), &pose).unwrap();
        let r = losses.rigid_flow(&mut tape, &CAM, t_rho, t_pose, 1e-3).unwrap();
        assert_eq!(tape.value(r.mask).unwrap(), valid.as_slice(), "same validity");
        close("flow", tape.value(r.flow).unwrap(), &flow, 1e-5);
        // No NaN from a masked pixel reaches a gradient.
        let s = tape.sum(r.flow).unwrap();
        tape.backward(s).unwrap();
        assert!(tape.grad(t_rho).unwrap().iter().chain(tape.grad(t_pose).unwrap()).all(|g| g.is_finite()));
        assert_eq!(tape.grad(t_rho).unwrap()[3], 0.0);
    }
}

/// Every loss with NaN, infinities and non-positive values behind its mask:
/// finite value, finite gradients, and the same value as the clean inputs.
#[test]
fn masked_non_finite_values_reach_no_value_or_gradient() {
    let mut rng = Pcg32::new(13, 2);
    let s1 = Shape::nchw(1, 1, H, W);
    let s2 = Shape::nchw(1, 2, H, W);
    let mask: Vec<f32> = (0..HW).map(|k| if k % 3 == 0 { 0.0 } else { 1.0 }).collect();
    let (rho, sigma, target) = (draw(&mut rng, HW, 0.1, 1.0), draw(&mut rng, HW, 0.1, 1.0), draw(&mut rng, HW, 0.1, 1.0));
    let (flow, ftarget) = (draw(&mut rng, 2 * HW, -3.0, 3.0), draw(&mut rng, 2 * HW, -3.0, 3.0));
    let dirty = |v: &[f32], planes: usize| -> Vec<f32> {
        let mut d = v.to_vec();
        for p in 0..planes {
            for k in (0..HW).filter(|k| k % 3 == 0) {
                d[p * HW + k] = [f32::NAN, f32::INFINITY, -1.0][k % 9 / 3];
            }
        }
        d
    };
    let mut values = [[0.0f32; 3]; 2];
    for (pass, vals) in values.iter_mut().enumerate() {
        let clean = pass == 0;
        let pick = |v: &[f32], planes: usize| if clean { v.to_vec() } else { dirty(v, planes) };
        let mut mem = vec![0.0f32; Tape::<MAX_NODES>::memory_len(&CONFIG)];
        let mut tape = Tape::<MAX_NODES>::new(&CONFIG, &mut mem).unwrap();
        let (cfg, mut work) = losses_for(1, 1);
        let mut losses = Losses::new(&cfg, &mut work).unwrap();
        let m1 = tape.input(s1, &mask).unwrap();
        let t_rho = tape.input_with_grad(s1, &rho).unwrap();
        let t_sigma = tape.input_with_grad(s1, &pick(&sigma, 1)).unwrap();
        let t_target = tape.input(s1, &pick(&target, 1)).unwrap();
        let t_flow = tape.input_with_grad(s2, &flow).unwrap();
        let t_ft = tape.input(s2, &pick(&ftarget, 2)).unwrap();
        let d = losses.depth_nll(&mut tape, t_rho, t_sigma, t_target, m1).unwrap();
        let f = losses.flow_l1(&mut tape, t_flow, t_ft, m1).unwrap();
        let q = losses.sequence_loss(&mut tape, &[t_flow, t_flow], t_ft, m1, RAFT_GAMMA, RAFT_MAX_FLOW).unwrap();
        let ids: [TensorId; 3] = [d, f, q];
        for (o, &id) in vals.iter_mut().zip(&ids) {
            *o = tape.value(id).unwrap()[0];
        }
        let df = tape.add(d, f).unwrap();
        let total = tape.add(df, q).unwrap();
        tape.backward(total).unwrap();
        for id in [t_rho, t_sigma, t_flow] {
            assert!(tape.grad(id).unwrap().iter().all(|g| g.is_finite()), "pass {pass}: a non-finite gradient");
        }
    }
    assert_eq!(values[0], values[1], "masked values change nothing");
    assert!(values[0].iter().all(|v| v.is_finite()));
}

#[test]
fn photometric_nll_masks_non_finite_flow_and_gamma() {
    let mut rng = Pcg32::new(14, 5);
    let (ik, it) = (draw(&mut rng, HW, 0.0, 1.0), draw(&mut rng, HW, 0.0, 1.0));
    let mut flow = draw(&mut rng, 2 * HW, -1.5, 1.5);
    let mut gamma = draw(&mut rng, HW, 0.2, 1.0);
    flow[5] = f32::NAN;
    flow[HW + 9] = f32::INFINITY;
    gamma[17] = 0.0;
    gamma[18] = f32::NAN;
    let mut mem = vec![0.0f32; Tape::<MAX_NODES>::memory_len(&CONFIG)];
    let mut tape = Tape::<MAX_NODES>::new(&CONFIG, &mut mem).unwrap();
    let (cfg, mut work) = losses_for(1, 1);
    let mut losses = Losses::new(&cfg, &mut work).unwrap();
    let s1 = Shape::nchw(1, 1, H, W);
    let t_ik = tape.input(s1, &ik).unwrap();
    let t_it = tape.input_with_grad(s1, &it).unwrap();
    let t_flow = tape.input_with_grad(Shape::nchw(1, 2, H, W), &flow).unwrap();
    let t_gamma = tape.input_with_grad(s1, &gamma).unwrap();
    let l = losses.photometric_nll(&mut tape, t_ik, t_it, t_flow, t_gamma, None).unwrap();
    assert!(tape.value(l).unwrap()[0].is_finite());
    tape.backward(l).unwrap();
    for id in [t_it, t_flow, t_gamma] {
        assert!(tape.grad(id).unwrap().iter().all(|g| g.is_finite()));
    }
    for k in [5, HW + 9] {
        assert_eq!(tape.grad(t_flow).unwrap()[k], 0.0);
    }
    // A NaN in the sampled image is refused (its sampling gradient would be NaN).
    let mut bad = it.clone();
    bad[0] = f32::NAN;
    let t_bad = tape.input(s1, &bad).unwrap();
    assert_eq!(losses.photometric_nll(&mut tape, t_ik, t_bad, t_flow, t_gamma, None).err(), Some(LossError::NonFiniteImage));
}

#[test]
fn empty_masks_bad_shapes_and_short_memory_are_errors() {
    let cfg = LossConfig { batch: 1, channels: 3, height: H, width: W };
    let needed = Losses::memory_len(&cfg).unwrap();
    let mut short = vec![0.0f32; needed - 1];
    assert_eq!(Losses::new(&cfg, &mut short).err(), Some(LossError::MemoryTooSmall { needed, got: needed - 1 }));
    assert_eq!(Losses::memory_len(&LossConfig { height: 0, ..cfg }).err(), Some(LossError::ZeroSize));
    assert_eq!(Losses::memory_len(&LossConfig { channels: 5, ..cfg }).err(), Some(LossError::BadParam));

    let mut mem = vec![0.0f32; Tape::<MAX_NODES>::memory_len(&CONFIG)];
    let mut tape = Tape::<MAX_NODES>::new(&CONFIG, &mut mem).unwrap();
    let mut work = vec![0.0f32; needed];
    let mut losses = Losses::new(&cfg, &mut work).unwrap();
    let s1 = Shape::nchw(1, 1, H, W);
    let ones = vec![1.0f32; 2 * HW];
    let a = tape.input_with_grad(s1, &ones[..HW]).unwrap();
    let zero = tape.input(s1, &vec![0.0; HW]).unwrap();
    assert_eq!(losses.depth_nll(&mut tape, a, a, a, zero).err(), Some(LossError::NoValidPixels));
    let f = tape.input_with_grad(Shape::nchw(1, 2, H, W), &ones).unwrap();
    assert_eq!(losses.flow_l1(&mut tape, f, f, zero).err(), Some(LossError::NoValidPixels));
    assert_eq!(losses.flow_l1(&mut tape, a, a, zero).err(), Some(LossError::ShapeMismatch));
    assert_eq!(losses.sequence_loss(&mut tape, &[], f, a, RAFT_GAMMA, RAFT_MAX_FLOW).err(), Some(LossError::BadParam));
    let small = tape.input(Shape::nchw(1, 1, H, W - 1), &vec![1.0; H * (W - 1)]).unwrap();
    assert_eq!(losses.smoothness(&mut tape, small, small, false).err(), Some(LossError::ShapeMismatch), "size other than the config");
    let pose = tape.input(Shape::matrix(1, 12), &POSE).unwrap();
    let bad_cam = Camera { fx: 0.0, ..CAM };
    assert_eq!(losses.rigid_flow(&mut tape, &bad_cam, a, pose, 1e-3).err(), Some(LossError::BadCamera));
    assert_eq!(losses.rigid_flow(&mut tape, &CAM, a, pose, f32::NAN).err(), Some(LossError::BadParam));
    let (mut fl, mut va) = (vec![0.0; 2 * HW], vec![0.0; HW - 1]);
    assert_eq!(rigid_flow(&CAM, &POSE, H, W, 1e-3, &ones[..HW], &mut fl, &mut va).err(), Some(LossError::ShapeMismatch));
}

/// The whole online loss twice on fresh tapes: the same bits everywhere.
#[test]
fn online_loss_is_bit_identical_across_runs() {
    let run = || -> (Vec<u32>, Vec<u32>) {
        let mut rng = Pcg32::new(15, 7);
        let (c, s1, s2) = (3, Shape::nchw(1, 1, H, W), Shape::nchw(1, 2, H, W));
        let mut mem = vec![0.0f32; Tape::<MAX_NODES>::memory_len(&CONFIG)];
        let mut tape = Tape::<MAX_NODES>::new(&CONFIG, &mut mem).unwrap();
        let (cfg, mut work) = losses_for(1, c);
        let mut losses = Losses::new(&cfg, &mut work).unwrap();
        let mut input = |tape: &mut Tape<'_, MAX_NODES>, s: Shape, lo: f32, hi: f32, grad: bool| {
            let v = draw(&mut rng, s.numel(), lo, hi);
            if grad { tape.input_with_grad(s, &v) } else { tape.input(s, &v) }.unwrap()
        };
        let image_k = input(&mut tape, Shape::nchw(1, c, H, W), 0.0, 1.0, false);
        let image_t = input(&mut tape, Shape::nchw(1, c, H, W), 0.0, 1.0, false);
        let inv_depth = input(&mut tape, s1, 0.1, 1.0, true);
        let sigma = input(&mut tape, s1, 0.1, 1.0, true);
        let flow = input(&mut tape, s2, -2.0, 2.0, true);
        let gamma = input(&mut tape, s1, 0.2, 1.0, true);
        let target_inv_depth = input(&mut tape, s1, 0.1, 1.0, false);
        let target_flow = input(&mut tape, s2, -2.0, 2.0, false);
        let mask = tape.input(s1, &vec![1.0; HW]).unwrap();
        let inp = OnlineInputs {
            image_k,
            image_t,
            inv_depth,
            sigma,
            flow,
            gamma,
            target_inv_depth,
            depth_mask: mask,
            target_flow,
            flow_mask: mask,
            warp_flow: flow,
            warp_mask: None,
        };
        let terms = losses.online(&mut tape, &inp, &OnlineWeights::default()).unwrap();
        tape.backward(terms.total).unwrap();
        let values = [terms.total, terms.photometric, terms.depth_nll, terms.depth_smoothness, terms.flow_l1, terms.flow_smoothness]
            .iter()
            .map(|&t| tape.value(t).unwrap()[0].to_bits())
            .collect();
        let grads = [inv_depth, sigma, flow, gamma].iter().flat_map(|&t| tape.grad(t).unwrap().iter().map(|g| g.to_bits()).collect::<Vec<_>>()).collect();
        (values, grads)
    };
    let (a, b) = (run(), run());
    assert_eq!(a, b);
    assert!(a.0.iter().all(|&v| f32::from_bits(v).is_finite() && f32::from_bits(v) != 0.0));
}
