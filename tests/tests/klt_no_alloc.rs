//! `KltTracker::track`, `KltTracker::set_keyframe` and
//! `Odometry::track_matches` allocate nothing: the held-out street
//! sequence's first 12 frames (2D-2D or PnP frames, a keyframe switch that
//! re-keys both the tracker and the filter) and a NaN frame run inside a
//! counting global allocator's window. Images and priors are read before
//! the window.

use ovo::datasets::{self, ColorMode};
use ovo::vo_inputs::{depth_prior, planar_rgb, DepthRange, DepthSource};
use ovo_core::geometry::camera::Pinhole;
use ovo_core::geometry::se3::Se3;
use ovo_core::sparse::{rgb_planar_to_gray, KltConfig, KltTracker};
use ovo_core::vo::{DepthPrior, Odometry, OdometryConfig, Solver};
use ovo_tests::counting_alloc::{allocations_during, CountingAllocator};

#[global_allocator]
static ALLOCATOR: CountingAllocator = CountingAllocator;

#[test]
fn sparse_tracking_allocates_nothing() {
    let seq = datasets::open(&ovo_tests::fixtures().join("sequences").join("street-heldout-901")).unwrap();
    let (w, h) = seq.native_size();
    let n = 12.min(seq.len());
    let source = DepthSource::GtNoisy { amplitude: 0.1, global_scale: 1.5, seed: 0 };
    let range = DepthRange { min_depth: 0.1, max_depth: 100.0 };
    let mut frames = Vec::new();
    for i in 0..n {
        let img = seq.frame(i, ColorMode::Rgb, None).unwrap().image;
        let mut rgb = vec![0.0f32; 3 * w * h];
        planar_rgb(&img, &mut rgb).unwrap();
        let mut g = vec![0.0f32; w * h];
        rgb_planar_to_gray(&rgb, w, h, &mut g).unwrap();
        frames.push((g, depth_prior(&seq.gt_depth(i).unwrap().unwrap(), source, range, i).unwrap()));
    }
    let nan = vec![f32::NAN; w * h];
    let k = seq.intrinsics();
    let cfg = OdometryConfig::new(w, h, Pinhole::new(k.fx, k.fy, k.cx, k.cy).unwrap());
    let kcfg = KltConfig::new(w, h);
    let mut memory = vec![0.0f32; Odometry::memory_len(&cfg).unwrap()];
    let mut odo = Box::new(Odometry::new(&cfg, &mut memory).unwrap());
    let mut kmem = vec![0.0f32; KltTracker::memory_len(&kcfg).unwrap()];
    let mut klt = Box::new(KltTracker::new(&kcfg, &mut kmem).unwrap());
    let (g0, (d0, s0)) = &frames[0];
    odo.start(DepthPrior { depth: d0, sigma: s0 }, Se3::IDENTITY).unwrap();
    let mut tracks = Vec::with_capacity(n + 1);
    let mut matched = Vec::with_capacity(n + 1);

    assert_eq!(allocations_during(|| drop(std::hint::black_box(vec![1u8; 16]))), 1);
    let count = allocations_during(|| {
        if klt.set_keyframe(g0).is_err() {
            return;
        }
        for i in 1..=n {
            let (g, prior) = match frames.get(i) {
                Some((g, (d, s))) => (g.as_slice(), Some(DepthPrior { depth: d, sigma: s })),
                None => (nan.as_slice(), None),
            };
            let Ok(stats) = klt.track(g) else { return };
            match odo.track_matches(klt.matches(), prior) {
                Ok(t) => {
                    if t.keyframe && prior.is_some() && klt.set_keyframe(g).is_err() {
                        return;
                    }
                    tracks.push(t);
                    matched.push(stats.tracked);
                }
                Err(_) => return,
            }
        }
    });
    assert_eq!(tracks.len(), n, "every frame tracked");
    assert_eq!(count, 0, "{count} allocations while tracking {} frames", tracks.len());
    // The window covered the measured path, a keyframe and the NaN frame.
    let measured = tracks[..n - 1].iter().filter(|t| matches!(t.solver, Solver::Essential | Solver::Pnp)).count();
    assert!(measured >= n / 2, "{:?}", tracks.iter().map(|t| t.solver).collect::<Vec<_>>());
    assert!(tracks[..n - 1].iter().any(|t| t.keyframe), "no keyframe in the window");
    assert_eq!((matched[n - 1], tracks[n - 1].solver), (0, Solver::Fallback));
}
