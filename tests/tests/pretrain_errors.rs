//! `ovo pretrain` refuses bad input with errors that say what is wrong.

use std::path::{Path, PathBuf};

use ovo::pretrain::{self, NetKind, Options};

fn street() -> PathBuf {
    ovo_tests::fixtures().join("sequences/street-kitti")
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("ovo-pretrain-err-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn opts(dir: &Path) -> Options {
    let mut o = Options::new(vec![street()], NetKind::Flow, dir.join("f.safetensors"));
    o.height = 64;
    o.width = 208;
    o.iters = 2;
    o.steps = 2;
    o
}

fn err(o: &Options) -> String {
    format!("{:#}", pretrain::run(o).unwrap_err())
}

fn copy_dir(from: &Path, to: &Path, skip: &str) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        let name = e.file_name();
        if name == skip {
            continue;
        }
        if e.file_type().unwrap().is_dir() {
            copy_dir(&e.path(), &to.join(&name), skip);
        } else {
            std::fs::copy(e.path(), to.join(&name)).unwrap();
        }
    }
}

#[test]
fn missing_data_folder_is_named() {
    let dir = tmp("missing");
    let mut o = opts(&dir);
    o.data = vec![dir.join("nope")];
    let m = err(&o);
    assert!(m.contains("nope") && m.contains("no such data folder"), "{m}");
}

#[test]
fn sequence_without_ground_truth_flow_or_depth_is_refused() {
    let dir = tmp("nogt");
    let noflow = dir.join("noflow");
    copy_dir(&street(), &noflow, "flow_2");
    let mut o = opts(&dir);
    o.data = vec![noflow.clone()];
    let m = err(&o);
    assert!(m.contains("no ground-truth flow"), "{m}");

    let nodepth = dir.join("nodepth");
    copy_dir(&street(), &nodepth, "depth_2");
    let mut o = opts(&dir);
    o.net = NetKind::Depth;
    o.height = 64;
    o.width = 192;
    o.data = vec![nodepth];
    let m = err(&o);
    assert!(m.contains("no ground-truth depth"), "{m}");
}

#[test]
fn backward_pairs_without_backward_flow_or_for_depthnet_are_refused() {
    let dir = tmp("noback");
    let noback = dir.join("noback");
    copy_dir(&street(), &noback, "flow_2_back");
    let mut o = opts(&dir);
    o.data = vec![noback];
    o.backward_pairs = true;
    let m = err(&o);
    assert!(m.contains("no ground-truth backward flow") && m.contains("frame 1"), "{m}");
    let mut o = opts(&dir);
    o.net = NetKind::Depth;
    o.height = 64;
    o.width = 192;
    o.backward_pairs = true;
    assert!(err(&o).contains("are for FlowNet (--net flow)"));
}

#[test]
fn bad_sizes_are_refused() {
    let dir = tmp("sizes");
    let mut o = opts(&dir);
    o.height = 60;
    assert!(err(&o).contains("multiples of 8"));
    let mut o = opts(&dir);
    o.net = NetKind::Depth;
    assert!(err(&o).contains("multiples of 32"), "64x208 is not a DepthNet size");
    assert!(pretrain::parse_size("64by208").is_err());
    assert!(pretrain::parse_size("64x").is_err());
    assert_eq!(pretrain::parse_size("64x208").unwrap(), (64, 208));
    let mut o = opts(&dir);
    o.steps = 0;
    assert!(err(&o).contains("--steps"));
    let mut o = opts(&dir);
    o.lr = f32::NAN;
    assert!(err(&o).contains("--lr"));
}

#[test]
fn resume_with_other_settings_or_a_broken_checkpoint_is_refused() {
    let dir = tmp("resume");
    let o = opts(&dir);
    pretrain::run(&o).unwrap();
    let ck = o.checkpoint_path();
    let mut r = opts(&dir);
    r.out = dir.join("r.safetensors");
    r.steps = 4;
    r.seed = 1;
    r.resume = Some(ck.clone());
    let m = err(&r);
    assert!(m.contains("seed"), "{m}");
    // Truncated checkpoint.
    let bad = dir.join("bad.ckpt.safetensors");
    let b = std::fs::read(&ck).unwrap();
    std::fs::write(&bad, &b[..b.len() / 2]).unwrap();
    r.seed = o.seed;
    r.resume = Some(bad);
    let m = err(&r);
    assert!(m.contains("bad.ckpt.safetensors"), "{m}");
    // Weights without the moments file.
    let lone = dir.join("lone.ckpt.safetensors");
    std::fs::copy(&ck, &lone).unwrap();
    r.resume = Some(lone);
    let m = err(&r);
    assert!(m.contains("lone.ckpt.adam.safetensors"), "{m}");
}

/// A learning rate that blows the weights up: the run stops at the first
/// non-finite loss with the last good state saved, and says so.
#[test]
fn non_finite_loss_stops_with_a_checkpoint() {
    let dir = tmp("nan");
    let mut o = opts(&dir);
    o.lr = 1e30;
    o.steps = 5;
    let m = err(&o);
    assert!(m.contains("not finite") && m.contains("saved in"), "{m}");
    let ck = o.checkpoint_path();
    let md = ovo::weights::read_metadata(&ck).unwrap();
    let step: u64 = md["step"].parse().unwrap();
    assert!((1..5).contains(&step), "stopped at step {step}");
    assert!(!o.out.exists(), "no final weights after a failed run");
}
