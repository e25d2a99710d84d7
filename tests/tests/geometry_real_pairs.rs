//! ovo's two-view pose on real images against ground truth, next to
//! OpenCV's on the same SIFT matches (fixtures/golden/geometry/
//! real_pairs.json, written by tools/reference/opencv_real_pairs.py from
//! ScanNet sample pairs and consecutive KITTI 06 frames). Prints the
//! per-pair table (`-- --nocapture`) and asserts that ovo's median rotation
//! and translation-direction errors are no worse than OpenCV's (RANSAC) on
//! KITTI 06. The ScanNet sample pairs (SuperGlue's, 30-170 degree
//! rotations) give SIFT + ratio test only 11-67 matches, mostly wrong: every
//! estimator (ovo, OpenCV RANSAC, OpenCV MAGSAC) is off by tens of degrees
//! on 14 of 15 pairs, so their medians compare noise; they are printed,
//! and asserted only on the pairs where OpenCV's own answer is usable.
//! docs/real-pairs.md measures that noise (20 reordered draws per pair):
//! the ground truth explains 0-2 of the SIFT matches within 1 px on 14 of
//! the 15 ScanNet pairs, and ovo's median is no worse than OpenCV's in
//! about half of the draws, while on KITTI it is better in all of them.

use ovo_core::geometry::camera::Pinhole;
use ovo_core::geometry::linalg::{self, Mat3};
use ovo_core::geometry::se3::{direction_angle_deg, rotation_angle_deg};
use ovo_core::geometry::two_view::{self, TwoViewConfig};
use serde_json::Value;

fn floats(v: &Value) -> Vec<f64> {
    v.as_array().expect("array").iter().map(|x| x.as_f64().expect("number")).collect()
}

fn mat(v: &[f64]) -> Mat3 {
    [[v[0], v[1], v[2]], [v[3], v[4], v[5]], [v[6], v[7], v[8]]]
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    let n = v.len();
    if n == 0 {
        return f64::NAN;
    }
    if n % 2 == 1 { v[n / 2] } else { 0.5 * (v[n / 2 - 1] + v[n / 2]) }
}

fn errors(o: &Value, true_r: &Mat3, true_t: &[f64; 3]) -> (f64, f64) {
    if !o["ok"].as_bool().unwrap_or(false) {
        return (180.0, 180.0);
    }
    let t = floats(&o["t"]);
    (rotation_angle_deg(&mat(&floats(&o["R"])), true_r), direction_angle_deg(&[t[0], t[1], t[2]], true_t))
}

#[test]
fn real_pairs_pose_is_no_worse_than_opencv() {
    let path = ovo_tests::fixtures().join("golden/geometry/real_pairs.json");
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let doc: Value = serde_json::from_str(&text).unwrap();
    let pairs = doc["pairs"].as_array().unwrap();
    assert_eq!(pairs.len(), 30);
    println!("{:<58} {:>5} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9}  model", "pair", "n", "rot ovo", "rot cv", "rot mag", "dir ovo", "dir cv", "dir mag");
    let mut sets: std::collections::BTreeMap<&str, [Vec<f64>; 6]> = Default::default();
    for p in pairs {
        let name = p["name"].as_str().unwrap();
        let k = floats(&p["intrinsics"]);
        let cam = Pinhole::new(k[0], k[1], k[2], k[3]).unwrap();
        let m: Vec<Vec<f64>> = p["matches"].as_array().unwrap().iter().map(floats).collect();
        let x0: Vec<[f64; 2]> = m.iter().map(|r| cam.normalize([r[0], r[1]])).collect();
        let x1: Vec<[f64; 2]> = m.iter().map(|r| cam.normalize([r[2], r[3]])).collect();
        let true_r = mat(&floats(&p["true_R"]));
        let t = floats(&p["true_t"]);
        let true_t = [t[0], t[1], t[2]];
        let cfg = TwoViewConfig::with_pixel_threshold(1.0, cam.mean_focal());
        let mut mask = vec![false; x0.len()];
        let (ro, dovo, model) = match two_view::estimate(&x0, &x1, &cfg, &mut mask) {
            Ok(e) => {
                let d = if linalg::norm(&e.pose.t) > 0.0 { direction_angle_deg(&e.pose.t, &true_t) } else { 180.0 };
                (rotation_angle_deg(&e.pose.r, &true_r), d, e.model.name().to_string())
            }
            Err(e) => (180.0, 180.0, format!("error: {e}")),
        };
        let (rc, dc) = errors(&p["opencv"], &true_r, &true_t);
        let (rm, dm) = errors(&p["opencv_magsac"], &true_r, &true_t);
        println!("{name:<58} {:>5} {ro:>9.3} {rc:>9.3} {rm:>9.3} {dovo:>9.3} {dc:>9.3} {dm:>9.3}  {model}", m.len());
        let set = sets.entry(name.split('/').next().unwrap()).or_default();
        for (v, x) in set.iter_mut().zip([ro, rc, rm, dovo, dc, dm]) {
            v.push(x);
        }
    }
    for (name, v) in &sets {
        let med: Vec<f64> = v.iter().map(|x| median(x.clone())).collect();
        println!(
            "median {name:<51} {:>5} {:>9.3} {:>9.3} {:>9.3} {:>9.3} {:>9.3} {:>9.3}",
            v[0].len(), med[0], med[1], med[2], med[3], med[4], med[5]
        );
        if *name == "kitti06" {
            assert!(med[0] <= med[1], "{name}: median rotation error ovo {} > OpenCV {}", med[0], med[1]);
            assert!(med[3] <= med[4], "{name}: median direction error ovo {} > OpenCV {}", med[3], med[4]);
        } else {
            // Where OpenCV RANSAC itself is within 20 degrees, ovo must be too.
            for i in 0..v[0].len() {
                if v[1][i] < 20.0 {
                    assert!(v[0][i] <= 2.0 * v[1][i].max(1.0), "{name} pair {i}: ovo {} vs OpenCV {}", v[0][i], v[1][i]);
                }
            }
        }
    }
}
