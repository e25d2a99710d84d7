//! The geometry paths allocate nothing and answer degenerate input with an
//! error value: counted with a global allocator (this thread only), and
//! exercised on identical, collinear, NaN and too-small inputs through the
//! library and through `ovo pose2` / `ovo pnp`.

use ovo_core::geometry::camera::Pinhole;
use ovo_core::geometry::correspondences::{self, Correspondence, SelectionConfig};
use ovo_core::geometry::essential::{self, EssentialConfig};
use ovo_core::geometry::homography::{self, HomographyConfig};
use ovo_core::geometry::pnp::{self, PnpConfig};
use ovo_core::geometry::scale::{self, ScaleConfig};
use ovo_core::geometry::se3::{so3_exp, Se3};
use ovo_core::geometry::triangulation::triangulate_pair;
use ovo_core::geometry::two_view::{self, TwoViewConfig};
use ovo_core::geometry::GeometryError;
use ovo_core::rng::Pcg32;

use ovo_tests::counting_alloc::{allocations_during, CountingAllocator};

#[global_allocator]
static ALLOCATOR: CountingAllocator = CountingAllocator;

fn scene(n: usize, outliers: usize) -> (Vec<[f64; 3]>, Vec<[f64; 2]>, Vec<[f64; 2]>, Se3) {
    let mut rng = Pcg32::new(21, 3);
    let pose = Se3 { r: so3_exp(&[0.03, -0.05, 0.01]), t: [0.1, -0.05, 0.99] };
    let (mut w, mut a, mut b) = (vec![], vec![], vec![]);
    for k in 0..n {
        let p = [rng.uniform(-4.0, 4.0) as f64, rng.uniform(-2.0, 2.0) as f64, rng.uniform(5.0, 30.0) as f64];
        let q = pose.transform(&p);
        w.push(p);
        a.push([p[0] / p[2], p[1] / p[2]]);
        b.push(if k < outliers { [rng.uniform(-0.8, 0.8) as f64, rng.uniform(-0.3, 0.3) as f64] } else { [q[0] / q[2], q[1] / q[2]] });
    }
    (w, a, b, pose)
}

#[test]
fn geometry_paths_do_not_allocate() {
    let (world, x0, x1, pose) = scene(2000, 400);
    let mut mask = vec![false; x0.len()];
    let f = 718.0;
    let n = allocations_during(|| {
        let e = essential::estimate(&x0, &x1, &EssentialConfig::with_pixel_threshold(1.0, f), &mut mask).unwrap();
        assert!(e.inliers > 1500);
        let t = two_view::estimate(&x0, &x1, &TwoViewConfig::with_pixel_threshold(1.0, f), &mut mask).unwrap();
        assert!(t.inliers > 1500);
        let cfg = HomographyConfig { threshold: 1.0 / f, confidence: 0.999, max_iterations: 200, seed: 0 };
        let _ = homography::estimate(&x0, &x1, &cfg);
        let p = pnp::estimate(&world, &x1, &PnpConfig::with_pixel_threshold(2.0, f), &mut mask).unwrap();
        assert!(p.inliers > 1500);
        let mut tri = [0.0f64; 64];
        let mut reference = [0.0f64; 64];
        let unit = Se3 { r: pose.r, t: [pose.t[0], pose.t[1], pose.t[2]] };
        for k in 0..64 {
            let x = triangulate_pair(x0[1000 + k], x1[1000 + k], &unit).unwrap();
            tri[k] = x[2];
            reference[k] = 2.0 * world[1000 + k][2];
        }
        let s = scale::robust_scale(&tri, &reference, &ScaleConfig::default()).unwrap();
        assert!((s.scale - 2.0).abs() < 1e-6);
    });
    assert_eq!(n, 0, "{n} allocations in the geometry paths");
    // Selection allocates nothing either (fixed-capacity output).
    let (w, h) = (64usize, 48usize);
    let mut fwd = vec![0.0f32; 2 * w * h];
    let mut bwd = vec![0.0f32; 2 * w * h];
    for i in 0..w * h {
        fwd[2 * i] = 5.0;
        bwd[2 * i] = -5.0;
    }
    let mut out: heapless::Vec<Correspondence, 2048> = heapless::Vec::new();
    let cfg = SelectionConfig { min_points: 50, ..Default::default() };
    let n = allocations_during(|| correspondences::select(&fwd, &bwd, w, h, &cfg, &mut out).unwrap());
    assert_eq!(n, 0);
    assert!(out.len() >= 1000);
}

#[test]
fn degenerate_input_gives_errors_not_panics() {
    let cfg2 = TwoViewConfig::with_pixel_threshold(1.0, 500.0);
    let cfgp = PnpConfig::with_pixel_threshold(2.0, 500.0);
    let same = vec![[0.2, -0.1]; 50];
    let line: Vec<[f64; 2]> = (0..50).map(|k| [0.01 * k as f64, -0.3 + 0.005 * k as f64]).collect();
    let mut nan = line.clone();
    nan[7][0] = f64::NAN;
    let mut mask = vec![false; 50];
    assert_eq!(two_view::estimate(&same, &same, &cfg2, &mut mask).err(), Some(GeometryError::Degenerate));
    assert_eq!(two_view::estimate(&line, &line, &cfg2, &mut mask).err(), Some(GeometryError::Degenerate));
    assert_eq!(two_view::estimate(&nan, &line, &cfg2, &mut mask).err(), Some(GeometryError::NonFinite));
    let mut m4 = vec![false; 4];
    assert_eq!(two_view::estimate(&line[..4], &line[..4], &cfg2, &mut m4).err(), Some(GeometryError::TooFewPoints));
    assert_eq!(two_view::estimate(&line, &line[..4], &cfg2, &mut mask).err(), Some(GeometryError::LengthMismatch));
    let world = vec![[1.0, 2.0, 10.0]; 50];
    assert_eq!(pnp::estimate(&world, &line, &cfgp, &mut mask).err(), Some(GeometryError::Degenerate));
    let mut wn: Vec<[f64; 3]> = (0..50).map(|k| [k as f64, 0.5 * k as f64, 5.0 + (k % 7) as f64]).collect();
    assert!(matches!(pnp::estimate(&wn, &same, &cfgp, &mut mask), Err(GeometryError::Degenerate)));
    wn[3][2] = f64::INFINITY;
    assert_eq!(pnp::estimate(&wn, &line, &cfgp, &mut mask).err(), Some(GeometryError::NonFinite));
    let mut m5 = vec![false; 5];
    assert_eq!(pnp::estimate(&wn[..5], &line[..5], &cfgp, &mut m5).err(), Some(GeometryError::TooFewPoints));
    // Random (structureless) matches: an error or a finite pose, never a panic or NaN.
    let mut rng = Pcg32::new(5, 5);
    let r0: Vec<[f64; 2]> = (0..100).map(|_| [rng.uniform(-1.0, 1.0) as f64, rng.uniform(-1.0, 1.0) as f64]).collect();
    let r1: Vec<[f64; 2]> = (0..100).map(|_| [rng.uniform(-1.0, 1.0) as f64, rng.uniform(-1.0, 1.0) as f64]).collect();
    let mut m100 = vec![false; 100];
    if let Ok(e) = two_view::estimate(&r0, &r1, &cfg2, &mut m100) {
        assert!(e.pose.r.iter().flatten().chain(e.pose.t.iter()).all(|v| v.is_finite()));
    }
    assert_eq!(Pinhole::new(-1.0, 1.0, 0.0, 0.0).err(), Some(GeometryError::BadIntrinsics));
}

fn run(cmd: &str, lines: &str, extra: &[&str]) -> anyhow::Result<()> {
    let dir = std::env::temp_dir().join(format!("ovo-geometry-cli-{}-{cmd}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let file = dir.join("in.txt");
    std::fs::write(&file, lines)?;
    let flag = if cmd == "pose2" { "--matches" } else { "--points" };
    let mut args: Vec<String> = vec![cmd.into(), flag.into(), file.display().to_string()];
    args.extend(extra.iter().map(|s| s.to_string()));
    if cmd == "pose2" { ovo::cli::pose::run_pose2(&args) } else { ovo::cli::pose::run_pnp(&args) }
}

#[test]
fn pose_commands_report_bad_input_as_errors() {
    let k = ["--intrinsics", "500,500,320,240"];
    let e = run("pose2", "1 2 3 4\n1 2 x 4\n", &k).unwrap_err();
    assert!(format!("{e:#}").contains("in.txt:2"), "{e:#}");
    let e = run("pose2", "1 2 3 4\n", &k).unwrap_err();
    assert!(format!("{e:#}").contains("too few"), "{e:#}");
    let same: String = (0..30).map(|_| "10 10 12 12\n").collect();
    let e = run("pose2", &same, &k).unwrap_err();
    assert!(format!("{e:#}").contains("degenerate"), "{e:#}");
    let e = run("pose2", "1 2 3 4\n", &["--intrinsics", "0,500,320,240"]).unwrap_err();
    assert!(format!("{e:#}").contains("focal"), "{e:#}");
    let e = run("pnp", "1 2 3 4\n", &k).unwrap_err();
    assert!(format!("{e:#}").contains("expected 5 numbers"), "{e:#}");
    let e = run("pose2", "", &["--intrinsics", "1,2"]).unwrap_err();
    assert!(format!("{e:#}").contains("fx,fy,cx,cy"), "{e:#}");
}

#[test]
fn same_input_gives_the_same_bits() {
    let (world, x0, x1, _) = scene(500, 100);
    let mut m = vec![false; 500];
    let cfg = TwoViewConfig::with_pixel_threshold(1.0, 718.0);
    let a = two_view::estimate(&x0, &x1, &cfg, &mut m).unwrap();
    let b = two_view::estimate(&x0, &x1, &cfg, &mut m).unwrap();
    let bits = |p: &Se3| p.r.iter().flatten().chain(p.t.iter()).map(|v| v.to_bits()).collect::<Vec<u64>>();
    assert_eq!(bits(&a.pose), bits(&b.pose));
    assert_eq!(a.inliers, b.inliers);
    let cfgp = PnpConfig::with_pixel_threshold(2.0, 718.0);
    let c = pnp::estimate(&world, &x1, &cfgp, &mut m).unwrap();
    let d = pnp::estimate(&world, &x1, &cfgp, &mut m).unwrap();
    assert_eq!(bits(&c.pose), bits(&d.pose));
    // A different seed is a different RANSAC run (same answer to rounding here).
    let mut cfg2 = cfg;
    cfg2.essential.seed = 99;
    let e = two_view::estimate(&x0, &x1, &cfg2, &mut m).unwrap();
    assert!(ovo_core::geometry::se3::rotation_angle_deg(&e.pose.r, &a.pose.r) < 1e-3);
}

#[test]
fn the_allocation_counter_sees_an_allocation() {
    // Guards the zero counts above: a counter that never counts would pass them.
    assert_eq!(allocations_during(|| drop(std::hint::black_box(vec![1u8; 16]))), 1);
}
