//! ovo's online-adaptation losses against the PyTorch float64 reference
//! (`tools/reference/losses.py`, fixture `fixtures/golden/losses/cases.json`).
//!
//! Every case builds the loss on a tape from the fixture's f32 inputs and
//! compares the value and the gradient of every differentiable input (for
//! the rigid flow, a map, the gradient of `sum(flow * grad_output)`).
//!
//! Tolerances (f32 tape ops vs float64 autograd; the reference draws keep
//! every |.| argument and sampling coordinate away from its kink, so both
//! sides take the same branches): an element passes when
//! `|got - want| <= rtol |want| + atol * max|want|` over its tensor, with
//! values `rtol = 1e-5, atol = 1e-6` and gradients `rtol = 1e-4,
//! atol = 1e-5` (a gradient tensor mixes entries of very different sizes,
//! e.g. zeros at masked pixels next to O(1/count) ones).

use ovo_core::learn::losses::*;
use ovo_core::refine::photometric::Camera;
use ovo_core::tape::{Shape, Tape, TapeConfig, TensorId};
use serde_json::Value;
use std::collections::HashMap;

const MAX_NODES: usize = 512;
const CONFIG: TapeConfig = TapeConfig { persistent_len: 0, scratch_len: 1 << 21 };

struct Input {
    shape: Vec<usize>,
    data: Vec<f32>,
    grad: bool,
}

fn floats(v: &Value) -> Vec<f64> {
    v.as_array().expect("array").iter().map(|x| x.as_f64().expect("number")).collect()
}

fn shape_of(v: &Value) -> Vec<usize> {
    v["shape"].as_array().expect("shape").iter().map(|d| d.as_u64().expect("dim") as usize).collect()
}

/// Worst `|got - want| / (rtol |want| + atol max|want|)`.
fn worst(got: &[f32], want: &[f64], rtol: f64, atol: f64) -> (f64, usize) {
    assert_eq!(got.len(), want.len(), "length");
    let scale = want.iter().fold(0.0f64, |m, v| m.max(v.abs())).max(1e-30);
    let mut w = (0.0, 0);
    for (i, (&g, &t)) in got.iter().zip(want).enumerate() {
        let r = if g.is_finite() { (g as f64 - t).abs() / (rtol * t.abs() + atol * scale) } else { f64::INFINITY };
        if r > w.0 {
            w = (r, i);
        }
    }
    w
}

fn run_case(c: &Value, mem: &mut [f32], report: &mut Vec<String>, failures: &mut Vec<String>) {
    let name = c["name"].as_str().expect("name");
    let loss = c["loss"].as_str().expect("loss");
    let params = &c["params"];
    let mut inputs: Vec<(String, Input)> = Vec::new();
    for t in c["inputs"].as_array().expect("inputs") {
        let data: Vec<f32> = floats(&t["data"]).iter().map(|&v| v as f32).collect();
        inputs.push((t["name"].as_str().expect("input name").to_string(), Input { shape: shape_of(t), data, grad: t["grad"].as_bool().unwrap_or(false) }));
    }
    let mut tape = Tape::<MAX_NODES>::new(&CONFIG, mem).expect("tape");
    let mut ids: HashMap<String, TensorId> = HashMap::new();
    for (n, t) in &inputs {
        let shape = Shape::new(&t.shape).expect("shape");
        let id = if t.grad { tape.input_with_grad(shape, &t.data) } else { tape.input(shape, &t.data) }.expect("input");
        ids.insert(n.clone(), id);
    }
    // Size the workspace from the largest image-like input.
    let dims = inputs.iter().map(|(_, t)| &t.shape).filter(|s| s.len() == 4).max_by_key(|s| s.iter().product::<usize>()).expect("a map input").clone();
    let (h, w) = (dims[2], dims[3]);
    let batch = inputs.iter().filter(|(_, t)| t.shape.len() == 4).map(|(_, t)| t.shape[0]).max().unwrap_or(1).max(2);
    let channels = inputs.iter().filter(|(_, t)| t.shape.len() == 4).map(|(_, t)| t.shape[1]).max().unwrap_or(1).min(4);
    let cfg = LossConfig { batch, channels, height: h, width: w };
    let mut work = vec![0.0f32; Losses::memory_len(&cfg).expect("memory_len")];
    let mut losses = Losses::new(&cfg, &mut work).expect("losses");
    let id = |k: &str| *ids.get(k).unwrap_or_else(|| panic!("{name}: input {k} missing"));
    let out = match loss {
        "smoothness" => losses.smoothness(&mut tape, id("g"), id("image"), params["normalise"].as_bool().expect("normalise")),
        "depth_nll" => losses.depth_nll(&mut tape, id("inv_depth"), id("sigma"), id("target"), id("mask")),
        "flow_l1" => losses.flow_l1(&mut tape, id("flow"), id("target"), id("mask")),
        "photometric_nll" => losses.photometric_nll(&mut tape, id("image_k"), id("image_t"), id("flow"), id("gamma"), ids.get("mask").copied()),
        "rigid_flow" => {
            let k = floats(&params["camera"]);
            let cam = Camera { fx: k[0] as f32, fy: k[1] as f32, cx: k[2] as f32, cy: k[3] as f32 };
            losses.rigid_flow(&mut tape, &cam, id("inv_depth"), id("pose"), params["min_depth"].as_f64().expect("min_depth") as f32).map(|r| r.flow)
        }
        "sequence_loss" => {
            let n = params["predictions"].as_u64().expect("predictions") as usize;
            let preds: Vec<TensorId> = (0..n).map(|i| id(&format!("pred{i}"))).collect();
            let gamma = params["gamma"].as_f64().expect("gamma") as f32;
            losses.sequence_loss(&mut tape, &preds, id("gt"), id("valid"), gamma, params["max_flow"].as_f64().expect("max_flow") as f32)
        }
        "online" => {
            let wt = &params["weights"];
            let g = |k: &str| wt[k].as_f64().unwrap_or_else(|| panic!("weight {k}")) as f32;
            let weights = OnlineWeights { photometric: g("photometric"), depth: g("depth"), flow: g("flow"), depth_smoothness: g("depth_smoothness"), flow_smoothness: g("flow_smoothness") };
            assert_eq!(weights, OnlineWeights::default(), "the fixture uses the default weights");
            let inp = OnlineInputs {
                image_k: id("image_k"),
                image_t: id("image_t"),
                inv_depth: id("inv_depth"),
                sigma: id("sigma"),
                flow: id("flow"),
                gamma: id("gamma"),
                target_inv_depth: id("target_inv_depth"),
                depth_mask: id("depth_mask"),
                target_flow: id("target_flow"),
                flow_mask: id("flow_mask"),
                warp_flow: id("warp_flow"),
                warp_mask: ids.get("warp_mask").copied(),
            };
            losses.online(&mut tape, &inp, &weights).map(|t| t.total)
        }
        other => panic!("{name}: unknown loss {other}"),
    };
    let out = out.unwrap_or_else(|e| panic!("{name}: {e:?}"));
    let want_out = &c["output"];
    assert_eq!(tape.shape(out).unwrap().dims(), shape_of(want_out).as_slice(), "{name}: output shape");
    let (r, i) = worst(tape.value(out).unwrap(), &floats(&want_out["data"]), 1e-5, 1e-6);
    let case_worst = r;
    if r > 1.0 {
        failures.push(format!("{name}: output[{i}] {} vs {}", tape.value(out).unwrap()[i], floats(&want_out["data"])[i]));
    }
    let loss_id = if c["grad_output"].is_null() {
        out
    } else {
        let go = &c["grad_output"];
        let g: Vec<f32> = floats(&go["data"]).iter().map(|&v| v as f32).collect();
        let gid = tape.input(Shape::new(&shape_of(go)).unwrap(), &g).unwrap();
        tape.weighted_sum(out, gid).unwrap()
    };
    tape.backward(loss_id).unwrap_or_else(|e| panic!("{name}: backward {e:?}"));
    let grads = c["grads"].as_object().expect("grads");
    assert!(!grads.is_empty(), "{name}: a case without gradients");
    let mut gworst = 0.0f64;
    for (k, g) in grads {
        let got = tape.grad(id(k)).unwrap_or_else(|e| panic!("{name}: grad {k}: {e:?}"));
        let want = floats(&g["data"]);
        let (r, i) = worst(got, &want, 1e-4, 1e-5);
        gworst = gworst.max(r);
        if r > 1.0 {
            failures.push(format!("{name}: grad {k}[{i}] {} vs {} ({r:.2}x the bound)", got[i], want[i]));
        }
    }
    report.push(format!("{name:28} {loss:16} value {case_worst:.3} / gradients {gworst:.3} of the bound"));
}

#[test]
fn losses_match_pytorch_float64_values_and_gradients() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../fixtures/golden/losses/cases.json");
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{path}: {e} (regenerate: venv/bin/python tools/reference/losses.py)"));
    let doc: Value = serde_json::from_str(&text).expect("json");
    let cases = doc["cases"].as_array().expect("cases");
    let mut seen: Vec<&str> = cases.iter().map(|c| c["loss"].as_str().unwrap_or("?")).collect();
    seen.sort();
    seen.dedup();
    assert_eq!(seen, ["depth_nll", "flow_l1", "online", "photometric_nll", "rigid_flow", "sequence_loss", "smoothness"], "every loss has a case");
    let mut mem = vec![0.0f32; Tape::<MAX_NODES>::memory_len(&CONFIG)];
    let (mut report, mut failures) = (Vec::new(), Vec::new());
    for c in cases {
        run_case(c, &mut mem, &mut report, &mut failures);
    }
    println!("{}", report.join("\n"));
    assert!(failures.is_empty(), "{} failures:\n{}", failures.len(), failures.join("\n"));
}
