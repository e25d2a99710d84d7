//! `ovo pose2` (relative pose of two views from pixel matches) and `ovo pnp`
//! (pose from 3D-2D points): thin shells over `ovo_core::geometry`.
//!
//! Output follows OpenCV: pose2 gives `X1 = R X0 + t` with unit `t`
//! (`recoverPose`), pnp gives `X_cam = R X + t` (`solvePnP`). `ms` times the
//! core call only (parsing excluded), median over `--repeat` runs.

use crate::geometry_io;
use anyhow::{bail, Result};
use clap::Parser;
use ovo_core::geometry::camera::Pinhole;
use ovo_core::geometry::two_view::{self, TwoViewConfig};
use ovo_core::geometry::pnp::{self, PnpConfig};
use ovo_core::geometry::se3::Se3;
use std::path::PathBuf;
use std::time::Instant;

#[derive(Parser, Debug)]
#[command(name = "pose2", bin_name = "ovo pose2", about = "Relative pose of two views from pixel correspondences (X1 = R X0 + t, |t| = 1)")]
struct Pose2Args {
    /// Text file, one correspondence per line: x0 y0 x1 y1 (pixels).
    #[arg(long)]
    matches: PathBuf,
    /// fx,fy,cx,cy in pixels.
    #[arg(long, allow_hyphen_values = true)]
    intrinsics: String,
    /// Sampson inlier threshold in pixels.
    #[arg(long, default_value_t = 1.0)]
    threshold: f64,
    /// RANSAC confidence.
    #[arg(long, default_value_t = 0.999)]
    confidence: f64,
    #[arg(long, default_value_t = 1000)]
    max_iterations: u32,
    /// RANSAC seed (same seed, same bits).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Run this many times and report the median time.
    #[arg(long, default_value_t = 1)]
    repeat: usize,
    /// Print one JSON object (R, t, inliers, model, ms).
    #[arg(long)]
    json: bool,
}

/// clap parsing: `--help` / `--version` are printed by clap (exit 0), any
/// other problem becomes an error value.
fn parse_args<T: Parser>(args: &[String]) -> Result<T> {
    match T::try_parse_from(args) {
        Ok(a) => Ok(a),
        Err(e) if matches!(e.kind(), clap::error::ErrorKind::DisplayHelp | clap::error::ErrorKind::DisplayVersion) => e.exit(),
        Err(e) => bail!("{e}"),
    }
}

fn median_ms(mut times: Vec<f64>) -> f64 {
    times.sort_by(|a, b| a.total_cmp(b));
    times[times.len() / 2]
}

fn print_pose(pose: &Se3, inliers: usize, total: usize, model: &str, ms: f64, json: bool) -> Result<()> {
    let r: Vec<f64> = pose.r.iter().flatten().copied().collect();
    if r.iter().chain(pose.t.iter()).any(|v| !v.is_finite()) {
        bail!("internal error: non-finite pose");
    }
    if json {
        let doc = serde_json::json!({
            "R": r, "t": pose.t, "inliers": inliers, "points": total, "model": model, "ms": ms,
        });
        println!("{doc}");
    } else {
        println!("model    {model}");
        println!("inliers  {inliers} / {total}");
        for row in &pose.r {
            println!("R        {:>12.9} {:>12.9} {:>12.9}", row[0], row[1], row[2]);
        }
        println!("t        {:>12.9} {:>12.9} {:>12.9}", pose.t[0], pose.t[1], pose.t[2]);
        println!("time     {ms:.3} ms");
    }
    Ok(())
}

pub fn run_pose2(args: &[String]) -> Result<()> {
    let a: Pose2Args = parse_args(args)?;
    let k = geometry_io::parse_intrinsics(&a.intrinsics)?;
    let cam = Pinhole::new(k[0], k[1], k[2], k[3]).map_err(|e| anyhow::anyhow!("--intrinsics: {e}"))?;
    if !(a.threshold > 0.0) || !(a.confidence > 0.0 && a.confidence < 1.0) || a.repeat == 0 {
        bail!("--threshold must be > 0, --confidence in (0, 1), --repeat >= 1");
    }
    let m = geometry_io::read_matches(&a.matches)?;
    let x0: Vec<[f64; 2]> = m.x0.iter().map(|p| cam.normalize(*p)).collect();
    let x1: Vec<[f64; 2]> = m.x1.iter().map(|p| cam.normalize(*p)).collect();
    let mut cfg = TwoViewConfig::with_pixel_threshold(a.threshold, cam.mean_focal());
    cfg.essential.confidence = a.confidence;
    cfg.essential.max_iterations = a.max_iterations;
    cfg.essential.seed = a.seed;
    let mut mask = vec![false; x0.len()];
    let mut times = Vec::with_capacity(a.repeat);
    let mut result = None;
    for _ in 0..a.repeat {
        let start = Instant::now();
        let r = two_view::estimate(&x0, &x1, &cfg, &mut mask);
        times.push(start.elapsed().as_secs_f64() * 1e3);
        result = Some(r);
    }
    let est = match result {
        Some(Ok(e)) => e,
        Some(Err(e)) => bail!("{}: {e}", a.matches.display()),
        None => bail!("no run"),
    };
    print_pose(&est.pose, est.inliers, x0.len(), est.model.name(), median_ms(times), a.json)
}

#[derive(Parser, Debug)]
#[command(name = "pnp", bin_name = "ovo pnp", about = "Camera pose from 3D-2D correspondences (X_cam = R X + t)")]
struct PnpArgs {
    /// Text file, one point per line: X Y Z x y (X in the reference camera, x y pixels).
    #[arg(long)]
    points: PathBuf,
    /// fx,fy,cx,cy in pixels.
    #[arg(long, allow_hyphen_values = true)]
    intrinsics: String,
    /// Reprojection inlier threshold in pixels.
    #[arg(long, default_value_t = 2.0)]
    threshold: f64,
    #[arg(long, default_value_t = 0.99)]
    confidence: f64,
    #[arg(long, default_value_t = 1000)]
    max_iterations: u32,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    #[arg(long, default_value_t = 1)]
    repeat: usize,
    #[arg(long)]
    json: bool,
}

pub fn run_pnp(args: &[String]) -> Result<()> {
    let a: PnpArgs = parse_args(args)?;
    let k = geometry_io::parse_intrinsics(&a.intrinsics)?;
    let cam = Pinhole::new(k[0], k[1], k[2], k[3]).map_err(|e| anyhow::anyhow!("--intrinsics: {e}"))?;
    if !(a.threshold > 0.0) || !(a.confidence > 0.0 && a.confidence < 1.0) || a.repeat == 0 {
        bail!("--threshold must be > 0, --confidence in (0, 1), --repeat >= 1");
    }
    let p = geometry_io::read_points(&a.points)?;
    let obs: Vec<[f64; 2]> = p.pixels.iter().map(|q| cam.normalize(*q)).collect();
    let mut cfg = PnpConfig::with_pixel_threshold(a.threshold, cam.mean_focal());
    cfg.confidence = a.confidence;
    cfg.max_iterations = a.max_iterations;
    cfg.seed = a.seed;
    let mut mask = vec![false; obs.len()];
    let mut times = Vec::with_capacity(a.repeat);
    let mut result = None;
    for _ in 0..a.repeat {
        let start = Instant::now();
        let r = pnp::estimate(&p.world, &obs, &cfg, &mut mask);
        times.push(start.elapsed().as_secs_f64() * 1e3);
        result = Some(r);
    }
    let est = match result {
        Some(Ok(e)) => e,
        Some(Err(e)) => bail!("{}: {e}", a.points.display()),
        None => bail!("no run"),
    };
    print_pose(&est.pose, est.inliers, obs.len(), "pnp", median_ms(times), a.json)
}
