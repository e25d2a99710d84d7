//! The registries have PyTorch's `state_dict` names, shapes and order
//! (`fixtures/golden/nets/*_params.json`, written by models.py), the
//! parameter counts of REFERENCES.md at every width, seeded init with
//! PyTorch's default distributions, and memory plans that cover what a
//! step really uses.

mod nets_common;

use nets_common::nets_dir;
use ovo_core::nn::depthnet::{self, DepthNet, DepthNetConfig};
use ovo_core::nn::flownet::{self, FlowNet, FlowNetConfig};
use ovo_core::nn::graph::Planner;
use ovo_core::nn::registry::{Init, Kind, Registry};
use ovo_core::tape::{Shape, Tape};

fn table(name: &str) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(nets_dir().join(name)).unwrap()).unwrap()
}

fn init_name(i: Init) -> &'static str {
    match i {
        Init::DefaultWeight => "torch_default_uniform_a_sqrt5",
        Init::DefaultBias { .. } => "torch_default_bias_uniform_1_over_sqrt_fan_in",
        Init::KaimingNormalFanOut => "kaiming_normal_fan_out_relu",
        Init::Ones => "ones",
        Init::Zeros => "zeros",
    }
}

/// Parameters (in order) and buffers (in order) agree with the table.
fn check_against<Id: Copy>(reg: &Registry<Id>, params: &serde_json::Value, buffers: Option<&serde_json::Value>) {
    let ours: Vec<_> = reg.entries().iter().filter(|e| e.kind == Kind::Param).collect();
    let want = params.as_array().unwrap();
    assert_eq!(ours.len(), want.len(), "parameter count");
    for (e, w) in ours.iter().zip(want) {
        assert_eq!(e.name.as_str(), w["name"].as_str().unwrap());
        let shape: Vec<usize> = w["shape"].as_array().unwrap().iter().map(|v| v.as_u64().unwrap() as usize).collect();
        assert_eq!(e.shape.dims(), &shape[..], "{}", e.name);
        assert_eq!(init_name(e.init), w["init"].as_str().unwrap(), "{}", e.name);
    }
    if let Some(b) = buffers {
        let ours: Vec<_> = reg.entries().iter().filter(|e| e.kind == Kind::Buffer).map(|e| e.name.as_str()).collect();
        let want: Vec<_> = b.as_array().unwrap().iter().map(|v| v["name"].as_str().unwrap()).collect();
        assert_eq!(ours, want);
    }
}

#[test]
fn registries_have_pytorch_state_dict_names_shapes_order_and_counts() {
    let t = table("flownet_params.json");
    let mut p = Planner::new(true);
    let net = FlowNet::build(&mut p, &FlowNetConfig::small(128, 416, 12)).unwrap();
    check_against(&net.registry, &t["parameters"], Some(&t["buffers"]));
    assert_eq!(net.registry.param_count(), 992_563);
    assert_eq!(t["total_parameters"].as_u64(), Some(992_563));

    let t = table("depthnet_params.json");
    let mut p = Planner::new(true);
    let net = DepthNet::build(&mut p, &DepthNetConfig::new(128, 416, 0.5)).unwrap();
    check_against(&net.registry, &t["parameters"], Some(&t["buffers"]));
    let mut p = Planner::new(true);
    let small = DepthNet::build(&mut p, &DepthNetConfig::new(64, 96, 0.125)).unwrap();
    check_against(&small.registry, &t["fixture_parameters"], None);
    for (w, n) in t["total_parameters_by_width"].as_object().unwrap() {
        let mut p = Planner::new(true);
        let net = DepthNet::build(&mut p, &DepthNetConfig::new(64, 96, w.parse().unwrap())).unwrap();
        assert_eq!(net.registry.param_count() as u64, n.as_u64().unwrap(), "width {w}");
    }
}

#[test]
fn seeded_init_follows_pytorch_default_distributions_and_is_reproducible() {
    let cfg = FlowNetConfig::small(64, 96, 1);
    let plan = flownet::plan(&cfg, false).unwrap();
    let draw = |seed| {
        let mut mem = vec![0.0f32; Tape::<512>::memory_len(&plan.tape)];
        let mut tape = Tape::<512>::new(&plan.tape, &mut mem).unwrap();
        let net = FlowNet::new(&mut tape, &cfg, seed).unwrap();
        net.registry.entries().iter().map(|e| (e.name.to_string(), e.init, e.shape, tape.value(e.id).unwrap().to_vec())).collect::<Vec<_>>()
    };
    let a = draw(7);
    assert_eq!(a, draw(7), "same seed, same weights");
    assert_ne!(a, draw(8), "another seed, other weights");
    for (name, init, shape, v) in &a {
        let d = shape.dims();
        let recept: usize = d.iter().skip(2).product();
        let n = v.len() as f64;
        let mean = v.iter().map(|&x| x as f64).sum::<f64>() / n;
        let std = (v.iter().map(|&x| (x as f64 - mean).powi(2)).sum::<f64>() / n).sqrt();
        let (bound, want_std) = match *init {
            Init::DefaultWeight => {
                let b = 1.0 / ((d[1] * recept) as f64).sqrt();
                (Some(b), b / 3f64.sqrt())
            }
            Init::DefaultBias { fan_in } => {
                let b = 1.0 / (fan_in as f64).sqrt();
                (Some(b), b / 3f64.sqrt())
            }
            Init::KaimingNormalFanOut => (None, (2.0 / (d[0] * recept) as f64).sqrt()),
            _ => unreachable!("FlowNet has no batch norm"),
        };
        if let Some(b) = bound {
            assert!(v.iter().all(|&x| (x as f64).abs() <= b), "{name} outside ±{b}");
        }
        if v.len() >= 1000 {
            assert!((std / want_std - 1.0).abs() < 0.1, "{name}: std {std} vs {want_std}");
            assert!(mean.abs() < 0.1 * want_std, "{name}: mean {mean}");
        }
    }
}

#[test]
fn memory_plans_cover_and_closely_match_a_real_step() {
    const N: usize = 1024;
    for training in [false, true] {
        let cfg = FlowNetConfig::small(64, 96, 3);
        let plan = flownet::plan(&cfg, training).unwrap();
        let mut mem = vec![0.0f32; Tape::<N>::memory_len(&plan.tape)];
        let mut tape = Tape::<N>::new(&plan.tape, &mut mem).unwrap();
        tape.set_grad_enabled(training);
        let net = FlowNet::new(&mut tape, &cfg, 1).unwrap();
        tape.reset();
        let img = Shape::nchw(1, 3, 64, 96);
        let i1 = tape.input_full(img, 100.0).unwrap();
        let i2 = tape.input_full(img, 120.0).unwrap();
        let fi = tape.input_full(Shape::nchw(1, 2, 8, 12), 0.5).unwrap();
        let out = net.forward(&mut tape, i1, i2, Some(fi)).unwrap();
        if training {
            let mut loss = None;
            for x in out.flows.iter().copied().chain([out.flow_low, out.gamma]) {
                let w = tape.input_full(tape.shape(x).unwrap(), 0.25).unwrap();
                let t = tape.weighted_sum(x, w).unwrap();
                loss = Some(match loss {
                    Some(l) => tape.add(l, t).unwrap(),
                    None => t,
                });
            }
            tape.backward(loss.unwrap()).unwrap();
        }
        let used = tape.scratch_high_water();
        assert_eq!(tape.len(), plan.nodes, "node count");
        assert!(used <= plan.tape.scratch_len && plan.tape.scratch_len as f64 <= 1.15 * used as f64, "FlowNet training={training}: plan {} vs used {used}", plan.tape.scratch_len);
        assert_eq!(tape.persistent_used(), plan.tape.persistent_len);

        let cfg = DepthNetConfig::new(64, 96, 0.25);
        let plan = depthnet::plan(&cfg, training).unwrap();
        let mut mem = vec![0.0f32; Tape::<N>::memory_len(&plan.tape)];
        let mut tape = Tape::<N>::new(&plan.tape, &mut mem).unwrap();
        tape.set_grad_enabled(training);
        let net = DepthNet::new(&mut tape, &cfg, 2).unwrap();
        tape.reset();
        let img = tape.input_full(Shape::nchw(1, 3, 64, 96), 0.3).unwrap();
        let out = net.forward(&mut tape, img).unwrap();
        if training {
            let mut loss = None;
            for x in out.disp.into_iter().chain([out.depth, out.sigma]) {
                let w = tape.input_full(tape.shape(x).unwrap(), 0.25).unwrap();
                let t = tape.weighted_sum(x, w).unwrap();
                loss = Some(match loss {
                    Some(l) => tape.add(l, t).unwrap(),
                    None => t,
                });
            }
            tape.backward(loss.unwrap()).unwrap();
        }
        let used = tape.scratch_high_water();
        assert_eq!(tape.len(), plan.nodes, "node count");
        assert!(used <= plan.tape.scratch_len && plan.tape.scratch_len as f64 <= 1.15 * used as f64, "DepthNet training={training}: plan {} vs used {used}", plan.tape.scratch_len);
    }
}

#[test]
fn configs_out_of_range_are_errors_not_panics() {
    assert!(flownet::plan(&FlowNetConfig::small(60, 96, 4), true).is_err());
    assert!(flownet::plan(&FlowNetConfig::small(64, 96, 0), true).is_err());
    assert!(flownet::plan(&FlowNetConfig::small(64, 96, 33), true).is_err());
    assert!(depthnet::plan(&DepthNetConfig::new(64, 100, 0.5), true).is_err());
    assert!(depthnet::plan(&DepthNetConfig::new(64, 96, 0.0), true).is_err());
    // A tape that is too small fails with an error value.
    let cfg = FlowNetConfig::small(64, 96, 2);
    let plan = flownet::plan(&cfg, false).unwrap();
    let mut mem = vec![0.0f32; plan.tape.persistent_len + 1000];
    let small = ovo_core::tape::TapeConfig { persistent_len: plan.tape.persistent_len, scratch_len: 1000 };
    let mut tape = Tape::<1024>::new(&small, &mut mem).unwrap();
    let net = FlowNet::new(&mut tape, &cfg, 1).unwrap();
    let img = tape.input_full(Shape::nchw(1, 3, 64, 96), 1.0);
    assert!(img.is_err() || net.forward(&mut tape, img.unwrap(), img.unwrap(), None).is_err());
}
