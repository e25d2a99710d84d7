//! A training step of the core (forward, backward, Adam) allocates nothing:
//! every byte comes from the caller's buffers handed over at setup.
//!
//! A counting global allocator counts the allocations made by the thread
//! under test while a flag is set; setup (buffers, tape, network, Adam) is
//! outside the counted window, the training steps inside it.

use ovo_core::learn::adam::{Adam, AdamConfig};
use ovo_core::tape::check_net::{self, CheckNet};
use ovo_core::tape::Tape;

#[path = "../../tests/src/counting_alloc.rs"]
mod counting_alloc;
use counting_alloc::{allocations_during, CountingAllocator};

#[global_allocator]
static ALLOCATOR: CountingAllocator = CountingAllocator;

#[test]
fn training_steps_allocate_nothing() {
    // Setup: allocation allowed.
    let cfg = CheckNet::tape_config();
    let mut mem = vec![0.0f32; Tape::<{ check_net::MAX_NODES }>::memory_len(&cfg)];
    let adam_cfg = AdamConfig::with_lr(1e-3, check_net::PARAM_LEN);
    let mut moments = vec![0.0f32; Adam::memory_len(&adam_cfg)];
    let mut tape = Tape::<{ check_net::MAX_NODES }>::new(&cfg, &mut mem).expect("tape memory");
    let net = CheckNet::new(&mut tape, 3).expect("parameters");
    let mut adam = Adam::new(&adam_cfg, &mut moments).expect("adam memory");
    let (img1, img2) = CheckNet::images(3);

    // The counter works: a deliberate allocation inside the window is seen.
    assert_eq!(allocations_during(|| drop(std::hint::black_box(vec![1u8; 16]))), 1);

    let mut losses = [0.0f32; 4];
    let mut failure = None;
    let n = allocations_during(|| {
        for l in losses.iter_mut() {
            tape.reset();
            let step = net.loss(&mut tape, &img1, &img2).and_then(|loss| {
                *l = tape.value(loss)?.first().copied().unwrap_or(f32::NAN);
                tape.backward(loss)
            });
            if let Err(e) = step {
                failure = Some(e);
                return;
            }
            if adam.step(&mut tape).is_err() {
                return;
            }
        }
    });
    assert_eq!(failure, None, "training step failed");
    assert_eq!(adam.steps(), 4, "every step reached Adam");
    assert_eq!(n, 0, "{n} allocations during 4 training steps");
    assert!(losses.iter().all(|l| l.is_finite()), "losses {losses:?}");
}

/// Three training steps of a network (64x96; FlowNet 3 iterations,
/// DepthNet width 0.125), each: forward with gradients, a loss of one
/// weighted sum per output, backward, Adam; none may allocate.
fn nets_steps_allocate_nothing(net: &str) {
    use ovo_core::nn::{depthnet, flownet};
    use ovo_core::tape::{Shape, TensorId};
    const N: usize = 1024;
    let fcfg = flownet::FlowNetConfig::small(64, 96, 3);
    let dcfg = depthnet::DepthNetConfig::new(64, 96, 0.125);
    let plan = if net == "flownet" { flownet::plan(&fcfg, true) } else { depthnet::plan(&dcfg, true) }.expect("plan");
    let mut mem = vec![0.0f32; Tape::<N>::memory_len(&plan.tape)];
    let mut tape = Tape::<N>::new(&plan.tape, &mut mem).expect("tape memory");
    let adam_cfg = AdamConfig::with_lr(1e-4, plan.param_len);
    let mut moments = vec![0.0f32; Adam::memory_len(&adam_cfg)];
    let mut adam = Adam::new(&adam_cfg, &mut moments).expect("adam memory");
    let flow = if net == "flownet" { Some(flownet::FlowNet::new(&mut tape, &fcfg, 1).expect("flownet")) } else { None };
    let depth = if net == "depthnet" { Some(depthnet::DepthNet::new(&mut tape, &dcfg, 2).expect("depthnet")) } else { None };
    let img: Vec<f32> = (0..3 * 64 * 96).map(|i| ((i * 31) % 256) as f32).collect();
    let img2: Vec<f32> = img.iter().map(|v| 255.0 - v).collect();
    let unit: Vec<f32> = img.iter().map(|v| v / 255.0).collect();

    let mut losses = [0.0f32; 3];
    let mut failure = None;
    let n = allocations_during(|| {
        for l in losses.iter_mut() {
            tape.reset();
            let step = (|| -> Result<TensorId, ovo_core::nn::NnError> {
                let shape = Shape::nchw(1, 3, 64, 96);
                let mut outs: heapless::Vec<TensorId, 16> = heapless::Vec::new();
                if let Some(f) = &flow {
                    let i1 = tape.input(shape, &img)?;
                    let i2 = tape.input(shape, &img2)?;
                    let o = f.forward(&mut tape, i1, i2, None)?;
                    outs.extend(o.flows.iter().copied());
                    let _ = outs.push(o.flow_low);
                    let _ = outs.push(o.gamma);
                }
                if let Some(d) = &depth {
                    let i = tape.input(shape, &unit)?;
                    let o = d.forward(&mut tape, i)?;
                    outs.extend(o.disp);
                    let _ = outs.push(o.depth);
                    let _ = outs.push(o.sigma);
                }
                let mut loss = None;
                for x in outs {
                    let w = tape.input_full(tape.shape(x)?, 1e-3)?;
                    let t = tape.weighted_sum(x, w)?;
                    loss = Some(match loss {
                        Some(a) => tape.add(a, t)?,
                        None => t,
                    });
                }
                let loss = loss.ok_or(ovo_core::nn::NnError::InputShape)?;
                tape.backward(loss)?;
                Ok(loss)
            })();
            match step {
                Ok(loss) => *l = tape.value(loss).ok().and_then(|v| v.first().copied()).unwrap_or(f32::NAN),
                Err(e) => {
                    failure = Some(e);
                    return;
                }
            }
            if adam.step(&mut tape).is_err() {
                return;
            }
        }
    });
    assert_eq!(failure, None, "{net} training step failed");
    assert_eq!(adam.steps(), 3, "every {net} step reached Adam");
    assert_eq!(n, 0, "{n} allocations during 3 {net} training steps");
    assert!(losses.iter().all(|l| l.is_finite()), "{net} losses {losses:?}");
    assert!(losses[0] != losses[2], "{net}: Adam changed nothing ({losses:?})");
}

#[test]
fn flownet_training_steps_allocate_nothing() {
    nets_steps_allocate_nothing("flownet");
}

#[test]
fn depthnet_training_steps_allocate_nothing() {
    nets_steps_allocate_nothing("depthnet");
}
