//! KITTI odometry: `SEQ/image_0` or `SEQ/image_2` (`%06d.png`),
//! `SEQ/calib.txt` (`P0:`..`P3:` lines, 12 numbers each; other lines such
//! as `Tr:` are ignored), `SEQ/times.txt`, and poses in `SEQ/poses.txt`
//! (ovo-synth), `SEQ/poses/NN.txt` (the only file there), or
//! `SEQ/../../poses/NAME.txt` (the official layout). The
//! ovo-synth layout adds `depth_2/%06d.png` (uint16, metres * 256, 0
//! invalid) and `flow_2/%06d.png` (KITTI flow PNG, frame i to i + 1).
//!
//! Official KITTI poses belong to the left gray camera (cam 0); with
//! `image_2` they are off by cam 2's ~6 cm baseline (not corrected here).

// `!(x > 0.0)` is deliberate throughout: NaN must fail these checks.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};

use super::{check_index, read_depth_png, DepthMap, Intrinsics, Sequence};
use crate::eval::se3::Pose;
use crate::eval::trajectory::{data_lines, parse_numbers, read_kitti, read_text, read_times};
use crate::imageio::{self, FlowField};

#[derive(Clone, Debug, Default)]
pub struct KittiOptions {
    /// 0 or 2; `None` picks image_2 if present, else image_0.
    pub camera: Option<u8>,
    /// An explicit pose file, overriding the search.
    pub poses: Option<PathBuf>,
}

#[derive(Debug)]
pub struct Kitti {
    dir: PathBuf,
    camera: u8,
    size: (usize, usize),
    k: Intrinsics,
    times: Vec<f64>,
    poses: Option<Vec<Pose>>,
    has_depth: bool,
    has_flow: bool,
}

/// Parses `calib.txt` into its `Pn` projection matrices.
pub fn read_calib(path: &Path) -> Result<[Option<[f64; 12]>; 4]> {
    let text = read_text(path)?;
    let mut out = [None; 4];
    for (n, line) in data_lines(&text) {
        let Some((key, rest)) = line.split_once(':') else {
            bail!("{}:{}: expected `KEY: numbers`", path.display(), n);
        };
        let cam = match key.trim() {
            "P0" => 0,
            "P1" => 1,
            "P2" => 2,
            "P3" => 3,
            _ => continue,
        };
        let v = parse_numbers(rest, path, n)?;
        let arr: [f64; 12] = v.as_slice().try_into().map_err(|_| {
            anyhow::anyhow!(
                "{}:{}: {} needs 12 numbers, found {}",
                path.display(),
                n,
                key.trim(),
                v.len()
            )
        })?;
        out[cam] = Some(arr);
    }
    Ok(out)
}

impl Kitti {
    pub fn open(dir: &Path, opts: &KittiOptions) -> Result<Kitti> {
        let camera = match opts.camera {
            Some(c @ (0 | 2)) => c,
            Some(c) => bail!("KITTI camera must be 0 or 2, got {c}"),
            None if dir.join("image_2").is_dir() => 2,
            None if dir.join("image_0").is_dir() => 0,
            None => bail!("{}: neither image_2/ nor image_0/ exists", dir.display()),
        };
        let calib_path = dir.join("calib.txt");
        let calib = read_calib(&calib_path)?;
        let p = calib[camera as usize].with_context(|| {
            format!(
                "{}: no P{} line for image_{}",
                calib_path.display(),
                camera,
                camera
            )
        })?;
        let k = Intrinsics {
            fx: p[0],
            fy: p[5],
            cx: p[2],
            cy: p[6],
        };
        if !(k.fx > 0.0 && k.fy > 0.0) {
            bail!(
                "{}: P{} has non-positive focal lengths",
                calib_path.display(),
                camera
            );
        }
        let times = read_times(&dir.join("times.txt"))?;
        if times.is_empty() {
            bail!("{}: no frames", dir.join("times.txt").display());
        }
        let mut seq = Kitti {
            dir: dir.to_path_buf(),
            camera,
            size: (0, 0),
            k,
            times,
            poses: None,
            has_depth: false,
            has_flow: false,
        };
        for i in 0..seq.times.len() {
            let p = seq.image_path(i)?;
            if !p.is_file() {
                bail!(
                    "{}: missing image for frame {} of {} listed in times.txt",
                    p.display(),
                    i,
                    seq.times.len()
                );
            }
        }
        let first = imageio::read_gray8(&seq.image_path(0)?)?;
        seq.size = (first.width, first.height);
        let pose_file = match &opts.poses {
            Some(p) => Some(p.clone()),
            None => {
                let name = dir
                    .file_name()
                    .map(|s| s.to_string_lossy().into_owned())
                    .unwrap_or_default();
                [
                    dir.join("poses.txt"),
                    dir.join("..")
                        .join("..")
                        .join("poses")
                        .join(format!("{name}.txt")),
                ]
                .into_iter()
                .find(|p| p.is_file())
            }
        };
        if let Some(pf) = pose_file {
            let traj = read_kitti(&pf)?;
            if traj.len() != seq.times.len() {
                bail!(
                    "{}: {} poses for {} frames in times.txt",
                    pf.display(),
                    traj.len(),
                    seq.times.len()
                );
            }
            seq.poses = Some(traj.poses);
        }
        seq.has_depth = dir.join(format!("depth_{camera}")).is_dir();
        seq.has_flow = dir.join(format!("flow_{camera}")).is_dir();
        Ok(seq)
    }

    pub fn camera(&self) -> u8 {
        self.camera
    }
}

impl Sequence for Kitti {
    fn name(&self) -> String {
        format!("kitti:{}", self.dir.display())
    }
    fn len(&self) -> usize {
        self.times.len()
    }
    fn native_size(&self) -> (usize, usize) {
        self.size
    }
    fn intrinsics(&self) -> Intrinsics {
        self.k
    }
    fn notes(&self) -> Vec<String> {
        if self.camera == 2 && !self.dir.join("poses.txt").is_file() {
            vec!["official KITTI poses are of camera 0; image_2 is ~6 cm to its side".into()]
        } else {
            Vec::new()
        }
    }
    fn timestamp(&self, i: usize) -> Result<f64> {
        check_index(i, self.len(), &self.name())?;
        Ok(self.times[i])
    }
    fn image_path(&self, i: usize) -> Result<PathBuf> {
        check_index(i, self.len(), &self.name())?;
        Ok(self
            .dir
            .join(format!("image_{}", self.camera))
            .join(format!("{i:06}.png")))
    }
    fn gt_pose(&self, i: usize) -> Result<Option<Pose>> {
        check_index(i, self.len(), &self.name())?;
        Ok(self.poses.as_ref().map(|p| p[i]))
    }
    fn gt_depth(&self, i: usize) -> Result<Option<DepthMap>> {
        check_index(i, self.len(), &self.name())?;
        if !self.has_depth {
            return Ok(None);
        }
        let p = self
            .dir
            .join(format!("depth_{}", self.camera))
            .join(format!("{i:06}.png"));
        Ok(Some(read_depth_png(&p, 256.0, None, self.size)?))
    }
    fn gt_flow(&self, i: usize) -> Result<Option<FlowField>> {
        check_index(i, self.len(), &self.name())?;
        if !self.has_flow || i + 1 >= self.len() {
            return Ok(None);
        }
        self.read_flow(&format!("flow_{}", self.camera), i).map(Some)
    }
    fn gt_flow_back(&self, i: usize) -> Result<Option<FlowField>> {
        check_index(i, self.len(), &self.name())?;
        let dir = format!("flow_{}_back", self.camera);
        if i == 0 || !self.dir.join(&dir).is_dir() {
            return Ok(None);
        }
        self.read_flow(&dir, i).map(Some)
    }
}

impl Kitti {
    /// `DIR/<sub>/%06d.png` as a flow field of the sequence's size.
    fn read_flow(&self, sub: &str, i: usize) -> Result<FlowField> {
        let p = self.dir.join(sub).join(format!("{i:06}.png"));
        let f = imageio::read_flow_png(&p)?;
        if (f.width, f.height) != self.size {
            bail!("{}: flow is {}x{}, the images are {}x{}", p.display(), f.width, f.height, self.size.0, self.size.1);
        }
        Ok(f)
    }
}
