//! `ovo export`: a sequence's frames exactly as `ovo run`'s networks see
//! them (resized on pixel centres to the network size; stored as 8-bit RGB
//! PNG, so within half a grey level of the network's float input), with
//! the intrinsics at that size, the timestamps and the ground truth, in one
//! plain folder. Why: a peer written in another language (the classic
//! OpenCV odometry of `tools/reference/classic_vo.py`) then runs on the same
//! pixels as ovo, without reimplementing every dataset reader.
//!
//! Layout: `frames/%06d.png`, `intrinsics.txt` (`fx fy cx cy`), `times.txt`
//! (seconds, one per frame), `groundtruth.tum` (TUM `t tx ty tz qx qy qz
//! qw`, `T_w_c`, frames with a finite ground-truth pose only).

use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use clap::Parser;

use crate::datasets::{self, ColorMode};
use crate::eval::trajectory::{write_tum, Trajectory};
use crate::imageio::{write_rgb8, Image};

#[derive(Parser, Debug)]
#[command(name = "export", bin_name = "ovo export")]
struct ExportArgs {
    /// Sequence folder (KITTI, TUM, 7-Scenes or ovo-synth layout)
    #[arg(long)]
    sequence: PathBuf,
    /// Size HxW, or auto (as `ovo run`), or native
    #[arg(long, default_value = "auto")]
    size: String,
    /// Export only the first N frames
    #[arg(long)]
    frames: Option<usize>,
    /// Output folder (created; must not hold a previous export's frames)
    #[arg(long)]
    out: PathBuf,
}

pub fn run(args: &[String]) -> Result<()> {
    let Some(a) = super::parse_args::<ExportArgs>(args)? else { return Ok(()) };
    let seq = datasets::open(&a.sequence)?;
    let native = seq.native_size();
    let (w, h) = match a.size.as_str() {
        "native" => native,
        "auto" => {
            let (h, w) = super::run::auto_size(native);
            (w, h)
        }
        s => {
            let (h, w) = super::run::parse_size(s)?;
            (w, h)
        }
    };
    let n = a.frames.unwrap_or(seq.len()).min(seq.len());
    let frames_dir = a.out.join("frames");
    if frames_dir.join("000000.png").exists() {
        bail!("{}: already holds exported frames; choose an empty folder", a.out.display());
    }
    std::fs::create_dir_all(&frames_dir).with_context(|| format!("cannot create {}", frames_dir.display()))?;
    let k = seq.intrinsics().resized(native, (w, h));
    std::fs::write(a.out.join("intrinsics.txt"), format!("{:.17e} {:.17e} {:.17e} {:.17e}\n", k.fx, k.fy, k.cx, k.cy))
        .with_context(|| format!("cannot write {}", a.out.join("intrinsics.txt").display()))?;
    let mut times = String::new();
    let mut gt = Trajectory { stamps: Some(Vec::new()), poses: Vec::new() };
    for i in 0..n {
        let f = seq.frame(i, ColorMode::Rgb, Some((w, h)))?;
        let img = Image { width: w, height: h, channels: 3, data: f.image.data.iter().map(|v| (v * 255.0).round().clamp(0.0, 255.0) as u8).collect() };
        write_rgb8(&frames_dir.join(format!("{i:06}.png")), &img)?;
        let t = seq.timestamp(i)?;
        times.push_str(&format!("{t:.9}\n"));
        if let Some(p) = seq.gt_pose(i)?.filter(|p| p.is_finite()) {
            if gt.stamps.as_ref().and_then(|s| s.last()).is_none_or(|last| t > *last) {
                if let Some(s) = gt.stamps.as_mut() {
                    s.push(t);
                }
                gt.poses.push(p);
            }
        }
    }
    std::fs::write(a.out.join("times.txt"), times).with_context(|| format!("cannot write {}", a.out.join("times.txt").display()))?;
    if !gt.poses.is_empty() {
        write_tum(&a.out.join("groundtruth.tum"), &gt)?;
    }
    println!("exported {n} frames of {} at {w}x{h} to {} ({} ground-truth poses)", seq.name(), a.out.display(), gt.poses.len());
    Ok(())
}
