//! Summary statistics of an error series, as evo reports them.

use serde::Serialize;

#[derive(Clone, Copy, Debug, Default, Serialize)]
pub struct Stats {
    pub rmse: f64,
    pub mean: f64,
    pub median: f64,
    pub std: f64,
    pub min: f64,
    pub max: f64,
    pub count: usize,
}

impl Stats {
    /// Statistics of `errors` (all zeros for an empty series, count 0).
    /// The median is numpy's (mean of the two middle values).
    pub fn of(errors: &[f64]) -> Stats {
        let n = errors.len();
        if n == 0 {
            return Stats::default();
        }
        let nf = n as f64;
        let mean = errors.iter().sum::<f64>() / nf;
        let rmse = (errors.iter().map(|e| e * e).sum::<f64>() / nf).sqrt();
        let std = (errors.iter().map(|e| (e - mean) * (e - mean)).sum::<f64>() / nf).sqrt();
        let mut sorted = errors.to_vec();
        sorted.sort_by(f64::total_cmp);
        let median = if n % 2 == 1 {
            sorted[n / 2]
        } else {
            0.5 * (sorted[n / 2 - 1] + sorted[n / 2])
        };
        Stats {
            rmse,
            mean,
            median,
            std,
            min: sorted[0],
            max: sorted[n - 1],
            count: n,
        }
    }
}
