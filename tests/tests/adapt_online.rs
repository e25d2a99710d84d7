//! Online adaptation (`ovo_core::vo::adapt`) and `ovo run --flow net
//! --depth net` on the bundled indoor sequence at 64x96 with 2-3 GRU
//! iterations: the loss of a fixed frame pair goes down after a few Adam
//! steps, adaptation off leaves the weights bit-identical, equal seeds give
//! equal bits, NaN network outputs skip the step and keep the pose finite,
//! and a bad weights file is an error that names the tensor.

use ovo::cli::run::{run, run_net, AdaptOutcome, NetOptions, SceneArg};
use ovo::datasets::{self, ColorMode, Sequence};
use ovo::vo_inputs::{planar_rgb, relative_pose_f32, to_core};
use ovo_core::geometry::camera::Pinhole;
use ovo_core::nn::depthnet::DepthNetConfig;
use ovo_core::nn::flownet::FlowNetConfig;
use ovo_core::refine::photometric::Camera;
use ovo_core::tape::liveness::PlanBuf;
use ovo_core::vo::adapt::{AdaptConfig, NetFrontEnd, Skip};
use ovo_core::vo::{DepthPrior, FrameInputs, Odometry, OdometryConfig, Solver};

const N: usize = 2048;
const H: usize = 64;
const W: usize = 96;

fn indoor() -> std::path::PathBuf {
    ovo_tests::fixtures().join("sequences/indoor-tum")
}

/// The front end keeps its tape nodes inline: run on a roomy stack.
fn big_stack<T: Send>(f: impl FnOnce() -> T + Send) -> T {
    std::thread::scope(|s| std::thread::Builder::new().stack_size(64 << 20).spawn_scoped(s, f).unwrap().join().unwrap())
}

fn image(seq: &dyn Sequence, i: usize) -> Vec<f32> {
    let f = seq.frame(i, ColorMode::Rgb, Some((W, H))).unwrap();
    let mut v = vec![0.0; 3 * W * H];
    planar_rgb(&f.image, &mut v).unwrap();
    v
}

fn config(seq: &dyn Sequence, iters: usize) -> AdaptConfig {
    let k = seq.intrinsics().resized(seq.native_size(), (W, H));
    let mut d = DepthNetConfig::new(H, W, 0.5);
    d.max_depth = 10.0;
    AdaptConfig::new(FlowNetConfig::small(H, W, iters), d, Camera { fx: k.fx as f32, fy: k.fy as f32, cx: k.cx as f32, cy: k.cy as f32 })
}

/// Ground-truth inverse depth at the network size (nearest native pixel).
fn gt_inv_depth(seq: &dyn Sequence, i: usize) -> Vec<f32> {
    let d = seq.gt_depth(i).unwrap().unwrap();
    let (nw, nh) = seq.native_size();
    let mut out = vec![0.0; W * H];
    for y in 0..H {
        for x in 0..W {
            let sx = (((x as f64 + 0.5) * nw as f64 / W as f64) as usize).min(nw - 1);
            let sy = (((y as f64 + 0.5) * nh as f64 / H as f64) as usize).min(nh - 1);
            let z = d.data[sy * nw + sx];
            out[y * W + x] = if z > 0.0 { 1.0 / z } else { 0.0 };
        }
    }
    out
}

/// Front end on frames (0, 4) of the indoor sequence with ground-truth
/// targets; returns the loss before, the adaptation report, the loss after
/// and the weights hash before and after.
fn adapt_fixed_pair(steps: usize, gn_iterations: usize) -> (f32, ovo_core::vo::adapt::AdaptReport, f32, u64, u64) {
    let seq = datasets::open(&indoor()).unwrap();
    let mut cfg = config(seq.as_ref(), 3);
    cfg.gn_iterations = gn_iterations;
    let mut plans = vec![PlanBuf::default(); NetFrontEnd::<N>::plan_len(&cfg).unwrap()];
    let mut mem = vec![0.0f32; NetFrontEnd::<N>::memory_len(&cfg, &mut plans).unwrap()];
    let mut fe = Box::new(NetFrontEnd::<N>::new(&cfg, &mut mem, &mut plans, 7).unwrap());
    let (b, n, high) = fe.budget();
    assert!(high <= b && high > 0 && n <= N, "rehearsal used {high} of {b} f32, {n} of {N} nodes");
    fe.set_keyframe(&image(seq.as_ref(), 0)).unwrap();
    fe.flow(&image(seq.as_ref(), 4)).unwrap();
    let (p0, p4) = (seq.gt_pose(0).unwrap().unwrap(), seq.gt_pose(4).unwrap().unwrap());
    let pose = relative_pose_f32(&to_core(&p4), &to_core(&p0));
    let tr = fe.set_targets(&gt_inv_depth(seq.as_ref(), 0), &pose).unwrap();
    assert!(tr.flow_valid > W * H / 2, "rigid flow defined on {} pixels", tr.flow_valid);
    assert_eq!(tr.gauss_newton, gn_iterations > 0, "{tr:?}");
    let before = fe.loss().unwrap();
    let h0 = fe.weights_hash();
    let rep = fe.adapt(steps).unwrap();
    let after = fe.loss().unwrap();
    (before.total, rep, after.total, h0, fe.weights_hash())
}

#[test]
fn online_loss_on_a_fixed_pair_decreases_after_adaptation_steps_and_is_reproducible() {
    let (before, rep, after, h0, h1) = big_stack(|| adapt_fixed_pair(4, 0));
    assert_eq!((rep.steps, rep.attempted, rep.skipped), (4, 4, None));
    assert!(before.is_finite() && after.is_finite());
    // The first step's loss is the loss of the untouched weights, bit for bit.
    assert_eq!(rep.loss[0].to_bits(), before.to_bits());
    eprintln!("online loss on frames (0, 4): {before} -> {after} after 4 Adam steps (per step {:?})", &rep.loss[..4]);
    assert!(after < before, "online loss {before} -> {after} after 4 Adam steps");
    assert_ne!(h0, h1, "Adam changed no weight");
    // Same seed, same inputs: the same bits again.
    let (b2, rep2, a2, h0b, h1b) = big_stack(|| adapt_fixed_pair(4, 0));
    assert_eq!((b2.to_bits(), a2.to_bits(), h0b, h1b), (before.to_bits(), after.to_bits(), h0, h1));
    assert_eq!(rep2.loss.map(f32::to_bits), rep.loss.map(f32::to_bits));
}

#[test]
fn gauss_newton_refined_targets_are_finite_and_the_loss_still_decreases() {
    let (before, rep, after, _, _) = big_stack(|| adapt_fixed_pair(3, 3));
    eprintln!("with 3 Gauss-Newton iterations: online loss {before} -> {after} ({:?})", &rep.loss[..3]);
    assert_eq!((rep.steps, rep.skipped), (3, None));
    assert!(after < before, "online loss {before} -> {after}");
}

#[test]
fn nan_network_output_skips_the_adaptation_step_and_keeps_the_pose_finite() {
    big_stack(|| {
        let seq = datasets::open(&indoor()).unwrap();
        let cfg = config(seq.as_ref(), 2);
        let mut plans = vec![PlanBuf::default(); NetFrontEnd::<N>::plan_len(&cfg).unwrap()];
        let mut mem = vec![0.0f32; NetFrontEnd::<N>::memory_len(&cfg, &mut plans).unwrap()];
        let mut fe = Box::new(NetFrontEnd::<N>::new(&cfg, &mut mem, &mut plans, 3).unwrap());
        // Poison FlowNet's last flow-head bias: every flow value becomes NaN.
        {
            let (tape, freg) = fe.flow_tape_and_registry();
            let e = freg.find("update_block.flow_head.conv2.bias").expect("tensor registered");
            tape.value_mut(e.id).unwrap().fill(f32::NAN);
        }
        let k = seq.intrinsics().resized(seq.native_size(), (W, H));
        let ocfg = OdometryConfig::new(W, H, Pinhole::new(k.fx, k.fy, k.cx, k.cy).unwrap());
        let mut omem = vec![0.0f32; Odometry::memory_len(&ocfg).unwrap()];
        let mut odo = Box::new(Odometry::new(&ocfg, &mut omem).unwrap());
        fe.set_keyframe(&image(seq.as_ref(), 0)).unwrap();
        odo.start(DepthPrior { depth: fe.depth(), sigma: fe.sigma() }, ovo_core::geometry::se3::Se3::IDENTITY).unwrap();
        let fr = fe.flow(&image(seq.as_ref(), 2)).unwrap();
        assert_eq!(fr.non_finite, 4 * W * H);
        let track = odo.track(&FrameInputs { flow_fwd: fe.flow_fwd(), flow_bwd: fe.flow_bwd(), depth_prior: None }).unwrap();
        assert_eq!(track.solver, Solver::Fallback);
        assert!(track.pose.t.iter().chain(track.pose.r.iter().flatten()).all(|v| v.is_finite()));
        // Targets from ground truth: the loss sees the NaN flow and refuses.
        let (p0, p2) = (seq.gt_pose(0).unwrap().unwrap(), seq.gt_pose(2).unwrap().unwrap());
        fe.set_targets(&gt_inv_depth(seq.as_ref(), 0), &relative_pose_f32(&to_core(&p2), &to_core(&p0))).unwrap();
        let h0 = fe.weights_hash();
        let rep = fe.adapt(2).unwrap();
        // NaN flow leaves L_pho without a valid pixel (or the loss NaN): skipped either way.
        assert_eq!((rep.steps, rep.attempted), (0, 1));
        assert!(matches!(rep.skipped, Some(Skip::NoValidPixels | Skip::NonFiniteLoss)), "{:?}", rep.skipped);
        assert_eq!(fe.weights_hash(), h0, "a skipped step must not touch the weights");
        // A non-finite pose target is refused outright.
        let mut bad = relative_pose_f32(&to_core(&p2), &to_core(&p0));
        bad[3] = f32::INFINITY;
        assert!(fe.set_targets(&gt_inv_depth(seq.as_ref(), 0), &bad).is_err());
    });
}

fn net_opts(adapt_steps: usize) -> NetOptions {
    let mut o = NetOptions::new((H, W), 2);
    o.adapt_steps = adapt_steps;
    o.scene = SceneArg::Indoor;
    o.frames = Some(10);
    o
}

#[test]
fn net_run_completes_with_finite_poses_and_adapt_off_leaves_weights_bit_identical() {
    let off = run_net(&indoor(), &net_opts(0)).unwrap();
    assert_eq!(off.run.poses.len(), 10);
    assert!(off.run.poses.iter().all(|p| p.is_finite()));
    assert!(off.adapt.iter().all(|a| *a == AdaptOutcome::Off));
    assert_eq!(off.weights_hash_start, off.weights_hash_end);
    let (budget, _, high) = off.budget;
    assert!(high <= budget);
    // Adaptation on, same seed twice: the same trajectory bits and weights.
    let a = run_net(&indoor(), &net_opts(2)).unwrap();
    let b = run_net(&indoor(), &net_opts(2)).unwrap();
    assert_eq!(a.run.poses.len(), 10);
    let bits = |o: &ovo::cli::run::NetRunOutput| -> Vec<u64> { o.run.poses.iter().flat_map(|p| p.t.iter().chain(p.r.iter().flatten()).map(|v| v.to_bits()).collect::<Vec<_>>()).collect() };
    assert_eq!(bits(&a), bits(&b));
    assert_eq!(a.weights_hash_end, b.weights_hash_end);
    assert_eq!(a.weights_hash_start, off.weights_hash_start, "same seed, same initial weights");
    // Weights change exactly when a step was taken.
    let stepped = a.adapt.iter().any(|o| matches!(o, AdaptOutcome::Ran(r, _) if r.steps > 0));
    assert_eq!(stepped, a.weights_hash_start != a.weights_hash_end);
}

#[test]
fn bad_weights_file_is_an_error_naming_the_tensor() {
    let dir = std::env::temp_dir().join(format!("ovo-adapt-weights-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    // A FlowNet file with every tensor right but one of the wrong shape.
    let good = dir.join("flow.safetensors");
    big_stack(|| {
        let seq = datasets::open(&indoor()).unwrap();
        let cfg = config(seq.as_ref(), 2);
        let mut plans = vec![PlanBuf::default(); NetFrontEnd::<N>::plan_len(&cfg).unwrap()];
        let mut mem = vec![0.0f32; NetFrontEnd::<N>::memory_len(&cfg, &mut plans).unwrap()];
        let mut fe = Box::new(NetFrontEnd::<N>::new(&cfg, &mut mem, &mut plans, 0).unwrap());
        let (tape, freg) = fe.flow_tape_and_registry();
        ovo::weights::save(&good, freg, tape, &[]).unwrap();
    });
    let mut tensors = ovo::weights::read_f32(&good).unwrap();
    let t = tensors.get_mut("gamma_head.weight").unwrap();
    t.shape = vec![t.data.len()];
    let bad = dir.join("flow_bad.safetensors");
    let list: Vec<(&str, &[usize], &[f32])> = tensors.iter().map(|(k, v)| (k.as_str(), v.shape.as_slice(), v.data.as_slice())).collect();
    ovo::weights::write_f32(&bad, &list, &[]).unwrap();
    let mut o = net_opts(0);
    o.frames = Some(2);
    o.flow_weights = Some(bad.clone());
    let e = format!("{:#}", run_net(&indoor(), &o).err().expect("a bad weights file must be refused"));
    assert!(e.contains("gamma_head.weight") && e.contains("shape"), "{e}");
    // The good file loads (the run with it finishes).
    o.flow_weights = Some(good.clone());
    assert_eq!(run_net(&indoor(), &o).unwrap().run.poses.len(), 2);
    // A truncated file names itself.
    let bytes = std::fs::read(&good).unwrap();
    let cut = dir.join("flow_cut.safetensors");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    o.flow_weights = Some(cut.clone());
    let e = format!("{:#}", run_net(&indoor(), &o).err().expect("a truncated file must be refused"));
    assert!(e.contains("flow_cut.safetensors"), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn net_cli_flags_are_checked() {
    let s = indoor();
    let s = s.to_str().unwrap();
    let args = |v: &[&str]| v.iter().map(|x| x.to_string()).collect::<Vec<_>>();
    let e = run(&args(&["run", "--sequence", s, "--flow", "net", "--depth", "net", "--size", "60x96"])).unwrap_err().to_string();
    assert!(e.contains("multiples of 32"), "{e}");
    let e = run(&args(&["run", "--sequence", s, "--flow", "net", "--depth", "gt"])).unwrap_err().to_string();
    assert!(e.contains("--depth net"), "{e}");
    let e = run(&args(&["run", "--sequence", s, "--flow", "net", "--depth", "net", "--adapt-steps", "9"])).unwrap_err().to_string();
    assert!(e.contains("at most 8"), "{e}");
}

/// With ORACLE flow for tracking (`--flow gt --depth net`) the odometry
/// measures a pose on every frame, so the whole loop runs in `ovo run`:
/// targets, adaptation, Adam. FlowNet's error against the oracle flow over
/// the second half of the run must then be below that of the same run
/// without adaptation (untrained start, no warm start: an untrained
/// network's warm start runs away, see the report).
#[test]
fn online_adaptation_in_the_run_lowers_flownet_error_against_oracle_flow() {
    let opts = |steps: usize| {
        let mut o = net_opts(steps);
        o.frames = Some(12);
        o.oracle_flow = true;
        o.warm_start = false;
        o
    };
    let on = run_net(&indoor(), &opts(2)).unwrap();
    let off = run_net(&indoor(), &opts(0)).unwrap();
    assert!(on.run.poses.iter().all(|p| p.is_finite()));
    let ran = on.adapt.iter().filter(|o| matches!(o, AdaptOutcome::Ran(r, _) if r.steps == 2 && r.loss[..2].iter().all(|l| l.is_finite()))).count();
    assert_eq!(ran, 11, "every tracked frame adapted: {:?}", on.adapt);
    assert_ne!(on.weights_hash_start, on.weights_hash_end);
    let late = |o: &ovo::cli::run::NetRunOutput| o.flow_epe[6..].iter().sum::<f64>() / 6.0;
    let (e_on, e_off) = (late(&on), late(&off));
    eprintln!("FlowNet EPE vs oracle, frames 6..12: adapted {e_on:.3} px, not adapted {e_off:.3} px");
    assert!(e_on.is_finite() && e_on < e_off, "adapted {e_on} px, not adapted {e_off} px");
}

/// The ablation switches change exactly their terms: w/o PU only L_pho
/// (Gamma fixed to 1), w/o RDS the depth NLL (gone) and the flow target
/// (rigid flow of the network's own depth), nothing else.
#[test]
fn ablation_switches_change_only_their_terms() {
    let losses = big_stack(|| {
        let seq = datasets::open(&indoor()).unwrap();
        let mut out = Vec::new();
        for (rds, pu) in [(true, true), (true, false), (false, true)] {
            let mut cfg = config(seq.as_ref(), 2);
            cfg.refined_depth_supervision = rds;
            cfg.photometric_uncertainty = pu;
            let mut plans = vec![PlanBuf::default(); NetFrontEnd::<N>::plan_len(&cfg).unwrap()];
            let mut mem = vec![0.0f32; NetFrontEnd::<N>::memory_len(&cfg, &mut plans).unwrap()];
            let mut fe = Box::new(NetFrontEnd::<N>::new(&cfg, &mut mem, &mut plans, 5).unwrap());
            fe.set_keyframe(&image(seq.as_ref(), 0)).unwrap();
            fe.flow(&image(seq.as_ref(), 3)).unwrap();
            let (p0, p3) = (seq.gt_pose(0).unwrap().unwrap(), seq.gt_pose(3).unwrap().unwrap());
            fe.set_targets(&gt_inv_depth(seq.as_ref(), 0), &relative_pose_f32(&to_core(&p3), &to_core(&p0))).unwrap();
            out.push(fe.loss().unwrap());
        }
        out
    });
    let (full, no_pu, no_rds) = (losses[0], losses[1], losses[2]);
    let b = |v: f32| v.to_bits();
    assert_ne!(b(no_pu.photometric), b(full.photometric));
    assert_eq!([b(no_pu.depth_nll), b(no_pu.depth_smoothness), b(no_pu.flow_l1), b(no_pu.flow_smoothness)], [b(full.depth_nll), b(full.depth_smoothness), b(full.flow_l1), b(full.flow_smoothness)]);
    assert!(full.depth_nll != 0.0 && no_rds.depth_nll == 0.0);
    assert_ne!(b(no_rds.flow_l1), b(full.flow_l1));
    assert_eq!([b(no_rds.photometric), b(no_rds.depth_smoothness), b(no_rds.flow_smoothness)], [b(full.photometric), b(full.depth_smoothness), b(full.flow_smoothness)]);
    // Without PU, L_pho is a plain mean absolute difference: non-negative.
    assert!(no_pu.photometric >= 0.0);
}
