//! `ovo pretrain` on the bundled street sequence (64x208): training lowers
//! the loss, resuming equals an uninterrupted run bit for bit, checkpoints
//! load back strictly.

use std::path::{Path, PathBuf};

use ovo::pretrain::{self, checkpoint, NetKind, Options};
use ovo::weights;
use ovo_core::nn::depthnet::{self, DepthNet, DepthNetConfig};
use ovo_core::nn::flownet::{self, FlowNet, FlowNetConfig};
use ovo_core::tape::Tape;

fn street() -> PathBuf {
    ovo_tests::fixtures().join("sequences/street-kitti")
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("ovo-pretrain-test-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn flow_options(dir: &Path, out: &str) -> Options {
    let mut o = Options::new(vec![street()], NetKind::Flow, dir.join(out));
    o.height = 64;
    o.width = 208;
    o.iters = 3;
    o.seed = 5;
    o
}

fn depth_options(dir: &Path, out: &str) -> Options {
    let mut o = Options::new(vec![street()], NetKind::Depth, dir.join(out));
    o.height = 64;
    o.width = 192;
    o.width_mult = 0.25;
    o.seed = 6;
    o
}

#[test]
fn flownet_overfits_a_single_pair() {
    let dir = tmp("overfit-flow");
    let mut o = flow_options(&dir, "f.safetensors");
    o.steps = 12;
    o.lr = 1e-3;
    o.augment = false;
    o.fixed_sample = Some(3);
    let r = pretrain::run(&o).unwrap();
    assert_eq!(r.losses.len(), 12);
    let first = r.losses[0].main;
    let last = r.losses[11].main;
    assert!(last < 0.7 * first, "sequence loss on one pair: {first} -> {last}");
    let (p0, p1) = (r.losses[0].aux, r.losses[11].aux);
    assert!(p1 < p0, "photometric NLL (trains Gamma) on one pair: {p0} -> {p1}");
    assert!(r.scratch_used <= r.scratch_len);
}

/// Backward pairs: every forward pair of a sequence, then every pair
/// reversed (frame i -> i-1 with the renderer's backward flow), and a
/// backward sample trains like a forward one.
#[test]
fn backward_pairs_reverse_every_pair_and_train() {
    use ovo::pretrain::data::{self, Need};
    let fwd = data::load_set(&[street()], Need::Flow, 208, 64).unwrap();
    let both = data::load_set_with(&[street()], Need::Flow, 208, 64, true).unwrap();
    let n = both.sequences[0].frames.len();
    assert_eq!(fwd.samples.len(), n - 1);
    assert_eq!(both.samples.len(), 2 * (n - 1));
    assert!(both.samples[..n - 1].iter().zip(&fwd.samples).all(|(a, b)| a == b), "forward pairs first, unchanged");
    for (k, s) in both.samples[n - 1..].iter().enumerate() {
        assert!(s.backward && s.frame == k + 1, "backward sample {k}: {s:?}");
    }
    // The backward flow of frame i + 1, read at the end point of frame i's
    // forward flow, brings the pixel back (median round trip), and it is
    // not the forward flow of frame i + 1 (which does not).
    let frames = &both.sequences[0].frames;
    let (w, h) = (208usize, 64usize);
    let trip = |fwd: &[f32], fv: &[f32], back: &[f32], bv: &[f32]| {
        let mut t = Vec::new();
        for y in 0..h {
            for x in 0..w {
                let p = y * w + x;
                let (xe, ye) = ((x as f32 + fwd[p]).round(), (y as f32 + fwd[w * h + p]).round());
                if fv[p] == 0.0 || xe < 0.0 || ye < 0.0 || xe >= w as f32 || ye >= h as f32 {
                    continue;
                }
                let q = ye as usize * w + xe as usize;
                if bv[q] != 0.0 {
                    t.push((fwd[p] + back[q]).hypot(fwd[w * h + p] + back[w * h + q]));
                }
            }
        }
        t.sort_by(f32::total_cmp);
        (t.len(), t[t.len() / 2])
    };
    let (count, median) = trip(&frames[4].flow, &frames[4].flow_valid, &frames[5].flow_back, &frames[5].flow_back_valid);
    assert!(count > 2000 && median < 0.25, "round trip with the backward flow: {count} pixels, median {median:.3} px");
    let (_, wrong) = trip(&frames[4].flow, &frames[4].flow_valid, &frames[5].flow, &frames[5].flow_valid);
    assert!(wrong > 4.0 * median, "round trip with the next forward flow: median {wrong:.3} px");

    let dir = tmp("overfit-backward");
    let mut o = flow_options(&dir, "b.safetensors");
    o.steps = 12;
    o.lr = 1e-3;
    o.augment = false;
    o.backward_pairs = true;
    o.fixed_sample = Some(n - 1 + 3);
    let r = pretrain::run(&o).unwrap();
    let (first, last) = (r.losses[0].main, r.losses[11].main);
    assert!(last < 0.7 * first, "sequence loss on one backward pair: {first} -> {last}");
}

#[test]
fn depthnet_overfits_a_single_frame() {
    let dir = tmp("overfit-depth");
    let mut o = depth_options(&dir, "d.safetensors");
    o.steps = 12;
    o.lr = 1e-3;
    o.augment = false;
    o.fixed_sample = Some(0);
    o.val = vec![street()];
    o.val_samples = 2;
    o.val_every = 0;
    let r = pretrain::run(&o).unwrap();
    let (first, last) = (r.losses[0].main, r.losses[11].main);
    assert!(last < first - 0.5, "depth NLL on one frame: {first} -> {last}");
    // abs_rel before and after (validation on frames 0 and 10).
    assert_eq!(r.val.len(), 2);
    assert!(r.val[1].1 < r.val[0].1, "abs_rel {:?}", r.val);
}

/// Every tensor of a safetensors file as bit patterns, by name (the
/// files' metadata is a hash map, so their bytes may be ordered differently).
fn bits(p: &Path) -> Vec<(String, Vec<usize>, Vec<u32>)> {
    let t = weights::read_f32(p).unwrap_or_else(|e| panic!("{}: {e:#}", p.display()));
    t.into_iter().map(|(k, v)| (k, v.shape, v.data.iter().map(|x| x.to_bits()).collect())).collect()
}

/// Uninterrupted N steps vs N/2 + checkpoint + resume to N: same weights,
/// moments and per-step losses, bit for bit (augmentation on, random sampling).
fn resume_equals_uninterrupted(mk: fn(&Path, &str) -> Options, name: &str) {
    let dir = tmp(name);
    let mut a = mk(&dir, "a.safetensors");
    a.steps = 6;
    let ra = pretrain::run(&a).unwrap();

    let mut b = mk(&dir, "b.safetensors");
    b.steps = 3;
    pretrain::run(&b).unwrap();
    let ck = b.checkpoint_path();
    let mut c = mk(&dir, "c.safetensors");
    c.steps = 6;
    c.resume = Some(ck);
    let rc = pretrain::run(&c).unwrap();
    assert_eq!(rc.start_step, 3);
    assert_eq!(rc.losses.len(), 3);
    for (k, (x, y)) in ra.losses[3..].iter().zip(&rc.losses).enumerate() {
        assert_eq!(x.total.to_bits(), y.total.to_bits(), "loss of step {}", k + 4);
    }
    assert!(bits(&a.out) == bits(&c.out), "final weights differ");
    let (ma, mc) = (bits(&checkpoint::adam_path(&a.checkpoint_path())), bits(&checkpoint::adam_path(&c.checkpoint_path())));
    assert_eq!(ma.len(), 2);
    assert!(ma == mc, "Adam moments differ");
    // And the run did change the weights (the comparison is not vacuous).
    assert!(bits(&a.out) != bits(&b.out), "3 and 6 steps gave the same weights");
}

#[test]
fn flownet_resume_equals_uninterrupted_bit_for_bit() {
    resume_equals_uninterrupted(flow_options, "resume-flow");
}

#[test]
fn depthnet_resume_equals_uninterrupted_bit_for_bit() {
    resume_equals_uninterrupted(depth_options, "resume-depth");
}

#[test]
fn checkpoints_and_weights_load_back_strictly() {
    let dir = tmp("load");
    let mut o = flow_options(&dir, "f.safetensors");
    o.steps = 2;
    o.checkpoint_every = 1;
    pretrain::run(&o).unwrap();
    let cfg = FlowNetConfig::small(64, 208, 3);
    let plan = flownet::plan(&cfg, false).unwrap();
    let mut mem = vec![0.0f32; Tape::<2048>::memory_len(&plan.tape)];
    let mut tape = Tape::<2048>::new(&plan.tape, &mut mem).unwrap();
    let net = FlowNet::new(&mut tape, &cfg, 99).unwrap();
    for p in [o.out.clone(), o.checkpoint_path()] {
        weights::load(&p, &net.registry, &mut tape).unwrap_or_else(|e| panic!("{}: {e:#}", p.display()));
    }
    // Same values as the file, tensor by tensor, under the registry's names.
    let file = weights::read_f32(&o.out).unwrap();
    assert_eq!(file.len(), net.registry.entries().len());
    for e in net.registry.entries() {
        assert_eq!(tape.value(e.id).unwrap(), &file[e.name.as_str()].data[..], "{}", e.name);
    }
    let md = weights::read_metadata(&o.checkpoint_path()).unwrap();
    assert_eq!(md.get("step").map(String::as_str), Some("2"));
    assert_eq!(md.get("format").map(String::as_str), Some(checkpoint::FORMAT));

    // A FlowNet file is not a DepthNet file: strict loading refuses it.
    let dcfg = DepthNetConfig::new(64, 192, 0.25);
    let dplan = depthnet::plan(&dcfg, false).unwrap();
    let mut dmem = vec![0.0f32; Tape::<2048>::memory_len(&dplan.tape)];
    let mut dtape = Tape::<2048>::new(&dplan.tape, &mut dmem).unwrap();
    let dnet = DepthNet::new(&mut dtape, &dcfg, 1).unwrap();
    let err = weights::load(&o.out, &dnet.registry, &mut dtape).unwrap_err();
    assert!(format!("{err:#}").contains("missing"), "{err:#}");
}

#[test]
fn init_starts_from_the_given_weights() {
    let dir = tmp("init");
    let mut a = flow_options(&dir, "a.safetensors");
    a.steps = 2;
    a.val = vec![street()];
    a.val_samples = 2;
    let ra = pretrain::run(&a).unwrap();
    let mut b = flow_options(&dir, "b.safetensors");
    b.steps = 1;
    b.lr = 5e-5;
    b.val = a.val.clone();
    b.val_samples = 2;
    b.init = Some(a.out.clone());
    let rb = pretrain::run(&b).unwrap();
    // B's validation before its first step is A's after its last.
    assert_eq!(rb.val[0].1.to_bits(), ra.val.last().unwrap().1.to_bits(), "{:?} vs {:?}", rb.val, ra.val);
    // A file of another network is refused, naming the option.
    let mut d = depth_options(&dir, "d.safetensors");
    d.steps = 1;
    pretrain::run(&d).unwrap();
    b.init = Some(d.out.clone());
    let m = format!("{:#}", pretrain::run(&b).unwrap_err());
    assert!(m.contains("--init") && m.contains("missing"), "{m}");
}

/// The shipped street FlowNet (fixtures/weights) loads strictly and, on
/// the bundled street sequence (a seed it never saw, upsampled from 64x208
/// to its 128x416 training size), predicts flow far better than zero flow,
/// in both directions (it was trained on reversed pairs too; the first
/// shipped file, trained forward only, had 13 px EPE backward). (At 64x208
/// itself it does not: it was trained at 128x416 only.)
#[test]
fn shipped_street_flownet_beats_zero_flow_both_ways_on_the_bundled_sequence() {
    let dir = tmp("shipped");
    let mut o = flow_options(&dir, "x.safetensors");
    o.iters = 8;
    o.height = 128;
    o.width = 416;
    o.steps = 1;
    o.lr = 1e-12;
    o.init = Some(ovo_tests::fixtures().join("weights/flownet-street.safetensors"));
    o.val = vec![street()];
    o.val_every = 0;
    o.backward_pairs = true;
    let r = pretrain::run(&o).unwrap();
    let epe = r.val[0].1;
    let set = ovo::pretrain::data::load_set_with(&[street()], ovo::pretrain::data::Need::Flow, 416, 128, true).unwrap();
    let hw = 128 * 416;
    let mut zero = 0.0;
    for sample in &set.samples {
        let f = &set.sequences[sample.sequence].frames[sample.frame];
        let (flow, valid) = if sample.backward { (&f.flow_back, &f.flow_back_valid) } else { (&f.flow, &f.flow_valid) };
        let (mut sum, mut n) = (0.0f64, 0usize);
        for p in 0..hw {
            if valid[p] != 0.0 {
                sum += (flow[p] as f64).hypot(flow[hw + p] as f64);
                n += 1;
            }
        }
        zero += sum / n as f64;
    }
    zero /= set.samples.len() as f64;
    eprintln!("shipped FlowNet EPE {epe:.3} px (both directions), zero flow {zero:.3} px");
    assert!(epe < 0.5 * zero, "shipped FlowNet EPE {epe:.3} px vs zero flow {zero:.3} px");
}

/// The shipped street DepthNet (fixtures/weights, the sha256 of its
/// README) loads strictly and gives metric depth on the bundled held-out
/// street sequence (seed 901, never trained on, at its 128x416 training
/// size): abs_rel without median scaling as the pretraining validation
/// computes it. Measured 0.179, against 0.111 on the seed that chose its
/// checkpoint (900) and 0.987 for the untrained init; the bound keeps it
/// within 12% of the measurement.
#[test]
fn shipped_street_depthnet_gives_metric_depth_on_a_held_out_sequence() {
    let dir = tmp("shipped-depth");
    let heldout = ovo_tests::fixtures().join("sequences/street-heldout-901");
    let mut o = Options::new(vec![heldout.clone()], NetKind::Depth, dir.join("x.safetensors"));
    o.height = 128;
    o.width = 416;
    o.width_mult = 0.5;
    o.steps = 1;
    o.lr = 1e-12;
    o.init = Some(ovo_tests::fixtures().join("weights/depthnet-street.safetensors"));
    o.val = vec![heldout];
    o.val_every = 0;
    let r = pretrain::run(&o).unwrap();
    let abs_rel = r.val[0].1;
    eprintln!("shipped DepthNet abs_rel {abs_rel:.4} on street-heldout-901");
    assert!(abs_rel < 0.2, "shipped DepthNet abs_rel {abs_rel:.4}");
}
