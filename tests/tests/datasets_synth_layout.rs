//! The loaders read the exact layouts `ovo-synth` writes (KITTI:
//! image_2/, calib.txt with P2, times.txt, poses.txt, depth_2/ at 256 per
//! metre, flow_2/ KITTI flow PNGs; TUM: rgb.txt, depth.txt, groundtruth.txt,
//! depth at 5000 per metre, flow/<timestamp>.png, intrinsics.txt), built
//! here by hand for a scene with known answers: a textured fronto-parallel
//! plane at depth Z seen by a camera that moves sideways by exactly 3
//! pixels of disparity. Ground-truth flow, depth and pose must then explain
//! the second image exactly.

use std::path::{Path, PathBuf};

use ovo::datasets::consistency::{depth_pose_warp_error, flow_warp_error};
use ovo::datasets::kitti::{Kitti, KittiOptions};
use ovo::datasets::tum::Tum;
use ovo::datasets::{ColorMode, Sequence};
use ovo::imageio::{write_flow_png, write_rgb8, write_u16, FlowField, Image};

const W: usize = 64;
const H: usize = 48;
const FX: f64 = 50.0;
const Z: f64 = 4.0;
const SHIFT: usize = 3;

fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("ovo-test-{}-{}", name, std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Frame k sees the texture shifted left by k * SHIFT pixels.
fn texture(k: usize) -> Image<u8> {
    let mut data = Vec::with_capacity(W * H * 3);
    for y in 0..H {
        for x in 0..W {
            let u = x + k * SHIFT;
            let v = ((u * 37 + y * 91) % 256) as u8 ^ ((u * u + 3 * y) % 97) as u8;
            data.extend_from_slice(&[v, v.wrapping_mul(3), 255 - v]);
        }
    }
    Image {
        width: W,
        height: H,
        channels: 3,
        data,
    }
}

fn depth_png(per_metre: f64) -> Image<u16> {
    Image {
        width: W,
        height: H,
        channels: 1,
        data: vec![(Z * per_metre) as u16; W * H],
    }
}

fn flow() -> FlowField {
    let n = W * H;
    FlowField {
        width: W,
        height: H,
        u: vec![-(SHIFT as f32); n],
        v: vec![0.0; n],
        valid: vec![true; n],
    }
}

/// Baseline so that the plane at Z moves by SHIFT pixels: camera moves +x.
fn baseline() -> f64 {
    SHIFT as f64 * Z / FX
}

fn write_kitti_layout(dir: &Path, frames: usize) {
    std::fs::create_dir_all(dir.join("image_2")).unwrap();
    std::fs::create_dir_all(dir.join("depth_2")).unwrap();
    std::fs::create_dir_all(dir.join("flow_2")).unwrap();
    let p = format!(
        "{FX:e} 0 {:e} 0 0 {FX:e} {:e} 0 0 0 1 0",
        W as f64 / 2.0,
        H as f64 / 2.0
    );
    std::fs::write(
        dir.join("calib.txt"),
        format!("P0: {p}\nP1: {p}\nP2: {p}\nP3: {p}\n"),
    )
    .unwrap();
    let mut times = String::new();
    let mut poses = String::new();
    for k in 0..frames {
        write_rgb8(&dir.join(format!("image_2/{k:06}.png")), &texture(k)).unwrap();
        write_u16(&dir.join(format!("depth_2/{k:06}.png")), &depth_png(256.0)).unwrap();
        if k + 1 < frames {
            write_flow_png(&dir.join(format!("flow_2/{k:06}.png")), &flow()).unwrap();
        }
        times.push_str(&format!("{:e}\n", k as f64 * 0.1));
        poses.push_str(&format!(
            "1 0 0 {:e} 0 1 0 0 0 0 1 0\n",
            k as f64 * baseline()
        ));
    }
    std::fs::write(dir.join("times.txt"), times).unwrap();
    std::fs::write(dir.join("poses.txt"), poses).unwrap();
}

fn write_tum_layout(dir: &Path, frames: usize) {
    for sub in ["rgb", "depth", "flow"] {
        std::fs::create_dir_all(dir.join(sub)).unwrap();
    }
    std::fs::write(
        dir.join("intrinsics.txt"),
        format!("{FX} {FX} {} {}\n", W as f64 / 2.0, H as f64 / 2.0),
    )
    .unwrap();
    let (mut rgb, mut depth, mut gt) = (
        String::from("# color images\n"),
        String::from("# depth maps\n"),
        String::from("# timestamp tx ty tz qx qy qz qw\n"),
    );
    for k in 0..frames {
        let t = format!("{:.6}", 100.0 + k as f64 / 30.0);
        write_rgb8(&dir.join(format!("rgb/{t}.png")), &texture(k)).unwrap();
        write_u16(&dir.join(format!("depth/{t}.png")), &depth_png(5000.0)).unwrap();
        if k + 1 < frames {
            write_flow_png(&dir.join(format!("flow/{t}.png")), &flow()).unwrap();
        }
        rgb.push_str(&format!("{t} rgb/{t}.png\n"));
        depth.push_str(&format!("{t} depth/{t}.png\n"));
        gt.push_str(&format!("{t} {} 0 0 0 0 0 1\n", k as f64 * baseline()));
    }
    std::fs::write(dir.join("rgb.txt"), rgb).unwrap();
    std::fs::write(dir.join("depth.txt"), depth).unwrap();
    std::fs::write(dir.join("groundtruth.txt"), gt).unwrap();
}

fn check_ground_truth_explains_motion(s: &dyn Sequence) {
    assert_eq!(s.len(), 3);
    assert_eq!(s.native_size(), (W, H));
    assert_eq!(s.intrinsics().fx, FX);
    let a = s.frame(0, ColorMode::Gray, None).unwrap().image;
    let b = s.frame(1, ColorMode::Gray, None).unwrap().image;
    let d = s.gt_depth(0).unwrap().expect("synthetic depth");
    assert!(
        d.data.iter().all(|&v| (v as f64 - Z).abs() < 1e-3),
        "depth decodes to Z metres"
    );
    let f = s.gt_flow(0).unwrap().expect("synthetic flow");
    assert!(f.u.iter().all(|&u| u == -(SHIFT as f32)) && f.valid.iter().all(|&v| v));
    assert!(
        s.gt_flow(2).unwrap().is_none(),
        "no flow after the last frame"
    );
    let fe = flow_warp_error(&a, &b, &f).unwrap();
    let (pa, pb) = (
        s.gt_pose(0).unwrap().unwrap(),
        s.gt_pose(1).unwrap().unwrap(),
    );
    let pe = depth_pose_warp_error(
        &a,
        &b,
        &d,
        &s.intrinsics(),
        &s.intrinsics(),
        &pb.inverse().compose(&pa),
    )
    .unwrap();
    assert!(
        fe.identity > 0.05 && pe.identity > 0.05,
        "texture must change without a warp"
    );
    assert!(fe.warped < 1e-6, "flow warp error {}", fe.warped);
    assert!(pe.warped < 1e-3, "depth+pose warp error {}", pe.warped);
}

#[test]
fn synth_kitti_layout_loads_with_depth_flow_and_consistent_pose() {
    let dir = scratch("synth-kitti");
    write_kitti_layout(&dir, 3);
    let s = Kitti::open(&dir, &KittiOptions::default()).unwrap_or_else(|e| panic!("{e:#}"));
    assert_eq!(s.camera(), 2);
    check_ground_truth_explains_motion(&s);
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn synth_tum_layout_loads_with_depth_flow_and_consistent_pose() {
    let dir = scratch("synth-tum");
    write_tum_layout(&dir, 3);
    let s = Tum::open(&dir).unwrap_or_else(|e| panic!("{e:#}"));
    assert!(s.notes().is_empty(), "ovo-synth images have no distortion");
    check_ground_truth_explains_motion(&s);
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn loader_errors_name_the_file_and_line() {
    let dir = scratch("errors");
    write_kitti_layout(&dir, 3);
    let msg = |r: anyhow::Result<Kitti>| format!("{:#}", r.expect_err("must fail"));

    std::fs::write(
        dir.join("poses.txt"),
        "1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 0 0 1 0 0 0 0 1\n1 0 0 0 0 1 0 0 0 0 1 0\n",
    )
    .unwrap();
    let m = msg(Kitti::open(&dir, &KittiOptions::default()));
    assert!(m.contains("poses.txt:2") && m.contains("12 numbers"), "{m}");

    std::fs::write(
        dir.join("poses.txt"),
        "1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 x 0 1 0 0 0 0 1 0\n1 0 0 0 0 1 0 0 0 0 1 0\n",
    )
    .unwrap();
    let m = msg(Kitti::open(&dir, &KittiOptions::default()));
    assert!(m.contains("poses.txt:2") && m.contains("`x`"), "{m}");

    std::fs::write(dir.join("poses.txt"), "1 0 0 0 0 1 0 0 0 0 1 0\n").unwrap();
    let m = msg(Kitti::open(&dir, &KittiOptions::default()));
    assert!(m.contains("1 poses for 3 frames"), "{m}");

    std::fs::remove_file(dir.join("poses.txt")).unwrap();
    let s = Kitti::open(&dir, &KittiOptions::default()).unwrap();
    assert!(s.gt_pose(0).unwrap().is_none());
    let m = format!("{:#}", s.gt_trajectory().err().unwrap());
    assert!(m.contains("no ground-truth pose"), "{m}");

    // Truncated image: decodes with an error naming the file.
    let img = dir.join("image_2/000001.png");
    let bytes = std::fs::read(&img).unwrap();
    std::fs::write(&img, &bytes[..bytes.len() / 2]).unwrap();
    let m = format!("{:#}", s.frame(1, ColorMode::Rgb, None).err().unwrap());
    assert!(m.contains("000001.png"), "{m}");

    // Mismatched size.
    write_rgb8(
        &img,
        &Image {
            width: 8,
            height: 8,
            channels: 3,
            data: vec![0; 192],
        },
    )
    .unwrap();
    let m = format!("{:#}", s.frame(1, ColorMode::Rgb, None).err().unwrap());
    assert!(m.contains("8x8") && m.contains("64x48"), "{m}");

    // Missing image listed in times.txt.
    std::fs::remove_file(dir.join("image_2/000002.png")).unwrap();
    let m = msg(Kitti::open(&dir, &KittiOptions::default()));
    assert!(
        m.contains("000002.png") && m.contains("missing image"),
        "{m}"
    );

    // calib.txt without the camera's P line.
    std::fs::write(dir.join("calib.txt"), "P0: 1 0 0 0 0 1 0 0 0 0 1 0\n").unwrap();
    let m = msg(Kitti::open(&dir, &KittiOptions::default()));
    assert!(m.contains("no P2 line"), "{m}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn tum_errors_name_the_file_and_line() {
    let dir = scratch("tum-errors");
    write_tum_layout(&dir, 3);
    std::fs::write(
        dir.join("groundtruth.txt"),
        "# header\n100.0 0 0 0 0 0 0 1\n100.03 0 0 0 0 0 1\n",
    )
    .unwrap();
    let m = format!("{:#}", Tum::open(&dir).err().unwrap());
    assert!(
        m.contains("groundtruth.txt:3") && m.contains("8 numbers"),
        "{m}"
    );
    std::fs::write(
        dir.join("groundtruth.txt"),
        "100.0 0 0 0 0 0 0 1\n100.03 0 0 0 0 0 0 0\n",
    )
    .unwrap();
    let m = format!("{:#}", Tum::open(&dir).err().unwrap());
    assert!(
        m.contains("groundtruth.txt:2") && m.contains("zero quaternion"),
        "{m}"
    );
    std::fs::write(
        dir.join("groundtruth.txt"),
        "100.0 0 0 0 0 0 0 1\n100.0 nan 0 0 0 0 0 1\n",
    )
    .unwrap();
    let m = format!("{:#}", Tum::open(&dir).err().unwrap());
    assert!(
        m.contains("groundtruth.txt:2") && m.contains("non-finite"),
        "{m}"
    );
    std::fs::write(
        dir.join("rgb.txt"),
        "100.000000 rgb/100.000000.png\n100.033333\n",
    )
    .unwrap();
    let m = format!("{:#}", Tum::open(&dir).err().unwrap());
    assert!(m.contains("rgb.txt:2"), "{m}");
    std::fs::remove_dir_all(&dir).ok();
}
