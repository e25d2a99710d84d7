//! `Odometry::track` allocates nothing: every frame of the bundled
//! indoor sequence (2D-2D, PnP, rotation-only flagging, a keyframe switch
//! with its filter re-initialisation, and a NaN-flow fallback) runs inside
//! a counting global allocator's window. Inputs (oracle flow and priors)
//! are built before the window; the first pass without counting finds the
//! keyframes the inputs must be built against (the run is deterministic).

use ovo::cli::run::{run_oracle, RunOptions};
use ovo::datasets;
use ovo::vo_inputs::{depth_prior, rigid_flow, DepthRange, DepthSource};
use ovo_core::geometry::camera::Pinhole;
use ovo_core::geometry::se3::Se3;
use ovo_core::vo::{DepthPrior, FrameInputs, Odometry, OdometryConfig, Solver};

#[path = "../../tests/src/counting_alloc.rs"]
mod counting_alloc;
use counting_alloc::{allocations_during, CountingAllocator};

#[global_allocator]
static ALLOCATOR: CountingAllocator = CountingAllocator;


#[test]
fn tracking_allocates_nothing() {
    let dir = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../fixtures/sequences/indoor-tum");
    let seq = datasets::open(&dir).expect("indoor fixture");
    let source = DepthSource::GtNoisy { amplitude: 0.1, global_scale: 1.5, seed: 0 };
    let range = DepthRange { min_depth: 0.1, max_depth: 10.0 };
    let opts = RunOptions { frames: None, depth: source, range: Some(range), seed: 0, force_pnp: false, fb_threshold: 0.1, strict: true, front_end: ovo::cli::run::FrontEnd::Oracle, filter_patch_radius: 1 };
    let reference = run_oracle(seq.as_ref(), &opts).expect("reference run");
    let n = seq.len();
    // Inputs per frame against the keyframe the reference run used.
    let k = seq.intrinsics();
    let mut inputs = Vec::new();
    for t in 1..n {
        let key = reference.tracks[t].reference_keyframe as usize;
        let (pk, pt) = (seq.gt_pose(key).unwrap().unwrap(), seq.gt_pose(t).unwrap().unwrap());
        let t_t_k = pt.inverse().compose(&pk);
        let fwd = rigid_flow(&seq.gt_depth(key).unwrap().unwrap(), &k, &t_t_k).unwrap();
        let bwd = rigid_flow(&seq.gt_depth(t).unwrap().unwrap(), &k, &t_t_k.inverse()).unwrap();
        let prior = depth_prior(&seq.gt_depth(t).unwrap().unwrap(), source, range, t).unwrap();
        inputs.push((fwd, bwd, prior));
    }
    let nan = vec![f32::NAN; inputs[0].0.len()];
    let (w, h) = seq.native_size();
    let cfg = OdometryConfig::new(w, h, Pinhole::new(k.fx, k.fy, k.cx, k.cy).unwrap());
    let mut memory = vec![0.0f32; Odometry::memory_len(&cfg).unwrap()];
    let mut odo = Box::new(Odometry::new(&cfg, &mut memory).unwrap());
    let (d0, s0) = depth_prior(&seq.gt_depth(0).unwrap().unwrap(), source, range, 0).unwrap();
    odo.start(DepthPrior { depth: &d0, sigma: &s0 }, Se3::IDENTITY).unwrap();
    let mut tracks = Vec::with_capacity(n + 1);

    assert_eq!(allocations_during(|| drop(std::hint::black_box(vec![1u8; 16]))), 1);
    let count = allocations_during(|| {
        for (fwd, bwd, (d, s)) in &inputs {
            let prior = Some(DepthPrior { depth: d, sigma: s });
            match odo.track(&FrameInputs { flow_fwd: fwd, flow_bwd: bwd, depth_prior: prior }) {
                Ok(t) => tracks.push(t),
                Err(_) => return,
            }
        }
        if let Ok(t) = odo.track(&FrameInputs { flow_fwd: &nan, flow_bwd: &nan, depth_prior: None }) {
            tracks.push(t);
        }
    });
    assert_eq!(tracks.len(), n, "every frame tracked");
    assert_eq!(count, 0, "{count} allocations while tracking {} frames", tracks.len());
    // The window covered every path: the same solvers as the reference run.
    for (a, b) in tracks.iter().zip(&reference.tracks[1..]) {
        assert_eq!((a.solver, a.keyframe), (b.solver, b.keyframe), "frame {}", a.frame);
    }
    for s in [Solver::Essential, Solver::Pnp, Solver::Fallback] {
        assert!(tracks.iter().any(|t| t.solver == s), "no {s:?} frame in the window");
    }
    assert!(tracks.iter().any(|t| t.keyframe) && tracks.iter().any(|t| t.rotation_only));
}
