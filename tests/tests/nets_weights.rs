//! Weights files: save -> load gives the same bits, and every malformed
//! file is refused with an error naming the tensor. With `OVO_EXPORT_DIR`
//! set, also writes ovo-initialised weights, inputs and ovo's outputs for
//! `tools/reference/check_ovo_weights.py` (the PyTorch side of the round trip).

mod nets_common;

use std::path::Path;

use ovo::weights;
use ovo_core::nn::depthnet::{self, DepthNet, DepthNetConfig};
use ovo_core::nn::flownet::{self, FlowNet, FlowNetConfig};
use ovo_core::tape::{Shape, Tape};

const N: usize = 1024;

fn tmp(name: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("ovo-nets-weights-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

#[test]
fn weights_save_then_load_gives_the_same_bits() {
    let cfg = DepthNetConfig::new(64, 96, 0.125);
    let plan = depthnet::plan(&cfg, false).unwrap();
    let mut m1 = vec![0.0f32; Tape::<N>::memory_len(&plan.tape)];
    let mut m2 = m1.clone();
    let mut t1 = Tape::<N>::new(&plan.tape, &mut m1).unwrap();
    let a = DepthNet::new(&mut t1, &cfg, 5).unwrap();
    let path = tmp("depth.safetensors");
    weights::save(&path, &a.registry, &t1, &[("model", "DepthNet")]).unwrap();
    let mut t2 = Tape::<N>::new(&plan.tape, &mut m2).unwrap();
    let b = DepthNet::new(&mut t2, &cfg, 6).unwrap();
    weights::load(&path, &b.registry, &mut t2).unwrap();
    for (ea, eb) in a.registry.entries().iter().zip(b.registry.entries()) {
        let (va, vb) = (t1.value(ea.id).unwrap(), t2.value(eb.id).unwrap());
        assert!(va.iter().zip(vb).all(|(x, y)| x.to_bits() == y.to_bits()), "{}", ea.name);
    }
    assert_eq!(weights::read_metadata(&path).unwrap()["model"], "DepthNet");
}

#[test]
fn malformed_weights_files_are_refused_naming_the_tensor() {
    let cfg = FlowNetConfig::small(64, 96, 1);
    let plan = flownet::plan(&cfg, false).unwrap();
    let mut mem = vec![0.0f32; Tape::<N>::memory_len(&plan.tape)];
    let mut tape = Tape::<N>::new(&plan.tape, &mut mem).unwrap();
    let net = FlowNet::new(&mut tape, &cfg, 1).unwrap();
    let good = weights::read_f32(&nets_common::nets_dir().join("flownet_weights.safetensors")).unwrap();
    type Edit<'a> = &'a dyn Fn(&str, &mut Vec<usize>, &mut Vec<f32>) -> bool;
    let write = |path: &Path, edit: Edit| {
        let mut owned = Vec::new();
        for (name, t) in &good {
            let (mut s, mut d) = (t.shape.clone(), t.data.clone());
            if edit(name, &mut s, &mut d) {
                owned.push((name.clone(), s, d));
            }
        }
        let list: Vec<(&str, &[usize], &[f32])> = owned.iter().map(|(n, s, d)| (n.as_str(), &s[..], &d[..])).collect();
        weights::write_f32(path, &list, &[]).unwrap();
    };
    let mut err = |path: &Path| match weights::load(path, &net.registry, &mut tape) {
        Ok(()) => String::from("loaded"),
        Err(e) => format!("{e:#}"),
    };

    let p = tmp("missing.safetensors");
    write(&p, &|n, _, _| n != "update_block.gru.convq.bias");
    let e = err(&p);
    assert!(e.contains("`update_block.gru.convq.bias` is missing"), "{e}");

    let p = tmp("shape.safetensors");
    write(&p, &|n, s, d| {
        if n == "gamma_head.weight" {
            *s = vec![1, 96, 25];
            d.truncate(96 * 25);
        }
        true
    });
    let e = err(&p);
    assert!(e.contains("`gamma_head.weight` has shape [1, 96, 25], expected [1, 96, 5, 5]"), "{e}");

    let p = tmp("extra.safetensors");
    write(&p, &|_, _, _| true);
    assert_eq!(err(&p), "loaded", "the unmodified file loads");
    let mut list: Vec<(&str, &[usize], &[f32])> = good.iter().map(|(n, t)| (n.as_str(), &t.shape[..], &t.data[..])).collect();
    list.push(("update_block.mask.0.weight", &[1], &[0.5]));
    let p2 = tmp("unexpected.safetensors");
    weights::write_f32(&p2, &list, &[]).unwrap();
    let e = err(&p2);
    assert!(e.contains("unexpected tensor `update_block.mask.0.weight`"), "{e}");

    // A NaN cannot even be written; patch one into the bytes instead.
    let p = tmp("nan.safetensors");
    write(&p, &|_, _, _| true);
    let mut bytes = std::fs::read(&p).unwrap();
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let header: serde_json::Value = serde_json::from_slice(&bytes[8..8 + n]).unwrap();
    let off = header["cnet.conv1.bias"]["data_offsets"][0].as_u64().unwrap() as usize;
    bytes[8 + n + off..8 + n + off + 4].copy_from_slice(&f32::NAN.to_le_bytes());
    std::fs::write(&p, &bytes).unwrap();
    let e = err(&p);
    assert!(e.contains("`cnet.conv1.bias` has a non-finite value"), "{e}");

    // Wrong dtype: an F64 io fixture tensor under a weight's name.
    let p = tmp("dtype.safetensors");
    let mut bytes = std::fs::read(tmp("missing.safetensors")).unwrap();
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let text = String::from_utf8(bytes[8..8 + n].to_vec()).unwrap();
    let patched = text.replacen("\"F32\"", "\"I32\"", 1);
    bytes.splice(8..8 + n, patched.into_bytes());
    std::fs::write(&p, &bytes).unwrap();
    let e = err(&p);
    assert!(e.contains("dtype I32, expected F32"), "{e}");

    let p = tmp("truncated.safetensors");
    let bytes = std::fs::read(tmp("extra.safetensors")).unwrap();
    std::fs::write(&p, &bytes[..bytes.len() / 2]).unwrap();
    assert!(err(&p).contains("not a valid safetensors file"));
    assert!(err(&tmp("no-such-file.safetensors")).contains("cannot read weights file"));
    assert!(weights::write_f32(&tmp("bad.safetensors"), &[("x", &[2], &[1.0, f32::INFINITY])], &[]).is_err());
}

/// The same tensors and metadata written twice gave different bytes when
/// the metadata went through the safetensors crate's `HashMap`; now the
/// header is assembled in a fixed order and the bytes repeat.
#[test]
fn same_weights_and_metadata_give_identical_file_bytes() {
    let a: Vec<f32> = (0..12).map(|i| i as f32 * 0.25 - 1.0).collect();
    let b = [3.5f32, -2.0];
    let meta: Vec<(String, String)> = (0..16).map(|i| (format!("key{i:02}"), format!("value \"{i}\""))).collect();
    let meta_refs: Vec<(&str, &str)> = meta.iter().map(|(k, v)| (k.as_str(), v.as_str())).collect();
    let mut files = Vec::new();
    for round in 0..4 {
        let p = tmp(&format!("repeat-{round}.safetensors"));
        weights::write_f32(&p, &[("conv.weight", &[3, 4], &a), ("conv.bias", &[2], &b)], &meta_refs).unwrap();
        files.push(std::fs::read(&p).unwrap());
    }
    assert!(files.iter().all(|f| f == &files[0]), "file bytes differ between identical writes");
    let p = tmp("repeat-0.safetensors");
    let back = weights::read_metadata(&p).unwrap();
    assert_eq!(back.len(), 16);
    assert_eq!(back["key07"], "value \"7\"");
    let t = weights::read_f32(&p).unwrap();
    assert_eq!(t["conv.weight"].shape, vec![3, 4]);
    assert_eq!(t["conv.weight"].data, a);
    assert_eq!(t["conv.bias"].data, b.to_vec());
    let dup = weights::write_f32(&tmp("dup.safetensors"), &[("x", &[1], &[1.0]), ("x", &[1], &[2.0])], &[]);
    assert!(dup.unwrap_err().to_string().contains("duplicate"));
}

/// With `OVO_EXPORT_DIR`: ovo-initialised weights of both nets, saved by
/// ovo, with inputs and ovo's outputs, for check_ovo_weights.py.
#[test]
fn export_ovo_weights_and_outputs_for_pytorch_when_asked() {
    let Some(dir) = std::env::var_os("OVO_EXPORT_DIR") else { return };
    let dir = Path::new(&dir);
    std::fs::create_dir_all(dir).unwrap();
    let fixture = nets_common::io("flownet");

    let cfg = FlowNetConfig::small(64, 96, 3);
    let plan = flownet::plan(&cfg, false).unwrap();
    let mut mem = vec![0.0f32; Tape::<N>::memory_len(&plan.tape)];
    let mut tape = Tape::<N>::new(&plan.tape, &mut mem).unwrap();
    tape.set_grad_enabled(false);
    let net = FlowNet::new(&mut tape, &cfg, 2024).unwrap();
    weights::save(&dir.join("flownet_ovo_weights.safetensors"), &net.registry, &tape, &[("generator", "ovo nets_weights test"), ("seed", "2024")]).unwrap();
    tape.reset();
    let names = ["image1", "image2", "flow_init"];
    let ids: Vec<_> = names.iter().map(|n| {
        let t = &fixture[&format!("input.{n}")];
        tape.input(Shape::new(&t.shape).unwrap(), &nets_common::f32s(t)).unwrap()
    }).collect();
    let out = net.forward(&mut tape, ids[0], ids[1], Some(ids[2])).unwrap();
    let mut list: Vec<(String, Vec<usize>, Vec<f32>)> = names.iter().zip(&ids).map(|(n, &i)| (format!("input.{n}"), tape.shape(i).unwrap().dims().to_vec(), tape.value(i).unwrap().to_vec())).collect();
    for (i, &f) in out.flows.iter().enumerate() {
        list.push((format!("output.flows.{i}"), tape.shape(f).unwrap().dims().to_vec(), tape.value(f).unwrap().to_vec()));
    }
    for (n, id) in [("flow_low", out.flow_low), ("gamma", out.gamma)] {
        list.push((format!("output.{n}"), tape.shape(id).unwrap().dims().to_vec(), tape.value(id).unwrap().to_vec()));
    }
    let refs: Vec<(&str, &[usize], &[f32])> = list.iter().map(|(n, s, d)| (n.as_str(), &s[..], &d[..])).collect();
    weights::write_f32(&dir.join("flownet_ovo_io.safetensors"), &refs, &[("iters", "3")]).unwrap();

    let cfg = DepthNetConfig::new(64, 96, 0.25);
    let plan = depthnet::plan(&cfg, false).unwrap();
    let mut mem = vec![0.0f32; Tape::<N>::memory_len(&plan.tape)];
    let mut tape = Tape::<N>::new(&plan.tape, &mut mem).unwrap();
    tape.set_grad_enabled(false);
    let net = DepthNet::new(&mut tape, &cfg, 2025).unwrap();
    // Non-trivial running statistics, so the PyTorch side must load them.
    for e in net.registry.entries() {
        if e.name.ends_with("running_var") || e.name.ends_with("running_mean") {
            let var = e.name.ends_with("running_var");
            for (k, v) in tape.value_mut(e.id).unwrap().iter_mut().enumerate() {
                *v = if var { 0.5 + (k % 7) as f32 * 0.1 } else { ((k % 5) as f32 - 2.0) * 0.05 };
            }
        }
    }
    weights::save(&dir.join("depthnet_ovo_weights.safetensors"), &net.registry, &tape, &[("width", "0.25")]).unwrap();
    tape.reset();
    let img = tape.input_with(Shape::nchw(1, 3, 64, 96), |v| {
        for (i, x) in v.iter_mut().enumerate() {
            *x = ((i * 37) % 101) as f32 / 100.0;
        }
    }).unwrap();
    let out = net.forward(&mut tape, img).unwrap();
    let mut list = vec![("input.image".to_string(), vec![1, 3, 64, 96], tape.value(img).unwrap().to_vec())];
    for (i, &d) in out.disp.iter().enumerate() {
        list.push((format!("output.disp.{i}"), tape.shape(d).unwrap().dims().to_vec(), tape.value(d).unwrap().to_vec()));
    }
    for (n, id) in [("depth", out.depth), ("sigma", out.sigma)] {
        list.push((format!("output.{n}"), tape.shape(id).unwrap().dims().to_vec(), tape.value(id).unwrap().to_vec()));
    }
    let refs: Vec<(&str, &[usize], &[f32])> = list.iter().map(|(n, s, d)| (n.as_str(), &s[..], &d[..])).collect();
    weights::write_f32(&dir.join("depthnet_ovo_io.safetensors"), &refs, &[("width", "0.25")]).unwrap();
}
