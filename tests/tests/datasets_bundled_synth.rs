//! The sequences `ovo-synth` rendered into `fixtures/sequences/` load
//! through the ordinary KITTI and TUM loaders unchanged (`datasets::open`
//! detects the layout), with the intrinsics the renderer wrote, a pose,
//! depth and flow (forward and backward) for every frame, and ground truth
//! that explains the images: warping with depth + pose, or with either
//! flow, beats no warp.

use ovo::datasets::consistency::{depth_pose_warp_error, flow_warp_error};
use ovo::datasets::{self, ColorMode, Intrinsics, Sequence};


fn open(name: &str) -> Box<dyn Sequence> {
    let dir = ovo_tests::fixtures().join("sequences").join(name);
    datasets::open(&dir).unwrap_or_else(|e| panic!("{}: {e:#}", dir.display()))
}

fn assert_intrinsics(got: Intrinsics, want: [f64; 4]) {
    let got = [got.fx, got.fy, got.cx, got.cy];
    for (g, w) in got.iter().zip(want) {
        assert!((g - w).abs() < 1e-9 * w.abs(), "intrinsics {got:?}, file says {want:?}");
    }
}

/// Every frame has pose and depth, every frame but the last has flow, and
/// consecutive frames are explained by both kinds of ground truth.
fn check_ground_truth(s: &dyn Sequence) {
    assert_eq!(s.len(), 20, "{}: frame count", s.name());
    for i in 0..s.len() {
        assert!(s.gt_pose(i).unwrap().is_some(), "frame {i}: no pose");
        let d = s.gt_depth(i).unwrap().expect("depth");
        assert_eq!((d.width, d.height), s.native_size());
        let flow = s.gt_flow(i).unwrap();
        assert_eq!(flow.is_some(), i + 1 < s.len(), "frame {i}: flow presence");
        let back = s.gt_flow_back(i).unwrap();
        assert_eq!(back.is_some(), i > 0, "frame {i}: backward flow presence");
    }
    for i in [0, 9, 18] {
        let a = s.frame(i, ColorMode::Gray, None).unwrap().image;
        let b = s.frame(i + 1, ColorMode::Gray, None).unwrap().image;
        let flow = s.gt_flow(i).unwrap().unwrap();
        let e = flow_warp_error(&a, &b, &flow).unwrap();
        assert!(e.warped < 0.6 * e.identity, "{} frame {i}: flow warp {e:?}", s.name());
        // The backward flow of frame i + 1 explains frame i from it, and the
        // forward flow read as backward does not.
        let back = s.gt_flow_back(i + 1).unwrap().unwrap();
        let e = flow_warp_error(&b, &a, &back).unwrap();
        assert!(e.warped < 0.6 * e.identity, "{} frame {}: backward flow warp {e:?}", s.name(), i + 1);
        let swapped = s.gt_flow(i + 1).map(|f| f.map(|f| flow_warp_error(&b, &a, &f).unwrap().warped)).unwrap();
        if let Some(w) = swapped {
            assert!(e.warped < w, "{} frame {}: backward flow no better than the forward one", s.name(), i + 1);
        }
        let d = s.gt_depth(i).unwrap().unwrap();
        let (pa, pb) = (s.gt_pose(i).unwrap().unwrap(), s.gt_pose(i + 1).unwrap().unwrap());
        let t_b_a = pb.inverse().compose(&pa);
        let k = s.intrinsics();
        let e = depth_pose_warp_error(&a, &b, &d, &k, &k, &t_b_a).unwrap();
        assert!(e.warped < 0.6 * e.identity, "{} frame {i}: depth+pose warp {e:?}", s.name());
        // The inverse convention (T_c_w read as T_w_c) must not explain it.
        let wrong = pb.compose(&pa.inverse());
        let ew = depth_pose_warp_error(&a, &b, &d, &k, &k, &wrong).unwrap();
        assert!(e.warped < ew.warped, "{} frame {i}: convention not distinguished", s.name());
    }
}

#[test]
fn street_sequence_loads_through_the_kitti_loader() {
    let s = open("street-kitti");
    let p2: Vec<f64> = std::fs::read_to_string(ovo_tests::fixtures().join("sequences/street-kitti/calib.txt"))
        .unwrap()
        .lines()
        .find_map(|l| l.strip_prefix("P2:").map(|r| r.split_whitespace().map(|v| v.parse().unwrap()).collect()))
        .unwrap();
    assert_intrinsics(s.intrinsics(), [p2[0], p2[5], p2[2], p2[6]]);
    assert_eq!(s.native_size(), (208, 64));
    // KITTI convention: the first camera defines the world frame.
    assert_eq!(s.gt_pose(0).unwrap().unwrap(), ovo::eval::se3::Pose::IDENTITY);
    check_ground_truth(&*s);
}

#[test]
fn indoor_sequence_loads_through_the_tum_loader() {
    let s = open("indoor-tum");
    let k: Vec<f64> = std::fs::read_to_string(ovo_tests::fixtures().join("sequences/indoor-tum/intrinsics.txt"))
        .unwrap()
        .split_whitespace()
        .map(|v| v.parse().unwrap())
        .collect();
    assert_intrinsics(s.intrinsics(), [k[0], k[1], k[2], k[3]]);
    assert_eq!(s.native_size(), (128, 96));
    check_ground_truth(&*s);
}

#[test]
fn resizing_a_synthetic_frame_scales_its_intrinsics() {
    let s = open("street-kitti");
    let f = s.frame(3, ColorMode::Rgb, Some((104, 32))).unwrap();
    assert_eq!((f.image.width, f.image.height), (104, 32));
    let want = s.intrinsics().resized((208, 64), (104, 32));
    assert_intrinsics(f.intrinsics, [want.fx, want.fy, want.cx, want.cy]);
}
