//! `ovo eval` (trajectory metrics) and `ovo eval-depth` (depth metrics).

use std::path::{Path, PathBuf};

use anyhow::{bail, Result};
use clap::{Parser, ValueEnum};
use serde_json::json;

use crate::eval::depth::{Crop, DepthEvalOptions};
use crate::eval::depth_dir::{evaluate_dirs, DepthFormat};
use crate::eval::report::{evaluate, EvalOptions, EvalReport};
use crate::eval::trajectory::{
    read_kitti, read_times, read_tum, write_kitti, write_tum, Trajectory,
};
use crate::eval::umeyama::Alignment;
use crate::plot::plot_top_view;

#[derive(Clone, Copy, Debug, ValueEnum)]
enum TrajFormat {
    /// 12 numbers per line: T_w_c row-major 3x4
    Kitti,
    /// timestamp tx ty tz qx qy qz qw
    Tum,
}

#[derive(Clone, Copy, Debug, ValueEnum)]
enum AlignArg {
    Sim3,
    Se3,
    Scale,
    None,
}

/// Trajectory metrics as evo (ATE, RPE per frame), TUM's evaluate_rpe
/// (RPE per second) and the KITTI devkit (t_err, r_err after one
/// whole-trajectory scale) compute them.
#[derive(Parser, Debug)]
#[command(name = "eval", bin_name = "ovo eval")]
struct EvalArgs {
    /// Ground-truth trajectory file
    #[arg(long)]
    gt: PathBuf,
    /// Estimated trajectory file
    #[arg(long)]
    est: PathBuf,
    /// File format of both trajectories
    #[arg(long, value_enum)]
    format: TrajFormat,
    /// Umeyama alignment of the estimate before ATE and RPE
    #[arg(long, value_enum, default_value = "sim3")]
    align: AlignArg,
    /// KITTI times.txt, to give untimed KITTI files timestamps (enables RPE per second)
    #[arg(long)]
    times: Option<PathBuf>,
    /// Maximum time difference for associating timestamped poses, seconds (evo's default)
    #[arg(long, default_value_t = 0.01)]
    max_diff: f64,
    /// Delta of the per-second RPE, seconds
    #[arg(long, default_value_t = 1.0)]
    rpe_delta: f64,
    /// Print JSON instead of text
    #[arg(long)]
    json: bool,
    /// Write a top-view PNG of ground truth and aligned estimate
    #[arg(long)]
    plot: Option<PathBuf>,
    /// Side of the plot in pixels
    #[arg(long, default_value_t = 800)]
    plot_size: usize,
    /// Write the aligned estimate (associated poses) in the input format
    #[arg(long)]
    write_aligned: Option<PathBuf>,
}

fn read_traj(path: &Path, format: TrajFormat, times: &Option<Vec<f64>>) -> Result<Trajectory> {
    let mut t = match format {
        TrajFormat::Kitti => read_kitti(path)?,
        TrajFormat::Tum => read_tum(path)?,
    };
    if let (TrajFormat::Kitti, Some(ts)) = (format, times) {
        if ts.len() != t.len() {
            bail!(
                "{}: {} poses but {} timestamps in --times",
                path.display(),
                t.len(),
                ts.len()
            );
        }
        t.stamps = Some(ts.clone());
    }
    Ok(t)
}

/// "s" for one second, else "0.5s" etc.
fn per(delta: f64) -> String {
    if delta == 1.0 {
        "s".to_string()
    } else {
        format!("{delta}s")
    }
}

fn print_report(r: &EvalReport, delta: f64) {
    println!(
        "poses compared: {} (alignment {}, scale {:.6})",
        r.poses, r.align, r.scale
    );
    let a = &r.ate;
    println!(
        "ATE        rmse {:.6} m  mean {:.6}  median {:.6}  max {:.6}",
        a.rmse, a.mean, a.median, a.max
    );
    println!(
        "RPE/frame  trans rmse {:.6} m  rot rmse {:.6} deg  ({} pairs)",
        r.rpe_frame.trans.rmse, r.rpe_frame.rot_deg.rmse, r.rpe_frame.trans.count
    );
    match (&r.rpe_second, &r.rpe_second_note) {
        (Some(s), _) => println!(
            "RPE/{}  trans rmse {:.6} m/{}  rot rmse {:.6} deg/{}  ({} pairs, TUM evaluate_rpe --fixed_delta)",
            per(delta), s.trans.rmse, per(delta), s.rot_deg.rmse, per(delta), s.trans.count
        ),
        (None, Some(n)) => println!("RPE/{}  not computed: {n}", per(delta)),
        (None, None) => {}
    }
    match (&r.kitti, &r.kitti_note) {
        (Some(k), _) => {
            println!(
                "KITTI      t_err {:.4} %  r_err {:.4} deg/100m  ({} segments, step 10 frames, scale {:.6})",
                k.t_err_percent, k.r_err_deg_per_100m, k.segments, k.scale
            );
            if k.shortened {
                println!(
                    "           sequence is {:.1} m, shorter than 100 m: segments shortened proportionally to {:.2}..{:.2} m (10%..80% of its length)",
                    k.path_length_m,
                    k.lengths_m[0],
                    k.lengths_m[k.lengths_m.len() - 1]
                );
            }
        }
        (None, Some(n)) => println!("KITTI      not computed: {n}"),
        (None, None) => {}
    }
}

use super::parse_args as parse;

pub fn run_eval(args: &[String]) -> Result<()> {
    let Some(a) = parse::<EvalArgs>(args)? else {
        return Ok(());
    };
    let align = match a.align {
        AlignArg::Sim3 => Alignment::Sim3,
        AlignArg::Se3 => Alignment::Se3,
        AlignArg::Scale => Alignment::Scale,
        AlignArg::None => Alignment::None,
    };
    if !(a.max_diff >= 0.0 && a.rpe_delta > 0.0) {
        bail!("--max-diff must be >= 0 and --rpe-delta > 0");
    }
    let times = a.times.as_deref().map(read_times).transpose()?;
    let gt = read_traj(&a.gt, a.format, &times)?;
    let est = read_traj(&a.est, a.format, &times)?;
    let opts = EvalOptions {
        align,
        max_diff: a.max_diff,
        rpe_delta_s: a.rpe_delta,
    };
    let r = evaluate(&gt, &est, &opts)?;
    let plot = match &a.plot {
        Some(p) => Some((
            p,
            plot_top_view(
                p,
                &r.gt_poses,
                &r.est_aligned,
                a.plot_size,
                match a.format {
                    TrajFormat::Kitti => Some((0, 2)),
                    TrajFormat::Tum => None,
                },
            )?,
        )),
        None => None,
    };
    if let Some(out) = &a.write_aligned {
        let stamps = if gt.stamps.is_some() && est.stamps.is_some() {
            let (_, e) = crate::eval::trajectory::associate(&gt, &est, a.max_diff)?;
            e.stamps
        } else {
            None
        };
        let t = Trajectory {
            stamps,
            poses: r.est_aligned.clone(),
        };
        match a.format {
            TrajFormat::Kitti => write_kitti(out, &t)?,
            TrajFormat::Tum => write_tum(out, &t)?,
        }
    }
    if a.json {
        let mut v = serde_json::to_value(&r)?;
        if let Some((p, info)) = plot {
            v["plot"] =
                json!({"file": p, "axes": [info.axes.0, info.axes.1], "grid_m": info.grid_m});
        }
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        print_report(&r, a.rpe_delta);
        if let Some((p, info)) = plot {
            let n = ["x", "y", "z"];
            println!(
                "plot       {} ({}-{} plane, grid {} m; ground truth black dashed, estimate green)",
                p.display(),
                n[info.axes.0],
                n[info.axes.1],
                info.grid_m
            );
        }
    }
    Ok(())
}

#[derive(Clone, Copy, Debug, ValueEnum)]
enum DepthFormatArg {
    /// uint16 PNG, metres * 256, Garg crop, 80 m cap
    Kitti,
    /// uint16 PNG, metres * 5000, no crop, 10 m cap
    Tum,
    /// uint16 PNG, millimetres (65535 invalid), no crop, 10 m cap; files *.depth.png
    #[value(name = "7scenes")]
    SevenScenes,
    /// uint16 PNG, millimetres, Eigen crop, 10 m cap
    Nyu,
}

#[derive(Clone, Copy, Debug, ValueEnum)]
enum CropArg {
    None,
    Garg,
    Eigen,
}

/// Depth metrics (abs_rel, sq_rel, rmse, rmse_log, log10, delta < 1.25^n)
/// as Monodepth2 computes them, averaged over images.
///
/// Predictions: for each ground-truth PNG `NAME.png` in --gt, the
/// prediction is `NAME.npy` (float32 metres, shape HxW) or `NAME.png`
/// (uint16 with --pred-scale units per metre, default the ground truth's)
/// in --pred. A prediction of another size is resized bilinearly to the
/// ground truth's.
#[derive(Parser, Debug)]
#[command(name = "eval-depth", bin_name = "ovo eval-depth")]
struct DepthArgs {
    /// Folder of ground-truth depth PNGs
    #[arg(long)]
    gt: PathBuf,
    /// Folder of predictions (NAME.npy or NAME.png)
    #[arg(long)]
    pred: PathBuf,
    /// Dataset conventions (scale, invalid value, crop, depth cap)
    #[arg(long, value_enum, default_value = "kitti")]
    format: DepthFormatArg,
    /// Override the crop of the format
    #[arg(long, value_enum)]
    crop: Option<CropArg>,
    /// Minimum valid depth, metres
    #[arg(long, default_value_t = 1e-3)]
    min_depth: f64,
    /// Maximum valid depth, metres (default: the format's)
    #[arg(long)]
    max_depth: Option<f64>,
    /// Units per metre of 16-bit PNG predictions (default: the ground truth's)
    #[arg(long)]
    pred_scale: Option<f32>,
    /// Evaluate metric depth: no per-image median scaling
    #[arg(long)]
    no_median_scaling: bool,
    /// Print JSON instead of text
    #[arg(long)]
    json: bool,
}

pub fn run_eval_depth(args: &[String]) -> Result<()> {
    let Some(a) = parse::<DepthArgs>(args)? else {
        return Ok(());
    };
    let format = match a.format {
        DepthFormatArg::Kitti => DepthFormat::Kitti,
        DepthFormatArg::Tum => DepthFormat::Tum,
        DepthFormatArg::SevenScenes => DepthFormat::SevenScenes,
        DepthFormatArg::Nyu => DepthFormat::Nyu,
    };
    let crop = match a.crop {
        Some(CropArg::None) => Crop::None,
        Some(CropArg::Garg) => Crop::Garg,
        Some(CropArg::Eigen) => Crop::Eigen,
        None => format.default_crop(),
    };
    let opts = DepthEvalOptions {
        min_depth: a.min_depth,
        max_depth: a.max_depth.unwrap_or(format.default_max_depth()),
        crop,
        median_scaling: !a.no_median_scaling,
    };
    if !(opts.min_depth > 0.0 && opts.max_depth > opts.min_depth) {
        bail!("need 0 < --min-depth < --max-depth");
    }
    let r = evaluate_dirs(&a.gt, &a.pred, format, a.pred_scale, &opts)?;
    let crop_name = match crop {
        Crop::None => "none",
        Crop::Garg => "garg",
        Crop::Eigen => "eigen",
    };
    let m = &r.metrics;
    if a.json {
        let v = json!({
            "images": r.images, "metrics": m, "crop": crop_name, "min_depth": opts.min_depth,
            "max_depth": opts.max_depth, "median_scaling": opts.median_scaling, "median_scale": r.median_scale,
        });
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        println!(
            "{} images, crop {}, depth ({}, {}) m, {}",
            r.images,
            crop_name,
            opts.min_depth,
            opts.max_depth,
            if opts.median_scaling {
                format!("median scaling (median ratio {:.4})", r.median_scale)
            } else {
                "no scaling".into()
            }
        );
        println!(
            "{:>9} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9}",
            "abs_rel", "sq_rel", "rmse", "rmse_log", "log10", "a1", "a2", "a3"
        );
        println!(
            "{:9.4} {:9.4} {:9.4} {:9.4} {:9.4} {:9.4} {:9.4} {:9.4}",
            m.abs_rel, m.sq_rel, m.rmse, m.rmse_log, m.log10, m.a1, m.a2, m.a3
        );
    }
    Ok(())
}
