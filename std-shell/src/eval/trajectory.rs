//! Trajectory files: KITTI (12 numbers per line, `T_w_c` row-major 3x4) and
//! TUM (`timestamp tx ty tz qx qy qz qw`), readers, writers and evo's
//! nearest-timestamp association.
//!
//! Readers fail with the file and line number on anything unparsable,
//! non-finite or of the wrong width, so a pose is never NaN.

use std::path::Path;

use anyhow::{bail, Context, Result};

use super::se3::Pose;

/// A sequence of camera-to-world poses, with timestamps when the format has
/// them (TUM) or when they were supplied (KITTI `times.txt`).
#[derive(Clone, Debug, Default)]
pub struct Trajectory {
    pub stamps: Option<Vec<f64>>,
    pub poses: Vec<Pose>,
}

impl Trajectory {
    pub fn len(&self) -> usize {
        self.poses.len()
    }

    pub fn is_empty(&self) -> bool {
        self.poses.is_empty()
    }

    /// Summed distance between consecutive positions.
    pub fn path_length(&self) -> f64 {
        self.poses.windows(2).map(|w| dist(&w[0].t, &w[1].t)).sum()
    }
}

/// Euclidean distance between two positions.
pub fn dist(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

/// Parses the whitespace-separated numbers of one line (commas count as
/// separators too, as in the TUM tools). Errors name `file:line`.
pub fn parse_numbers(line: &str, file: &Path, line_no: usize) -> Result<Vec<f64>> {
    line.split(|c: char| c.is_whitespace() || c == ',')
        .filter(|s| !s.is_empty())
        .map(|s| {
            let v: f64 = s.parse().with_context(|| {
                format!("{}:{}: `{}` is not a number", file.display(), line_no, s)
            })?;
            if !v.is_finite() {
                bail!("{}:{}: non-finite value `{}`", file.display(), line_no, s);
            }
            Ok(v)
        })
        .collect()
}

/// Lines that carry data: not empty, not `#` comments, with their 1-based
/// line numbers.
pub fn data_lines(text: &str) -> impl Iterator<Item = (usize, &str)> {
    text.lines()
        .enumerate()
        .map(|(i, l)| (i + 1, l.trim()))
        .filter(|(_, l)| !l.is_empty() && !l.starts_with('#'))
}

pub fn read_text(path: &Path) -> Result<String> {
    std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))
}

/// Largest entry of `|R^T R - I|` a KITTI pose may have. Files written with
/// 6 to 9 significant digits (the devkit's ground truth, ovo, DF-VO) stay
/// below 2e-7; a matrix beyond 1e-3 is not a rotation, and evaluating it
/// overflowed (relative poses of entries like 1e308 gave NaN RPE).
pub const MAX_ROTATION_DEVIATION: f64 = 1e-3;

/// The largest entry of `|R^T R - I|` (NaN or inf when it overflows).
pub fn rotation_deviation(p: &Pose) -> f64 {
    let r = &p.r;
    let mut worst = 0.0f64;
    for i in 0..3 {
        for j in 0..3 {
            let dot = r[0][i] * r[0][j] + r[1][i] * r[1][j] + r[2][i] * r[2][j];
            let d = (dot - if i == j { 1.0 } else { 0.0 }).abs();
            if d.is_nan() || d > worst {
                worst = d;
            }
        }
    }
    worst
}

/// Reads a KITTI pose file. A leading frame index (13 numbers, as DF-VO
/// accepts) is not allowed here: the 12-number format is the standard.
/// Each 3x3 part must be a rotation within [`MAX_ROTATION_DEVIATION`].
pub fn read_kitti(path: &Path) -> Result<Trajectory> {
    let text = read_text(path)?;
    let mut poses = Vec::new();
    for (n, line) in data_lines(&text) {
        let v = parse_numbers(line, path, n)?;
        let arr: [f64; 12] = v.as_slice().try_into().map_err(|_| {
            anyhow::anyhow!(
                "{}:{}: expected 12 numbers (KITTI 3x4 pose), found {}",
                path.display(),
                n,
                v.len()
            )
        })?;
        let pose = Pose::from_3x4(&arr);
        let dev = rotation_deviation(&pose);
        if dev.is_nan() || dev > MAX_ROTATION_DEVIATION {
            bail!(
                "{}:{}: the 3x3 part is not a rotation (|R^T R - I| = {:.3e} > {:e})",
                path.display(),
                n,
                dev,
                MAX_ROTATION_DEVIATION
            );
        }
        poses.push(pose);
    }
    if poses.is_empty() {
        bail!("{}: no poses", path.display());
    }
    Ok(Trajectory {
        stamps: None,
        poses,
    })
}

/// Reads a TUM trajectory file. Stamps must increase strictly.
pub fn read_tum(path: &Path) -> Result<Trajectory> {
    let text = read_text(path)?;
    let mut poses = Vec::new();
    let mut stamps = Vec::new();
    for (n, line) in data_lines(&text) {
        let v = parse_numbers(line, path, n)?;
        if v.len() != 8 {
            bail!(
                "{}:{}: expected 8 numbers (timestamp tx ty tz qx qy qz qw), found {}",
                path.display(),
                n,
                v.len()
            );
        }
        let pose = Pose::from_tum([v[1], v[2], v[3]], [v[4], v[5], v[6], v[7]])
            .with_context(|| format!("{}:{}: zero quaternion", path.display(), n))?;
        if let Some(&last) = stamps.last() {
            if v[0] <= last {
                bail!(
                    "{}:{}: timestamp {} does not increase (previous {})",
                    path.display(),
                    n,
                    v[0],
                    last
                );
            }
        }
        stamps.push(v[0]);
        poses.push(pose);
    }
    if poses.is_empty() {
        bail!("{}: no poses", path.display());
    }
    Ok(Trajectory {
        stamps: Some(stamps),
        poses,
    })
}

/// Reads a KITTI `times.txt` (one number per line).
pub fn read_times(path: &Path) -> Result<Vec<f64>> {
    let text = read_text(path)?;
    let mut out = Vec::new();
    for (n, line) in data_lines(&text) {
        let v = parse_numbers(line, path, n)?;
        if v.len() != 1 {
            bail!(
                "{}:{}: expected one timestamp, found {} numbers",
                path.display(),
                n,
                v.len()
            );
        }
        out.push(v[0]);
    }
    Ok(out)
}

/// Writes the KITTI format (`%e`-style, full f64 precision).
pub fn write_kitti(path: &Path, traj: &Trajectory) -> Result<()> {
    let mut s = String::new();
    for p in &traj.poses {
        let line: Vec<String> = p.to_3x4().iter().map(|v| format!("{v:.17e}")).collect();
        s.push_str(&line.join(" "));
        s.push('\n');
    }
    std::fs::write(path, s).with_context(|| format!("cannot write {}", path.display()))
}

/// Writes the TUM format; needs stamps.
pub fn write_tum(path: &Path, traj: &Trajectory) -> Result<()> {
    let Some(stamps) = &traj.stamps else {
        bail!("TUM format needs timestamps")
    };
    if stamps.len() != traj.poses.len() {
        bail!("{} stamps for {} poses", stamps.len(), traj.poses.len());
    }
    let mut s = String::new();
    for (t, p) in stamps.iter().zip(&traj.poses) {
        let q = p.quaternion();
        s.push_str(&format!(
            "{:.6} {:.17e} {:.17e} {:.17e} {:.17e} {:.17e} {:.17e} {:.17e}\n",
            t, p.t[0], p.t[1], p.t[2], q[0], q[1], q[2], q[3]
        ));
    }
    std::fs::write(path, s).with_context(|| format!("cannot write {}", path.display()))
}

/// evo's `matching_time_indices` for sorted stamps: for each stamp of `a`,
/// the nearest stamp of `b` if within `max_diff` (ties go to the earlier).
pub fn matching_time_indices(a: &[f64], b: &[f64], max_diff: f64) -> Vec<(usize, usize)> {
    let mut out = Vec::new();
    let (Some(&first), Some(&last)) = (b.first(), b.last()) else {
        return out;
    };
    for (i, &s) in a.iter().enumerate() {
        if s < first - max_diff || s > last + max_diff {
            continue;
        }
        let mut j = b.partition_point(|&x| x <= s);
        if j >= b.len() {
            j = b.len() - 1;
        }
        let ub = b[j] - s;
        let lb = if j > 0 { s - b[j - 1] } else { f64::INFINITY };
        if ub <= max_diff && ub < lb {
            out.push((i, j));
        } else if lb <= max_diff && lb <= ub {
            out.push((i, j - 1));
        }
    }
    out
}

/// evo's `associate_trajectories` (nearest time): starting from the shorter
/// trajectory, keeps the pairs within `max_diff`. Returns (gt, est) with
/// equal lengths and the gt stamps.
pub fn associate(
    gt: &Trajectory,
    est: &Trajectory,
    max_diff: f64,
) -> Result<(Trajectory, Trajectory)> {
    let (Some(sg), Some(se)) = (&gt.stamps, &est.stamps) else {
        bail!("association needs timestamps on both trajectories")
    };
    let est_longer = est.len() > gt.len();
    let pairs = if est_longer {
        matching_time_indices(sg, se, max_diff)
            .into_iter()
            .collect::<Vec<_>>()
    } else {
        matching_time_indices(se, sg, max_diff)
            .into_iter()
            .map(|(e, g)| (g, e))
            .collect()
    };
    if pairs.is_empty() {
        bail!("no matching timestamps between ground truth and estimate within {max_diff} s");
    }
    let g = Trajectory {
        stamps: Some(pairs.iter().map(|&(i, _)| sg[i]).collect()),
        poses: pairs.iter().map(|&(i, _)| gt.poses[i]).collect(),
    };
    let e = Trajectory {
        stamps: Some(pairs.iter().map(|&(_, j)| se[j]).collect()),
        poses: pairs.iter().map(|&(_, j)| est.poses[j]).collect(),
    };
    Ok((g, e))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matching_takes_the_nearest_stamp_within_max_diff() {
        let a = [0.0, 0.1, 0.2, 0.5];
        let b = [0.004, 0.095, 0.106, 0.3];
        assert_eq!(matching_time_indices(&a, &b, 0.01), vec![(0, 0), (1, 1)]);
    }

    #[test]
    fn tum_writer_round_trips() {
        let dir = std::env::temp_dir().join(format!("ovo-traj-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = Pose::from_tum([1.0, 2.0, 3.0], [0.1, 0.2, -0.3, 0.9]).unwrap();
        let t = Trajectory {
            stamps: Some(vec![1.5, 2.5]),
            poses: vec![Pose::IDENTITY, p],
        };
        write_tum(&dir.join("t.txt"), &t).unwrap();
        write_kitti(&dir.join("k.txt"), &t).unwrap();
        let back = read_tum(&dir.join("t.txt")).unwrap();
        let kb = read_kitti(&dir.join("k.txt")).unwrap();
        for (q, r) in [(&back.poses[1], &p), (&kb.poses[1], &p)] {
            for i in 0..3 {
                assert!((q.t[i] - r.t[i]).abs() < 1e-15);
                for j in 0..3 {
                    assert!((q.r[i][j] - r.r[i][j]).abs() < 1e-15);
                }
            }
        }
        assert_eq!(back.stamps, Some(vec![1.5, 2.5]));
        std::fs::remove_dir_all(&dir).ok();
    }
}
