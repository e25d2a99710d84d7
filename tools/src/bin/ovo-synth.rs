//! ovo-synth: renders a synthetic sequence with exact ground truth.

use std::path::PathBuf;
use std::time::Instant;

use clap::{Parser, ValueEnum};
use ovo_tools::synth::{generate, Config, Domain, Format};

#[derive(Clone, Copy, ValueEnum)]
enum DomainArg {
    Street,
    Indoor,
}

#[derive(Clone, Copy, ValueEnum)]
enum FormatArg {
    Kitti,
    Tum,
}

/// Deterministic renderer of textured 3D scenes with exact ground truth.
///
/// Domains: `street` (KITTI-like city driving at 10 Hz, default 128x416,
/// intrinsics fx=fy=718.856, cx=607.19, cy=185.22 at 370x1226 scaled) and
/// `indoor` (TUM-like hand-held camera in a room at 30 Hz, default 192x256,
/// fx=517.3, fy=516.5, cx=318.6, cy=255.3 at 480x640 scaled). Pinhole, no
/// distortion, pixel centres at integer coordinates; each axis is scaled by
/// its own ratio (so fx != fy at 128x416, as when resizing KITTI images).
///
/// KITTI layout (--format kitti): DIR/image_2/%06d.png (8-bit RGB),
/// DIR/depth_2/%06d.png (uint16, metres*256, 0 = invalid),
/// DIR/flow_2/%06d.png (flow from frame i to i+1, KITTI flow PNG: uint16 RGB,
/// R = u*64+2^15, G = v*64+2^15, B = 1 valid / 0 invalid; none for the last
/// frame), DIR/flow_2_back/%06d.png (flow from frame i to i-1, same
/// encoding; none for frame 0), DIR/calib.txt (P0..P3, 12 numbers each, P2 = [K | 0]),
/// DIR/times.txt (seconds), DIR/poses.txt (camera-to-world 3x4 row-major per
/// line, first pose identity).
///
/// TUM layout (--format tum): DIR/rgb/<t>.png, DIR/depth/<t>.png (uint16,
/// 5000 per metre, z-depth, 0 = invalid), DIR/flow/<t>.png (KITTI flow PNG,
/// to the next frame), DIR/flow_back/<t>.png (to the previous frame),
/// DIR/rgb.txt and DIR/depth.txt ('#' header lines, then
/// `timestamp filename`), DIR/groundtruth.txt (`timestamp tx ty tz qx qy qz
/// qw`, camera-to-world in a z-up world), DIR/intrinsics.txt (one line
/// `fx fy cx cy`).
///
/// Depth is the z-depth of the surface at the pixel centre; it is 0 where
/// there is no surface (sky) or beyond the format's range (255.99 m for
/// KITTI, 13.1 m for TUM). Flow is invalid where the surface point is
/// occluded in the next frame, leaves the image, or where there is no
/// surface; with --moving-objects it includes the objects' own motion. Same
/// arguments give identical bytes, whatever the thread count, and a shorter
/// sequence is a prefix of a longer one with the same seed.
#[derive(Parser)]
#[command(name = "ovo-synth", verbatim_doc_comment)]
struct Args {
    #[arg(long, value_enum)]
    domain: DomainArg,
    /// Number of frames.
    #[arg(long)]
    frames: usize,
    /// Seed of the sequence (scene layout, trajectory, sampling jitter).
    #[arg(long)]
    seed: u64,
    #[arg(long, value_enum)]
    format: FormatArg,
    /// Output directory (created).
    #[arg(long)]
    out: PathBuf,
    /// Image size HxW (default 128x416 for street, 192x256 for indoor).
    #[arg(long)]
    size: Option<String>,
    /// Add independently moving objects (cars; a cart and a person indoors).
    #[arg(long)]
    moving_objects: bool,
    /// Anti-aliasing: SS x SS jittered samples per pixel.
    #[arg(long, default_value_t = 3)]
    supersampling: usize,
}

fn parse_size(s: &str) -> anyhow::Result<(usize, usize)> {
    let (h, w) = s.split_once(['x', 'X']).ok_or_else(|| anyhow::anyhow!("--size {s:?}: expected HxW, e.g. 128x416"))?;
    let h = h.trim().parse().map_err(|_| anyhow::anyhow!("--size {s:?}: height is not a number"))?;
    let w = w.trim().parse().map_err(|_| anyhow::anyhow!("--size {s:?}: width is not a number"))?;
    Ok((h, w))
}

fn main() {
    if let Err(e) = run(Args::parse()) {
        eprintln!("ovo-synth: {e:#}");
        std::process::exit(1);
    }
}

fn run(a: Args) -> anyhow::Result<()> {
    let domain = match a.domain {
        DomainArg::Street => Domain::Street,
        DomainArg::Indoor => Domain::Indoor,
    };
    let (height, width) = match &a.size {
        Some(s) => parse_size(s)?,
        None => domain.default_size(),
    };
    let format = match a.format {
        FormatArg::Kitti => Format::Kitti,
        FormatArg::Tum => Format::Tum,
    };
    let config = Config {
        domain,
        frames: a.frames,
        seed: a.seed,
        height,
        width,
        moving_objects: a.moving_objects,
        supersampling: a.supersampling,
    };
    let start = Instant::now();
    let n = generate(&config, format, &a.out)?;
    let secs = start.elapsed().as_secs_f64();
    eprintln!("ovo-synth: {n} frames {height}x{width} in {secs:.2} s ({:.1} ms/frame) -> {}", 1e3 * secs / n as f64, a.out.display());
    Ok(())
}
