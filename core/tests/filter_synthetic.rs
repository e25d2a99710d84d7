//! The depth filter on synthetic data with known truth: single seeds fed
//! one-pixel-noise inliers mixed with uniform outliers, and a whole keyframe
//! refined from densified sparse points.

use ovo_core::refine::filter::{
    px_error_angle, DepthFilter, FilterConfig, FilterParams, Measurement, PatchPoint, Seed, SeedStatus,
};
use ovo_core::rng::Pcg32;

const FOCAL: f32 = 200.0;

/// A random camera translation of length in `[lo, hi)`, mostly sideways.
fn baseline(rng: &mut Pcg32, lo: f32, hi: f32) -> [f32; 3] {
    let d = [rng.normal(), 0.5 * rng.normal(), 0.3 * rng.normal()];
    let n = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt().max(1e-6);
    let len = rng.uniform(lo, hi);
    [d[0] * len / n, d[1] * len / n, d[2] * len / n]
}

/// One measurement of a point at z-depth `truth` on `ray`: with probability
/// `p_out` an outlier uniform in `[z_lo, z_hi]` (inverse depth), otherwise
/// the truth plus the one-pixel noise of this baseline. `None` when the
/// geometry gives no measurement (the caller skips it).
fn measure(rng: &mut Pcg32, ray: [f32; 3], truth: f32, p_out: f32, z_lo: f32, z_hi: f32) -> Option<Measurement> {
    let angle = px_error_angle(FOCAL);
    let t = baseline(rng, 0.3, 0.6);
    let outlier = rng.next_f32() < p_out;
    let x = if outlier {
        rng.uniform(z_lo, z_hi)
    } else {
        let exact = Measurement::from_triangulation(ray, truth, t, angle).ok()?;
        1.0 / truth + exact.tau2().sqrt() * rng.normal()
    };
    Measurement::from_triangulation(ray, 1.0 / x, t, angle).ok()
}

fn range(seed: &Seed, sigma: f32) -> (f32, f32) {
    ((seed.mu - sigma).max(1e-6), seed.mu + sigma)
}

#[test]
fn filter_seed_converges_to_truth_with_30pct_outliers() {
    let params = FilterParams::default();
    let ray = [(40.0 - 128.0) / FOCAL, (150.0 - 96.0) / FOCAL, 1.0];
    let (truth, prior_depth, prior_sigma) = (2.0f32, 2.6f32, 0.3f32);
    let mut worst = 0.0f32;
    let mut steps_needed = 0usize;
    for trial in 0..20u64 {
        let mut rng = Pcg32::new(7, trial);
        let mut seed = Seed::from_prior(prior_depth, prior_sigma, &params).expect("prior");
        let (lo, hi) = range(&seed, prior_sigma);
        let mut step = 0;
        while seed.status(&params) == SeedStatus::Updating && step < 300 {
            step += 1;
            if let Some(m) = measure(&mut rng, ray, truth, 0.3, lo, hi) {
                seed.update(m, &params).expect("update");
            }
        }
        assert_eq!(seed.status(&params), SeedStatus::Converged, "trial {trial} after {step} steps: {seed:?}");
        let err = (seed.mu - 1.0 / truth).abs() / (1.0 / truth);
        // The prior was 30% off; converged means sigma < z_range / 200 (0.5%
        // of mu here), so a 2% error would be four sigma.
        assert!(err < 0.02, "trial {trial}: mu {} vs {} ({err})", seed.mu, 1.0 / truth);
        worst = worst.max(err);
        steps_needed = steps_needed.max(step);
    }
    println!("30% outliers: all 20 trials converged within {steps_needed} steps, worst relative error {worst:e}");
}

#[test]
fn filter_seed_fed_only_outliers_never_converges_and_is_flagged() {
    let params = FilterParams::default();
    let ray = [0.0, 0.0, 1.0];
    let mut flagged_by = 0usize;
    for trial in 0..20u64 {
        let mut rng = Pcg32::new(11, trial);
        let mut seed = Seed::from_prior(3.0, 0.2, &params).expect("prior");
        let (lo, hi) = range(&seed, 0.2);
        let mut step = 0;
        while seed.status(&params) == SeedStatus::Updating && step < 1000 {
            step += 1;
            if let Some(m) = measure(&mut rng, ray, 3.0, 1.0, lo, hi) {
                seed.update(m, &params).expect("update");
            }
        }
        assert_eq!(seed.status(&params), SeedStatus::Diverged, "trial {trial} after {step} steps: {seed:?}");
        flagged_by = flagged_by.max(step);
    }
    println!("only outliers: all 20 trials flagged as diverged (never converged) within {flagged_by} steps");
}

/// A tilted plane seen by a 64x48 keyframe: z-depth per pixel.
fn plane_depth(col: usize, row: usize) -> f32 {
    2.0 + 0.01 * col as f32 + 0.005 * row as f32
}

#[test]
fn filter_keyframe_refines_a_wrong_prior_from_densified_points() {
    let (w, h) = (64usize, 48usize);
    let config = FilterConfig { width: w, height: h, params: FilterParams::default() };
    let mut memory = vec![0.0f32; DepthFilter::memory_len(&config).expect("len")];
    let mut filter = DepthFilter::new(&config, &mut memory).expect("filter");
    // DepthNet 30% too far everywhere, with an inverse-depth uncertainty of 0.3.
    let truth: Vec<f32> = (0..w * h).map(|i| plane_depth(i % w, i / w)).collect();
    let prior: Vec<f32> = truth.iter().map(|d| 1.3 * d).collect();
    filter.init_from_prior(&prior, &vec![0.3; w * h]).expect("prior");
    let mean_error = |f: &DepthFilter<'_>| {
        let mu = f.inv_depth().expect("mu");
        mu.iter().zip(&truth).map(|(m, d)| (m - 1.0 / d).abs() * d).sum::<f32>() / (w * h) as f32
    };
    let before = mean_error(&filter);
    let mut rng = Pcg32::new(3, 0);
    let angle = px_error_angle(FOCAL);
    for _frame in 0..80 {
        let t = baseline(&mut rng, 0.3, 0.6);
        let mut points = Vec::new();
        for _ in 0..300 {
            let (col, row) = (rng.below(w as u32) as usize, rng.below(h as u32) as usize);
            let ray = [(col as f32 - 32.0) / FOCAL, (row as f32 - 24.0) / FOCAL, 1.0];
            let d = plane_depth(col, row);
            let Ok(exact) = Measurement::from_triangulation(ray, d, t, angle) else { continue };
            let x = if rng.next_f32() < 0.3 {
                rng.uniform(0.05, 0.7)
            } else {
                1.0 / d + exact.tau2().sqrt() * rng.normal()
            };
            if let Ok(measurement) = Measurement::from_triangulation(ray, 1.0 / x, t, angle) {
                points.push(PatchPoint { col, row, measurement });
            }
        }
        let stats = filter.update_from_points(&points).expect("update");
        assert_eq!(stats.numerical, 0);
        assert_eq!(stats.points_outside, 0);
    }
    let after = mean_error(&filter);
    let mut mask = vec![false; w * h];
    filter.write_convergence_mask(&mut mask).expect("mask");
    let converged = mask.iter().filter(|c| **c).count();
    let mu = filter.inv_depth().expect("mu");
    let converged_err = mask
        .iter()
        .zip(mu.iter().zip(&truth))
        .filter(|(c, _)| **c)
        .map(|(_, (m, d))| (m - 1.0 / d).abs() * d)
        .fold(0.0f32, f32::max);
    println!(
        "keyframe: mean relative inverse-depth error {before:.4} -> {after:.4}; {converged}/{} converged, worst converged error {converged_err:.4}",
        w * h
    );
    assert!(after < 0.25 * before, "mean error {before} -> {after}");
    assert!(converged > w * h / 4, "only {converged} pixels converged");
    // Densified patches assume equal depth across 3x3 pixels, a bias of up to
    // 1% on this plane; converged seeds must be within a few percent.
    assert!(converged_err < 0.05, "a converged pixel is {converged_err} off");
}
