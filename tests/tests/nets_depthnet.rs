//! DepthNet against PyTorch (float64, `tools/reference/models.py`): seeded
//! weights with randomised batch-norm statistics (eval mode) exported from
//! PyTorch load into ovo; outputs (4 disparities, depth, sigma at 64x96,
//! width 0.125) agree within 1e-4 relative, every parameter gradient of the
//! fixture loss within 1e-3, and the frozen running statistics get none.
//! No exceptions: models.py draws the fixture input so that no ReLU input or
//! max-pool runner-up lies within max(1e-5 of its tensor's max, 10x the
//! float32 noise there) of its kink (the io metadata `kink_margins`), so a
//! float32 forward cannot round any of them to the other side.

mod nets_common;

use nets_common::*;
use ovo::weights;
use ovo_core::nn::depthnet::{self, DepthNet, DepthNetConfig};
use ovo_core::nn::registry::Kind;
use ovo_core::tape::{Shape, Tape};

const NODES: usize = 1024;

#[test]
fn depthnet_matches_pytorch_forward_and_parameter_gradients() {
    let io = io("depthnet");
    let meta = weights::read_metadata(&nets_dir().join("depthnet_io.safetensors")).unwrap();
    let mcfg: serde_json::Value = serde_json::from_str(&meta["config"]).unwrap();
    let width = mcfg["width"].as_f64().unwrap() as f32;
    let cfg = DepthNetConfig::new(64, 96, width);
    let plan = depthnet::plan(&cfg, true).unwrap();
    assert!(plan.nodes <= NODES, "{} nodes", plan.nodes);
    let mut mem = vec![0.0f32; Tape::<NODES>::memory_len(&plan.tape)];
    let mut tape = Tape::<NODES>::new(&plan.tape, &mut mem).unwrap();
    let net = DepthNet::build(&mut tape, &cfg).unwrap();
    weights::load(&nets_dir().join("depthnet_weights.safetensors"), &net.registry, &mut tape).unwrap();
    tape.reset();

    let t = &io["input.image"];
    let image = tape.input(Shape::new(&t.shape).unwrap(), &f32s(t)).unwrap();
    let out = net.forward(&mut tape, image).unwrap();
    let mut named: Vec<(String, _)> = out.disp.iter().enumerate().map(|(i, &d)| (format!("disp.{i}"), d)).collect();
    named.push(("depth".into(), out.depth));
    named.push(("sigma".into(), out.sigma));

    let mut loss = None;
    for (name, id) in &named {
        let want = &io[&format!("output.{name}")];
        assert_eq!(tape.shape(*id).unwrap().dims(), &want.shape[..], "{name} shape");
        let e = rel_err(tape.value(*id).unwrap(), &want.data);
        println!("output {name}: rel err {e:.2e}");
        assert!(e < 1e-4, "output {name}: rel err {e:.3e}");
        let lw = &io[&format!("lossw.{name}")];
        let w = tape.input(Shape::new(&lw.shape).unwrap(), &f32s(lw)).unwrap();
        let term = tape.weighted_sum(*id, w).unwrap();
        loss = Some(match loss {
            Some(l) => tape.add(l, term).unwrap(),
            None => term,
        });
    }
    let loss = loss.unwrap();
    println!("loss {} vs {}", tape.value(loss).unwrap()[0], io["loss"].data[0]);
    tape.backward(loss).unwrap();
    assert!(tape.scratch_high_water() <= plan.tape.scratch_len, "plan {} < used {}", plan.tape.scratch_len, tape.scratch_high_water());

    // No DepthNet parameter has an exactly-zero gradient (no bias feeds a
    // normalisation), so every one is held to the relative tolerance.
    let zero: Vec<String> = serde_json::from_str(&meta["zero_gradient_params"]).unwrap();
    assert!(zero.is_empty(), "zero-gradient parameters {zero:?} need an absolute check");
    let (mut params, mut buffers, mut worst) = (0, 0, (0.0f64, String::new()));
    for e in net.registry.entries() {
        match e.kind {
            Kind::Param => {
                let err = rel_err(tape.grad(e.id).unwrap(), &io[&format!("grad.{}", e.name)].data);
                if std::env::var("OVO_VERBOSE").is_ok() {
                    println!("grad {}: {err:.2e}", e.name);
                }
                if err > worst.0 {
                    worst = (err, e.name.to_string());
                }
                assert!(err < 1e-3, "gradient {}: rel err {err:.3e}", e.name);
                params += 1;
            }
            Kind::Buffer => {
                assert!(tape.grad(e.id).is_err(), "{} is a frozen buffer", e.name);
                assert!(!io.contains_key(&format!("grad.{}", e.name)));
                buffers += 1;
            }
        }
    }
    println!("{params} parameter gradients, worst rel err {:.2e} ({}); {buffers} buffers", worst.0, worst.1);
    assert_eq!((params, buffers), (90, 40));
}
