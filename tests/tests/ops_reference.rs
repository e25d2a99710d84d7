//! Every op of OPSPEC.md against PyTorch float64: forward output and input
//! gradients, case by case, from `fixtures/golden/ops/<op>.json` (written by
//! `tools/reference/ops_reference.py`).
//!
//! The gradient of a case is that of `L = weighted_sum(out, grad_output)`,
//! built on the tape itself, so `backward` is seeded exactly as PyTorch's
//! `out.backward(grad_output)`.
//!
//! Tolerance: an element passes when `|got - want| <= atol + rtol * |want|`
//! (per-op `atol`/`rtol` in [`tolerance`]; `want` is the float64 value).
//! A failure names the op, case, tensor, worst element and both values.
//! A missing fixture file for an op of the list fails the test. Each case
//! is also run in no_grad mode, which must give bit-identical outputs.

use ovo_core::kernels::im2col::Padding;
use ovo_core::kernels::sample::SamplePadding;
use ovo_core::learn::adam::{Adam, AdamConfig};
use ovo_core::tape::ops::conv::ConvOptions;
use ovo_core::tape::{Shape, Tape, TapeConfig, TensorId};
use serde_json::Value;
use std::fmt::Write as _;

/// The op list of OPSPEC.md: each must have a fixture.
const OPS: &[&str] = &[
    "add", "sub", "mul", "div", "add_scalar", "mul_scalar", "relu", "elu", "sigmoid", "tanh", "softplus", "exp", "log", "abs", "sqrt",
    "square", "conv2d", "instance_norm", "avg_pool2", "upsample_nearest2", "resize_bilinear", "max_pool2d", "concat", "slice_channels", "grid_sample",
    "corr_volume", "corr_lookup", "sum", "mean", "weighted_sum", "matmul", "solve", "adam", "diff_x", "diff_y",
];

/// `(atol, rtol)` per op. f32 arithmetic against float64: the bound is a
/// few ulps per accumulated term for the long sums (conv, norms, corr) and
/// a few ulps otherwise (measured worst errors are 0.13 of these bounds or
/// less: see the table the test prints with --nocapture).
fn tolerance(op: &str) -> (f64, f64) {
    match op {
        "conv2d" | "matmul" | "corr_volume" | "corr_lookup" | "weighted_sum" | "sum" | "mean" => (1e-5, 1e-4),
        "instance_norm" => (1e-5, 1e-4),
        "solve" => (1e-5, 1e-4),
        "grid_sample" | "resize_bilinear" => (1e-5, 1e-4),
        "adam" => (1e-6, 1e-5),
        _ => (1e-6, 1e-5),
    }
}

const MAX_NODES: usize = 256;
const CONFIG: TapeConfig = TapeConfig { persistent_len: 1 << 16, scratch_len: 1 << 22 };

struct Tensor {
    name: String,
    shape: Vec<usize>,
    data: Vec<f64>,
    grad: bool,
}

fn tensor(v: &Value) -> Result<Tensor, String> {
    let shape = v["shape"].as_array().ok_or("shape missing")?.iter().map(|d| d.as_u64().map(|d| d as usize).ok_or("bad dim")).collect::<Result<Vec<_>, _>>()?;
    let data = v["data"].as_array().ok_or("data missing")?.iter().map(|d| d.as_f64().ok_or("bad number")).collect::<Result<Vec<_>, _>>()?;
    if data.len() != shape.iter().product::<usize>() {
        return Err(format!("data length {} does not match shape {:?}", data.len(), shape));
    }
    Ok(Tensor { name: v["name"].as_str().unwrap_or("").to_string(), shape, data, grad: v["grad"].as_bool().unwrap_or(false) })
}

fn f32s(x: &[f64]) -> Vec<f32> {
    x.iter().map(|&v| v as f32).collect()
}

fn param_usize(p: &Value, key: &str) -> Result<usize, String> {
    p[key].as_u64().map(|v| v as usize).ok_or(format!("param {key} missing"))
}

fn param_f32(p: &Value, key: &str) -> Result<f32, String> {
    p[key].as_f64().map(|v| v as f32).ok_or(format!("param {key} missing"))
}

/// Builds `op` on the tape over `ids` (the case's inputs in order).
fn build(tape: &mut Tape<'_, MAX_NODES>, op: &str, p: &Value, ids: &[TensorId]) -> Result<TensorId, String> {
    let e = |e| format!("{e:?}");
    let x = *ids.first().ok_or("no inputs")?;
    let y = ids.get(1).copied();
    let two = || y.ok_or_else(|| "second input missing".to_string());
    match op {
        "add" | "sub" | "mul" | "div" => {
            let b = two()?;
            let want_channel = p["broadcast"].as_str() == Some("channel");
            let is_channel = tape.shape(b).map_err(e)?.rank() == 1 && tape.shape(x).map_err(e)?.rank() > 1;
            if want_channel != is_channel {
                return Err("broadcast flag does not match the shapes".into());
            }
            match op {
                "add" => tape.add(x, b),
                "sub" => tape.sub(x, b),
                "mul" => tape.mul(x, b),
                _ => tape.div(x, b),
            }
            .map_err(e)
        }
        "add_scalar" => tape.add_scalar(x, param_f32(p, "s")?).map_err(e),
        "mul_scalar" => tape.mul_scalar(x, param_f32(p, "s")?).map_err(e),
        "relu" => tape.relu(x).map_err(e),
        "elu" => tape.elu(x).map_err(e),
        "sigmoid" => tape.sigmoid(x).map_err(e),
        "tanh" => tape.tanh(x).map_err(e),
        "softplus" => tape.softplus(x).map_err(e),
        "exp" => tape.exp(x).map_err(e),
        "log" => tape.log(x).map_err(e),
        "abs" => tape.abs(x).map_err(e),
        "sqrt" => tape.sqrt(x).map_err(e),
        "square" => tape.square(x).map_err(e),
        "conv2d" => {
            let padding = match p["padding_mode"].as_str() {
                Some("zeros") => Padding::Zeros,
                Some("reflect") => Padding::Reflect,
                other => return Err(format!("padding_mode {other:?}")),
            };
            let opt = ConvOptions { stride: param_usize(p, "stride")?, pad: param_usize(p, "padding")?, padding };
            let bias = if p["bias"].as_bool() == Some(true) { Some(*ids.get(2).ok_or("bias input missing")?) } else { None };
            tape.conv2d(x, two()?, bias, opt).map_err(e)
        }
        "instance_norm" => tape.instance_norm(x, param_f32(p, "eps")?).map_err(e),
        "avg_pool2" => tape.avg_pool2(x).map_err(e),
        "upsample_nearest2" => tape.upsample_nearest2(x).map_err(e),
        "max_pool2d" => tape.max_pool2d(x, param_usize(p, "kernel")?, param_usize(p, "stride")?, param_usize(p, "padding")?).map_err(e),
        "resize_bilinear" => {
            let ac = p["align_corners"].as_bool().ok_or("align_corners missing")?;
            tape.resize_bilinear(x, param_usize(p, "out_h")?, param_usize(p, "out_w")?, ac).map_err(e)
        }
        "concat" => tape.concat(ids).map_err(e),
        "slice_channels" => tape.slice_channels(x, param_usize(p, "start")?, param_usize(p, "len")?).map_err(e),
        "grid_sample" => {
            let padding = match p["padding"].as_str() {
                Some("border") => SamplePadding::Border,
                Some("zeros") => SamplePadding::Zeros,
                other => return Err(format!("padding {other:?}")),
            };
            tape.grid_sample(x, two()?, padding).map_err(e)
        }
        "corr_volume" => tape.corr_volume(x, two()?).map_err(e),
        "corr_lookup" => {
            // RAFT's CorrBlock(f1, f2, num_levels, radius)(coords): pyramid once, then the lookup.
            let coords = *ids.get(2).ok_or("coords missing")?;
            let pyr = tape.corr_pyramid(x, two()?, param_usize(p, "levels")?).map_err(e)?;
            tape.corr_lookup(pyr, coords, param_usize(p, "radius")?).map_err(e)
        }
        "sum" => tape.sum(x).map_err(e),
        "mean" => tape.mean(x).map_err(e),
        "weighted_sum" => tape.weighted_sum(x, two()?).map_err(e),
        "matmul" => tape.matmul(x, two()?).map_err(e),
        "solve" => tape.solve(x, two()?).map_err(e),
        "diff_x" => tape.diff_x(x).map_err(e),
        "diff_y" => tape.diff_y(x).map_err(e),
        _ => Err(format!("op {op} is not wired into the harness")),
    }
}

/// Worst `|got - want| / (atol + rtol |want|)` and where; `Err` on a length mismatch.
fn worst(got: &[f32], want: &[f64], tol: (f64, f64)) -> Result<(f64, usize), String> {
    if got.len() != want.len() {
        return Err(format!("length {} vs expected {}", got.len(), want.len()));
    }
    let mut w = (0.0f64, 0usize);
    for (i, (&g, &t)) in got.iter().zip(want).enumerate() {
        let r = if g.is_finite() { (g as f64 - t).abs() / (tol.0 + tol.1 * t.abs()) } else { f64::INFINITY };
        if r > w.0 {
            w = (r, i);
        }
    }
    Ok(w)
}

struct Outcome {
    worst_ratio: f64,
    failures: Vec<String>,
}

fn check(op: &str, case: &str, what: &str, got: &[f32], want: &[f64], tol: (f64, f64), out: &mut Outcome) {
    match worst(got, want, tol) {
        Err(m) => out.failures.push(format!("{op}/{case}/{what}: {m}")),
        Ok((r, i)) => {
            out.worst_ratio = out.worst_ratio.max(r);
            if r > 1.0 {
                out.failures.push(format!(
                    "{op}/{case}/{what}: element {i} got {} want {} (|err| = {:.3e}, {:.2}x the bound atol {:e} + rtol {:e} * |want|)",
                    got.get(i).copied().unwrap_or(f32::NAN),
                    want.get(i).copied().unwrap_or(f64::NAN),
                    (got.get(i).copied().unwrap_or(f32::NAN) as f64 - want.get(i).copied().unwrap_or(f64::NAN)).abs(),
                    r,
                    tol.0,
                    tol.1
                ));
            }
        }
    }
}

fn run_case(op: &str, c: &Value, mem: &mut [f32], out: &mut Outcome) -> Result<(), String> {
    let name = c["name"].as_str().unwrap_or("?").to_string();
    let inputs = c["inputs"].as_array().ok_or("inputs missing")?.iter().map(tensor).collect::<Result<Vec<_>, _>>()?;
    let tol = tolerance(op);
    let want_out = tensor(&c["output"])?;
    if op == "adam" {
        return run_adam(&name, &c["params"], &inputs, &want_out, mem, out);
    }
    let mut tape = Tape::<MAX_NODES>::new(&CONFIG, mem).map_err(|e| format!("{e:?}"))?;
    let mut ids = Vec::new();
    for t in &inputs {
        let shape = Shape::new(&t.shape).map_err(|e| format!("{e:?}"))?;
        let data = f32s(&t.data);
        let id = if t.grad { tape.input_with_grad(shape, &data) } else { tape.input(shape, &data) };
        ids.push(id.map_err(|e| format!("input {}: {e:?}", t.name))?);
    }
    let y = build(&mut tape, op, &c["params"], &ids)?;
    // Inference (no_grad, nothing saved) must compute the very same bits.
    {
        let forward_bits: Vec<u32> = tape.value(y).map_err(|e| format!("{e:?}"))?.iter().map(|v| v.to_bits()).collect();
        tape.set_grad_enabled(false);
        let y2 = build(&mut tape, op, &c["params"], &ids)?;
        let again: Vec<u32> = tape.value(y2).map_err(|e| format!("{e:?}"))?.iter().map(|v| v.to_bits()).collect();
        tape.set_grad_enabled(true);
        if again != forward_bits {
            out.failures.push(format!("{op}/{name}: no_grad forward differs from the recorded forward"));
        }
    }
    let shape = tape.shape(y).map_err(|e| format!("{e:?}"))?;
    if shape.dims() != want_out.shape.as_slice() {
        return Err(format!("output shape {:?}, expected {:?}", shape.dims(), want_out.shape));
    }
    check(op, &name, "output", tape.value(y).map_err(|e| format!("{e:?}"))?, &want_out.data, tol, out);
    let grads = c["grads"].as_object().ok_or("grads missing")?;
    if grads.is_empty() {
        return Err("case has no gradients (every op needs a gradient test)".into());
    }
    let go = tensor(&c["grad_output"])?;
    let go_id = tape.input(Shape::new(&go.shape).map_err(|e| format!("{e:?}"))?, &f32s(&go.data)).map_err(|e| format!("{e:?}"))?;
    let loss = tape.weighted_sum(y, go_id).map_err(|e| format!("{e:?}"))?;
    tape.backward(loss).map_err(|e| format!("backward: {e:?}"))?;
    for (iname, g) in grads {
        let want = tensor(g)?;
        let k = inputs.iter().position(|t| &t.name == iname).ok_or(format!("gradient for unknown input {iname}"))?;
        let got = tape.grad(ids[k]).map_err(|e| format!("grad {iname}: {e:?}"))?;
        check(op, &name, &format!("grad {iname}"), got, &want.data, tol, out);
    }
    Ok(())
}

fn run_adam(case: &str, p: &Value, inputs: &[Tensor], want: &Tensor, mem: &mut [f32], out: &mut Outcome) -> Result<(), String> {
    let (p0, g) = (inputs.first().ok_or("p missing")?, inputs.get(1).ok_or("g missing")?);
    let n = p0.data.len();
    let steps = param_usize(p, "steps")?;
    if g.data.len() != steps * n {
        return Err("g is not [steps, n]".into());
    }
    let cfg = AdamConfig { lr: param_f32(p, "lr")?, beta1: param_f32(p, "beta1")?, beta2: param_f32(p, "beta2")?, eps: param_f32(p, "eps")?, param_len: n };
    let mut moments = vec![0.0f32; Adam::memory_len(&cfg)];
    let mut adam = Adam::new(&cfg, &mut moments).map_err(|e| format!("{e:?}"))?;
    let mut tape = Tape::<MAX_NODES>::new(&CONFIG, mem).map_err(|e| format!("{e:?}"))?;
    let id = tape.param(Shape::vector(n)).map_err(|e| format!("{e:?}"))?;
    tape.value_mut(id).map_err(|e| format!("{e:?}"))?.copy_from_slice(&f32s(&p0.data));
    for t in 0..steps {
        tape.param_grad_mut(id).map_err(|e| format!("{e:?}"))?.copy_from_slice(&f32s(&g.data[t * n..(t + 1) * n]));
        adam.step(&mut tape).map_err(|e| format!("{e:?}"))?;
    }
    check("adam", case, "p after steps", tape.value(id).map_err(|e| format!("{e:?}"))?, &want.data, tolerance("adam"), out);
    Ok(())
}

#[test]
fn every_op_matches_pytorch_float64_forward_and_gradients() {
    let dir = ovo_tests::fixtures().join("golden").join("ops");
    let mut mem = vec![0.0f32; Tape::<MAX_NODES>::memory_len(&CONFIG)];
    let mut report = String::new();
    let mut failures = Vec::new();
    for &op in OPS {
        let path = dir.join(format!("{op}.json"));
        let text = match std::fs::read_to_string(&path) {
            Ok(t) => t,
            Err(e) => {
                failures.push(format!("{op}: fixture {} unreadable: {e}", path.display()));
                continue;
            }
        };
        let json: Value = match serde_json::from_str(&text) {
            Ok(j) => j,
            Err(e) => {
                failures.push(format!("{op}: {}: {e}", path.display()));
                continue;
            }
        };
        let cases = json["cases"].as_array().cloned().unwrap_or_default();
        if json["op"].as_str() != Some(op) || cases.is_empty() {
            failures.push(format!("{op}: {} names another op or has no cases", path.display()));
            continue;
        }
        let mut out = Outcome { worst_ratio: 0.0, failures: Vec::new() };
        for c in &cases {
            if let Err(m) = run_case(op, c, &mut mem, &mut out) {
                out.failures.push(format!("{op}/{}: {m}", c["name"].as_str().unwrap_or("?")));
            }
        }
        let _ = writeln!(report, "{op:18} {} cases, worst error {:.3} of the bound {:?}", cases.len(), out.worst_ratio, tolerance(op));
        failures.extend(out.failures);
    }
    println!("{report}");
    assert!(failures.is_empty(), "{} failures:\n{}", failures.len(), failures.join("\n"));
}
