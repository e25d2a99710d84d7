//! TUM RGB-D: `rgb.txt`, `depth.txt` (`timestamp filename` lines),
//! `groundtruth.txt` (`timestamp tx ty tz qx qy qz qw`, `T_w_c` of the
//! colour camera), depth PNGs at 5000 per metre. Depth and ground truth are
//! associated to each colour frame as TUM's `associate.py` does: all pairs
//! closer than 0.02 s, taken greedily from the closest, each stamp used
//! once. Frames are the colour images; a frame without a match has no
//! depth or pose.
//!
//! Intrinsics: `intrinsics.txt` (`fx fy cx cy`, written by ovo-synth) if
//! present, else the published values of the freiburg1/2/3 camera named in
//! the folder. fr1 and fr2 images are NOT undistorted (see `notes`).
//! ovo-synth adds `flow/<timestamp>.png` (KITTI flow PNG, frame i to i+1).

// `!(x > 0.0)` is deliberate throughout: NaN must fail these checks.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};

use super::{check_index, read_depth_png, DepthMap, Intrinsics, Sequence};
use crate::eval::se3::Pose;
use crate::eval::trajectory::{data_lines, parse_numbers, read_text, read_tum};
use crate::imageio::{self, FlowField};

/// associate.py's default maximum time difference, seconds.
pub const MAX_DIFF: f64 = 0.02;

#[derive(Debug)]
pub struct Tum {
    dir: PathBuf,
    stamps: Vec<f64>,
    rgb: Vec<PathBuf>,
    depth: Vec<Option<PathBuf>>,
    poses: Vec<Option<Pose>>,
    size: (usize, usize),
    k: Intrinsics,
    notes: Vec<String>,
}

/// Reads a `timestamp filename` list (rgb.txt, depth.txt).
pub fn read_file_list(path: &Path) -> Result<Vec<(f64, String)>> {
    let text = read_text(path)?;
    let mut out = Vec::new();
    for (n, line) in data_lines(&text) {
        let mut it = line.split_whitespace();
        let (Some(ts), Some(file), None) = (it.next(), it.next(), it.next()) else {
            bail!("{}:{}: expected `timestamp filename`", path.display(), n);
        };
        // One number: `,` also separates numbers, so `1,2` or `,` are not
        // one timestamp.
        let [t] = parse_numbers(ts, path, n)?[..] else {
            bail!("{}:{}: `{ts}` is not one timestamp", path.display(), n);
        };
        out.push((t, file.to_string()));
    }
    Ok(out)
}

/// associate.py: greedy one-to-one matching of `a` and `b` stamps closer
/// than `max_diff`, closest first. Returns, for each index of `a`, the
/// matched index of `b`.
pub fn associate(a: &[f64], b: &[f64], max_diff: f64) -> Vec<Option<usize>> {
    let mut order_b: Vec<usize> = (0..b.len()).collect();
    order_b.sort_by(|&i, &j| b[i].total_cmp(&b[j]).then(i.cmp(&j)));
    let sorted_b: Vec<f64> = order_b.iter().map(|&i| b[i]).collect();
    let mut cands = Vec::new();
    for (i, &t) in a.iter().enumerate() {
        let lo = sorted_b.partition_point(|&x| x <= t - max_diff);
        for k in lo..sorted_b.len() {
            let d = (t - sorted_b[k]).abs();
            if sorted_b[k] >= t + max_diff {
                break;
            }
            if d < max_diff {
                cands.push((d, t, sorted_b[k], i, order_b[k]));
            }
        }
    }
    cands.sort_by(|x, y| {
        x.0.total_cmp(&y.0)
            .then(x.1.total_cmp(&y.1))
            .then(x.2.total_cmp(&y.2))
            .then(x.3.cmp(&y.3))
    });
    let mut out = vec![None; a.len()];
    let mut used_b = vec![false; b.len()];
    for (_, _, _, i, j) in cands {
        if out[i].is_none() && !used_b[j] {
            out[i] = Some(j);
            used_b[j] = true;
        }
    }
    out
}

fn intrinsics_for(dir: &Path) -> Result<(Intrinsics, Vec<String>)> {
    let file = dir.join("intrinsics.txt");
    if file.is_file() {
        let text = read_text(&file)?;
        let mut lines = data_lines(&text);
        let (n, line) = lines
            .next()
            .with_context(|| format!("{}: empty", file.display()))?;
        let v = parse_numbers(line, &file, n)?;
        if v.len() != 4 || !(v[0] > 0.0 && v[1] > 0.0) {
            bail!(
                "{}:{}: expected `fx fy cx cy` with positive focal lengths",
                file.display(),
                n
            );
        }
        return Ok((
            Intrinsics {
                fx: v[0],
                fy: v[1],
                cx: v[2],
                cy: v[3],
            },
            Vec::new(),
        ));
    }
    let name = dir.to_string_lossy();
    let distorted = |k: Intrinsics, d: &str| {
        (
            k,
            vec![format!(
                "TUM images are not undistorted; published distortion {d} is ignored"
            )],
        )
    };
    if name.contains("freiburg1") {
        Ok(distorted(
            Intrinsics {
                fx: 517.3,
                fy: 516.5,
                cx: 318.6,
                cy: 255.3,
            },
            "(0.2624, -0.9531, -0.0054, 0.0026, 1.1633)",
        ))
    } else if name.contains("freiburg2") {
        Ok(distorted(
            Intrinsics {
                fx: 520.9,
                fy: 521.0,
                cx: 325.1,
                cy: 249.7,
            },
            "(0.2312, -0.7849, -0.0033, -0.0001, 0.9172)",
        ))
    } else if name.contains("freiburg3") {
        Ok((
            Intrinsics {
                fx: 535.4,
                fy: 539.2,
                cx: 320.1,
                cy: 247.6,
            },
            Vec::new(),
        ))
    } else {
        bail!(
            "{}: no intrinsics.txt and the folder name does not say freiburg1/2/3",
            dir.display()
        )
    }
}

impl Tum {
    pub fn open(dir: &Path) -> Result<Tum> {
        let rgb_list = read_file_list(&dir.join("rgb.txt"))?;
        if rgb_list.is_empty() {
            bail!("{}: no frames", dir.join("rgb.txt").display());
        }
        for w in rgb_list.windows(2) {
            if w[1].0 <= w[0].0 {
                bail!(
                    "{}: timestamps do not increase at {}",
                    dir.join("rgb.txt").display(),
                    w[1].0
                );
            }
        }
        let stamps: Vec<f64> = rgb_list.iter().map(|r| r.0).collect();
        let rgb: Vec<PathBuf> = rgb_list.iter().map(|r| dir.join(&r.1)).collect();
        for p in &rgb {
            if !p.is_file() {
                bail!("{}: missing image listed in rgb.txt", p.display());
            }
        }
        let depth = if dir.join("depth.txt").is_file() {
            let list = read_file_list(&dir.join("depth.txt"))?;
            let ds: Vec<f64> = list.iter().map(|d| d.0).collect();
            associate(&stamps, &ds, MAX_DIFF)
                .into_iter()
                .map(|m| m.map(|j| dir.join(&list[j].1)))
                .collect()
        } else {
            vec![None; stamps.len()]
        };
        let poses = if dir.join("groundtruth.txt").is_file() {
            let gt = read_tum(&dir.join("groundtruth.txt"))?;
            let gs = gt.stamps.clone().unwrap_or_default();
            associate(&stamps, &gs, MAX_DIFF)
                .into_iter()
                .map(|m| m.map(|j| gt.poses[j]))
                .collect()
        } else {
            vec![None; stamps.len()]
        };
        let first = imageio::read_gray8(&rgb[0])?;
        let (k, notes) = intrinsics_for(dir)?;
        Ok(Tum {
            dir: dir.to_path_buf(),
            stamps,
            rgb,
            depth,
            poses,
            size: (first.width, first.height),
            k,
            notes,
        })
    }
}

impl Sequence for Tum {
    fn name(&self) -> String {
        format!("tum:{}", self.dir.display())
    }
    fn len(&self) -> usize {
        self.stamps.len()
    }
    fn native_size(&self) -> (usize, usize) {
        self.size
    }
    fn intrinsics(&self) -> Intrinsics {
        self.k
    }
    fn notes(&self) -> Vec<String> {
        self.notes.clone()
    }
    fn timestamp(&self, i: usize) -> Result<f64> {
        check_index(i, self.len(), &self.name())?;
        Ok(self.stamps[i])
    }
    fn image_path(&self, i: usize) -> Result<PathBuf> {
        check_index(i, self.len(), &self.name())?;
        Ok(self.rgb[i].clone())
    }
    fn gt_pose(&self, i: usize) -> Result<Option<Pose>> {
        check_index(i, self.len(), &self.name())?;
        Ok(self.poses[i])
    }
    fn gt_depth(&self, i: usize) -> Result<Option<DepthMap>> {
        check_index(i, self.len(), &self.name())?;
        match &self.depth[i] {
            Some(p) => Ok(Some(read_depth_png(p, 5000.0, None, self.size)?)),
            None => Ok(None),
        }
    }
    fn gt_flow(&self, i: usize) -> Result<Option<FlowField>> {
        check_index(i, self.len(), &self.name())?;
        if i + 1 >= self.len() {
            return Ok(None);
        }
        self.read_flow("flow", i)
    }
    fn gt_flow_back(&self, i: usize) -> Result<Option<FlowField>> {
        check_index(i, self.len(), &self.name())?;
        if i == 0 {
            return Ok(None);
        }
        self.read_flow("flow_back", i)
    }
}

impl Tum {
    /// Frame `i`'s flow in `DIR/<sub>/`, named like the colour image or by
    /// the 6-decimal timestamp; `None` when neither file exists.
    fn read_flow(&self, sub: &str, i: usize) -> Result<Option<FlowField>> {
        let stem = self.rgb[i].file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
        let flow_dir = self.dir.join(sub);
        let candidates = [flow_dir.join(format!("{stem}.png")), flow_dir.join(format!("{:.6}.png", self.stamps[i]))];
        let Some(p) = candidates.into_iter().find(|p| p.is_file()) else {
            return Ok(None);
        };
        let f = imageio::read_flow_png(&p)?;
        if (f.width, f.height) != self.size {
            bail!("{}: flow is {}x{}, the images are {}x{}", p.display(), f.width, f.height, self.size.0, self.size.1);
        }
        Ok(Some(f))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn associate_is_greedy_closest_first_and_one_to_one() {
        // 1.000 and 1.012 both want 1.010; the closer (1.012) gets it, and
        // 1.000 falls back to 0.995.
        let a = [1.000, 1.012, 2.0];
        let b = [0.995, 1.010, 1.5];
        assert_eq!(associate(&a, &b, 0.02), vec![Some(0), Some(1), None]);
    }
}
