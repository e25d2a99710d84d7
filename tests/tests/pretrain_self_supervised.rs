//! Self-supervised pretraining (`ovo pretrain --objective self-supervised`)
//! on the held-out street fixture, without reading its ground truth: the
//! odometry's samples survive the targets folder bit for bit, a run
//! resumes bit for bit, and bad targets or options are clear errors.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use ovo::pretrain::{self, NetKind, Objective, Options};
use ovo::weights;

fn heldout() -> PathBuf {
    ovo_tests::fixtures().join("sequences/street-heldout-901")
}

fn shipped(name: &str) -> PathBuf {
    ovo_tests::fixtures().join("weights").join(name)
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("ovo-selfsup-test-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn bits(p: &Path) -> Vec<(String, Vec<usize>, Vec<u32>)> {
    let t = weights::read_f32(p).unwrap_or_else(|e| panic!("{}: {e:#}", p.display()));
    t.into_iter().map(|(k, v)| (k, v.shape, v.data.iter().map(|x| x.to_bits()).collect())).collect()
}

fn depth_options(dir: &Path, out: &str) -> Options {
    let mut o = Options::new(vec![heldout()], NetKind::Depth, dir.join(out));
    o.objective = Objective::SelfSupervised;
    o.init = Some(shipped("depthnet-street.safetensors"));
    o.steps = 2;
    o.seed = 3;
    o
}

/// Harvested once (two DepthNet steps) and exported: the targets folder
/// the other tests train on, and that run's weights.
fn harvested() -> &'static (PathBuf, PathBuf, Vec<f32>) {
    static ONCE: OnceLock<(PathBuf, PathBuf, Vec<f32>)> = OnceLock::new();
    ONCE.get_or_init(|| {
        let dir = tmp("harvest");
        let mut o = depth_options(&dir, "from-data.safetensors");
        o.export_targets = Some(dir.join("targets"));
        let r = pretrain::run(&o).unwrap();
        (dir.join("targets"), o.out.clone(), r.losses.iter().map(|l| l.total).collect())
    })
}

#[test]
fn harvested_samples_train_the_same_bits_from_the_targets_folder() {
    let (targets, from_data, losses) = harvested();
    let index: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(targets.join("targets.json")).unwrap()).unwrap();
    let samples = index["samples"].as_array().unwrap();
    // The fixture's 30 frames: the odometry measures nearly all of them.
    assert!(samples.len() >= 20, "only {} samples", samples.len());
    assert!(samples.iter().all(|s| s["frame"].as_u64() > s["keyframe"].as_u64()));
    let dir = tmp("from-targets");
    let mut o = depth_options(&dir, "from-targets.safetensors");
    o.data.clear();
    o.targets = Some(targets.clone());
    let r = pretrain::run(&o).unwrap();
    let again: Vec<f32> = r.losses.iter().map(|l| l.total).collect();
    assert_eq!(again.iter().map(|v| v.to_bits()).collect::<Vec<_>>(), losses.iter().map(|v| v.to_bits()).collect::<Vec<_>>());
    assert!(bits(from_data) == bits(&o.out), "weights differ between the harvested and the exported samples");
    assert!(bits(&o.out) != bits(&shipped("depthnet-street.safetensors")), "two steps changed nothing");
}

#[test]
fn self_supervised_depth_step_is_the_online_losss_depth_terms() {
    // nets.rs trains both objectives' DepthNet with one step: its
    // smoothness weight must be the online loss's.
    let w = ovo_core::learn::losses::OnlineWeights::default();
    assert_eq!(ovo::pretrain::nets::DEPTH_SMOOTHNESS, w.depth * w.depth_smoothness);
    assert_eq!(w.depth, 1.0);
}

#[test]
fn self_supervised_flownet_resumes_bit_for_bit() {
    let (targets, _, _) = harvested();
    let dir = tmp("flow-resume");
    let mk = |out: &str, steps: u64| {
        let mut o = Options::new(Vec::new(), NetKind::Flow, dir.join(out));
        o.objective = Objective::SelfSupervised;
        o.targets = Some(targets.clone());
        o.init = Some(shipped("flownet-street.safetensors"));
        o.iters = 2;
        o.steps = steps;
        o.seed = 4;
        o
    };
    let a = mk("a.safetensors", 4);
    let ra = pretrain::run(&a).unwrap();
    assert!(ra.losses.iter().all(|l| l.total.is_finite() && l.aux > 0.0), "{:?}", ra.losses);
    let b = mk("b.safetensors", 2);
    pretrain::run(&b).unwrap();
    let mut c = mk("c.safetensors", 4);
    c.resume = Some(b.checkpoint_path());
    let rc = pretrain::run(&c).unwrap();
    assert_eq!(rc.start_step, 2);
    assert!(bits(&a.out) == bits(&c.out), "resumed weights differ");
}

#[test]
fn bad_targets_and_options_are_clear_errors() {
    let (targets, _, _) = harvested();
    let dir = tmp("bad");
    let copy = dir.join("t");
    std::fs::create_dir_all(&copy).unwrap();
    for e in std::fs::read_dir(targets).unwrap() {
        let e = e.unwrap();
        std::fs::copy(e.path(), copy.join(e.file_name())).unwrap();
    }
    let run = |o: &Options| pretrain::run(o).map(|_| ()).unwrap_err().to_string();
    let mut o = depth_options(&dir, "x.safetensors");
    o.data.clear();
    o.targets = Some(copy.clone());
    // Truncated file: the error names it.
    let f = copy.join("s00003.flow.npy");
    let bytes = std::fs::read(&f).unwrap();
    std::fs::write(&f, &bytes[..bytes.len() / 2]).unwrap();
    let e = format!("{:#}", pretrain::run(&o).map(|_| ()).unwrap_err());
    assert!(e.contains("s00003.flow.npy") && e.contains("truncated"), "{e}");
    std::fs::write(&f, &bytes).unwrap();
    // Another size than the samples'.
    let mut small = o.clone();
    small.height = 64;
    assert!(run(&small).contains("the training size is 64x416"));
    // Not a targets folder.
    let j = copy.join("targets.json");
    let text = std::fs::read_to_string(&j).unwrap();
    std::fs::write(&j, text.replace("targets v1", "targets v0")).unwrap();
    assert!(run(&o).contains("not \"ovo self-supervised targets v1\""));
    // Options that contradict each other.
    let mut neither = depth_options(&dir, "y.safetensors");
    neither.data.clear();
    assert!(run(&neither).contains("needs --data"));
    let mut both = depth_options(&dir, "y.safetensors");
    both.targets = Some(copy.clone());
    assert!(run(&both).contains("not both"));
    let mut sup = Options::new(vec![heldout()], NetKind::Depth, dir.join("z.safetensors"));
    sup.targets = Some(copy);
    assert!(run(&sup).contains("are for --objective self-supervised"));
}
