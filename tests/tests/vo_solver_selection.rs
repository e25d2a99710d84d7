//! Solver selection and bad input of `ovo_core::vo::Odometry`, on an exact
//! synthetic scene: the camera inside a box-shaped room (convex, so no
//! occlusions), depth and forward/backward flow computed analytically for
//! any pose. Frame 0's camera frame is the world frame.

use ovo_core::geometry::camera::Pinhole;
use ovo_core::geometry::linalg::{self, Vec3};
use ovo_core::geometry::se3::{rotation_angle_deg, Se3};
use ovo_core::vo::{DepthPrior, Failure, FrameInputs, Odometry, OdometryConfig, Solver, Track, VoError};

const W: usize = 160;
const H: usize = 120;
const ROOM_MIN: Vec3 = [-3.0, -2.0, -4.0];
const ROOM_MAX: Vec3 = [3.0, 2.0, 6.0];

fn camera() -> Pinhole {
    Pinhole::new(120.0, 120.0, 79.5, 59.5).unwrap()
}

/// z-depth of every pixel of a camera at `pose` (T_w_c) inside the room.
fn depth(pose: &Se3) -> Vec<f32> {
    let cam = camera();
    let mut out = Vec::with_capacity(W * H);
    for y in 0..H {
        for x in 0..W {
            let n = cam.normalize([x as f64, y as f64]);
            let d = linalg::mat_vec(&pose.r, &[n[0], n[1], 1.0]);
            let mut s = f64::INFINITY;
            for a in 0..3 {
                if d[a] > 1e-12 {
                    s = s.min((ROOM_MAX[a] - pose.t[a]) / d[a]);
                } else if d[a] < -1e-12 {
                    s = s.min((ROOM_MIN[a] - pose.t[a]) / d[a]);
                }
            }
            out.push(s as f32);
        }
    }
    out
}

/// Flow from camera a to camera b (both T_w_c), from a's depth.
fn flow(a: &Se3, b: &Se3) -> Vec<f32> {
    let cam = camera();
    let da = depth(a);
    let b_from_a = b.inverse().compose(a);
    let mut out = vec![f32::NAN; 2 * W * H];
    for y in 0..H {
        for x in 0..W {
            let xa = cam.backproject([x as f64, y as f64], da[y * W + x] as f64);
            if let Some(q) = cam.project(&b_from_a.transform(&xa)) {
                out[2 * (y * W + x)] = (q[0] - x as f64) as f32;
                out[2 * (y * W + x) + 1] = (q[1] - y as f64) as f32;
            }
        }
    }
    out
}

fn sigma(d: &[f32]) -> Vec<f32> {
    d.iter().map(|v| 0.05 / v).collect()
}

struct Rig {
    memory: Vec<f32>,
    cfg: OdometryConfig,
}

impl Rig {
    fn new(cfg: OdometryConfig) -> Rig {
        Rig { memory: vec![0.0; Odometry::memory_len(&cfg).unwrap()], cfg }
    }
    fn odometry(&mut self) -> Box<Odometry<'_>> {
        Box::new(Odometry::new(&self.cfg, &mut self.memory).unwrap())
    }
}

fn config() -> OdometryConfig {
    OdometryConfig::new(W, H, camera())
}

/// Runs the odometry over `poses` (poses[0] is the start), handing each
/// frame's exact depth as its prior; returns the tracks.
fn run(odo: &mut Odometry<'_>, poses: &[Se3]) -> Vec<Track> {
    run_with_prior(odo, poses, depth)
}

/// [`run`] with `prior(pose)` as each frame's depth prior.
fn run_with_prior(odo: &mut Odometry<'_>, poses: &[Se3], prior: impl Fn(&Se3) -> Vec<f32>) -> Vec<Track> {
    let d0 = prior(&poses[0]);
    let mut tracks = vec![odo.start(DepthPrior { depth: &d0, sigma: &sigma(&d0) }, poses[0]).unwrap()];
    let mut key = poses[0];
    for p in &poses[1..] {
        let (fwd, bwd) = (flow(&key, p), flow(p, &key));
        let d = prior(p);
        let s = sigma(&d);
        let t = odo.track(&FrameInputs { flow_fwd: &fwd, flow_bwd: &bwd, depth_prior: Some(DepthPrior { depth: &d, sigma: &s }) }).unwrap();
        if t.keyframe {
            key = *p;
        }
        tracks.push(t);
    }
    tracks
}

fn translating(frames: usize) -> Vec<Se3> {
    (0..frames).map(|i| Se3::exp(&[0.12 * i as f64, 0.01 * i as f64, 0.1 * i as f64, 0.0, 0.008 * i as f64, 0.001 * i as f64])).collect()
}

fn rotating(frames: usize) -> Vec<Se3> {
    (0..frames).map(|i| Se3::exp(&[0.0, 0.0, 0.0, 0.003 * i as f64, 0.025 * i as f64, 0.0])).collect()
}

fn position_error(a: &Se3, b: &Se3) -> f64 {
    linalg::norm(&linalg::sub(&a.t, &b.t))
}

#[test]
fn translating_camera_uses_the_essential_matrix_with_metric_scale() {
    let mut rig = Rig::new(config());
    let mut odo = rig.odometry();
    let poses = translating(16);
    let tracks = run(&mut odo, &poses);
    for (t, p) in tracks.iter().zip(&poses) {
        assert!(position_error(&t.pose, p) < 0.01, "frame {}: {:?} vs {:?} ({:?})", t.frame, t.pose.t, p.t, t.solver);
        assert!(rotation_angle_deg(&t.pose.r, &p.r) < 0.05, "frame {}", t.frame);
        assert!(t.solver != Solver::Fallback && !t.rotation_only, "frame {}: {t:?}", t.frame);
    }
    let essential = tracks.iter().filter(|t| t.solver == Solver::Essential).count();
    assert!(essential >= 10, "{essential} essential frames");
    assert!(tracks.iter().skip(1).any(|t| t.keyframe), "no keyframe in 16 frames of > 30 px flow");
    assert!(tracks.iter().any(|t| t.filter.updated > 0), "the depth filter was never updated");
}

#[test]
fn pure_rotation_is_flagged_and_keeps_the_camera_in_place() {
    let mut rig = Rig::new(config());
    let mut odo = rig.odometry();
    let poses = rotating(10);
    let tracks = run(&mut odo, &poses);
    let moving: Vec<_> = tracks.iter().filter(|t| t.mean_flow_px > 3.0).collect();
    assert!(moving.len() >= 6);
    for t in &moving {
        assert!(t.rotation_only, "frame {}: not flagged ({:?})", t.frame, t);
        assert!(matches!(t.solver, Solver::Pnp | Solver::RotationOnly), "frame {}: {:?}", t.frame, t.solver);
        assert_eq!(t.two_view_failure, Some(Failure::RotationOnly));
    }
    for (t, p) in tracks.iter().zip(&poses) {
        assert!(linalg::norm(&t.pose.t) < 0.01, "frame {}: translation {:?} during pure rotation", t.frame, t.pose.t);
        assert!(rotation_angle_deg(&t.pose.r, &p.r) < 0.1, "frame {}", t.frame);
    }
}

#[test]
fn injected_two_view_failure_falls_back_to_pnp() {
    let mut cfg = config();
    cfg.force_pnp = true;
    let mut rig = Rig::new(cfg);
    let mut odo = rig.odometry();
    let poses = translating(10);
    let tracks = run(&mut odo, &poses);
    for (t, p) in tracks.iter().zip(&poses).skip(1) {
        assert_eq!(t.solver, Solver::Pnp, "frame {}", t.frame);
        assert!(matches!(t.two_view_failure, Some(Failure::Disabled) | Some(Failure::Selection(_))), "{:?}", t.two_view_failure);
        assert!(position_error(&t.pose, p) < 0.01, "frame {}", t.frame);
    }
}

fn finite(p: &Se3) -> bool {
    p.t.iter().chain(p.r.iter().flatten()).all(|v| v.is_finite())
}

#[test]
fn nan_flow_gives_a_flagged_constant_velocity_pose_and_relocalises() {
    let mut rig = Rig::new(config());
    let mut odo = rig.odometry();
    let poses = translating(4);
    let tracks = run(&mut odo, &poses[..3]);
    let nan = vec![f32::NAN; 2 * W * H];
    let t = odo.track(&FrameInputs { flow_fwd: &nan, flow_bwd: &nan, depth_prior: None }).unwrap();
    assert_eq!(t.solver, Solver::Fallback);
    assert!(matches!(t.two_view_failure, Some(Failure::Selection(_))) && matches!(t.pnp_failure, Some(Failure::Selection(_))));
    // Constant velocity: the last motion once more.
    let (a, b) = (tracks[1].pose, tracks[2].pose);
    let expect = b.compose(&a.inverse().compose(&b));
    assert!(finite(&t.pose) && position_error(&t.pose, &expect) < 1e-9);
    // Infinite values are not selected either; after `rekey_after_failures`
    // fallbacks the frame is made a keyframe, waiting for its prior.
    let inf = vec![f32::INFINITY; 2 * W * H];
    let t2 = odo.track(&FrameInputs { flow_fwd: &inf, flow_bwd: &inf, depth_prior: None }).unwrap();
    assert_eq!(t2.solver, Solver::Fallback);
    let t3 = odo.track(&FrameInputs { flow_fwd: &nan, flow_bwd: &inf, depth_prior: None }).unwrap();
    assert!(t3.keyframe && finite(&t3.pose));
    assert_eq!(odo.track(&FrameInputs { flow_fwd: &nan, flow_bwd: &nan, depth_prior: None }).err(), Some(VoError::KeyframePriorMissing));
    let d = depth(&poses[3]);
    odo.set_keyframe_prior(DepthPrior { depth: &d, sigma: &sigma(&d) }).unwrap();
    assert_eq!(odo.set_keyframe_prior(DepthPrior { depth: &d, sigma: &sigma(&d) }).err(), Some(VoError::NoPendingKeyframe));
}

#[test]
fn zero_and_uniform_flow_give_finite_poses() {
    let mut rig = Rig::new(config());
    let mut odo = rig.odometry();
    let poses = translating(3);
    run(&mut odo, &poses);
    // A camera at rest: no flow at all.
    let zero = vec![0.0f32; 2 * W * H];
    let t = odo.track(&FrameInputs { flow_fwd: &zero, flow_bwd: &zero, depth_prior: None }).unwrap();
    assert!(finite(&t.pose) && t.solver != Solver::Essential, "{t:?}");
    // The same 5-px shift everywhere: consistent, but no rigid motion of
    // this room explains it well; whatever the solver, the pose is finite.
    let mut fwd = vec![0.0f32; 2 * W * H];
    let mut bwd = vec![0.0f32; 2 * W * H];
    for i in 0..W * H {
        fwd[2 * i] = 5.0;
        bwd[2 * i] = -5.0;
    }
    let t = odo.track(&FrameInputs { flow_fwd: &fwd, flow_bwd: &bwd, depth_prior: None }).unwrap();
    assert!(finite(&t.pose), "{t:?}");
}

#[test]
fn wrong_sizes_and_bad_priors_are_errors_that_change_nothing() {
    let mut rig = Rig::new(config());
    let mut odo = rig.odometry();
    let zero = vec![0.0f32; 2 * W * H];
    assert_eq!(odo.track(&FrameInputs { flow_fwd: &zero, flow_bwd: &zero, depth_prior: None }).err(), Some(VoError::NotStarted));
    let poses = translating(4);
    let mut d0 = depth(&poses[0]);
    let s0 = sigma(&d0);
    d0[7] = f32::NAN;
    assert_eq!(odo.start(DepthPrior { depth: &d0, sigma: &s0 }, Se3::IDENTITY).err(), Some(VoError::BadPrior { index: 7 }));
    assert!(matches!(odo.start(DepthPrior { depth: &d0[1..], sigma: &s0 }, Se3::IDENTITY), Err(VoError::LengthMismatch { .. })));
    let tracks = run(&mut odo, &poses[..3]);
    let short = vec![0.0f32; 2 * W * H - 2];
    assert_eq!(
        odo.track(&FrameInputs { flow_fwd: &short, flow_bwd: &zero, depth_prior: None }).err(),
        Some(VoError::LengthMismatch { expected: 2 * W * H, got: 2 * W * H - 2 })
    );
    assert!(odo.track(&FrameInputs { flow_fwd: &[], flow_bwd: &[], depth_prior: None }).is_err());
    let neg = vec![-1.0f32; W * H];
    let (fwd, bwd) = (flow(&poses[0], &poses[3]), flow(&poses[3], &poses[0]));
    let bad = FrameInputs { flow_fwd: &fwd, flow_bwd: &bwd, depth_prior: Some(DepthPrior { depth: &neg, sigma: &neg }) };
    assert_eq!(odo.track(&bad).err(), Some(VoError::BadPrior { index: 0 }));
    // Nothing changed: the next good frame tracks from frame 2's state.
    let t = odo.track(&FrameInputs { flow_fwd: &fwd, flow_bwd: &bwd, depth_prior: None }).unwrap();
    assert_eq!(t.frame, tracks.len() as u64);
    assert!(position_error(&t.pose, &poses[3]) < 0.01, "{t:?}");
}

#[test]
fn bad_configs_and_short_memory_are_errors() {
    let mut cfg = config();
    cfg.selection.total = 5000;
    assert_eq!(Odometry::memory_len(&cfg).err(), Some(VoError::BadConfig));
    let mut cfg = config();
    cfg.essential_threshold_px = f64::NAN;
    assert_eq!(Odometry::memory_len(&cfg).err(), Some(VoError::BadConfig));
    let cfg = config();
    let mut mem = vec![0.0f32; 10];
    assert!(matches!(Odometry::new(&cfg, &mut mem), Err(VoError::MemoryTooSmall { got: 10, .. })));
}

/// Each frame's step length over the true one, frames 1.. (`tracks[i]` and
/// `poses[i]`, T_w_c).
fn step_ratios(tracks: &[Track], poses: &[Se3]) -> Vec<f64> {
    (1..tracks.len())
        .map(|i| position_error(&tracks[i].pose, &tracks[i - 1].pose) / position_error(&poses[i], &poses[i - 1]))
        .collect()
}

/// Runs the odometry over `poses` with a depth prior whose error depends on
/// the depth, `d^0.4` (near points too far, far points too near, as
/// DepthNet's street-trained depth is on real KITTI images): no single
/// factor makes it right, so a scale measured against it depends on which
/// points a frame happens to see.
fn run_compressed_prior(odo: &mut Odometry<'_>, poses: &[Se3]) -> Vec<Track> {
    run_with_prior(odo, poses, |p| depth(p).iter().map(|d| d.powf(0.4)).collect())
}

/// The regression behind `chain_scale` (KITTI 06 stepped backwards on 17
/// of 50 frames): with a depth prior that is wrong by a depth-dependent
/// factor, the keyframe scale changes from frame to frame and from
/// keyframe to keyframe, while the chain (each frame scaled against the
/// last one's triangulations, carried into each new keyframe) keeps the
/// first frame's scale to the end.
#[test]
fn a_depth_dependent_prior_error_does_not_make_the_chained_scale_swing() {
    let poses = translating(16);
    let spread = |r: &[f64]| {
        let (lo, hi) = r.iter().fold((f64::INFINITY, 0.0f64), |(lo, hi), v| (lo.min(*v), hi.max(*v)));
        hi / lo
    };
    let mut cfg = config();
    cfg.chain_scale = true;
    cfg.chain_across_keyframes = true;
    cfg.scale_median = true;
    let mut rig = Rig::new(cfg);
    let chained = run_compressed_prior(&mut rig.odometry(), &poses);
    let mut rig = Rig::new(config());
    let keyframe = run_compressed_prior(&mut rig.odometry(), &poses);
    for t in chained.iter().skip(1).chain(keyframe.iter().skip(1)) {
        assert!(matches!(t.solver, Solver::Essential | Solver::Pnp), "frame {}: {t:?}", t.frame);
    }
    assert!(chained.iter().skip(1).any(|t| t.keyframe), "the chain must cross a keyframe here");
    assert!(chained.iter().filter(|t| t.scale_chained).count() >= 10, "{:?}", chained.iter().map(|t| t.scale_chained).collect::<Vec<_>>());
    let (c, k) = (step_ratios(&chained, &poses), step_ratios(&keyframe, &poses));
    println!("step ratio max/min: chained {:.4}, keyframe {:.4}", spread(&c), spread(&k));
    assert!(spread(&c) < 1.01, "chained step ratios {c:?}");
    assert!(spread(&k) > 1.1, "keyframe step ratios {k:?}: the prior's error did not show; the test proves nothing");
}

/// The 2D-2D solver's essential runs and homography run as tasks on the
/// odometry's executor (issue 12): on 2 and 3 threads, and with more runs
/// than are solved side by side at once (7), every track is the sequential
/// one to the bit, on a translating and a rotating camera.
#[test]
fn ransac_runs_on_threads_give_the_sequential_tracks() {
    let mut cfg = config();
    cfg.essential_runs = 7;
    for poses in [translating(10), rotating(8)] {
        let mut rig = Rig::new(cfg);
        let want = run(&mut rig.odometry(), &poses);
        for threads in [2, 3] {
            let pool = ovo::pool::ThreadPool::for_kernels(threads).unwrap();
            let mut rig = Rig::new(cfg);
            let mut odo = Box::new(Odometry::new(&rig.cfg, &mut rig.memory).unwrap());
            odo.set_executor(&pool);
            let got = run(&mut odo, &poses);
            assert_eq!(format!("{got:?}"), format!("{want:?}"), "{threads} threads");
        }
    }
}
