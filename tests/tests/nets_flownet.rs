//! FlowNet against PyTorch (float64, `tools/reference/models.py`): the
//! seeded weights exported from PyTorch load into ovo, the forward outputs
//! (4 iterations at 64x96, coarsest correlation level 1x1 px) agree within
//! 1e-4 relative and every parameter gradient of the fixture loss within 1e-3.

mod nets_common;

use nets_common::*;
use ovo::weights;
use ovo_core::nn::flownet::{self, FlowNet, FlowNetConfig};
use ovo_core::tape::{Shape, Tape};

const NODES: usize = 1024;

#[test]
fn flownet_matches_pytorch_forward_and_parameter_gradients() {
    let io = io("flownet");
    let meta = weights::read_metadata(&nets_dir().join("flownet_io.safetensors")).unwrap();
    let iters: usize = meta["iters"].parse().unwrap();
    let cfg = FlowNetConfig::small(64, 96, iters);
    let plan = flownet::plan(&cfg, true).unwrap();
    assert!(plan.nodes <= NODES, "{} nodes", plan.nodes);
    let mut mem = vec![0.0f32; Tape::<NODES>::memory_len(&plan.tape)];
    let mut tape = Tape::<NODES>::new(&plan.tape, &mut mem).unwrap();
    let net = FlowNet::build(&mut tape, &cfg).unwrap();
    weights::load(&nets_dir().join("flownet_weights.safetensors"), &net.registry, &mut tape).unwrap();
    tape.reset();

    let input = |tape: &mut Tape<NODES>, name: &str| {
        let t = &io[&format!("input.{name}")];
        tape.input(Shape::new(&t.shape).unwrap(), &f32s(t)).unwrap()
    };
    let i1 = input(&mut tape, "image1");
    let i2 = input(&mut tape, "image2");
    let fi = input(&mut tape, "flow_init");
    let out = net.forward(&mut tape, i1, i2, Some(fi)).unwrap();
    let mut named: Vec<(String, _)> = out.flows.iter().enumerate().map(|(i, &f)| (format!("flows.{i}"), f)).collect();
    named.push(("flow_low".into(), out.flow_low));
    named.push(("gamma".into(), out.gamma));

    let mut worst = 0.0f64;
    let mut loss = None;
    for (name, id) in &named {
        let want = &io[&format!("output.{name}")];
        assert_eq!(tape.shape(*id).unwrap().dims(), &want.shape[..], "{name} shape");
        let e = rel_err(tape.value(*id).unwrap(), &want.data);
        println!("output {name}: rel err {e:.2e}");
        assert!(e < 1e-4, "output {name}: rel err {e:.3e}");
        worst = worst.max(e);
        let lw = &io[&format!("lossw.{name}")];
        let w = tape.input(Shape::new(&lw.shape).unwrap(), &f32s(lw)).unwrap();
        let term = tape.weighted_sum(*id, w).unwrap();
        loss = Some(match loss {
            Some(l) => tape.add(l, term).unwrap(),
            None => term,
        });
    }
    let loss = loss.unwrap();
    let lv = tape.value(loss).unwrap()[0] as f64;
    let lref = io["loss"].data[0];
    println!("loss {lv} vs {lref}; worst output rel err {worst:.2e}");
    tape.backward(loss).unwrap();
    assert!(tape.scratch_high_water() <= plan.tape.scratch_len, "plan {} < used {}", plan.tape.scratch_len, tape.scratch_high_water());

    let zero: Vec<String> = serde_json::from_str(&meta["zero_gradient_params"]).unwrap();
    let gmax = io.iter().filter(|(k, _)| k.starts_with("grad.")).flat_map(|(_, t)| t.data.iter()).fold(0.0f64, |m, v| m.max(v.abs()));
    let mut worst_g = (0.0f64, String::new());
    let mut checked = 0;
    for e in net.registry.entries() {
        let want = &io[&format!("grad.{}", e.name)];
        let got = tape.grad(e.id).unwrap();
        if zero.iter().any(|z| z == e.name.as_str()) {
            // Exactly 0 in exact arithmetic (a bias before an instance norm).
            let m = got.iter().fold(0.0f32, |m, v| m.max(v.abs())) as f64;
            assert!(m <= 1e-5 * gmax, "{}: should be ~0, max {m:.3e} (largest gradient {gmax:.3e})", e.name);
        } else {
            let err = rel_err(got, &want.data);
            if err > worst_g.0 {
                worst_g = (err, e.name.to_string());
            }
            assert!(err < 1e-3, "gradient {}: rel err {err:.3e}", e.name);
        }
        checked += 1;
    }
    println!("{checked} parameter gradients; worst rel err {:.2e} ({})", worst_g.0, worst_g.1);
    assert_eq!(checked, 108);
}
