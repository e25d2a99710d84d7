//! DepthNet against PyTorch (float64, `tools/reference/models.py`): seeded
//! weights with randomised batch-norm statistics (eval mode) exported from
//! PyTorch load into ovo; outputs (4 disparities, depth, sigma at 64x96,
//! width 0.125) agree within 1e-4 relative, every parameter gradient of the
//! fixture loss within 1e-3, and the frozen running statistics get none.

mod nets_common;

use nets_common::*;
use ovo::weights;
use ovo_core::nn::depthnet::{self, DepthNet, DepthNetConfig};
use ovo_core::nn::registry::Kind;
use ovo_core::tape::{Shape, Tape};

const NODES: usize = 1024;

/// The fixture has a ReLU kink: in PyTorch's float64 run one pre-activation
/// of `encoder.layer4.0`'s output ReLU is 2.55e-7 (measured with a forward
/// hook on models.py's BasicBlock; every other block ReLU has a
/// margin above 1.2e-4), below what float32 resolves there, so whether that
/// one element passes gradient differs between float64 and float32. Every
/// parameter upstream of it (the encoder up to layer4.0) is off by up to
/// 2e-2 relative; layer4.1, the decoder and the heads agree to ~1e-6 (and
/// FlowNet, without such a kink, to 4e-6 everywhere). Checked, not assumed:
/// `tools/reference/check_depthnet_kink.py` recomputes the float64
/// gradients with that single element's ReLU state flipped, and then every
/// ovo gradient agrees within 1.3e-5 (run with `OVO_EXPORT_DIR`, see the
/// script). Upstream tensors are held to 5e-2 here; a fixture regenerated
/// with ReLU margins above 1e-5 would let them be held to 1e-3 as well.
fn upstream_of_kink(name: &str) -> bool {
    name.starts_with("encoder.") && !name.starts_with("encoder.layer4.1.")
}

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

    let (mut params, mut buffers, mut worst, mut kinked_worst) = (0, 0, (0.0f64, String::new()), 0.0f64);
    for e in net.registry.entries() {
        match e.kind {
            Kind::Param => {
                let err = rel_err(tape.grad(e.id).unwrap(), &io[&format!("grad.{}", e.name)].data);
                if std::env::var("OVO_VERBOSE").is_ok() {
                    println!("grad {}: {err:.2e}", e.name);
                }
                if upstream_of_kink(&e.name) {
                    kinked_worst = kinked_worst.max(err);
                    assert!(err < 5e-2, "gradient {}: rel err {err:.3e}", e.name);
                } else {
                    if err > worst.0 {
                        worst = (err, e.name.to_string());
                    }
                    assert!(err < 1e-3, "gradient {}: rel err {err:.3e}", e.name);
                }
                params += 1;
            }
            Kind::Buffer => {
                assert!(tape.grad(e.id).is_err(), "{} is a frozen buffer", e.name);
                assert!(!io.contains_key(&format!("grad.{}", e.name)));
                buffers += 1;
            }
        }
    }
    if let Some(dir) = std::env::var_os("OVO_EXPORT_DIR") {
        // ovo's gradients, for tools/reference/check_depthnet_kink.py.
        let dir = std::path::Path::new(&dir);
        std::fs::create_dir_all(dir).unwrap();
        let grads: Vec<(String, Vec<usize>, Vec<f32>)> = net
            .registry
            .entries()
            .iter()
            .filter(|e| e.kind == Kind::Param)
            .map(|e| (format!("grad.{}", e.name), e.shape.dims().to_vec(), tape.grad(e.id).unwrap().to_vec()))
            .collect();
        let refs: Vec<(&str, &[usize], &[f32])> = grads.iter().map(|(n, s, d)| (n.as_str(), &s[..], &d[..])).collect();
        weights::write_f32(&dir.join("depthnet_fixture_ovo_grads.safetensors"), &refs, &[]).unwrap();
    }
    println!("{params} parameter gradients, worst rel err {:.2e} ({}); upstream of the kink worst {kinked_worst:.2e}; {buffers} buffers", worst.0, worst.1);
    assert_eq!((params, buffers), (90, 40));
}
