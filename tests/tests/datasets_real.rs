//! Loaders on the real data in OVO_DATA (../shared/data): frame counts,
//! intrinsics, pose conventions, and the physical check that warping with
//! ground-truth depth and pose explains the next image far better than no
//! warp.

use ovo::datasets::consistency::depth_pose_warp_error;
use ovo::datasets::kitti::{Kitti, KittiOptions};
use ovo::datasets::sevenscenes::{SevenScenes, DEPTH_FOCAL};
use ovo::datasets::tum::Tum;
use ovo::datasets::{self, ColorMode, Intrinsics, Sequence};
use ovo::eval::se3::{det, mat_mul, transpose, IDENTITY3};

fn kitti06() -> Kitti {
    let dir = ovo_tests::shared_data().join("kitti-odometry/sequences/06");
    Kitti::open(&dir, &KittiOptions::default()).unwrap_or_else(|e| panic!("{e:#}"))
}

fn tum_pair() -> Tum {
    Tum::open(&ovo_tests::shared_data().join("tum/rgbd_dataset_freiburg1_xyz_pair"))
        .unwrap_or_else(|e| panic!("{e:#}"))
}

fn seven() -> SevenScenes {
    SevenScenes::open(&ovo_tests::shared_data().join("7scenes/redkitchen/seq-000-199"))
        .unwrap_or_else(|e| panic!("{e:#}"))
}

#[test]
fn kitti06_reads_51_gray_frames_with_p0_and_forward_poses() {
    let s = kitti06();
    assert_eq!(s.len(), 51);
    assert_eq!(s.camera(), 0, "only image_0 is shipped");
    assert_eq!(s.native_size(), (1226, 370));
    assert_eq!(
        s.intrinsics(),
        Intrinsics {
            fx: 707.0912,
            fy: 707.0912,
            cx: 601.8873,
            cy: 183.1104
        }
    );
    assert!((s.timestamp(1).unwrap() - 0.1044989).abs() < 1e-12);
    let poses = s.gt_trajectory().unwrap();
    assert_eq!(poses[0].t, [0.0, -1.110223e-16, 2.220446e-16]);
    // The car drives along the camera's +z (T_w_c, camera z forward).
    let last = poses[50].t;
    assert!(
        last[2] > 50.0 && last[0].abs() < 5.0,
        "last position {last:?}"
    );
    assert!(s.gt_depth(0).unwrap().is_none() && s.gt_flow(0).unwrap().is_none());
    let f = s.frame(3, ColorMode::Gray, None).unwrap();
    assert_eq!(
        (f.image.width, f.image.height, f.image.channels),
        (1226, 370, 1)
    );
}

#[test]
fn kitti_resize_scales_intrinsics_with_pixel_centres() {
    let s = kitti06();
    let f = s.frame(0, ColorMode::Rgb, Some((416, 128))).unwrap();
    assert_eq!(
        (f.image.width, f.image.height, f.image.channels),
        (416, 128, 3)
    );
    let sx = 416.0 / 1226.0;
    assert!((f.intrinsics.fx - 707.0912 * sx).abs() < 1e-9);
    assert!((f.intrinsics.cx - ((601.8873 + 0.5) * sx - 0.5)).abs() < 1e-9);
    assert!((f.intrinsics.cy - ((183.1104 + 0.5) * 128.0 / 370.0 - 0.5)).abs() < 1e-9);
}

#[test]
fn tum_pair_associates_depth_and_ground_truth_within_20ms() {
    let s = tum_pair();
    assert_eq!(s.len(), 2);
    assert_eq!(
        s.intrinsics(),
        Intrinsics {
            fx: 517.3,
            fy: 516.5,
            cx: 318.6,
            cy: 255.3
        }
    );
    assert!(s.notes().iter().any(|n| n.contains("not undistorted")));
    assert!((s.timestamp(0).unwrap() - 1305031102.175304).abs() < 1e-6);
    // rgb .175304 -> ground truth .1758 (closest, 0.5 ms away).
    let p = s.gt_pose(0).unwrap().unwrap();
    assert_eq!(p.t, [1.3405, 0.6266, 1.6575]);
    let d = s.gt_depth(0).unwrap().unwrap();
    assert_eq!((d.width, d.height), (640, 480));
    let valid: Vec<f32> = d.data.iter().copied().filter(|&v| v > 0.0).collect();
    let mean = valid.iter().sum::<f32>() / valid.len() as f32;
    assert!(
        valid.len() > 100_000 && mean > 0.5 && mean < 4.0,
        "depth in metres (5000 per metre), mean {mean}"
    );
}

#[test]
fn sevenscenes_reads_200_frames_with_rotations_on_so3() {
    let s = seven();
    assert_eq!(s.len(), 200);
    assert_eq!(s.native_size(), (640, 480));
    assert_eq!(s.intrinsics().fx, 525.0);
    assert_eq!(s.depth_intrinsics().fx, DEPTH_FOCAL);
    for p in s.gt_trajectory().unwrap() {
        let rtr = mat_mul(&transpose(&p.r), &p.r);
        let off = rtr
            .iter()
            .flatten()
            .zip(IDENTITY3.iter().flatten())
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        assert!(
            off < 1e-12 && (det(&p.r) - 1.0).abs() < 1e-12,
            "rotation not projected onto SO(3)"
        );
    }
    let d = s.gt_depth(0).unwrap().unwrap();
    assert!(
        d.data.iter().all(|&v| v == 0.0 || (v > 0.2 && v < 10.0)),
        "mm depth with 65535 invalid"
    );
}

#[test]
fn open_detects_each_layout() {
    let root = ovo_tests::shared_data();
    assert_eq!(
        datasets::open(&root.join("kitti-odometry/sequences/06"))
            .unwrap()
            .len(),
        51
    );
    assert_eq!(
        datasets::open(&root.join("tum/rgbd_dataset_freiburg1_xyz_pair"))
            .unwrap()
            .len(),
        2
    );
    assert_eq!(
        datasets::open(&root.join("7scenes/redkitchen/seq-000-199"))
            .unwrap()
            .len(),
        200
    );
    let err = datasets::open(&root.join("middlebury-motorcycle"))
        .err()
        .unwrap();
    assert!(format!("{err:#}").contains("not a KITTI"));
}

fn warp_check(s: &dyn Sequence, i: usize, j: usize, k_depth: Intrinsics) -> (f64, f64) {
    let a = s.frame(i, ColorMode::Gray, None).unwrap().image;
    let b = s.frame(j, ColorMode::Gray, None).unwrap().image;
    let d = s.gt_depth(i).unwrap().unwrap();
    let (pa, pb) = (
        s.gt_pose(i).unwrap().unwrap(),
        s.gt_pose(j).unwrap().unwrap(),
    );
    let t_b_a = pb.inverse().compose(&pa);
    let e = depth_pose_warp_error(&a, &b, &d, &k_depth, &s.intrinsics(), &t_b_a).unwrap();
    assert!(e.pixels > 50_000, "too few pixels warped: {}", e.pixels);
    (e.warped, e.identity)
}

#[test]
fn tum_ground_truth_warp_explains_the_second_frame() {
    let s = tum_pair();
    let (warped, identity) = warp_check(&s, 0, 1, s.intrinsics());
    // The inverted convention (T_c_w read as T_w_c) must do worse.
    let a = s.frame(0, ColorMode::Gray, None).unwrap().image;
    let b = s.frame(1, ColorMode::Gray, None).unwrap().image;
    let d = s.gt_depth(0).unwrap().unwrap();
    let (pa, pb) = (
        s.gt_pose(0).unwrap().unwrap(),
        s.gt_pose(1).unwrap().unwrap(),
    );
    let wrong = pb.compose(&pa.inverse());
    let ew = depth_pose_warp_error(&a, &b, &d, &s.intrinsics(), &s.intrinsics(), &wrong).unwrap();
    eprintln!(
        "TUM warp error {warped:.4}, no warp {identity:.4}, inverted convention {:.4}",
        ew.warped
    );
    assert!(
        warped < 0.6 * identity,
        "warp {warped} vs no warp {identity}"
    );
    assert!(
        warped < 0.8 * ew.warped,
        "warp {warped} vs inverted convention {}",
        ew.warped
    );
}

#[test]
fn sevenscenes_ground_truth_warp_explains_a_later_frame() {
    let s = seven();
    let (warped, identity) = warp_check(&s, 0, 10, s.depth_intrinsics());
    eprintln!("7-Scenes warp error {warped:.4}, no warp {identity:.4}");
    assert!(
        warped < 0.6 * identity,
        "warp {warped} vs no warp {identity}"
    );
}

#[test]
fn sevenscenes_colour_focal_525_fits_better_than_the_depth_cameras_585() {
    // Protects the documented choice of COLOR_FOCAL: with the depth camera's
    // poses and depth, projecting into the colour images with 525 px
    // explains a later frame better than with 585 px.
    let s = seven();
    let (i, j) = (50, 60);
    let a = s.frame(i, ColorMode::Gray, None).unwrap().image;
    let b = s.frame(j, ColorMode::Gray, None).unwrap().image;
    let d = s.gt_depth(i).unwrap().unwrap();
    let t = s
        .gt_pose(j)
        .unwrap()
        .unwrap()
        .inverse()
        .compose(&s.gt_pose(i).unwrap().unwrap());
    let err = |f: f64| {
        let k = Intrinsics {
            fx: f,
            fy: f,
            cx: 320.0,
            cy: 240.0,
        };
        depth_pose_warp_error(&a, &b, &d, &s.depth_intrinsics(), &k, &t)
            .unwrap()
            .warped
    };
    let (e525, e585) = (err(525.0), err(585.0));
    assert!(e525 < 0.9 * e585, "525 px: {e525}, 585 px: {e585}");
}

#[test]
fn tum_frames_come_as_u8_and_resized_f32_with_scaled_intrinsics() {
    let s = tum_pair();
    let raw = s.image_u8(1, ColorMode::Rgb).unwrap();
    assert_eq!((raw.width, raw.height, raw.channels), (640, 480, 3));
    let f = s.frame(1, ColorMode::Rgb, Some((256, 192))).unwrap();
    assert_eq!((f.image.width, f.image.height), (256, 192));
    assert!((f.intrinsics.fx - 517.3 * 0.4).abs() < 1e-9 && (f.intrinsics.cy - ((255.3 + 0.5) * 0.4 - 0.5)).abs() < 1e-9);
    // Resizing keeps the mean brightness (no scaling bug).
    let m_raw = raw.data.iter().map(|&v| v as f64 / 255.0).sum::<f64>() / raw.data.len() as f64;
    let m_res = f.image.data.iter().map(|&v| v as f64).sum::<f64>() / f.image.data.len() as f64;
    assert!((m_raw - m_res).abs() < 0.01, "{m_raw} vs {m_res}");
}
