//! The ORACLE flow of `ovo run --flow gt` is the rigid flow from
//! ground-truth depth and poses. It must agree with the renderer's own
//! flow for consecutive frames, and with the bilinear chaining of those
//! flows over a gap of several frames (the alternative construction), on
//! both bundled sequences. Measured: median 0.006 px, p90 0.009 px
//! (consecutive: the KITTI flow PNG's 1/64 px quantisation), median
//! 0.007-0.009 px, p90 0.014-0.018 px (chained over 3 hops); the bounds are
//! about 2-3x that and far below the 0.1 px consistency threshold the
//! odometry applies.

use ovo::datasets::{self, Sequence};
use ovo::vo_inputs::{chain_flows, interleave, rigid_flow};

fn open(name: &str) -> Box<dyn Sequence> {
    let dir = ovo_tests::fixtures().join("sequences").join(name);
    datasets::open(&dir).unwrap_or_else(|e| panic!("{}: {e:#}", dir.display()))
}

/// Median and 90th percentile of |a - b| over pixels finite in both, and
/// the fraction of pixels compared.
fn compare(a: &[f32], b: &[f32]) -> (f32, f32, f32) {
    let mut d: Vec<f32> = a
        .chunks(2)
        .zip(b.chunks(2))
        .filter(|(p, q)| p.iter().chain(q.iter()).all(|v| v.is_finite()))
        .map(|(p, q)| ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2)).sqrt())
        .collect();
    assert!(!d.is_empty(), "no pixel to compare");
    let frac = d.len() as f32 / (a.len() / 2) as f32;
    d.sort_by(|x, y| x.total_cmp(y));
    (d[d.len() / 2], d[d.len() * 9 / 10], frac)
}

fn rigid(seq: &dyn Sequence, a: usize, b: usize) -> Vec<f32> {
    let pa = seq.gt_pose(a).unwrap().unwrap();
    let pb = seq.gt_pose(b).unwrap().unwrap();
    let t_b_a = pb.inverse().compose(&pa);
    rigid_flow(&seq.gt_depth(a).unwrap().unwrap(), &seq.intrinsics(), &t_b_a).unwrap()
}

fn check(name: &str) {
    let seq = open(name);
    let (w, h) = seq.native_size();
    let gt: Vec<Vec<f32>> = (0..4).map(|i| interleave(&seq.gt_flow(i).unwrap().unwrap())).collect();
    for (i, f) in gt.iter().enumerate().take(3) {
        let (med, p90, frac) = compare(&rigid(seq.as_ref(), i, i + 1), f);
        println!("{name} {i}->{}: rigid vs dataset flow median {med:.4} px, p90 {p90:.4}, {:.0}% of pixels", i + 1, 100.0 * frac);
        assert!(med < 0.015 && p90 < 0.025 && frac > 0.5, "{name} {i}: median {med}, p90 {p90}, fraction {frac}");
    }
    let chained = chain_flows(&chain_flows(&gt[0], &gt[1], w, h).unwrap(), &gt[2], w, h).unwrap();
    let (med, p90, frac) = compare(&rigid(seq.as_ref(), 0, 3), &chained);
    println!("{name} 0->3: rigid vs chained flow median {med:.4} px, p90 {p90:.4}, {:.0}% of pixels", 100.0 * frac);
    assert!(med < 0.025 && p90 < 0.05 && frac > 0.4, "{name} 0->3: median {med}, p90 {p90}, fraction {frac}");
}

#[test]
fn rigid_oracle_flow_matches_dataset_and_chained_flow_on_street() {
    check("street-kitti");
}

#[test]
fn rigid_oracle_flow_matches_dataset_and_chained_flow_indoors() {
    check("indoor-tum");
}

#[test]
fn chaining_rejects_mismatched_sizes() {
    assert!(chain_flows(&[0.0; 8], &[0.0; 6], 2, 2).is_err());
}
