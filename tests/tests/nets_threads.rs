//! FlowNet-S and DepthNet, forward and backward, give the same bits with
//! the core's kernels split over the shell's thread pool (`ovo::pool`) of
//! 1, 2 and 3 threads as on the sequential executor: every output and
//! every parameter gradient. The work really is split (the pool counts it).

use ovo::pool::ThreadPool;
use ovo_core::exec::{Executor, SEQUENTIAL};
use ovo_core::kernels::elementwise::UnaryKind;
use ovo_core::nn::depthnet::{self, DepthNet, DepthNetConfig};
use ovo_core::nn::flownet::{self, FlowNet, FlowNetConfig};
use ovo_core::rng::Pcg32;
use ovo_core::tape::{Shape, Tape, TapeConfig, TensorId};

const NODES: usize = 2048;

fn image(len: usize, seed: u64, scale: f32) -> Vec<f32> {
    let mut rng = Pcg32::new(seed, 0);
    (0..len).map(|_| rng.uniform(0.0, scale)).collect()
}

/// Bits of `outputs` and of every trainable parameter's gradient.
fn bits<const N: usize>(tape: &mut Tape<N>, outputs: &[TensorId]) -> Vec<Vec<u32>> {
    let mut v: Vec<Vec<u32>> = outputs.iter().map(|&id| tape.value(id).unwrap().iter().map(|x| x.to_bits()).collect()).collect();
    for k in 0..tape.param_count() {
        if let Some((_, g)) = tape.param_value_grad_mut(k) {
            v.push(g.iter().map(|x| x.to_bits()).collect());
        }
    }
    v
}

/// The network's plan plus scratch for the test's loss and its gradients.
fn with_room_for_the_loss(mut c: TapeConfig) -> TapeConfig {
    c.scratch_len += 1 << 22;
    c
}

/// Sum of the means of `parts` (a scalar to differentiate).
fn loss<const N: usize>(tape: &mut Tape<N>, parts: &[TensorId]) -> TensorId {
    let mut total: Option<TensorId> = None;
    for &p in parts {
        let a = tape.unary(UnaryKind::Abs, p).unwrap();
        let m = tape.mean(a).unwrap();
        total = Some(match total {
            Some(t) => tape.add(t, m).unwrap(),
            None => m,
        });
    }
    total.unwrap()
}

fn flownet_bits(exec: &dyn Executor) -> Vec<Vec<u32>> {
    let (h, w) = (64, 208);
    let cfg = FlowNetConfig::small(h, w, 3);
    let tc = with_room_for_the_loss(flownet::plan(&cfg, true).unwrap().tape);
    let mut mem = vec![0.0f32; Tape::<NODES>::memory_len(&tc)];
    let mut tape = Tape::<NODES>::new(&tc, &mut mem).unwrap();
    tape.set_executor(exec);
    let net = FlowNet::new(&mut tape, &cfg, 5).unwrap();
    let img = Shape::nchw(1, 3, h, w);
    let i1 = tape.input(img, &image(3 * h * w, 1, 255.0)).unwrap();
    let i2 = tape.input(img, &image(3 * h * w, 2, 255.0)).unwrap();
    let out = net.forward(&mut tape, i1, i2, None).unwrap();
    let mut outs: Vec<TensorId> = out.flows.to_vec();
    outs.extend([out.flow_low, out.gamma]);
    let l = loss(&mut tape, &outs);
    tape.backward(l).unwrap();
    bits(&mut tape, &outs)
}

fn depthnet_bits(exec: &dyn Executor) -> Vec<Vec<u32>> {
    let (h, w) = (64, 192);
    let cfg = DepthNetConfig::new(h, w, 0.5);
    let tc = with_room_for_the_loss(depthnet::plan(&cfg, true).unwrap().tape);
    let mut mem = vec![0.0f32; Tape::<NODES>::memory_len(&tc)];
    let mut tape = Tape::<NODES>::new(&tc, &mut mem).unwrap();
    tape.set_executor(exec);
    let net = DepthNet::new(&mut tape, &cfg, 2).unwrap();
    let i = tape.input(Shape::nchw(1, 3, h, w), &image(3 * h * w, 3, 1.0)).unwrap();
    let out = net.forward(&mut tape, i).unwrap();
    let mut outs: Vec<TensorId> = out.disp.to_vec();
    outs.extend([out.depth, out.sigma]);
    let l = loss(&mut tape, &outs);
    tape.backward(l).unwrap();
    bits(&mut tape, &outs)
}

fn same_bits_on_every_thread_count(name: &str, f: fn(&dyn Executor) -> Vec<Vec<u32>>) {
    let want = f(&SEQUENTIAL);
    for threads in [1, 2, 3] {
        let pool = ThreadPool::for_kernels(threads).unwrap();
        let got = f(&pool);
        assert_eq!(got.len(), want.len());
        for (k, (g, w)) in got.iter().zip(&want).enumerate() {
            assert!(g == w, "{name}, {threads} threads: tensor {k} of outputs + gradients differs");
        }
        if threads > 1 {
            assert!(pool.split_runs() > 10, "{name}, {threads} threads: only {} kernels split their work", pool.split_runs());
        }
    }
}

#[test]
fn flownet_forward_and_backward_bits_do_not_depend_on_the_thread_count() {
    same_bits_on_every_thread_count("FlowNet-S", flownet_bits);
}

#[test]
fn depthnet_forward_and_backward_bits_do_not_depend_on_the_thread_count() {
    same_bits_on_every_thread_count("DepthNet", depthnet_bits);
}
