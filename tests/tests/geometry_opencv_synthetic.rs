//! ovo's two-view geometry against OpenCV 5 on the same synthetic problems
//! (fixtures/golden/geometry/opencv_synthetic.json, written by
//! tools/reference/opencv_geometry.py). Asserts the claims: median
//! rotation and translation-direction errors within 5 % of OpenCV's (or
//! better) and a failure rate no higher; prints the numbers
//! (`cargo test --release -p ovo-tests --test geometry_opencv_synthetic -- --nocapture`).

use ovo_core::geometry::camera::Pinhole;
use ovo_core::geometry::two_view::{self, TwoViewConfig, TwoViewModel};
use ovo_core::geometry::linalg::{self, Mat3};
use ovo_core::geometry::pnp::{self, PnpConfig};
use ovo_core::geometry::se3::Se3;
use ovo_core::geometry::triangulation::triangulate_pair;
use ovo_core::geometry::se3::{direction_angle_deg, rotation_angle_deg};
use serde_json::Value;

/// A pose counts as failed beyond these errors (degrees).
const FAIL_ROT_DEG: f64 = 5.0;
const FAIL_DIR_DEG: f64 = 20.0;

fn load() -> Value {
    let path = ovo_tests::fixtures().join("golden/geometry/opencv_synthetic.json");
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text).expect("fixture is JSON")
}

fn floats(v: &Value) -> Vec<f64> {
    v.as_array().expect("array").iter().map(|x| x.as_f64().expect("number")).collect()
}

fn points(v: &Value) -> Vec<[f64; 2]> {
    v.as_array().expect("array").iter().map(|p| {
        let f = floats(p);
        [f[0], f[1]]
    }).collect()
}

fn mat(v: &[f64]) -> Mat3 {
    [[v[0], v[1], v[2]], [v[3], v[4], v[5]], [v[6], v[7], v[8]]]
}

pub fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    if v.is_empty() {
        return f64::NAN;
    }
    let n = v.len();
    if n % 2 == 1 { v[n / 2] } else { 0.5 * (v[n / 2 - 1] + v[n / 2]) }
}

#[derive(Default)]
struct Tally {
    rot: Vec<f64>,
    dir: Vec<f64>,
    failures: usize,
    count: usize,
}

impl Tally {
    fn add(&mut self, rot: f64, dir: Option<f64>) {
        self.count += 1;
        let failed = !(rot <= FAIL_ROT_DEG) || dir.is_some_and(|d| !(d <= FAIL_DIR_DEG));
        self.failures += failed as usize;
        self.rot.push(if rot.is_finite() { rot } else { 180.0 });
        if let Some(d) = dir {
            self.dir.push(if d.is_finite() { d } else { 180.0 });
        }
    }
}

#[test]
fn essential_matches_or_beats_opencv_on_synthetic_problems() {
    let doc = load();
    let problems = doc["two_view"].as_array().expect("two_view");
    assert!(problems.len() >= 200, "fixture has {} problems", problems.len());
    let mut ovo = Tally::default();
    let mut cv = Tally::default();
    let mut by_kind: std::collections::BTreeMap<String, (Tally, Tally)> = Default::default();
    let mut rotation_flags: std::collections::BTreeMap<String, usize> = Default::default();
    for p in problems {
        let k = floats(&p["intrinsics"]);
        let cam = Pinhole::new(k[0], k[1], k[2], k[3]).unwrap();
        let x0: Vec<[f64; 2]> = points(&p["x0"]).into_iter().map(|q| cam.normalize(q)).collect();
        let x1: Vec<[f64; 2]> = points(&p["x1"]).into_iter().map(|q| cam.normalize(q)).collect();
        let true_r = mat(&floats(&p["true_R"]));
        let true_t = floats(&p["true_t"]);
        let true_t = [true_t[0], true_t[1], true_t[2]];
        let has_t = p["kind"] != "rotation";
        let mut cfg = TwoViewConfig::with_pixel_threshold(1.0, cam.mean_focal());
        cfg.essential.seed = p["id"].as_u64().unwrap();
        let mut mask = vec![false; x0.len()];
        let (ro, dovo) = match two_view::estimate(&x0, &x1, &cfg, &mut mask) {
            Ok(est) => {
                let key = format!("{}/{}", p["camera"].as_str().unwrap(), p["kind"].as_str().unwrap());
                *rotation_flags.entry(key).or_insert(0) += (est.model == TwoViewModel::HomographyRotation) as usize;
                // A rotation-only answer has t = 0: no direction, so it
                // counts as a translation failure wherever one is expected.
                let dir = if linalg::norm(&est.pose.t) > 0.0 { direction_angle_deg(&est.pose.t, &true_t) } else { 180.0 };
                (rotation_angle_deg(&est.pose.r, &true_r), dir)
            }
            Err(e) => {
                if std::env::var_os("OVO_GEOMETRY_VERBOSE").is_some() {
                    println!("problem {}: ovo error {e}", p["id"]);
                }
                (f64::INFINITY, f64::INFINITY)
            }
        };
        let o = &p["opencv"];
        let (rc, dcv) = if o["ok"].as_bool().unwrap() {
            let t = floats(&o["t"]);
            (rotation_angle_deg(&mat(&floats(&o["R"])), &true_r), direction_angle_deg(&[t[0], t[1], t[2]], &true_t))
        } else {
            (f64::INFINITY, f64::INFINITY)
        };
        if std::env::var_os("OVO_GEOMETRY_VERBOSE").is_some() && (ro > FAIL_ROT_DEG || (has_t && dovo > FAIL_DIR_DEG) || rc > FAIL_ROT_DEG || (has_t && dcv > FAIL_DIR_DEG)) {
            println!("problem {} {}/{} noise {} outliers {}: ovo rot {ro:.3} dir {dovo:.3}; opencv rot {rc:.3} dir {dcv:.3}", p["id"], p["camera"], p["kind"], p["noise_px"], p["outlier_ratio"]);
        }
        ovo.add(ro, has_t.then_some(dovo));
        cv.add(rc, has_t.then_some(dcv));
        let key = format!("{}/{}", p["camera"].as_str().unwrap(), p["kind"].as_str().unwrap());
        let e = by_kind.entry(key).or_default();
        e.0.add(ro, has_t.then_some(dovo));
        e.1.add(rc, has_t.then_some(dcv));
    }
    println!("{:<22} {:>4} {:>11} {:>11} {:>11} {:>11} {:>9} {:>9}", "set (median deg)", "n", "rot ovo", "rot cv", "dir ovo", "dir cv", "fail ovo", "fail cv");
    let row = |k: &str, a: &Tally, b: &Tally| {
        println!(
            "{:<22} {:>4} {:>11.5} {:>11.5} {:>11.5} {:>11.5} {:>9} {:>9}",
            k, a.count, median(a.rot.clone()), median(b.rot.clone()), median(a.dir.clone()), median(b.dir.clone()), a.failures, b.failures
        );
    };
    for (k, (a, b)) in &by_kind {
        row(k, a, b);
    }
    row("all", &ovo, &cv);
    println!("flagged homography-rotation by GRIC: {rotation_flags:?}");
    let (mr_o, mr_c) = (median(ovo.rot.clone()), median(cv.rot.clone()));
    let (md_o, md_c) = (median(ovo.dir.clone()), median(cv.dir.clone()));
    assert!(mr_o <= 1.05 * mr_c, "median rotation error ovo {mr_o} vs OpenCV {mr_c}");
    assert!(md_o <= 1.05 * md_c, "median direction error ovo {md_o} vs OpenCV {md_c}");
    assert!(ovo.failures <= cv.failures, "failures ovo {} vs OpenCV {}", ovo.failures, cv.failures);
}

fn vec3s(v: &Value) -> Vec<[f64; 3]> {
    v.as_array().expect("array").iter().map(|p| {
        let f = floats(p);
        [f[0], f[1], f[2]]
    }).collect()
}

#[test]
fn pnp_matches_or_beats_opencv_on_synthetic_problems() {
    let doc = load();
    let problems = doc["pnp"].as_array().expect("pnp");
    assert!(problems.len() >= 90);
    let (mut ovo_rot, mut cv_rot, mut ovo_t, mut cv_t) = (vec![], vec![], vec![], vec![]);
    let (mut ovo_fail, mut cv_fail) = (0, 0);
    for p in problems {
        let k = floats(&p["intrinsics"]);
        let cam = Pinhole::new(k[0], k[1], k[2], k[3]).unwrap();
        let world = vec3s(&p["X"]);
        let obs: Vec<[f64; 2]> = points(&p["x"]).into_iter().map(|q| cam.normalize(q)).collect();
        let true_r = mat(&floats(&p["true_R"]));
        let tt = floats(&p["true_t"]);
        let true_t = [tt[0], tt[1], tt[2]];
        let mut cfg = PnpConfig::with_pixel_threshold(2.0, cam.mean_focal());
        cfg.seed = p["id"].as_u64().unwrap();
        let mut mask = vec![false; obs.len()];
        let (ro, to) = match pnp::estimate(&world, &obs, &cfg, &mut mask) {
            Ok(e) => (rotation_angle_deg(&e.pose.r, &true_r), linalg::norm(&linalg::sub(&e.pose.t, &true_t))),
            Err(e) => {
                println!("pnp problem {}: ovo error {e}", p["id"]);
                (180.0, f64::INFINITY)
            }
        };
        let o = &p["opencv"];
        let (rc, tc) = if o["ok"].as_bool().unwrap() {
            let t = floats(&o["t"]);
            (rotation_angle_deg(&mat(&floats(&o["R"])), &true_r), linalg::norm(&linalg::sub(&[t[0], t[1], t[2]], &true_t)))
        } else {
            (180.0, f64::INFINITY)
        };
        if ro > FAIL_ROT_DEG || rc > FAIL_ROT_DEG {
            println!("pnp problem {} {} noise {} outliers {}: ovo {ro:.3} deg, OpenCV {rc:.3} deg", p["id"], p["camera"], p["noise_px"], p["outlier_ratio"]);
        }
        ovo_fail += (!(ro <= FAIL_ROT_DEG)) as usize;
        cv_fail += (!(rc <= FAIL_ROT_DEG)) as usize;
        ovo_rot.push(ro);
        cv_rot.push(rc);
        ovo_t.push(to);
        cv_t.push(tc);
    }
    let (a, b, c, d) = (median(ovo_rot), median(cv_rot), median(ovo_t), median(cv_t));
    println!("PnP {} problems: median rotation error ovo {a:.5} deg, OpenCV {b:.5} deg; median |t - t_true| ovo {c:.5}, OpenCV {d:.5}; failures ovo {ovo_fail}, OpenCV {cv_fail}", problems.len());
    assert!(a <= 1.05 * b, "PnP median rotation error ovo {a} vs OpenCV {b}");
    assert!(c <= 1.05 * d, "PnP median translation error ovo {c} vs OpenCV {d}");
    assert!(ovo_fail <= cv_fail, "PnP failures ovo {ovo_fail} vs OpenCV {cv_fail}");
}

#[test]
fn midpoint_triangulation_agrees_with_opencv() {
    let doc = load();
    for set in doc["triangulation"].as_array().expect("triangulation") {
        let k = floats(&set["intrinsics"]);
        let cam = Pinhole::new(k[0], k[1], k[2], k[3]).unwrap();
        let t = floats(&set["t"]);
        let pose = Se3 { r: mat(&floats(&set["R"])), t: [t[0], t[1], t[2]] };
        let noise = set["noise_px"].as_f64().unwrap();
        let (x0, x1) = (points(&set["x0"]), points(&set["x1"]));
        let (truth, cv) = (vec3s(&set["true_X"]), vec3s(&set["opencv_X"]));
        let (mut err_ovo, mut err_cv) = (vec![], vec![]);
        for i in 0..x0.len() {
            let x = triangulate_pair(cam.normalize(x0[i]), cam.normalize(x1[i]), &pose).unwrap();
            let rel = |a: &[f64; 3]| linalg::norm(&linalg::sub(a, &truth[i])) / linalg::norm(&truth[i]);
            if noise == 0.0 {
                // Exact rays: both methods must give the point (to the 1e-5 px rounding).
                assert!(linalg::norm(&linalg::sub(&x, &cv[i])) < 1e-4 * linalg::norm(&cv[i]), "point {i}: {x:?} vs {:?}", cv[i]);
            }
            err_ovo.push(rel(&x));
            err_cv.push(rel(&cv[i]));
        }
        let (a, b) = (median(err_ovo), median(err_cv));
        println!("triangulation noise {noise} px: median relative 3-D error mid-point {a:.6}, OpenCV DLT {b:.6}");
        if noise > 0.0 {
            assert!(a <= 1.25 * b, "mid-point {a} vs OpenCV {b}");
        }
    }
}
