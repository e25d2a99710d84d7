//! `ovo eval-nets`: the networks on held-out sequences with ground truth.
//! FlowNet on the queries the odometry makes, per frame gap, both
//! directions, warm started and cold (`ovo::pretrain::gap_table`);
//! DepthNet's abs_rel per sequence (`ovo::pretrain::depth_table`).

use std::path::PathBuf;

use clap::Parser;

use crate::pretrain::{self, depth_table, gap_table};

#[derive(Parser, Debug)]
#[command(
    name = "ovo eval-nets",
    bin_name = "ovo eval-nets",
    about = "The networks on sequences with ground truth (ovo-synth output). --net flow: end-point error per frame gap, forward and backward, warm started as the odometry does and cold, and the share of pixels passing the forward-backward check (keyframes every --max-gap frames). --net depth: abs_rel per sequence, metric and median-scaled"
)]
struct Args {
    /// flow or depth.
    #[arg(long, value_parser = ["flow", "depth"])]
    net: String,
    /// Sequence folder with ground truth (repeatable): flow both ways for FlowNet, depth for DepthNet.
    #[arg(long, required = true)]
    data: Vec<PathBuf>,
    /// Weights (default: the shipped flownet-street / depthnet-street file).
    #[arg(long)]
    weights: Option<PathBuf>,
    /// Network input size HxW (FlowNet: multiples of 8; DepthNet: of 32).
    #[arg(long, default_value = "128x416")]
    size: String,
    /// FlowNet GRU iterations.
    #[arg(long, default_value_t = 8)]
    iters: usize,
    /// DepthNet width multiplier.
    #[arg(long, default_value_t = 0.5)]
    width: f32,
    /// FlowNet: a keyframe every K frames, so gaps 1..=K.
    #[arg(long, default_value_t = 6)]
    max_gap: usize,
    /// FlowNet: forward-backward threshold in pixels (the odometry's --fb-threshold).
    #[arg(long, default_value_t = 0.1)]
    fb_threshold: f32,
    /// Write the rows as JSON here too.
    #[arg(long)]
    json: Option<PathBuf>,
    /// Threads (default: `OVO_THREADS` or the machine's cores); never changes a bit.
    #[arg(long)]
    threads: Option<usize>,
}

/// Parses `args` (`args[0]` is `eval-nets`), prints a markdown table.
pub fn run(args: &[String]) -> anyhow::Result<()> {
    let Some(a) = super::parse_args::<Args>(args)? else { return Ok(()) };
    let (height, width) = pretrain::parse_size(&a.size)?;
    let threads = a.threads.unwrap_or_else(crate::pool::default_threads);
    let flow = a.net == "flow";
    let weights = match a.weights {
        Some(p) => p,
        None => super::run::shipped_weights(if flow { "flownet-street.safetensors" } else { "depthnet-street.safetensors" })?,
    };
    let data: Vec<String> = a.data.iter().map(|p| p.display().to_string()).collect();
    let json = if flow {
        let o = gap_table::GapOptions { height, width, iters: a.iters, max_gap: a.max_gap, fb_threshold: a.fb_threshold, threads };
        let rows = gap_table::evaluate(&weights, &a.data, &o)?;
        print!("{}", gap_table::markdown(&rows, o.fb_threshold));
        serde_json::json!({"net": "flow", "weights": weights.display().to_string(), "data": data, "size": [height, width], "iters": a.iters, "max_gap": a.max_gap, "fb_threshold": a.fb_threshold, "rows": rows})
    } else {
        let rows = depth_table::evaluate(&weights, &a.data, height, width, a.width, threads)?;
        println!("| sequence | frames | abs_rel (metric) | abs_rel (median-scaled) |\n|---|---|---|---|");
        for r in &rows {
            println!("| {} | {} | {:.4} | {:.4} |", r.sequence, r.frames, r.abs_rel_metric, r.abs_rel_median_scaled);
        }
        let n = rows.len() as f64;
        let (m, s) = (rows.iter().map(|r| r.abs_rel_metric).sum::<f64>() / n, rows.iter().map(|r| r.abs_rel_median_scaled).sum::<f64>() / n);
        println!("| mean of {} | | {m:.4} | {s:.4} |", rows.len());
        serde_json::json!({"net": "depth", "weights": weights.display().to_string(), "data": data, "size": [height, width], "width": a.width, "rows": rows, "mean_abs_rel_metric": m, "mean_abs_rel_median_scaled": s})
    };
    if let Some(p) = a.json {
        std::fs::write(&p, serde_json::to_string_pretty(&json)? + "\n").map_err(|e| anyhow::anyhow!("cannot write {}: {e}", p.display()))?;
    }
    Ok(())
}
