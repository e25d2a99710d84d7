//! Writes rendered frames in the real dataset layouts (KITTI odometry, TUM
//! RGB-D) with ground-truth depth and flow PNGs.

use std::fs;
use std::io::BufWriter;
use std::path::Path;

use anyhow::{Context, Result};

use super::math::{Pose, M3};
use super::render::{FlowPx, FrameOut};
use super::scene::Intrinsics;

/// PNG pixel layouts written here.
pub enum PngKind {
    Rgb8,
    Gray16,
    Rgb16,
}

/// Encodes `data` (bytes for 8-bit, native u16 for 16-bit, packed in `u16s`).
pub fn write_png(path: &Path, w: usize, h: usize, kind: PngKind, bytes: &[u8], u16s: &[u16]) -> Result<()> {
    let file = fs::File::create(path).with_context(|| format!("cannot create {}", path.display()))?;
    let mut enc = png::Encoder::new(BufWriter::new(file), w as u32, h as u32);
    let (colour, depth) = match kind {
        PngKind::Rgb8 => (png::ColorType::Rgb, png::BitDepth::Eight),
        PngKind::Gray16 => (png::ColorType::Grayscale, png::BitDepth::Sixteen),
        PngKind::Rgb16 => (png::ColorType::Rgb, png::BitDepth::Sixteen),
    };
    enc.set_color(colour);
    enc.set_depth(depth);
    let mut writer = enc.write_header().with_context(|| format!("cannot write {}", path.display()))?;
    let data: Vec<u8> = match kind {
        PngKind::Rgb8 => bytes.to_vec(),
        _ => u16s.iter().flat_map(|v| v.to_be_bytes()).collect(),
    };
    writer.write_image_data(&data).with_context(|| format!("cannot write {}", path.display()))?;
    writer.finish().with_context(|| format!("cannot finish {}", path.display()))?;
    Ok(())
}

/// Depth in metres to uint16 at `per_metre` (0 where invalid or too far).
pub fn encode_depth(depth: &[f32], per_metre: f64) -> Vec<u16> {
    depth
        .iter()
        .map(|&z| {
            let q = (z as f64 * per_metre).round();
            if z > 0.0 && (1.0..=65535.0).contains(&q) {
                q as u16
            } else {
                0
            }
        })
        .collect()
}

/// KITTI flow PNG channels: u*64 + 2^15, v*64 + 2^15, valid.
pub fn encode_flow(flow: &[FlowPx]) -> Vec<u16> {
    let mut out = Vec::with_capacity(flow.len() * 3);
    for f in flow {
        if f.valid {
            out.push(((f.u as f64) * 64.0 + 32768.0).round().clamp(0.0, 65535.0) as u16);
            out.push(((f.v as f64) * 64.0 + 32768.0).round().clamp(0.0, 65535.0) as u16);
            out.push(1);
        } else {
            out.extend_from_slice(&[32768, 32768, 0]);
        }
    }
    out
}

/// C-style `%.{prec}e` (two-digit signed exponent), as KITTI files use.
pub fn sci(x: f64, prec: usize) -> String {
    let s = format!("{:.*e}", prec, x);
    match s.split_once('e') {
        Some((m, e)) => {
            let (sign, digits) = if let Some(d) = e.strip_prefix('-') { ('-', d) } else { ('+', e) };
            format!("{m}e{sign}{digits:0>2}")
        }
        None => s,
    }
}

fn create_dirs(out: &Path, subs: &[&str]) -> Result<()> {
    for s in subs {
        let d = out.join(s);
        fs::create_dir_all(&d).with_context(|| format!("cannot create {}", d.display()))?;
    }
    Ok(())
}

fn write_text(path: &Path, text: &str) -> Result<()> {
    fs::write(path, text).with_context(|| format!("cannot write {}", path.display()))
}

pub struct KittiWriter;

impl KittiWriter {
    pub fn prepare(out: &Path) -> Result<()> {
        create_dirs(out, &["image_2", "depth_2", "flow_2", "flow_2_back"])
    }

    /// calib.txt (P0..P3), times.txt and poses.txt (relative to frame 0).
    pub fn write_meta(out: &Path, k: &Intrinsics, camera: &[Pose], dt: f64) -> Result<()> {
        let p = |tx: f64| {
            [k.fx, 0.0, k.cx, tx, 0.0, k.fy, k.cy, 0.0, 0.0, 0.0, 1.0, 0.0].iter().map(|v| sci(*v, 12)).collect::<Vec<_>>().join(" ")
        };
        // P1/P3 describe a right camera 0.54 m away as in KITTI; only the
        // left colour camera (P2 = [K | 0]) is rendered.
        let right = -k.fx * 0.54;
        let calib = format!("P0: {}\nP1: {}\nP2: {}\nP3: {}\n", p(0.0), p(right), p(0.0), p(right));
        write_text(&out.join("calib.txt"), &calib)?;
        let times: String = (0..camera.len()).map(|i| sci(i as f64 * dt, 6) + "\n").collect();
        write_text(&out.join("times.txt"), &times)?;
        let inv0 = camera.first().copied().unwrap_or(Pose::IDENTITY).inverse();
        let poses: String = camera
            .iter()
            .enumerate()
            // Frame 0 is written as the exact identity (no rounding residue).
            .map(|(i, c)| if i == 0 { Pose::IDENTITY } else { inv0.compose(c) })
            .map(|c| c.to_3x4().iter().map(|v| sci(*v, 9)).collect::<Vec<_>>().join(" ") + "\n")
            .collect();
        write_text(&out.join("poses.txt"), &poses)
    }

    pub fn write_frame(out: &Path, i: usize, f: &FrameOut) -> Result<()> {
        let name = format!("{i:06}.png");
        write_png(&out.join("image_2").join(&name), f.width, f.height, PngKind::Rgb8, &f.rgb, &[])?;
        write_png(&out.join("depth_2").join(&name), f.width, f.height, PngKind::Gray16, &[], &encode_depth(&f.depth, 256.0))?;
        if let Some(flow) = &f.flow {
            write_png(&out.join("flow_2").join(&name), f.width, f.height, PngKind::Rgb16, &[], &encode_flow(flow))?;
        }
        // Flow from frame i to i - 1, named after frame i.
        if let Some(flow) = &f.flow_back {
            write_png(&out.join("flow_2_back").join(&name), f.width, f.height, PngKind::Rgb16, &[], &encode_flow(flow))?;
        }
        Ok(())
    }
}

pub struct TumWriter;

/// Rotation taking the renderer's y-down world to a z-up world (as a motion
/// capture system's): x stays, y_new = z, z_new = -y.
const Y_DOWN_TO_Z_UP: M3 = M3([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]]);

impl TumWriter {
    /// Timestamp of frame `i` as TUM prints it (seconds, 6 decimals), from
    /// integer microseconds so that names are exact.
    pub fn timestamp(i: usize, dt: f64) -> String {
        let base_us: u64 = 1_700_000_000_000_000;
        let us = base_us + (i as f64 * dt * 1e6).round() as u64;
        format!("{}.{:06}", us / 1_000_000, us % 1_000_000)
    }

    pub fn prepare(out: &Path) -> Result<()> {
        create_dirs(out, &["rgb", "depth", "flow", "flow_back"])
    }

    pub fn write_meta(out: &Path, k: &Intrinsics, camera: &[Pose], dt: f64, label: &str) -> Result<()> {
        let ts: Vec<String> = (0..camera.len()).map(|i| Self::timestamp(i, dt)).collect();
        let list = |title: &str, dir: &str| {
            let mut s = format!("# {title}\n# file: '{label}'\n# timestamp filename\n");
            for t in &ts {
                s += &format!("{t} {dir}/{t}.png\n");
            }
            s
        };
        write_text(&out.join("rgb.txt"), &list("color images", "rgb"))?;
        write_text(&out.join("depth.txt"), &list("depth maps", "depth"))?;
        let to_world = Pose::new(Y_DOWN_TO_Z_UP, Default::default());
        let mut gt = format!("# ground truth trajectory\n# file: '{label}'\n# timestamp tx ty tz qx qy qz qw\n");
        for (t, c) in ts.iter().zip(camera) {
            let p = to_world.compose(c);
            let q = p.r.to_quaternion();
            gt += &format!("{t} {:.7} {:.7} {:.7} {:.7} {:.7} {:.7} {:.7}\n", p.t.x, p.t.y, p.t.z, q[0], q[1], q[2], q[3]);
        }
        write_text(&out.join("groundtruth.txt"), &gt)?;
        write_text(&out.join("intrinsics.txt"), &format!("{} {} {} {}\n", k.fx, k.fy, k.cx, k.cy))
    }

    pub fn write_frame(out: &Path, i: usize, dt: f64, f: &FrameOut) -> Result<()> {
        let name = format!("{}.png", Self::timestamp(i, dt));
        write_png(&out.join("rgb").join(&name), f.width, f.height, PngKind::Rgb8, &f.rgb, &[])?;
        write_png(&out.join("depth").join(&name), f.width, f.height, PngKind::Gray16, &[], &encode_depth(&f.depth, 5000.0))?;
        if let Some(flow) = &f.flow {
            write_png(&out.join("flow").join(&name), f.width, f.height, PngKind::Rgb16, &[], &encode_flow(flow))?;
        }
        if let Some(flow) = &f.flow_back {
            write_png(&out.join("flow_back").join(&name), f.width, f.height, PngKind::Rgb16, &[], &encode_flow(flow))?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sci_prints_like_c_printf_e() {
        // The number format of KITTI's times.txt, poses and calib files.
        assert_eq!(sci(0.0, 6), "0.000000e+00");
        assert_eq!(sci(0.1, 6), "1.000000e-01");
        assert_eq!(sci(-1234.5, 4), "-1.2345e+03");
        assert_eq!(sci(1e-120, 2), "1.00e-120");
    }

    #[test]
    fn tum_timestamps_are_exact_microseconds() {
        assert_eq!(TumWriter::timestamp(0, 1.0 / 30.0), "1700000000.000000");
        assert_eq!(TumWriter::timestamp(1, 1.0 / 30.0), "1700000000.033333");
        assert_eq!(TumWriter::timestamp(30, 1.0 / 30.0), "1700000001.000000");
    }

    #[test]
    fn depth_encoding_marks_out_of_range_invalid() {
        let d = encode_depth(&[0.0, 1.0, 300.0, -2.0, f32::NAN], 256.0);
        assert_eq!(d, vec![0, 256, 0, 0, 0]);
    }
}
