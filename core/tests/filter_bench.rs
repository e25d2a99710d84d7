//! Timing of one depth-filter update of a full 192x256 keyframe (ignored by
//! default; speed is measured, never asserted):
//!
//!     cargo test -p ovo-core --release --test filter_bench -- --ignored --nocapture

use ovo_core::refine::filter::{px_error_angle, DepthFilter, FilterConfig, FilterParams, Measurement, PatchPoint};
use ovo_core::rng::Pcg32;
use std::time::Instant;

const W: usize = 256;
const H: usize = 192;
const FOCAL: f32 = 200.0;

fn points(rng: &mut Pcg32, pixels: impl Iterator<Item = (usize, usize)>) -> Vec<PatchPoint> {
    let angle = px_error_angle(FOCAL);
    let t = [0.4, 0.05, 0.02];
    pixels
        .filter_map(|(col, row)| {
            let ray = [(col as f32 - 128.0) / FOCAL, (row as f32 - 96.0) / FOCAL, 1.0];
            // Inverse depths around the prior (1/3) with 30% spread.
            let x = 1.0 / 3.0 * (1.0 + 0.3 * (rng.next_f32() - 0.5));
            Measurement::from_triangulation(ray, 1.0 / x, t, angle).ok().map(|measurement| PatchPoint {
                col,
                row,
                measurement,
            })
        })
        .collect()
}

fn time_updates(name: &str, pts: &[PatchPoint]) {
    let config = FilterConfig { width: W, height: H, params: FilterParams::default() };
    let len = DepthFilter::memory_len(&config).expect("len");
    let mut memory = vec![0.0f32; len];
    let mut filter = DepthFilter::new(&config, &mut memory).expect("filter");
    filter.init_from_prior(&vec![3.0; W * H], &vec![0.2; W * H]).expect("prior");
    let runs = 20;
    let mut best = f64::INFINITY;
    let mut total = 0.0;
    let mut measured = 0;
    for _ in 0..runs {
        // A fresh prior each run, so that no seed settles and every run does
        // the same work (prior init is not timed).
        filter.init_from_prior(&vec![3.0; W * H], &vec![0.2; W * H]).expect("prior");
        let start = Instant::now();
        let stats = filter.update_from_points(pts).expect("update");
        let secs = start.elapsed().as_secs_f64();
        measured = stats.measured;
        assert_eq!(stats.updated, stats.measured);
        best = best.min(secs);
        total += secs;
    }
    println!(
        "{name}: {} points -> {measured} seed updates; best {:.3} ms, mean {:.3} ms over {runs} runs ({:.1} ns per seed update); memory_len {len} f32 = {} bytes",
        pts.len(),
        best * 1e3,
        total / runs as f64 * 1e3,
        best * 1e9 / measured as f64,
        len * 4
    );
}

#[test]
#[ignore]
fn bench_filter_update_192x256() {
    let mut rng = Pcg32::new(1, 1);
    let sparse_pixels: Vec<(usize, usize)> =
        (0..2000).map(|_| (rng.below(W as u32) as usize, rng.below(H as u32) as usize)).collect();
    let sparse = points(&mut rng, sparse_pixels.into_iter());
    time_updates("2000 sparse points, 3x3 patches", &sparse);
    let dense = points(&mut rng, (0..H).flat_map(|r| (0..W).map(move |c| (c, r))));
    time_updates("every pixel measured", &dense);
}
