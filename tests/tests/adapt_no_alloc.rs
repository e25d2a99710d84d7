//! The network front end's per-frame path (FlowNet both ways, DepthNet on
//! a keyframe, the refinement targets, adaptation steps with forward, loss,
//! backward and Adam) allocates nothing: every byte is the one slice handed
//! to `NetFrontEnd::new`. A counting global allocator counts this thread's
//! allocations inside the window; image decoding and setup stay outside.

use ovo_core::tape::liveness::PlanBuf;
use ovo_core::vo::adapt::{AdaptError, NetFrontEnd};

use ovo_tests::counting_alloc::{allocations_during, CountingAllocator};

#[global_allocator]
static ALLOCATOR: CountingAllocator = CountingAllocator;

#[test]
fn per_frame_network_and_adaptation_path_allocates_nothing_and_its_high_water_is_the_plan() {
    const N: usize = 2048;
    let (h, w) = (64, 96);
    std::thread::scope(|s| {
        std::thread::Builder::new()
            .stack_size(64 << 20)
            .spawn_scoped(s, || {
                let ovo_tests::front_end::IndoorFrames { mut cfg, images, pose_2_0: pose } = ovo_tests::front_end::indoor(h, w, 3);
                // F(t,k) cold (the default) and warm started from F(k,t)
                // splatted; cold also on FlowNet's copy (`parallel_flows`).
                let mut backward = Vec::new();
                for (warm_backward, parallel) in [(false, false), (true, false), (false, true)] {
                    cfg.warm_start_backward = warm_backward;
                    cfg.parallel_flows = parallel;
                    let mut plans = vec![PlanBuf::default(); NetFrontEnd::<N>::plan_len(&cfg).unwrap()];
                    let mut mem = vec![0.0f32; NetFrontEnd::<N>::memory_len(&cfg, &mut plans).unwrap()];
                    let mut fe = Box::new(NetFrontEnd::<N>::new(&cfg, &mut mem, &mut plans, 1).unwrap());
                    let inv = vec![0.5f32; w * h];
                    let mut steps = 0;
                    let n = allocations_during(|| steps = ovo_tests::front_end::adapt_over_frames(&mut fe, &images, &inv, &pose));
                    assert_eq!(steps, 4, "every adaptation step ran");
                    assert_eq!(n, 0, "the per-frame path allocated {n} times (backward warm start {warm_backward}, parallel flows {parallel})");
                    assert!(fe.flow_bwd().iter().all(|x| x.is_finite()));
                    // The plan follows the very step a frame records
                    // (networks, online loss, backward): not a bound, the mark.
                    let (budget, _, high_water) = fe.budget();
                    assert_eq!(high_water, budget, "measured high-water mark vs plan (backward warm start {warm_backward}, parallel flows {parallel})");
                    backward.push(fe.flow_bwd().to_vec());
                }
                assert_ne!(backward[0], backward[1], "the backward warm start changes F(t,k)");
                assert_eq!(backward[0], backward[2], "FlowNet's copy gives F(t,k) bit for bit");
            })
            .unwrap()
            .join()
            .unwrap()
    });
}

#[test]
fn inference_only_front_end_allocates_nothing_and_its_high_water_is_the_plan() {
    // steps = 0 (`ovo run --adapt off`): both networks under their liveness
    // plans on a tape without gradients, Adam or loss memory.
    const N: usize = 2048;
    let (h, w) = (64, 96);
    std::thread::scope(|s| {
        std::thread::Builder::new()
            .stack_size(64 << 20)
            .spawn_scoped(s, || {
                let ovo_tests::front_end::IndoorFrames { mut cfg, images, .. } = ovo_tests::front_end::indoor(h, w, 3);
                let mut plans = vec![PlanBuf::default(); NetFrontEnd::<N>::plan_len(&cfg).unwrap()];
                let training = NetFrontEnd::<N>::plan(&cfg, &mut plans).unwrap();
                cfg.steps = 0;
                let plan = NetFrontEnd::<N>::plan(&cfg, &mut plans).unwrap();
                assert!(plan.inference_only && plan.adam == 0 && plan.losses == 0);
                assert_eq!(plan.tapes().persistent_len, training.param_len, "weights without gradients");
                assert_eq!(plan.flow_tape.scratch_len, plan.flow_warm_peak.max(plan.flow_cold_peak));
                assert_eq!(plan.depth_tape.scratch_len, plan.depth_peak);
                assert!(plan.total() < training.total());
                let mut mem = vec![0.0f32; plan.total()];
                let mut fe = Box::new(NetFrontEnd::<N>::new(&cfg, &mut mem, &mut plans, 1).unwrap());
                let mut warm = 0;
                let n = allocations_during(|| {
                    fe.set_keyframe(&images[0]).unwrap();
                    for img in &images[1..] {
                        warm += usize::from(fe.flow(img).unwrap().warm_started);
                    }
                    fe.set_keyframe(&images[2]).unwrap();
                });
                assert_eq!(n, 0, "the per-frame path allocated {n} times");
                assert_eq!(warm, 1, "the second frame ran the warm-started plan");
                let (budget, _, high_water) = fe.budget();
                assert_eq!(budget, plan.tapes().scratch_len);
                assert_eq!(high_water, budget, "measured high-water mark vs plan");
                fe.flow(&images[1]).unwrap();
                let inv = vec![0.5f32; w * h];
                let pose = [1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.1];
                fe.set_targets(&inv, &pose).unwrap();
                assert_eq!(fe.adapt(1).unwrap_err(), AdaptError::AdaptationOff);
            })
            .unwrap()
            .join()
            .unwrap()
    });
}

#[test]
fn the_allocation_counter_sees_an_allocation() {
    // Guards the zero count above: a counter that never counts would pass it.
    assert_eq!(allocations_during(|| drop(std::hint::black_box(vec![1u8; 16]))), 1);
}
