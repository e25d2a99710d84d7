//! Microsoft 7-Scenes: `frame-XXXXXX.color.png|jpg`, `.depth.png` (uint16
//! millimetres, 65535 invalid) and `.pose.txt` (4x4 camera-to-world).
//!
//! Rotations in the pose files are slightly non-orthonormal (singular
//! values 0.99992-0.99996); each is projected onto SO(3) by SVD, or a
//! perfect estimate would show false rotation error.
//!
//! Camera choice: the poses and the 585 px focal length belong to the
//! depth camera; the colour camera is not registered to it. Frames are the
//! colour images, with focal 525 px and the principal point at the image
//! centre (the value commonly used for 7-Scenes colour); depth is returned
//! as stored (in the depth camera, focal `DEPTH_FOCAL`). Measured on
//! redkitchen: warping frame 50 into 60 with ground-truth depth and pose,
//! projecting into the colour image with 525 px gives a mean photometric
//! error of 0.036 against 0.047 with 585 px (0.104 without warp); 100->110:
//! 0.028 against 0.048. Indoor numbers on 7-Scenes carry this
//! approximation.

use std::path::{Path, PathBuf};

use anyhow::{bail, Result};

use super::{check_index, read_depth_png, DepthMap, Intrinsics, Sequence};
use crate::eval::se3::{project_to_so3, Pose};
use crate::eval::trajectory::{data_lines, parse_numbers, read_text};
use crate::imageio::{self, FlowField};

/// Focal length of the colour camera used for frames, pixels.
pub const COLOR_FOCAL: f64 = 525.0;
/// Focal length of the depth camera (the one the poses belong to), pixels.
pub const DEPTH_FOCAL: f64 = 585.0;

#[derive(Debug)]
pub struct SevenScenes {
    dir: PathBuf,
    color: Vec<PathBuf>,
    poses: Vec<Pose>,
    size: (usize, usize),
}

/// Reads a 4x4 pose file and projects its rotation onto SO(3).
pub fn read_pose_4x4(path: &Path) -> Result<Pose> {
    let text = read_text(path)?;
    let mut rows = Vec::new();
    for (n, line) in data_lines(&text) {
        let v = parse_numbers(line, path, n)?;
        if v.len() != 4 {
            bail!(
                "{}:{}: expected 4 numbers per row, found {}",
                path.display(),
                n,
                v.len()
            );
        }
        rows.push(v);
    }
    if rows.len() != 4 {
        bail!("{}: expected 4 rows, found {}", path.display(), rows.len());
    }
    let m = [
        [rows[0][0], rows[0][1], rows[0][2]],
        [rows[1][0], rows[1][1], rows[1][2]],
        [rows[2][0], rows[2][1], rows[2][2]],
    ];
    let Some(r) = project_to_so3(&m) else {
        bail!("{}: degenerate rotation", path.display())
    };
    Ok(Pose {
        r,
        t: [rows[0][3], rows[1][3], rows[2][3]],
    })
}

impl SevenScenes {
    pub fn open(dir: &Path) -> Result<SevenScenes> {
        let mut color = Vec::new();
        let mut poses = Vec::new();
        loop {
            let i = color.len();
            let pose = dir.join(format!("frame-{i:06}.pose.txt"));
            if !pose.is_file() {
                break;
            }
            let png = dir.join(format!("frame-{i:06}.color.png"));
            let jpg = dir.join(format!("frame-{i:06}.color.jpg"));
            let img = if png.is_file() {
                png
            } else if jpg.is_file() {
                jpg
            } else {
                bail!(
                    "{}: missing colour image for frame {} (.color.png or .color.jpg)",
                    dir.display(),
                    i
                );
            };
            poses.push(read_pose_4x4(&pose)?);
            color.push(img);
        }
        if color.is_empty() {
            bail!("{}: no frame-000000.pose.txt", dir.display());
        }
        let first = imageio::read_gray8(&color[0])?;
        Ok(SevenScenes {
            dir: dir.to_path_buf(),
            color,
            poses,
            size: (first.width, first.height),
        })
    }

    /// Intrinsics of the depth camera (the one the poses belong to).
    pub fn depth_intrinsics(&self) -> Intrinsics {
        let (w, h) = self.size;
        Intrinsics {
            fx: DEPTH_FOCAL,
            fy: DEPTH_FOCAL,
            cx: w as f64 / 2.0,
            cy: h as f64 / 2.0,
        }
    }
}

impl Sequence for SevenScenes {
    fn name(&self) -> String {
        format!("7scenes:{}", self.dir.display())
    }
    fn len(&self) -> usize {
        self.color.len()
    }
    fn native_size(&self) -> (usize, usize) {
        self.size
    }
    fn intrinsics(&self) -> Intrinsics {
        let (w, h) = self.size;
        Intrinsics {
            fx: COLOR_FOCAL,
            fy: COLOR_FOCAL,
            cx: w as f64 / 2.0,
            cy: h as f64 / 2.0,
        }
    }
    fn notes(&self) -> Vec<String> {
        vec![format!(
            "7-Scenes: poses and depth belong to the depth camera (focal {DEPTH_FOCAL}); colour frames use focal {COLOR_FOCAL} and are not registered to it"
        )]
    }
    fn timestamp(&self, i: usize) -> Result<f64> {
        check_index(i, self.len(), &self.name())?;
        // 7-Scenes has no timestamps; the Kinect ran at 30 Hz.
        Ok(i as f64 / 30.0)
    }
    fn image_path(&self, i: usize) -> Result<PathBuf> {
        check_index(i, self.len(), &self.name())?;
        Ok(self.color[i].clone())
    }
    fn gt_pose(&self, i: usize) -> Result<Option<Pose>> {
        check_index(i, self.len(), &self.name())?;
        Ok(Some(self.poses[i]))
    }
    fn gt_depth(&self, i: usize) -> Result<Option<DepthMap>> {
        check_index(i, self.len(), &self.name())?;
        let p = self.dir.join(format!("frame-{i:06}.depth.png"));
        if !p.is_file() {
            return Ok(None);
        }
        Ok(Some(read_depth_png(&p, 1000.0, Some(65535), self.size)?))
    }
    fn gt_flow(&self, i: usize) -> Result<Option<FlowField>> {
        check_index(i, self.len(), &self.name())?;
        Ok(None)
    }
}
