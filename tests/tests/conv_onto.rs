//! `conv2d_onto` (a convolution whose sums continue from a tensor's values)
//! lets a convolution over `concat([a, b])` run without the concatenation:
//! `conv2d_part(a, w, 0, bias)` then `conv2d_onto(that, b, w, ca)`, both
//! reading their channels of the one weight in place.
//! It is only worth having if it is the same computation, so this checks
//! bit equality with the concatenating path, forward and every gradient
//! (both inputs, the weight, the bias), over geometries that exercise the
//! kernel's banding and the GEMM's split of long sums, zero and reflect
//! padding, strides 1 and 2, on 1 and 2 threads; and that DepthNet's
//! decoder, which uses it, needs no concatenated skip tensor.

use ovo::pool::ThreadPool;
use ovo_core::kernels::im2col::Padding;
use ovo_core::rng::Pcg32;
use ovo_core::tape::ops::conv::ConvOptions;
use ovo_core::tape::{Shape, Tape, TapeConfig, TensorId};

const NODES: usize = 64;

struct Case {
    ca: usize,
    cb: usize,
    cout: usize,
    h: usize,
    w: usize,
    k: usize,
    stride: usize,
    padding: Padding,
}

fn random(rng: &mut Pcg32, n: usize, scale: f32) -> Vec<f32> {
    (0..n).map(|_| rng.uniform(-scale, scale)).collect()
}

fn bits(v: &[f32]) -> Vec<u32> {
    v.iter().map(|x| x.to_bits()).collect()
}

/// Output and the gradients of a, b, w, bias, by one of the two paths.
fn run(c: &Case, split: bool, threads: usize) -> [Vec<u32>; 5] {
    let mut rng = Pcg32::new(c.ca as u64 * 31 + c.h as u64, 1);
    let (ho, wo) = (1 + (c.h + 2 * (c.k / 2) - c.k) / c.stride, 1 + (c.w + 2 * (c.k / 2) - c.k) / c.stride);
    let cin = c.ca + c.cb;
    let a = random(&mut rng, c.ca * c.h * c.w, 1.0);
    let b = random(&mut rng, c.cb * c.h * c.w, 1.0);
    let wv = random(&mut rng, c.cout * cin * c.k * c.k, 0.2);
    let bias = random(&mut rng, c.cout, 0.5);
    let lw = random(&mut rng, c.cout * ho * wo, 1.0);
    let cfg = TapeConfig { persistent_len: 2 * (wv.len() + bias.len()), scratch_len: 10_000_000 };
    let mut mem = vec![0.0f32; Tape::<NODES>::memory_len(&cfg)];
    let pool = ThreadPool::for_kernels(threads).unwrap();
    let mut t = Tape::<NODES>::new(&cfg, &mut mem).unwrap();
    t.set_executor(&pool);
    let pw = t.param(Shape::nchw(c.cout, cin, c.k, c.k)).unwrap();
    let pb = t.param(Shape::vector(c.cout)).unwrap();
    t.value_mut(pw).unwrap().copy_from_slice(&wv);
    t.value_mut(pb).unwrap().copy_from_slice(&bias);
    t.reset();
    let opt = ConvOptions { stride: c.stride, pad: c.k / 2, padding: c.padding };
    let xa = t.input_with_grad(Shape::nchw(1, c.ca, c.h, c.w), &a).unwrap();
    let xb = t.input_with_grad(Shape::nchw(1, c.cb, c.h, c.w), &b).unwrap();
    let y: TensorId = if split {
        let y0 = t.conv2d_part(xa, pw, 0, Some(pb), opt).unwrap();
        t.conv2d_onto(y0, xb, pw, c.ca, opt).unwrap()
    } else {
        let x = t.concat(&[xa, xb]).unwrap();
        t.conv2d(x, pw, Some(pb), opt).unwrap()
    };
    let lw = t.input(t.shape(y).unwrap(), &lw).unwrap();
    let l = t.weighted_sum(y, lw).unwrap();
    t.backward(l).unwrap();
    [bits(t.value(y).unwrap()), bits(t.grad(xa).unwrap()), bits(t.grad(xb).unwrap()), bits(t.grad(pw).unwrap()), bits(t.grad(pb).unwrap())]
}

#[test]
fn conv_over_a_concatenation_equals_conv_onto_bit_for_bit() {
    let cases = [
        // Small: one band, one panel of the sum.
        Case { ca: 3, cb: 5, cout: 4, h: 9, w: 11, k: 3, stride: 1, padding: Padding::Zeros },
        // DepthNet's decoder at 1/4 of 128x416 (16 + 32 channels, reflect).
        Case { ca: 16, cb: 32, cout: 16, h: 32, w: 104, k: 3, stride: 1, padding: Padding::Reflect },
        // Long sums (1152 terms: several GEMM panels) split mid-panel.
        Case { ca: 64, cb: 64, cout: 64, h: 16, w: 52, k: 3, stride: 1, padding: Padding::Reflect },
        // Large enough for column bands; odd split; stride 2; 5x5.
        Case { ca: 7, cb: 9, cout: 8, h: 64, w: 208, k: 5, stride: 2, padding: Padding::Zeros },
        Case { ca: 8, cb: 24, cout: 8, h: 64, w: 208, k: 3, stride: 1, padding: Padding::Reflect },
    ];
    for (i, c) in cases.iter().enumerate() {
        let want = run(c, false, 1);
        for threads in [1, 2] {
            let got = run(c, true, threads);
            for (k, what) in ["output", "grad a", "grad b", "grad w", "grad bias"].iter().enumerate() {
                assert!(got[k] == want[k], "case {i}, {threads} thread(s): {what} differs from the concatenating path");
            }
        }
    }
}

#[test]
fn conv_onto_refuses_an_accumulator_of_another_shape() {
    let cfg = TapeConfig { persistent_len: 0, scratch_len: 10_000 };
    let mut mem = vec![0.0f32; Tape::<NODES>::memory_len(&cfg)];
    let mut t = Tape::<NODES>::new(&cfg, &mut mem).unwrap();
    let x = t.input(Shape::nchw(1, 2, 6, 6), &[0.5; 72]).unwrap();
    let w = t.input(Shape::nchw(3, 2, 3, 3), &[0.1; 54]).unwrap();
    let acc = t.input(Shape::nchw(1, 3, 6, 5), &[0.0; 90]).unwrap();
    let opt = ConvOptions { stride: 1, pad: 1, padding: Padding::Zeros };
    assert_eq!(t.conv2d_onto(acc, x, w, 0, opt).map(|_| ()), Err(ovo_core::tape::TapeError::ShapeMismatch));
    // Channels past the weight's are refused too.
    let acc = t.input(Shape::nchw(1, 3, 6, 6), &[0.0; 108]).unwrap();
    assert_eq!(t.conv2d_onto(acc, x, w, 1, opt).map(|_| ()), Err(ovo_core::tape::TapeError::ShapeMismatch));
    assert!(t.conv2d_onto(acc, x, w, 0, opt).is_ok());
}

/// DepthNet-0.5's inference step at 128x416 records no concatenation (its
/// decoder convolves the skip features in place) and no tensor of the
/// concatenated width.
#[test]
fn depthnet_decoder_builds_no_concatenation() {
    use ovo_core::nn::depthnet::{self, DepthNet, DepthNetConfig};
    use ovo_tests::forward_kinds::ForwardKinds;
    let cfg = DepthNetConfig::new(64, 96, 0.5);
    let plan = depthnet::plan(&cfg, false).unwrap();
    let mut mem = vec![0.0f32; Tape::<1024>::memory_len(&plan.tape)];
    let mut kinds = ForwardKinds::default();
    {
        let mut t = Tape::<1024>::new(&plan.tape, &mut mem).unwrap();
        let net = DepthNet::new(&mut t, &cfg, 1).unwrap();
        t.set_grad_enabled(false);
        t.reset();
        t.set_audit(Some(&mut kinds));
        let img = t.input(Shape::nchw(1, 3, 64, 96), &vec![0.5; 3 * 64 * 96]).unwrap();
        net.forward(&mut t, img).unwrap();
        let _ = t.take_audit();
    }
    assert!(!kinds.0.contains(&"concat"), "a concatenation was recorded");
    assert_eq!(kinds.count("conv2d_onto"), 4, "one per skip connection");
}
