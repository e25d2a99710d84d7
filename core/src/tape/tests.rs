//! Unit tests of the tape machinery (the ops themselves are checked against
//! PyTorch in tests/tests/ops_reference.rs).
//!
//! Compiled only under #[cfg(test)] (declared `#[cfg(test)] mod tests;` in mod.rs).

use super::*;

const CFG: TapeConfig = TapeConfig { persistent_len: 64, scratch_len: 256 };

#[test]
fn memory_too_small_is_an_error_at_new() {
    let mut mem = [0.0f32; 10];
    assert!(matches!(Tape::<8>::new(&CFG, &mut mem), Err(TapeError::MemoryTooSmall { needed: 320, got: 10 })));
}

#[test]
fn gradient_accumulates_over_every_use_of_a_tensor() {
    // L = sum(x * x + x) -> dL/dx = 2x + 1
    let mut mem = [0.0f32; 320];
    let mut tape = Tape::<16>::new(&CFG, &mut mem).unwrap();
    let x = tape.input_with_grad(Shape::vector(3), &[1.0, -2.0, 0.5]).unwrap();
    let sq = tape.mul(x, x).unwrap();
    let s = tape.add(sq, x).unwrap();
    let l = tape.sum(s).unwrap();
    tape.backward(l).unwrap();
    assert_eq!(tape.grad(x).unwrap(), &[3.0, -3.0, 2.0]);
}

#[test]
fn parameters_survive_reset_and_stale_ids_are_refused() {
    let mut mem = [0.0f32; 320];
    let mut tape = Tape::<16>::new(&CFG, &mut mem).unwrap();
    let p = tape.param(Shape::vector(2)).unwrap();
    tape.value_mut(p).unwrap().copy_from_slice(&[2.0, 3.0]);
    let x = tape.input(Shape::vector(2), &[1.0, 1.0]).unwrap();
    let y = tape.weighted_sum(p, x).unwrap();
    tape.backward(y).unwrap();
    assert_eq!(tape.grad(p).unwrap(), &[1.0, 1.0]);
    tape.reset();
    assert_eq!(tape.value(x), Err(TapeError::StaleId));
    assert_eq!(tape.value(p).unwrap(), &[2.0, 3.0]);
    assert_eq!(tape.param(Shape::vector(1)).map(|_| ()), Ok(()));
    let _ = tape.input(Shape::vector(1), &[0.0]).unwrap();
    assert_eq!(tape.param(Shape::vector(1)), Err(TapeError::ParamAfterActivations));
}

#[test]
fn running_out_of_nodes_or_scratch_is_an_error_value() {
    let mut mem = [0.0f32; 320];
    let mut tape = Tape::<3>::new(&CFG, &mut mem).unwrap();
    let x = tape.input(Shape::vector(4), &[1.0; 4]).unwrap();
    let y = tape.exp(x).unwrap();
    let _ = tape.exp(y).unwrap();
    assert_eq!(tape.exp(y), Err(TapeError::NodesFull));
    tape.reset();
    let big = [0.0f32; 200];
    let _ = tape.input(Shape::vector(200), &big).unwrap();
    assert_eq!(tape.input(Shape::vector(200), &big), Err(TapeError::ScratchFull));
}

#[test]
fn no_grad_mode_records_no_gradient_path() {
    let mut mem = [0.0f32; 320];
    let mut tape = Tape::<16>::new(&CFG, &mut mem).unwrap();
    let p = tape.param(Shape::vector(2)).unwrap();
    tape.set_grad_enabled(false);
    let y = tape.sum(p).unwrap();
    assert_eq!(tape.requires_grad(y), Ok(false));
    assert_eq!(tape.backward(y), Err(TapeError::NoGradient));
}

#[test]
fn audit_sink_sees_every_forward_op_and_every_gradient() {
    let mut chain = crate::audit::HashChain::default();
    {
        let mut mem = [0.0f32; 320];
        let mut tape = Tape::<16>::new(&CFG, &mut mem).unwrap();
        tape.set_audit(Some(&mut chain));
        let x = tape.input_with_grad(Shape::vector(2), &[1.0, 2.0]).unwrap();
        let y = tape.tanh(x).unwrap();
        let l = tape.sum(y).unwrap();
        tape.backward(l).unwrap();
    }
    // 3 forward records (input, tanh, sum) and 3 gradients.
    assert_eq!(chain.records, 6);
}

#[test]
fn no_grad_mode_keeps_no_saved_values() {
    // instance_norm keeps 2 statistics per plane for backward, but only
    // when a gradient will flow.
    let mut mem = [0.0f32; 320];
    let data = [1.0, 2.0, 4.0, 8.0, 3.0, 5.0, 7.0, 11.0];
    for (grad, kept) in [(true, 8 + 8 + 4), (false, 8 + 8)] {
        let mut tape = Tape::<16>::new(&CFG, &mut mem).unwrap();
        tape.set_grad_enabled(grad);
        let x = tape.input_with_grad(Shape::nchw(1, 2, 2, 2), &data).unwrap();
        let _ = tape.instance_norm(x, 1e-5).unwrap();
        assert_eq!(tape.scratch_used(), kept, "grad mode {grad}");
    }
}

#[test]
fn frozen_parameters_get_no_gradient_and_adam_leaves_them() {
    use crate::learn::adam::{Adam, AdamConfig};
    let mut mem = [0.0f32; 320];
    let mut tape = Tape::<16>::new(&CFG, &mut mem).unwrap();
    let a = tape.param(Shape::vector(2)).unwrap();
    let b = tape.param(Shape::vector(2)).unwrap();
    tape.value_mut(a).unwrap().copy_from_slice(&[1.0, 1.0]);
    tape.value_mut(b).unwrap().copy_from_slice(&[2.0, 2.0]);
    tape.set_trainable(b, false).unwrap();
    let ab = tape.mul(a, b).unwrap();
    let l = tape.sum(ab).unwrap();
    tape.backward(l).unwrap();
    assert_eq!(tape.grad(a).unwrap(), &[2.0, 2.0]);
    assert_eq!(tape.grad(b), Err(TapeError::NoGradient));
    let cfg = AdamConfig::with_lr(0.1, 4);
    let mut moments = [0.0f32; 8];
    let mut adam = Adam::new(&cfg, &mut moments).unwrap();
    adam.step(&mut tape).unwrap();
    assert_eq!(tape.value(b).unwrap(), &[2.0, 2.0]);
    // First Adam step moves by lr against the gradient's sign (m / sqrt(v) = 1).
    let moved = tape.value(a).unwrap();
    assert!((moved[0] - 0.9).abs() < 1e-6, "{moved:?}");
    assert_eq!(tape.value_mut(ab).map(|_| ()), Err(TapeError::NotALeaf), "activations are read-only");
}

#[test]
fn a_second_backward_in_the_same_step_gives_the_same_gradients() {
    use super::liveness::PlanBuf;
    for planned in [false, true] {
        let mut mem = [0.0f32; 320];
        let mut bufs = [PlanBuf::default(); 8];
        let mut tape = Tape::<16>::new(&CFG, &mut mem).unwrap();
        if planned {
            tape.set_grad_plan(Some(&mut bufs));
        }
        let x = tape.input_with_grad(Shape::vector(3), &[0.5, -1.0, 2.0]).unwrap();
        let y = tape.sigmoid(x).unwrap();
        let l = tape.weighted_sum(y, x).unwrap();
        tape.backward(l).unwrap();
        let first: [f32; 3] = tape.grad(x).unwrap().try_into().unwrap();
        let used = tape.scratch_used();
        tape.backward(l).unwrap();
        assert_eq!(tape.grad(x).unwrap(), &first, "planned {planned}");
        assert_eq!(tape.scratch_used(), used, "gradient buffers are reused (planned {planned})");
    }
}

#[test]
fn reshape_keeps_the_elements_and_passes_gradients_back() {
    let mut mem = [0.0f32; 320];
    let mut tape = Tape::<16>::new(&CFG, &mut mem).unwrap();
    let x = tape.input_with_grad(Shape::nchw(1, 2, 1, 3), &[1.0, 2.0, 3.0, 4.0, 5.0, 6.0]).unwrap();
    let m = tape.reshape(x, Shape::matrix(3, 2)).unwrap();
    assert_eq!(tape.value(m).unwrap(), tape.value(x).unwrap());
    assert_eq!(tape.reshape(x, Shape::matrix(4, 2)), Err(TapeError::ShapeMismatch));
    let w = tape.input(Shape::matrix(3, 2), &[1.0, -1.0, 2.0, -2.0, 3.0, -3.0]).unwrap();
    let l = tape.weighted_sum(m, w).unwrap();
    tape.backward(l).unwrap();
    assert_eq!(tape.grad(x).unwrap(), &[1.0, -1.0, 2.0, -2.0, 3.0, -3.0]);
}

/// A graph with branches, a reused tensor and a parameter: the same
/// gradient bits with and without a gradient plan, in less scratch, and
/// an activation's gradient is `Freed` afterwards while the input's and
/// the parameter's stay readable.
#[test]
fn planned_gradients_are_the_same_bits_in_less_scratch() {
    use super::liveness::PlanBuf;
    let cfg = TapeConfig { persistent_len: 64, scratch_len: 1024 };
    let mut out = [([0u32; 8], [0u32; 8], 0usize); 2];
    for (k, planned) in [false, true].into_iter().enumerate() {
        let mut mem = [0.0f32; 64 + 1024];
        let mut bufs = [PlanBuf::default(); 16];
        let mut tape = Tape::<24>::new(&cfg, &mut mem).unwrap();
        if planned {
            tape.set_grad_plan(Some(&mut bufs));
        }
        let p = tape.param(Shape::vector(8)).unwrap();
        tape.value_mut(p).unwrap().copy_from_slice(&[0.5, -1.5, 2.0, 0.25, -0.75, 1.0, 3.0, -2.0]);
        // Two steps: the second's gradients land on memory the first left dirty.
        for step in 0..2 {
            tape.reset();
            let data = [0.1 * step as f32 + 0.3, -0.2, 0.7, 1.1, -0.9, 0.05, 0.6, -1.3];
            let x = tape.input_with_grad(Shape::vector(8), &data).unwrap();
            let y = tape.mul(x, p).unwrap();
            let z = tape.tanh(y).unwrap();
            let u = tape.add(z, x).unwrap();
            let v = tape.sigmoid(u).unwrap();
            let w = tape.mul(v, z).unwrap();
            let ww = tape.mul(w, w).unwrap();
            let l = tape.sum(ww).unwrap();
            tape.backward(l).unwrap();
            let bits = |g: &[f32]| -> [u32; 8] { core::array::from_fn(|i| g[i].to_bits()) };
            out[k] = (bits(tape.grad(x).unwrap()), bits(tape.grad(p).unwrap()), tape.scratch_high_water());
            let freed = if planned { Err(TapeError::Freed) } else { Ok(()) };
            assert_eq!(tape.grad(z).map(|_| ()), freed, "planned {planned}");
        }
    }
    assert_eq!(out[0].0, out[1].0, "input gradient");
    assert_eq!(out[0].1, out[1].1, "parameter gradient");
    assert!(out[1].2 < out[0].2, "scratch {} vs {}", out[1].2, out[0].2);
}

#[test]
fn a_gradient_plan_too_small_is_an_error_and_leaves_the_tape_usable() {
    use super::liveness::PlanBuf;
    let mut mem = [0.0f32; 320];
    let mut bufs = [PlanBuf::default(); 2];
    let mut tape = Tape::<16>::new(&CFG, &mut mem).unwrap();
    tape.set_grad_plan(Some(&mut bufs));
    let x = tape.input_with_grad(Shape::vector(3), &[1.0, -2.0, 0.5]).unwrap();
    let sq = tape.mul(x, x).unwrap();
    let s = tape.add(sq, x).unwrap();
    let l = tape.sum(s).unwrap();
    assert_eq!(tape.backward(l), Err(TapeError::PlanFull));
    tape.set_grad_plan(None);
    tape.backward(l).unwrap();
    assert_eq!(tape.grad(x).unwrap(), &[3.0, -3.0, 2.0]);
}
