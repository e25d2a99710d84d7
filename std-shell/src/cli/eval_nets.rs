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
    #[arg(long, required_unless_present = "curves")]
    data: Vec<PathBuf>,
    /// Instead of evaluating: draw the curves of earlier `--net flow --json`
    /// files over training steps into this SVG (per gap, F(k,t) warm and
    /// F(t,k) cold, as `ovo run` asks); each file given as STEP=FILE with --point.
    #[arg(long, requires = "point")]
    curves: Option<PathBuf>,
    /// STEP=FILE: the table of the checkpoint at STEP (repeatable, with --curves).
    #[arg(long)]
    point: Vec<String>,
    /// Title of the --curves figure.
    #[arg(long, default_value = "FlowNet EPE per frame gap over training")]
    title: String,
    /// Weights (default: the shipped flownet-street / depthnet-street file).
    #[arg(long)]
    weights: Option<PathBuf>,
    #[command(flatten)]
    shape: super::NetShapeArgs,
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
    if let Some(out) = &a.curves {
        return curves(out, &a.point, &a.title);
    }
    let (height, width) = pretrain::parse_size(&a.shape.size)?;
    let threads = a.threads.unwrap_or_else(crate::pool::default_threads);
    let flow = a.net == "flow";
    let weights = match a.weights {
        Some(p) => p,
        None => super::run::shipped_weights(if flow { "flownet-street.safetensors" } else { "depthnet-street.safetensors" })?,
    };
    let data: Vec<String> = a.data.iter().map(|p| p.display().to_string()).collect();
    let json = if flow {
        let o = gap_table::GapOptions { height, width, iters: a.shape.iters, max_gap: a.max_gap, fb_threshold: a.fb_threshold, threads };
        let rows = gap_table::evaluate(&weights, &a.data, &o)?;
        print!("{}", gap_table::markdown(&rows, o.fb_threshold));
        serde_json::json!({"net": "flow", "weights": weights.display().to_string(), "data": data, "size": [height, width], "iters": a.shape.iters, "max_gap": a.max_gap, "fb_threshold": a.fb_threshold, "rows": rows})
    } else {
        let rows = depth_table::evaluate(&weights, &a.data, height, width, a.shape.width, threads)?;
        println!("| sequence | frames | abs_rel (metric) | abs_rel (median-scaled) |\n|---|---|---|---|");
        for r in &rows {
            println!("| {} | {} | {:.4} | {:.4} |", r.sequence, r.frames, r.abs_rel_metric, r.abs_rel_median_scaled);
        }
        let n = rows.len() as f64;
        let (m, s) = (rows.iter().map(|r| r.abs_rel_metric).sum::<f64>() / n, rows.iter().map(|r| r.abs_rel_median_scaled).sum::<f64>() / n);
        println!("| mean of {} | | {m:.4} | {s:.4} |", rows.len());
        serde_json::json!({"net": "depth", "weights": weights.display().to_string(), "data": data, "size": [height, width], "width": a.shape.width, "rows": rows, "mean_abs_rel_metric": m, "mean_abs_rel_median_scaled": s})
    };
    if let Some(p) = a.json {
        std::fs::write(&p, serde_json::to_string_pretty(&json)? + "\n").map_err(|e| anyhow::anyhow!("cannot write {}: {e}", p.display()))?;
    }
    Ok(())
}

/// `--curves`: the EPE of F(k,t) warm started (solid) and F(t,k) cold
/// (dashed), as `ovo run` asks, of every gap against the training step.
fn curves(out: &std::path::Path, points: &[String], title: &str) -> anyhow::Result<()> {
    use crate::study::svg::{palette, LinePlot, Series};
    let mut tables: Vec<(f64, Vec<gap_table::GapRow>)> = Vec::with_capacity(points.len());
    for p in points {
        let (step, file) = p.split_once('=').ok_or_else(|| anyhow::anyhow!("--point {p}: expected STEP=FILE"))?;
        let step: f64 = step.parse().map_err(|_| anyhow::anyhow!("--point {p}: STEP is not a number"))?;
        let text = std::fs::read_to_string(file).map_err(|e| anyhow::anyhow!("cannot read {file}: {e}"))?;
        let v: serde_json::Value = serde_json::from_str(&text).map_err(|e| anyhow::anyhow!("{file}: not JSON: {e}"))?;
        let rows = v.get("rows").and_then(|r| r.as_array()).ok_or_else(|| anyhow::anyhow!("{file}: no \"rows\" (not an `ovo eval-nets --net flow --json` file)"))?;
        let mut parsed = Vec::with_capacity(rows.len());
        for r in rows {
            let f = |k: &str| r.get(k).and_then(|x| x.as_f64()).ok_or_else(|| anyhow::anyhow!("{file}: a row lacks {k}"));
            parsed.push(gap_table::GapRow { gap: f("gap")? as usize, pairs: f("pairs")? as usize, median_flow: f("median_flow")?, forward_warm: f("forward_warm")?, forward_cold: f("forward_cold")?, backward_warm: f("backward_warm")?, backward_cold: f("backward_cold")?, fb_pass: f("fb_pass")?, fb_pass_cold: f("fb_pass_cold")?, fb_pass_splat: f("fb_pass_splat")? });
        }
        tables.push((step, parsed));
    }
    tables.sort_by(|a, b| a.0.total_cmp(&b.0));
    let gaps = tables.iter().map(|t| t.1.len()).max().unwrap_or(0);
    let mut series = Vec::new();
    for g in 0..gaps {
        for backward in [false, true] {
            let points = tables.iter().filter_map(|(s, rows)| rows.get(g).map(|r| (*s, if backward { r.backward_cold } else { r.forward_warm }))).collect();
            series.push(Series { name: format!("gap {} {}", g + 1, if backward { "F(t,k)" } else { "F(k,t)" }), color: palette(g), dashed: backward, points });
        }
    }
    let plot = LinePlot { title: title.to_string(), x_label: "training step".into(), y_label: "EPE (px)".into(), series, equal_aspect: false, mark_start: false, width: 720, height: 480 };
    std::fs::write(out, plot.to_svg()).map_err(|e| anyhow::anyhow!("cannot write {}: {e}", out.display()))?;
    Ok(())
}
