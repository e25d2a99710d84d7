//! The correlation pyramid on the tape: its backward folds the levels'
//! gradients once for both features (`Tape::accumulate2`), so one tensor
//! used as both features must get both shares, with the bits of the two
//! gradients of two separate copies added.

use ovo_core::kernels::gemm::PACK_LEN;
use ovo_core::rng::Pcg32;
use ovo_core::tape::{Shape, Tape, TapeConfig};

fn values(len: usize, seed: u64) -> Vec<f32> {
    let mut rng = Pcg32::new(seed, 7);
    (0..len).map(|_| rng.uniform(-1.0, 1.0)).collect()
}

/// Gradients of `sum(pyramid(x, y) * w)` to `x` and `y`; `same`: `y` is `x`.
fn grads(x0: &[f32], w: &[f32], same: bool) -> (Vec<f32>, Vec<f32>) {
    let cfg = TapeConfig { persistent_len: 0, scratch_len: 4096 + PACK_LEN };
    let mut mem = vec![0.0f32; Tape::<16>::memory_len(&cfg)];
    let mut tape = Tape::<16>::new(&cfg, &mut mem).unwrap();
    let x = tape.input_with_grad(Shape::nchw(1, 2, 3, 3), x0).unwrap();
    let y = if same { x } else { tape.input_with_grad(Shape::nchw(1, 2, 3, 3), x0).unwrap() };
    let pyr = tape.corr_pyramid(x, y, 2).unwrap();
    let wt = tape.input(Shape::vector(w.len()), w).unwrap();
    let l = tape.weighted_sum(pyr, wt).unwrap();
    tape.backward(l).unwrap();
    (tape.grad(x).unwrap().to_vec(), tape.grad(y).unwrap().to_vec())
}

#[test]
fn a_pyramid_of_one_tensor_with_itself_gets_both_features_gradients() {
    // 3x3 planes, 2 levels: 9 planes of 3x3 and of 1x1.
    let (x0, w) = (values(18, 1), values(90, 2));
    let (g1, g2) = grads(&x0, &w, false);
    let (both, _) = grads(&x0, &w, true);
    let sum: Vec<u32> = g1.iter().zip(&g2).map(|(a, b)| (a + b).to_bits()).collect();
    assert_eq!(both.iter().map(|v| v.to_bits()).collect::<Vec<_>>(), sum);
    assert!(g1.iter().chain(&g2).all(|v| *v != 0.0), "both shares are non-zero: the test checks something");
}
