//! FlowNet pretraining pairs several frames apart (`--max-gap`): their
//! ground truth is the one-frame flows chained along each pixel's path. On
//! the bundled street sequence (a static scene) the chain must agree with
//! the flow that ground-truth depth and poses induce, in both directions.

use ovo::datasets::{self, Sequence};
use ovo::pretrain::data::{self, Need, Sample};
use ovo::pretrain::{self, NetKind, Options};

fn street() -> std::path::PathBuf {
    ovo_tests::fixtures().join("sequences/street-kitti")
}

/// Flow of pixel (x, y) of frame `i` to frame `j` from its depth and the poses.
fn induced(seq: &dyn Sequence, i: usize, j: usize, x: usize, y: usize, z: f64) -> (f64, f64) {
    let k = seq.intrinsics();
    let (pi, pj) = (seq.gt_pose(i).unwrap().unwrap(), seq.gt_pose(j).unwrap().unwrap());
    let t = pj.inverse().compose(&pi);
    let p = [(x as f64 - k.cx) / k.fx * z, (y as f64 - k.cy) / k.fy * z, z];
    let q: Vec<f64> = (0..3).map(|r| t.r[r][0] * p[0] + t.r[r][1] * p[1] + t.r[r][2] * p[2] + t.t[r]).collect();
    (k.fx * q[0] / q[2] + k.cx - x as f64, k.fy * q[1] / q[2] + k.cy - y as f64)
}

#[test]
fn chained_flow_at_a_gap_equals_the_depth_and_pose_flow_both_ways() {
    let seq = datasets::open(&street()).unwrap();
    let (w, h) = seq.native_size();
    let set = data::load_set_gaps(&[street()], Need::Flow, w, h, true, 4).unwrap();
    let n = seq.len();
    // Gaps 1..=4, each forward then backward.
    let expected: usize = (1..=4).map(|g| 2 * (n - g)).sum();
    assert_eq!(set.samples.len(), expected);
    assert!(set.samples.iter().all(|s| s.other_frame() < n));
    let (mut flow, mut valid) = (vec![0.0f32; 2 * w * h], vec![0.0f32; w * h]);
    for s in [Sample { sequence: 0, frame: 3, backward: false, gap: 4 }, Sample { sequence: 0, frame: 15, backward: true, gap: 4 }] {
        assert!(set.samples.contains(&s), "{s:?} listed");
        data::sample_flow(&set.sequences[0], &s, w, h, &mut flow, &mut valid);
        let depth = seq.gt_depth(s.frame).unwrap().unwrap();
        let mut errs = Vec::new();
        let mut magnitude = 0.0;
        for y in 0..h {
            for x in 0..w {
                let p = y * w + x;
                let z = depth.data[p] as f64;
                if valid[p] == 0.0 || !(z > 0.0) {
                    continue;
                }
                let (u, v) = induced(seq.as_ref(), s.frame, s.other_frame(), x, y, z);
                errs.push((flow[p] as f64 - u).hypot(flow[w * h + p] as f64 - v));
                magnitude += u.hypot(v);
            }
        }
        assert!(errs.len() > w * h / 3, "{s:?}: only {} valid pixels", errs.len());
        magnitude /= errs.len() as f64;
        errs.sort_by(f64::total_cmp);
        let (median, p95) = (errs[errs.len() / 2], errs[errs.len() * 95 / 100]);
        eprintln!("{s:?}: {} pixels, mean |flow| {magnitude:.2} px, error median {median:.3} p95 {p95:.3} px", errs.len());
        assert!(magnitude > 5.0, "{s:?}: the gap should move pixels ({magnitude:.2} px)");
        assert!(median < 0.05 && p95 < 0.3, "{s:?}: chained flow error median {median:.3} px, p95 {p95:.3} px");
    }
}

#[test]
fn a_gap_beyond_the_limit_or_for_depthnet_is_refused() {
    let dir = std::env::temp_dir().join(format!("ovo-pretrain-gaps-{}", std::process::id()));
    let mut o = Options::new(vec![street()], NetKind::Flow, dir.join("x.safetensors"));
    o.height = 64;
    o.width = 208;
    o.iters = 2;
    o.steps = 1;
    o.max_gap = data::MAX_GAP + 1;
    let m = format!("{:#}", pretrain::run(&o).unwrap_err());
    assert!(m.contains("frame gap must be 1..="), "{m}");
    o.max_gap = 0;
    assert!(format!("{:#}", pretrain::run(&o).unwrap_err()).contains("frame gap"));
    o.net = NetKind::Depth;
    o.width = 192;
    o.max_gap = 2;
    assert!(format!("{:#}", pretrain::run(&o).unwrap_err()).contains("are for FlowNet (--net flow)"));
}

#[test]
fn training_on_gap_pairs_lowers_the_loss_of_a_gap_pair() {
    let dir = std::env::temp_dir().join(format!("ovo-pretrain-gaps-train-{}", std::process::id()));
    let _ = std::fs::create_dir_all(&dir);
    let mut o = Options::new(vec![street()], NetKind::Flow, dir.join("g.safetensors"));
    o.height = 64;
    o.width = 208;
    o.iters = 3;
    o.seed = 5;
    o.steps = 12;
    o.lr = 1e-3;
    o.augment = false;
    o.max_gap = 3;
    o.backward_pairs = true;
    let set = data::load_set_gaps(&[street()], Need::Flow, 208, 64, true, 3).unwrap();
    let k = set.samples.iter().position(|s| s.gap == 3 && s.backward).unwrap();
    o.fixed_sample = Some(k);
    let r = pretrain::run(&o).unwrap();
    let (first, last) = (r.losses[0].main, r.losses[11].main);
    assert!(last < 0.7 * first, "sequence loss on one 3-frame backward pair: {first} -> {last}");
}

/// `--warm-start` gives each pair the guess the odometry would give it: a
/// forward pair k -> k+g starts from the (perturbed) truth of k -> k+g-1,
/// and with `--warm-start-backward` a reversed pair t -> t-g from the
/// forward truth splatted to frame t. On
/// the bundled street sequence both guesses must be far closer to the
/// pair's own truth at 1/8 resolution than a cold (zero) start is, and the
/// backward one must have the backward sign.
#[test]
fn warm_starts_are_close_to_the_pairs_own_flow_both_ways() {
    use ovo::pretrain::warm::{self, WarmBuffers};
    // At the training size (the bundled 64x208 upsampled), where a 4-frame
    // gap moves pixels by about a cell.
    let (w, h) = (416, 128);
    let set = data::load_set_gaps(&[street()], Need::Flow, w, h, true, 4).unwrap();
    let (mut flow, mut valid) = (vec![0.0f32; 2 * w * h], vec![0.0f32; w * h]);
    let mut truth = vec![0.0f32; 2 * (w / 8) * (h / 8)];
    let mut wb = WarmBuffers::new(h, w);
    for s in [Sample { sequence: 0, frame: 3, backward: false, gap: 4 }, Sample { sequence: 0, frame: 15, backward: true, gap: 4 }] {
        data::sample_flow(&set.sequences[0], &s, w, h, &mut flow, &mut valid);
        warm::downsample(&flow, &valid, h, w, &mut truth, &mut vec![0.0; (w / 8) * (h / 8)]);
        // The first stream that does not draw a cold start.
        let mut stream = 0;
        loop {
            warm::draw(&set, &s, true, &mut ovo_core::rng::Pcg32::new(3, stream), &mut wb);
            if wb.on {
                break;
            }
            stream += 1;
        }
        let half = truth.len() / 2;
        let (mut err, mut cold) = (Vec::new(), Vec::new());
        let (mut dot, mut norm) = (0.0f64, 0.0f64);
        for q in 0..half {
            err.push((wb.init[q] - truth[q]).hypot(wb.init[half + q] - truth[half + q]));
            cold.push(truth[q].hypot(truth[half + q]));
            dot += (wb.init[q] * truth[q] + wb.init[half + q] * truth[half + q]) as f64;
            norm += (truth[q] * truth[q] + truth[half + q] * truth[half + q]) as f64;
        }
        // The guess's projection on the truth: its sign and overall scale.
        let along = dot / norm;
        assert!((0.6..1.3).contains(&along), "{s:?}: warm start is {along:.3} x the pair's flow along it");
        err.sort_by(f32::total_cmp);
        cold.sort_by(f32::total_cmp);
        let (e, c) = (err[half / 2], cold[half / 2]);
        eprintln!("{s:?}: warm start median error {e:.3} cells, cold {c:.3} cells, {along:.3} x the flow along it");
        assert!(c > 0.5, "{s:?}: the pair should move ({c:.3} cells)");
        assert!(e < 0.6 * c, "{s:?}: warm start median error {e:.3} cells against {c:.3} cold");
    }
    // A forward pair one frame apart has no earlier flow: always cold; a
    // reversed pair is cold unless asked for.
    warm::draw(&set, &Sample { sequence: 0, frame: 3, backward: false, gap: 1 }, true, &mut ovo_core::rng::Pcg32::new(3, 0), &mut wb);
    assert!(!wb.on);
    for stream in 0..8 {
        warm::draw(&set, &Sample { sequence: 0, frame: 15, backward: true, gap: 4 }, false, &mut ovo_core::rng::Pcg32::new(3, stream), &mut wb);
        assert!(!wb.on);
    }
}

/// `ovo eval-nets --net flow`'s table on the bundled street sequence
/// (upsampled to the training size), shipped FlowNet: one row per gap, every
/// value finite and in range, the first gap's forward query cold in both
/// columns (the odometry has no earlier flow there), pixels moving further
/// at longer gaps, and the network better than zero flow at every gap.
#[test]
fn gap_table_replays_the_odometrys_queries() {
    use ovo::pretrain::gap_table::{self, GapOptions};
    let weights = ovo_tests::fixtures().join("weights/flownet-street.safetensors");
    let o = GapOptions { height: 128, width: 416, iters: 4, max_gap: 3, fb_threshold: 0.1, threads: 1 };
    let rows = gap_table::evaluate(&weights, &[street()], &o).unwrap();
    assert_eq!(rows.len(), 3);
    for r in &rows {
        eprintln!("{r:?}");
        assert!(r.pairs > 0);
        for v in [r.forward_warm, r.forward_cold, r.backward_warm, r.backward_cold] {
            assert!(v.is_finite() && v > 0.0 && v < r.median_flow, "gap {}: EPE {v} against a median flow of {}", r.gap, r.median_flow);
        }
        assert!([r.fb_pass, r.fb_pass_cold, r.fb_pass_splat].iter().all(|v| (0.0..=1.0).contains(v)));
    }
    assert_eq!(rows[0].forward_warm, rows[0].forward_cold);
    assert_eq!(rows[0].fb_pass, rows[0].fb_pass_cold);
    assert!(rows[0].median_flow < rows[1].median_flow && rows[1].median_flow < rows[2].median_flow);
    let mut bad = o.clone();
    bad.max_gap = 0;
    assert!(format!("{:#}", gap_table::evaluate(&weights, &[street()], &bad).unwrap_err()).contains("--max-gap"));
    bad = o.clone();
    bad.fb_threshold = f32::NAN;
    assert!(format!("{:#}", gap_table::evaluate(&weights, &[street()], &bad).unwrap_err()).contains("--fb-threshold"));
}

/// `flownet-street-gaps.safetensors` was fine-tuned for the odometry's
/// keyframe gaps: on the bundled street sequence (never trained on,
/// upsampled to 128x416), past the first gap its warm-started F(k,t) and its
/// cold F(t,k) must beat the shipped default's, the backward flow by far
/// (docs/pretrain.md, "FlowNet for the odometry's queries").
#[test]
fn gaps_flownet_beats_the_default_one_past_the_first_gap() {
    use ovo::pretrain::gap_table::{self, GapOptions};
    let dir = ovo_tests::fixtures().join("weights");
    let o = GapOptions { height: 128, width: 416, iters: 8, max_gap: 4, fb_threshold: 0.1, threads: 2 };
    let old = gap_table::evaluate(&dir.join("flownet-street.safetensors"), &[street()], &o).unwrap();
    let new = gap_table::evaluate(&dir.join("flownet-street-gaps.safetensors"), &[street()], &o).unwrap();
    for (a, b) in old.iter().zip(&new) {
        eprintln!("gap {}: F(k,t) warm {:.2} -> {:.2}, F(t,k) cold {:.2} -> {:.2}", a.gap, a.forward_warm, b.forward_warm, a.backward_cold, b.backward_cold);
    }
    for g in 2..=4 {
        let (a, b) = (&old[g - 1], &new[g - 1]);
        assert!(b.forward_warm < a.forward_warm, "gap {g}: F(k,t) warm {:.2} against {:.2}", b.forward_warm, a.forward_warm);
        assert!(b.backward_cold < 0.8 * a.backward_cold, "gap {g}: F(t,k) cold {:.2} against {:.2}", b.backward_cold, a.backward_cold);
    }
}
