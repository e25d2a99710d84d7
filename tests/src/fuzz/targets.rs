//! The parser targets of `ovo-fuzz`: every reader of outside input in the
//! shell, fed through the same function `ovo` calls (files written to the
//! target's scratch folder where the reader takes a path), with the result
//! checked where it is `Ok`.

use std::io::Cursor;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use ovo::cli::run_log::{self, FrameRow, FrameStatus, RunLog, TrajectoryFormat};
use ovo::datasets::{self, Sequence};
use ovo::eval::report::{evaluate, EvalOptions};
use ovo::eval::se3::Pose;
use ovo::eval::trajectory::{read_kitti, read_tum, Trajectory};
use ovo::eval::umeyama::Alignment;
use ovo::imageio::{self, Image};
use ovo::{geometry_io, weights};

use super::{ExecResult, Harness, Kind, Target};

fn fixtures() -> PathBuf {
    crate::fixtures()
}

fn read(p: &Path) -> Result<Vec<u8>> {
    std::fs::read(p).with_context(|| format!("fuzz seed {}", p.display()))
}

/// The outcome of a call that may fail: "ok" (with `detail`) or the error.
fn outcome<T>(r: &Result<T>, detail: impl FnOnce(&T) -> String) -> String {
    match r {
        Ok(v) => format!("ok {}", detail(v)),
        Err(e) => format!("{e:#}"),
    }
}

fn write(path: &Path, data: &[u8]) -> Result<(), String> {
    std::fs::write(path, data).map_err(|e| format!("cannot write the scratch file {}: {e}", path.display()))
}

fn check_image<T>(what: &str, img: &Image<T>, channels: usize) -> Result<(), String> {
    let n = img.width.checked_mul(img.height).and_then(|n| n.checked_mul(channels));
    if img.channels != channels || n != Some(img.data.len()) {
        return Err(format!(
            "{what}: {}x{}x{} image holds {} values",
            img.width,
            img.height,
            img.channels,
            img.data.len()
        ));
    }
    Ok(())
}

fn pose_ok(what: &str, p: &Pose) -> Result<(), String> {
    if p.is_finite() {
        Ok(())
    } else {
        Err(format!("{what}: non-finite pose {p:?}"))
    }
}

// ---------------------------------------------------------------- images

fn encode(img: &image::DynamicImage, format: image::ImageFormat) -> Result<Vec<u8>> {
    let mut c = Cursor::new(Vec::new());
    img.write_to(&mut c, format)?;
    Ok(c.into_inner())
}

/// Small crops of a bundled frame in the colour types the readers meet.
fn image_seeds(format: image::ImageFormat) -> Result<Vec<Vec<u8>>> {
    let src = fixtures().join("sequences/street-kitti/image_2/000000.png");
    let full = image::open(&src)?;
    let crop = full.crop_imm(40, 20, 16, 12);
    let mut out = vec![
        encode(&crop, format)?,
        encode(&image::DynamicImage::ImageLuma8(crop.to_luma8()), format)?,
        encode(&full.crop_imm(0, 0, 9, 7), format)?,
    ];
    if format == image::ImageFormat::Png {
        out.push(read(&src)?);
        out.push(encode(&image::DynamicImage::ImageRgba8(crop.to_rgba8()), format)?);
        out.push(encode(&image::DynamicImage::ImageLumaA8(crop.to_luma_alpha8()), format)?);
        out.push(encode(&image::DynamicImage::ImageRgb16(crop.to_rgb16()), format)?);
    } else {
        out.push(encode(&full.crop_imm(0, 0, 64, 32), format)?);
    }
    Ok(out)
}

/// `read_rgb8` and `read_gray8` of one file: they must agree.
fn colour_exec(path: PathBuf) -> impl FnMut(&[u8]) -> ExecResult {
    move |d| {
        write(&path, d)?;
        let rgb = imageio::read_rgb8(&path);
        let gray = imageio::read_gray8(&path);
        if let Ok(i) = &rgb {
            check_image("read_rgb8", i, 3)?;
        }
        if let Ok(i) = &gray {
            check_image("read_gray8", i, 1)?;
        }
        match (&rgb, &gray) {
            (Ok(a), Ok(b)) if (a.width, a.height) != (b.width, b.height) => {
                return Err(format!("rgb {}x{} but gray {}x{}", a.width, a.height, b.width, b.height))
            }
            (Ok(_), Err(e)) | (Err(e), Ok(_)) => return Err(format!("only one of rgb/gray decodes: {e:#}")),
            _ => {}
        }
        Ok(outcome(&rgb, |i| format!("{}x{}", i.width, i.height)))
    }
}

/// A colour-image target: seeds of `format`, mutated as `kind`, written to `file`.
fn image_target(scratch: &Path, format: image::ImageFormat, kind: Kind, file: &str) -> Result<Harness> {
    Ok(Harness { kind, seeds: image_seeds(format)?, max_len: 1 << 17, exec: Box::new(colour_exec(scratch.join(file))) })
}

fn png_target(scratch: &Path) -> Result<Harness> {
    image_target(scratch, image::ImageFormat::Png, Kind::Png, "frame.png")
}

fn jpeg_target(scratch: &Path) -> Result<Harness> {
    image_target(scratch, image::ImageFormat::Jpeg, Kind::Binary, "frame.jpg")
}

fn depth_target(scratch: &Path) -> Result<Harness> {
    let src = fixtures().join("sequences/street-kitti/depth_2/000000.png");
    let full = image::open(&src)?;
    let tum = fixtures().join("sequences/indoor-tum/depth");
    let tum_first = std::fs::read_dir(&tum)?.filter_map(|e| e.ok()).map(|e| e.path()).min().context("no TUM depth")?;
    let seeds = vec![
        encode(&full.crop_imm(30, 30, 16, 12), image::ImageFormat::Png)?,
        encode(&full.crop_imm(0, 0, 5, 3), image::ImageFormat::Png)?,
        read(&src)?,
        read(&tum_first)?,
    ];
    let path = scratch.join("depth.png");
    Ok(Harness {
        kind: Kind::Png,
        seeds,
        max_len: 1 << 17,
        exec: Box::new(move |d| {
            write(&path, d)?;
            let raw = imageio::read_u16(&path);
            if let Ok(i) = &raw {
                check_image("read_u16", i, 1)?;
            }
            let expect = raw.as_ref().map(|i| (i.width, i.height)).unwrap_or((16, 12));
            let depth = datasets::read_depth_png(&path, 256.0, Some(65535), expect);
            if let Ok(m) = &depth {
                check_image("read_depth_png", m, 1)?;
                if let Some(v) = m.data.iter().find(|v| !(v.is_finite() && **v >= 0.0)) {
                    return Err(format!("read_depth_png gave depth {v}"));
                }
            }
            if raw.is_ok() != depth.is_ok() {
                return Err("read_u16 and read_depth_png disagree on the same file".into());
            }
            Ok(outcome(&depth, |m| format!("{}x{}", m.width, m.height)))
        }),
    })
}

fn flow_target(scratch: &Path) -> Result<Harness> {
    let src = fixtures().join("sequences/street-kitti/flow_2/000000.png");
    let full = image::open(&src)?;
    let seeds = vec![
        encode(&full.crop_imm(50, 20, 16, 12), image::ImageFormat::Png)?,
        encode(&full.crop_imm(0, 0, 4, 3), image::ImageFormat::Png)?,
        read(&src)?,
    ];
    let path = scratch.join("flow.png");
    Ok(Harness {
        kind: Kind::Png,
        seeds,
        max_len: 1 << 18,
        exec: Box::new(move |d| {
            write(&path, d)?;
            let f = imageio::read_flow_png(&path);
            if let Ok(f) = &f {
                let n = f.width.checked_mul(f.height);
                if [f.u.len(), f.v.len(), f.valid.len()].iter().any(|&l| Some(l) != n) {
                    return Err(format!("{}x{} flow with {} / {} / {} values", f.width, f.height, f.u.len(), f.v.len(), f.valid.len()));
                }
                if f.u.iter().chain(&f.v).any(|x| !x.is_finite()) {
                    return Err("non-finite flow value".into());
                }
            }
            Ok(outcome(&f, |f| format!("{}x{}", f.width, f.height)))
        }),
    })
}

/// A `.npy` file as `numpy.save` writes it (format 1.0 or 2.0).
pub fn npy_bytes(shape: &str, values: &[f32], version: u8) -> Vec<u8> {
    let mut header = format!("{{'descr': '<f4', 'fortran_order': False, 'shape': ({shape}), }}");
    let pre = if version == 1 { 10 } else { 12 };
    while (pre + header.len() + 1) % 64 != 0 {
        header.push(' ');
    }
    header.push('\n');
    let mut out = b"\x93NUMPY".to_vec();
    out.push(version);
    out.push(0);
    if version == 1 {
        out.extend_from_slice(&(header.len() as u16).to_le_bytes());
    } else {
        out.extend_from_slice(&(header.len() as u32).to_le_bytes());
    }
    out.extend_from_slice(header.as_bytes());
    for v in values {
        out.extend_from_slice(&v.to_le_bytes());
    }
    out
}

fn npy_target(scratch: &Path) -> Result<Harness> {
    let vals: Vec<f32> = (0..12 * 16).map(|i| 1.0 + i as f32 * 0.25).collect();
    let seeds = vec![
        npy_bytes("12, 16", &vals, 1),
        npy_bytes("1, 12, 16", &vals, 2),
        npy_bytes("3, 2, 1", &vals[..6], 1),
        npy_bytes("2, 2", &[0.5, f32::MAX, 0.0, 1e-3], 3),
    ];
    let path = scratch.join("pred.npy");
    Ok(Harness {
        // The header is Python-literal text: token mutations reach the shape.
        kind: Kind::Text,
        seeds,
        max_len: 1 << 14,
        exec: Box::new(move |d| {
            write(&path, d)?;
            let r = imageio::read_npy_f32(&path);
            if let Ok((h, w, v)) = &r {
                if h.checked_mul(*w) != Some(v.len()) {
                    return Err(format!("read_npy_f32: shape {h}x{w} with {} values", v.len()));
                }
            }
            Ok(outcome(&r, |(h, w, _)| format!("{h}x{w}")))
        }),
    })
}

// -------------------------------------------------------------- datasets

fn copy_dir(from: &Path, to: &Path) -> Result<()> {
    std::fs::create_dir_all(to)?;
    for e in std::fs::read_dir(from)? {
        let e = e?;
        let dst = to.join(e.file_name());
        if e.file_type()?.is_dir() {
            copy_dir(&e.path(), &dst)?;
        } else {
            std::fs::copy(e.path(), dst)?;
        }
    }
    Ok(())
}

/// What a sequence that opened must satisfy.
fn check_sequence(seq: &dyn Sequence, depth_frames: usize) -> Result<String, String> {
    let k = seq.intrinsics();
    if !(k.fx > 0.0 && k.fy > 0.0 && k.fx.is_finite() && k.fy.is_finite() && k.cx.is_finite() && k.cy.is_finite()) {
        return Err(format!("intrinsics {k:?}"));
    }
    if seq.is_empty() || seq.native_size().0 == 0 || seq.native_size().1 == 0 {
        return Err(format!("{} frames of {:?}", seq.len(), seq.native_size()));
    }
    let mut poses = 0;
    for i in 0..seq.len() {
        match seq.timestamp(i) {
            Ok(t) if t.is_finite() => {}
            other => return Err(format!("frame {i}: timestamp {other:?}")),
        }
        match seq.gt_pose(i) {
            Ok(Some(p)) => {
                pose_ok(&format!("frame {i}"), &p)?;
                poses += 1;
            }
            Ok(None) => {}
            Err(e) => return Err(format!("frame {i}: gt_pose fails after open: {e:#}")),
        }
    }
    let mut depth = String::new();
    for i in 0..depth_frames.min(seq.len()) {
        match seq.gt_depth(i) {
            Ok(Some(d)) => check_image("gt_depth", &d, 1)?,
            Ok(None) => depth.push_str(" no-depth"),
            Err(e) => depth.push_str(&format!(" depth error {e:#}")),
        }
    }
    Ok(format!("ok {} frames {poses} poses{depth}", seq.len()))
}

/// A dataset target: the sequence `fixture` copied into the scratch folder,
/// the fuzzed bytes written to its file `file`, then `datasets::open`.
fn dataset_harness(scratch: &Path, fixture: &Path, file: &'static str, depth_frames: usize) -> Result<Harness> {
    let dir = scratch.join("seq");
    copy_dir(fixture, &dir)?;
    let seeds = vec![read(&fixture.join(file))?];
    let path = dir.join(file);
    Ok(Harness {
        kind: Kind::Text,
        seeds,
        max_len: 1 << 16,
        exec: Box::new(move |d| {
            write(&path, d)?;
            match datasets::open(&dir) {
                Ok(seq) => check_sequence(seq.as_ref(), depth_frames),
                Err(e) => Ok(format!("{e:#}")),
            }
        }),
    })
}

fn street() -> PathBuf {
    fixtures().join("sequences/street-kitti")
}

fn indoor() -> PathBuf {
    fixtures().join("sequences/indoor-tum")
}

/// A 7-Scenes folder of 3 frames built from the bundled indoor sequence:
/// its colour images and its ground truth as 4x4 pose files.
fn sevenscenes_target(scratch: &Path) -> Result<Harness> {
    let dir = scratch.join("seq");
    std::fs::create_dir_all(&dir)?;
    let tum = datasets::tum::Tum::open(&indoor())?;
    for i in 0..3 {
        std::fs::copy(tum.image_path(i)?, dir.join(format!("frame-{i:06}.color.png")))?;
        let p = tum.gt_pose(i)?.context("indoor fixture without ground truth")?;
        let m = p.to_3x4();
        let mut text = String::new();
        for r in 0..3 {
            text.push_str(&format!("{:.9e}\t{:.9e}\t{:.9e}\t{:.9e}\t\n", m[4 * r], m[4 * r + 1], m[4 * r + 2], m[4 * r + 3]));
        }
        text.push_str("0.000000000e0\t0.000000000e0\t0.000000000e0\t1.000000000e0\t\n");
        std::fs::write(dir.join(format!("frame-{i:06}.pose.txt")), text)?;
    }
    let path = dir.join("frame-000001.pose.txt");
    let seeds = vec![read(&path)?];
    Ok(Harness {
        kind: Kind::Text,
        seeds,
        max_len: 1 << 12,
        exec: Box::new(move |d| {
            write(&path, d)?;
            let direct = datasets::sevenscenes::read_pose_4x4(&path);
            if let Ok(p) = &direct {
                pose_ok("read_pose_4x4", p)?;
                // Projected onto SO(3): orthonormal with determinant +1.
                let r = &p.r;
                for i in 0..3 {
                    for j in 0..3 {
                        let dot: f64 = (0..3).map(|k| r[i][k] * r[j][k]).sum();
                        let want = if i == j { 1.0 } else { 0.0 };
                        if (dot - want).abs() > 1e-9 {
                            return Err(format!("read_pose_4x4: rotation not orthonormal: {r:?}"));
                        }
                    }
                }
                let det = r[0][0] * (r[1][1] * r[2][2] - r[1][2] * r[2][1]) - r[0][1] * (r[1][0] * r[2][2] - r[1][2] * r[2][0])
                    + r[0][2] * (r[1][0] * r[2][1] - r[1][1] * r[2][0]);
                if (det - 1.0).abs() > 1e-9 {
                    return Err(format!("read_pose_4x4: rotation with determinant {det}"));
                }
            }
            match datasets::open(&dir) {
                Ok(seq) => check_sequence(seq.as_ref(), 0),
                Err(e) => Ok(format!("{e:#}")),
            }
        }),
    })
}

// ------------------------------------------------------ geometry_io text

fn matches_target(scratch: &Path) -> Result<Harness> {
    let full = read(&fixtures().join("examples/kitti06_000000-000001.matches"))?;
    let text = String::from_utf8_lossy(&full);
    let head: String = text.lines().take(12).map(|l| format!("{l}\n")).collect();
    let path = scratch.join("pair.matches");
    Ok(Harness {
        kind: Kind::Text,
        seeds: vec![head.into_bytes(), full],
        max_len: 1 << 16,
        exec: Box::new(move |d| {
            write(&path, d)?;
            let m = geometry_io::read_matches(&path);
            if let Ok(m) = &m {
                if m.x0.len() != m.x1.len() || m.x0.iter().chain(&m.x1).flatten().any(|v| !v.is_finite()) {
                    return Err("read_matches: unequal or non-finite correspondences".into());
                }
            }
            Ok(outcome(&m, |m| m.x0.len().to_string()))
        }),
    })
}

fn points_target(scratch: &Path) -> Result<Harness> {
    // 3D-2D points of the bundled KITTI-like street frame: pixels of frame
    // 0 lifted with its ground-truth depth, with their pixels in frame 1.
    let seq = datasets::kitti::Kitti::open(&street(), &Default::default())?;
    let depth = seq.gt_depth(0)?.context("street fixture without depth")?;
    let flow = seq.gt_flow(0)?.context("street fixture without flow")?;
    let k = seq.intrinsics();
    let mut text = String::from("# X Y Z x y (bundled street-kitti, frame 0 -> 1)\n");
    for (n, i) in (0..depth.data.len()).step_by(397).enumerate().take(30) {
        let (x, y) = ((i % depth.width) as f64, (i / depth.width) as f64);
        let z = depth.data[i] as f64;
        if z > 0.0 && flow.valid[i] {
            let line = format!(
                "{:.6} {:.6} {:.6} {:.3} {:.3}\n",
                (x - k.cx) / k.fx * z,
                (y - k.cy) / k.fy * z,
                z,
                x + flow.u[i] as f64,
                y + flow.v[i] as f64
            );
            text.push_str(&line);
            if n % 7 == 3 {
                text.push('\n');
            }
        }
    }
    let path = scratch.join("pnp.points");
    Ok(Harness {
        kind: Kind::Text,
        seeds: vec![text.into_bytes()],
        max_len: 1 << 14,
        exec: Box::new(move |d| {
            write(&path, d)?;
            let p = geometry_io::read_points(&path);
            if let Ok(p) = &p {
                if p.world.len() != p.pixels.len()
                    || p.world.iter().flatten().chain(p.pixels.iter().flatten()).any(|v| !v.is_finite())
                {
                    return Err("read_points: unequal or non-finite correspondences".into());
                }
            }
            Ok(outcome(&p, |p| p.world.len().to_string()))
        }),
    })
}

fn intrinsics_target(_: &Path) -> Result<Harness> {
    Ok(Harness {
        kind: Kind::Text,
        seeds: vec![b"707.0912,707.0912,601.8873,183.1104".to_vec(), b"103.46, 103.3, 63.32, 50.66".to_vec()],
        max_len: 256,
        exec: Box::new(|d| {
            let s = String::from_utf8_lossy(d);
            let k = geometry_io::parse_intrinsics(&s);
            if let Ok(k) = &k {
                if !(k.iter().all(|v| v.is_finite()) && k[0] > 0.0 && k[1] > 0.0) {
                    return Err(format!("parse_intrinsics gave {k:?}"));
                }
            }
            Ok(outcome(&k, |_| String::new()))
        }),
    })
}

// --------------------------------------------------------------- weights

fn flownet_weights() -> PathBuf {
    fixtures().join("weights/flownet-street.safetensors")
}

fn check_tensors<T: Copy + Into<f64>>(what: &str, m: &std::collections::BTreeMap<String, weights::Tensor<T>>) -> Result<(), String> {
    for (name, t) in m {
        let n = t.shape.iter().try_fold(1usize, |a, &b| a.checked_mul(b));
        if n != Some(t.data.len()) {
            return Err(format!("{what}: tensor `{name}` of shape {:?} holds {} values", t.shape, t.data.len()));
        }
        if t.data.iter().any(|&v| !v.into().is_finite()) {
            return Err(format!("{what}: tensor `{name}` has a non-finite value"));
        }
    }
    Ok(())
}

/// Small safetensors files: three tensors of the shipped FlowNet (with
/// metadata), the same as F64, and an F16 tensor.
fn small_weights(scratch: &Path) -> Result<Vec<Vec<u8>>> {
    let all = weights::read_f32(&flownet_weights())?;
    let mut small: Vec<(&String, &weights::Tensor<f32>)> = all.iter().filter(|(_, t)| t.data.len() <= 200).collect();
    small.truncate(3);
    let p = scratch.join("seed.safetensors");
    let list: Vec<(&str, &[usize], &[f32])> = small.iter().map(|(n, t)| (n.as_str(), &t.shape[..], &t.data[..])).collect();
    weights::write_f32(&p, &list, &[("model", "FlowNet"), ("step", "1")])?;
    let mut out = vec![read(&p)?];
    let f64s: Vec<(String, Vec<usize>, Vec<u8>)> = small
        .iter()
        .map(|(n, t)| (n.to_string(), t.shape.clone(), t.data.iter().flat_map(|&v| f64::from(v).to_le_bytes()).collect()))
        .collect();
    let views: Vec<(String, safetensors::tensor::TensorView<'_>)> = f64s
        .iter()
        .map(|(n, s, b)| Ok((n.clone(), safetensors::tensor::TensorView::new(safetensors::Dtype::F64, s.clone(), b)?)))
        .collect::<Result<_>>()?;
    out.push(safetensors::serialize(views, None)?);
    let half = [0u8, 0x3c, 0, 0xc0];
    let v = safetensors::tensor::TensorView::new(safetensors::Dtype::F16, vec![2], &half)?;
    out.push(safetensors::serialize(vec![("h", v)], None)?);
    Ok(out)
}

fn weights_read_target(scratch: &Path) -> Result<Harness> {
    let seeds = small_weights(scratch)?;
    let path = scratch.join("w.safetensors");
    Ok(Harness {
        kind: Kind::Safetensors,
        seeds,
        max_len: 1 << 16,
        exec: Box::new(move |d| {
            write(&path, d)?;
            let a = weights::read_f32(&path);
            if let Ok(m) = &a {
                check_tensors("read_f32", m)?;
            }
            let b = weights::read_f64(&path);
            if let Ok(m) = &b {
                check_tensors("read_f64", m)?;
            }
            let c = weights::read_metadata(&path);
            Ok(format!(
                "{} | {} | {}",
                outcome(&a, |m| m.len().to_string()),
                outcome(&b, |m| m.len().to_string()),
                outcome(&c, |m| m.len().to_string())
            ))
        }),
    })
}

fn weights_load_target(scratch: &Path) -> Result<Harness> {
    use ovo_core::nn::flownet::{self, FlowNet, FlowNetConfig};
    use ovo_core::tape::Tape;
    const N: usize = 1024;
    let full = read(&flownet_weights())?;
    let hlen = u64::from_le_bytes(full[..8].try_into()?) as usize;
    let truncated = full[..(8 + hlen + 4096).min(full.len())].to_vec();
    let cfg = FlowNetConfig::small(64, 96, 1);
    let plan = flownet::plan(&cfg, false).map_err(|e| anyhow::anyhow!("{e:?}"))?;
    // The tape borrows its memory for the whole run: leak one buffer per
    // harness (a few MB, once per target run).
    let memory: &'static mut [f32] = Box::leak(vec![0.0f32; Tape::<N>::memory_len(&plan.tape)].into_boxed_slice());
    let mut tape: Tape<'static, N> = Tape::new(&plan.tape, memory).map_err(|e| anyhow::anyhow!("{e:?}"))?;
    let net = FlowNet::new(&mut tape, &cfg, 1).map_err(|e| anyhow::anyhow!("{e:?}"))?;
    let path = scratch.join("flownet.safetensors");
    std::fs::write(&path, &full)?;
    weights::load(&path, &net.registry, &mut tape).context("the shipped FlowNet weights must load")?;
    Ok(Harness {
        kind: Kind::Safetensors,
        seeds: vec![full, truncated],
        max_len: 8 << 20,
        exec: Box::new(move |d| {
            write(&path, d)?;
            let r = weights::load(&path, &net.registry, &mut tape);
            if r.is_ok() {
                for e in net.registry.entries() {
                    let v = tape.value(e.id).map_err(|err| format!("{err:?}"))?;
                    if v.iter().any(|x| !x.is_finite()) {
                        return Err(format!("load accepted a non-finite value in `{}`", e.name));
                    }
                }
            }
            Ok(outcome(&r, |_| String::new()))
        }),
    })
}

// ------------------------------------------------------------ trajectories

fn check_report(gt: &Trajectory, est: &Trajectory, scratch: &Path, kitti: bool) -> Result<String, String> {
    let mut out = String::new();
    for align in [Alignment::Sim3, Alignment::None] {
        let opts = EvalOptions { align, ..EvalOptions::default() };
        match evaluate(gt, est, &opts) {
            Ok(r) => {
                let nums = [r.scale, r.ate.rmse, r.ate.max, r.rpe_frame.trans.rmse, r.rpe_frame.rot_deg.rmse];
                if nums.iter().any(|v| !v.is_finite()) {
                    return Err(format!("evaluate ({}) gave non-finite numbers {nums:?}", align.name()));
                }
                let plot = ovo::plot::plot_top_view(&scratch.join("plot.png"), &r.gt_poses, &r.est_aligned, 64, kitti.then_some((0, 2)));
                out.push_str(&format!(" ok {} plot {}", r.poses, outcome(&plot, |_| String::new())));
            }
            Err(e) => out.push_str(&format!(" {e:#}")),
        }
    }
    Ok(out)
}

fn eval_kitti_target(scratch: &Path) -> Result<Harness> {
    let g = fixtures().join("golden/eval");
    let gt = read_kitti(&g.join("kitti06_gt.txt"))?;
    let seeds = vec![read(&g.join("kitti06_drift_est.txt"))?, read(&g.join("kitti06_noise_est.txt"))?, read(&g.join("kitti06x3_drift_est.txt"))?];
    let path = scratch.join("est.txt");
    let dir = scratch.to_path_buf();
    Ok(Harness {
        kind: Kind::Text,
        seeds,
        max_len: 1 << 16,
        exec: Box::new(move |d| {
            write(&path, d)?;
            match read_kitti(&path) {
                Ok(est) => {
                    for (i, p) in est.poses.iter().enumerate() {
                        pose_ok(&format!("read_kitti pose {i}"), p)?;
                    }
                    check_report(&gt, &est, &dir, true)
                }
                Err(e) => Ok(format!("{e:#}")),
            }
        }),
    })
}

fn eval_tum_target(scratch: &Path) -> Result<Harness> {
    let g = fixtures().join("golden/eval");
    let gt = read_tum(&g.join("tum_fr1xyz_gt.txt"))?;
    let seeds = vec![read(&g.join("tum_fr1xyz_drift_est.txt"))?, read(&g.join("tum_fr1xyz_gt.txt"))?];
    let path = scratch.join("est.tum");
    let dir = scratch.to_path_buf();
    Ok(Harness {
        kind: Kind::Text,
        seeds,
        max_len: 1 << 16,
        exec: Box::new(move |d| {
            write(&path, d)?;
            match read_tum(&path) {
                Ok(est) => {
                    let stamps = est.stamps.as_deref().unwrap_or(&[]);
                    if stamps.len() != est.poses.len() || stamps.windows(2).any(|w| w[1].partial_cmp(&w[0]) != Some(std::cmp::Ordering::Greater)) {
                        return Err("read_tum: stamps missing or not increasing".into());
                    }
                    for (i, p) in est.poses.iter().enumerate() {
                        pose_ok(&format!("read_tum pose {i}"), p)?;
                    }
                    check_report(&gt, &est, &dir, false)
                }
                Err(e) => Ok(format!("{e:#}")),
            }
        }),
    })
}

// ------------------------------------------------------------- sidecar

fn sidecar_target(scratch: &Path) -> Result<Harness> {
    let out = scratch.join("seed-traj.txt");
    let gt = read_kitti(&street().join("poses.txt"))?;
    let mut log = RunLog::create(&out, TrajectoryFormat::Kitti, "sequence=kitti:street-kitti mode=oracle flow=gt depth=gt-noisy seed=0", &[])?;
    let statuses = [FrameStatus::Tracked, FrameStatus::Tracked, FrameStatus::Skipped, FrameStatus::Fallback, FrameStatus::RotationOnly, FrameStatus::Tracked];
    for (i, (p, s)) in gt.poses.iter().zip(statuses).enumerate() {
        log.write(&FrameRow {
            frame: i,
            stamp: i as f64 * 0.1,
            status: s,
            solver: if s == FrameStatus::Skipped { "fallback".into() } else { "essential".into() },
            front_end: if s == FrameStatus::Skipped { "-".into() } else { "klt".into() },
            keyframe: i == 0 || i == 4,
            reference_keyframe: if i >= 4 { 4 } else { 0 },
            correspondences: 1800 - i,
            inliers: 1500 - i,
            pose: *p,
            note: if s == FrameStatus::Skipped { "cannot decode image frame 2".into() } else { String::new() },
        })?;
    }
    drop(log);
    let seeds = vec![read(&run_log::sidecar_path(&out))?];
    let path = scratch.join("run.frames.tsv");
    Ok(Harness {
        kind: Kind::Text,
        seeds,
        max_len: 1 << 15,
        exec: Box::new(move |d| {
            write(&path, d)?;
            let r = run_log::read_sidecar(&path);
            if let Ok((_, rows)) = &r {
                for (i, row) in rows.iter().enumerate() {
                    if row.frame != i {
                        return Err(format!("read_sidecar: row {i} is frame {}", row.frame));
                    }
                    pose_ok(&format!("read_sidecar frame {i}"), &row.pose)?;
                }
            }
            Ok(outcome(&r, |(_, rows)| rows.len().to_string()))
        }),
    })
}

/// The parser targets, in a fixed order.
pub fn parsers() -> Vec<Target> {
    vec![
        Target { name: "png", about: "imageio::read_rgb8/read_gray8 on PNG frames (chunk-aware, CRC fixed)", setup: png_target },
        Target { name: "jpeg", about: "imageio::read_rgb8/read_gray8 on JPEG frames", setup: jpeg_target },
        Target { name: "depth-png", about: "imageio::read_u16 and datasets::read_depth_png on 16-bit depth PNGs", setup: depth_target },
        Target { name: "flow-png", about: "imageio::read_flow_png on KITTI flow PNGs", setup: flow_target },
        Target { name: "npy", about: "imageio::read_npy_f32 (depth predictions of ovo eval-depth)", setup: npy_target },
        Target { name: "kitti-calib", about: "datasets::open on a KITTI folder with a fuzzed calib.txt", setup: |s| dataset_harness(s, &street(), "calib.txt", 0) },
        Target { name: "kitti-times", about: "datasets::open on a KITTI folder with a fuzzed times.txt", setup: |s| dataset_harness(s, &street(), "times.txt", 0) },
        Target { name: "kitti-poses", about: "datasets::open on a KITTI folder with a fuzzed poses.txt", setup: |s| dataset_harness(s, &street(), "poses.txt", 0) },
        Target { name: "tum-rgb", about: "datasets::open on a TUM folder with a fuzzed rgb.txt", setup: |s| dataset_harness(s, &indoor(), "rgb.txt", 0) },
        Target { name: "tum-depth", about: "datasets::open + gt_depth on a TUM folder with a fuzzed depth.txt", setup: |s| dataset_harness(s, &indoor(), "depth.txt", 2) },
        Target { name: "tum-groundtruth", about: "datasets::open on a TUM folder with a fuzzed groundtruth.txt", setup: |s| dataset_harness(s, &indoor(), "groundtruth.txt", 0) },
        Target { name: "tum-intrinsics", about: "datasets::open on a TUM folder with a fuzzed intrinsics.txt", setup: |s| dataset_harness(s, &indoor(), "intrinsics.txt", 0) },
        Target { name: "7scenes-pose", about: "sevenscenes::read_pose_4x4 and datasets::open on a 7-Scenes folder with a fuzzed frame-000001.pose.txt", setup: sevenscenes_target },
        Target { name: "matches", about: "geometry_io::read_matches (ovo pose2 input)", setup: matches_target },
        Target { name: "points", about: "geometry_io::read_points (ovo pnp input)", setup: points_target },
        Target { name: "intrinsics", about: "geometry_io::parse_intrinsics (--intrinsics fx,fy,cx,cy)", setup: intrinsics_target },
        Target { name: "weights-read", about: "weights::read_f32/read_f64/read_metadata on small safetensors files", setup: weights_read_target },
        Target { name: "weights-load", about: "weights::load of the shipped FlowNet file (header mutated, truncated) into a FlowNet registry", setup: weights_load_target },
        Target { name: "eval-kitti", about: "trajectory::read_kitti + report::evaluate + plot (ovo eval --format kitti)", setup: eval_kitti_target },
        Target { name: "eval-tum", about: "trajectory::read_tum + report::evaluate + plot (ovo eval --format tum)", setup: eval_tum_target },
        Target { name: "sidecar", about: "run_log::read_sidecar (the per-frame file ovo run --resume reads)", setup: sidecar_target },
    ]
}
