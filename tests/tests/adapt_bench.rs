//! Per-stage time of the network front end at 128x416 (FlowNet-S 8
//! iterations, DepthNet-0.5, 2 adaptation steps) on the bundled street
//! sequence upscaled from 64x208, with ground-truth targets so that the
//! adaptation steps run (untrained networks give the odometry no pose, so
//! `ovo run` alone never reaches them). Ignored: a measurement, not a check.
//!
//!     cargo test --release -p ovo-tests --test adapt_bench -- --ignored --nocapture

use std::time::Instant;

use ovo::datasets::{self, ColorMode};
use ovo::vo_inputs::{planar_rgb, relative_pose_f32, to_core};
use ovo_core::nn::depthnet::DepthNetConfig;
use ovo_core::nn::flownet::FlowNetConfig;
use ovo_core::refine::photometric::Camera;
use ovo_core::tape::liveness::PlanBuf;
use ovo_core::vo::adapt::{AdaptConfig, NetFrontEnd};

#[test]
#[ignore]
fn adapt_stage_times_at_128x416() {
    const N: usize = 8192;
    let (h, w) = (128, 416);
    std::thread::scope(|s| {
        std::thread::Builder::new()
            .stack_size(256 << 20)
            .spawn_scoped(s, || {
                let seq = datasets::open(&ovo_tests::fixtures().join("sequences/street-kitti")).unwrap();
                let k = seq.intrinsics().resized(seq.native_size(), (w, h));
                let cfg = AdaptConfig::new(FlowNetConfig::small(h, w, 8), DepthNetConfig::new(h, w, 0.5), Camera { fx: k.fx as f32, fy: k.fy as f32, cx: k.cx as f32, cy: k.cy as f32 });
                let mut plans = vec![PlanBuf::default(); NetFrontEnd::<N>::plan_len(&cfg).unwrap()];
                let plan = NetFrontEnd::<N>::plan(&cfg, &mut plans).unwrap();
                let mut mem = vec![0.0f32; plan.total()];
                let t = Instant::now();
                let mut fe = Box::new(NetFrontEnd::<N>::new(&cfg, &mut mem, &mut plans, 0).unwrap());
                let setup = t.elapsed().as_secs_f64();
                let img = |i: usize| {
                    let f = seq.frame(i, ColorMode::Rgb, Some((w, h))).unwrap();
                    let mut v = vec![0.0; 3 * w * h];
                    planar_rgb(&f.image, &mut v).unwrap();
                    v
                };
                let d = seq.gt_depth(0).unwrap().unwrap();
                let (nw, nh) = seq.native_size();
                let inv: Vec<f32> = (0..w * h)
                    .map(|p| {
                        let (x, y) = (p % w, p / w);
                        let z = d.data[((y * nh / h).min(nh - 1)) * nw + (x * nw / w).min(nw - 1)];
                        if z > 0.0 { 1.0 / z } else { 0.0 }
                    })
                    .collect();
                let (i0, i2) = (img(0), img(2));
                let pose = relative_pose_f32(&to_core(&seq.gt_pose(2).unwrap().unwrap()), &to_core(&seq.gt_pose(0).unwrap().unwrap()));
                let mut rows = Vec::new();
                for _ in 0..3 {
                    let t = Instant::now();
                    fe.set_keyframe(&i0).unwrap();
                    let depth = t.elapsed().as_secs_f64();
                    let t = Instant::now();
                    fe.flow(&i2).unwrap();
                    let flow = t.elapsed().as_secs_f64();
                    let t = Instant::now();
                    fe.set_targets(&inv, &pose).unwrap();
                    let refine = t.elapsed().as_secs_f64();
                    let t = Instant::now();
                    let rep = fe.adapt(2).unwrap();
                    let adapt = t.elapsed().as_secs_f64();
                    assert_eq!(rep.steps, 2);
                    rows.push((flow, depth, refine, adapt, rep.loss[0], rep.loss[1]));
                }
                let (budget, nodes, high) = fe.budget();
                println!("128x416, FlowNet-S 8 iters, DepthNet-0.5, 2 Adam steps; setup {setup:.2} s");
                println!("memory: total {:.1} MB (tape persistent {:.1}, scratch budget {:.1}, high-water {:.1}; Adam {:.1}); {nodes} nodes", plan.total() as f64 * 4e-6, plan.tapes().persistent_len as f64 * 4e-6, budget as f64 * 4e-6, high as f64 * 4e-6, plan.adam as f64 * 4e-6);
                for (flow, depth, refine, adapt, l0, l1) in rows {
                    println!("flow nets (both ways) {:.0} ms | depth net {:.0} ms | refinement targets {:.1} ms | adaptation x2 {:.0} ms | loss {l0:.4} -> {l1:.4}", 1e3 * flow, 1e3 * depth, 1e3 * refine, 1e3 * adapt);
                }
            })
            .unwrap()
            .join()
            .unwrap()
    });
}
