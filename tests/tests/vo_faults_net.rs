//! Faults that only the networks see: black, saturated and exposure-jumped
//! images (and an unreadable one) reach FlowNet, DepthNet and online
//! adaptation. On the bundled held-out street sequence at 128x416 with the
//! shipped FlowNet: no panic, every frame reported with a finite pose, the
//! unreadable frame skipped and no other, and every adaptation step either
//! taken or refused as non-finite (never a NaN in the weights: a refused
//! step leaves them bit for bit). With ORACLE flow for tracking (`--flow gt
//! --depth net`) the networks still run and adapt on the faulty images,
//! and tracking is measured on every readable frame.
//!
//! Tracking on FlowNet alone is not asserted: with today's weights most
//! frames fall back even without faults (issues 10 and 11).

use ovo::cli::run::{run_net_on, AdaptOutcome, NetOptions, NetRunOutput, SceneArg};
use ovo::cli::run_log::FrameStatus;
use ovo::datasets;
use ovo_core::vo::Solver;
use ovo_tests::faults::{Fault, Faulty};

const FRAMES: usize = 14;

fn faulty() -> Faulty {
    let dir = ovo_tests::fixtures().join("sequences").join("street-heldout-901");
    let base = datasets::open(&dir).unwrap();
    let mut faults = vec![(3, Fault::Black), (4, Fault::Black), (6, Fault::Saturated), (7, Fault::Unreadable)];
    faults.extend((9..FRAMES).map(|i| (i, Fault::Gain(2.0))));
    Faulty::new(base, "images", &(0..FRAMES).collect::<Vec<_>>(), &faults).unwrap()
}

fn run(oracle_flow: bool) -> NetRunOutput {
    let mut o = NetOptions::new((128, 416), 8);
    o.flow_weights = Some(ovo_tests::fixtures().join("weights/flownet-street.safetensors"));
    o.scene = SceneArg::Outdoor;
    o.oracle_flow = oracle_flow;
    std::thread::scope(|s| {
        std::thread::Builder::new()
            .stack_size(256 << 20)
            .spawn_scoped(s, || {
                let seq = faulty();
                run_net_on(&seq, &o, None, None).unwrap_or_else(|e| panic!("{e:#}"))
            })
            .unwrap()
            .join()
            .unwrap()
    })
}

fn check_common(out: &NetRunOutput, what: &str) {
    assert_eq!(out.run.poses.len(), FRAMES, "{what}: every frame reported");
    assert!(out.run.poses.iter().all(|p| p.is_finite()), "{what}: a pose is not finite");
    for (i, st) in out.run.statuses.iter().enumerate() {
        assert_eq!(*st == FrameStatus::Skipped, i == 7, "{what}: frame {i} is {st:?}: {}", out.run.notes[i]);
    }
    assert!(out.run.notes[7].contains("unreadable-frame-7"), "{}", out.run.notes[7]);
    for (i, a) in out.adapt.iter().enumerate() {
        if let AdaptOutcome::Ran(r, _) = a {
            assert!(r.loss[..r.steps].iter().all(|l| l.is_finite()), "{what}: frame {i}: a step was taken on a non-finite loss");
        }
    }
    let solvers: Vec<&str> = out.run.tracks.iter().map(|t| t.solver.name()).collect();
    let adapted = out.adapt.iter().filter(|a| matches!(a, AdaptOutcome::Ran(r, _) if r.steps > 0)).count();
    println!("{what}: solvers {solvers:?}; {adapted} frames adapted; non-finite flow values per frame {:?}", out.flow_non_finite);
}

#[test]
fn black_saturated_and_exposure_jumped_frames_leave_finite_poses_and_weights() {
    let net = run(false);
    check_common(&net, "FlowNet tracking");
    let oracle = run(true);
    check_common(&oracle, "ORACLE flow tracking");
    // With exact flow every readable frame is measured, faulty image or not:
    // what the networks make of the images cannot break the back end.
    for (i, t) in oracle.run.tracks.iter().enumerate().skip(1) {
        if i != 7 {
            assert!(matches!(t.solver, Solver::Essential | Solver::Pnp), "frame {i}: {:?}", t.solver);
        }
    }
    assert!(oracle.adapt.iter().any(|a| matches!(a, AdaptOutcome::Ran(r, _) if r.steps > 0)), "adaptation ran");
    assert_ne!(oracle.weights_hash_start, oracle.weights_hash_end);
}
