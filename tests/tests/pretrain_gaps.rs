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
    assert!(format!("{:#}", pretrain::run(&o).unwrap_err()).contains("--max-gap are for FlowNet"));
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
