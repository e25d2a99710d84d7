//! What `ovo run` writes while it runs: the trajectory (`--out`, KITTI or
//! TUM) and a per-frame sidecar (`<out>.frames.tsv`), one line per frame
//! appended as soon as the frame is done.
//!
//! Why per frame: a robot's run ends however it ends (Ctrl-C, SIGKILL, a
//! power switch, a panic elsewhere). Each line is formatted first and handed
//! to the OS in one `write` on an unbuffered file, so a killed process
//! leaves every finished frame on disk and never half a line. (It survives
//! the process, not a power cut: there is no fsync per frame.)
//!
//! The sidecar is also what `ovo run --resume` reads back: it holds every
//! pose at full f64 precision (`{:.17e}` round-trips exactly) and which
//! frames were keyframes, whatever the trajectory's format.

// `!(x > y)` is deliberate: it also rejects NaN, which `x <= y` would let through.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use std::fs::{File, OpenOptions};
use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};

use crate::eval::se3::Pose;

/// Column names of the sidecar, after its `#` metadata line.
pub const COLUMNS: &str = "frame\tstamp\tstatus\tsolver\tfront_end\tkeyframe\treference_keyframe\tcorrespondences\tinliers\tr00\tr01\tr02\tt0\tr10\tr11\tr12\tt1\tr20\tr21\tr22\tt2\tnote";

/// What happened to a frame, as the sidecar's `status` column says it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FrameStatus {
    /// A measured pose (the first keyframe, essential matrix or PnP).
    Tracked,
    /// Rotation-only motion: the rotation was measured, the translation is 0.
    RotationOnly,
    /// The inputs were read but no solver gave a pose: constant velocity.
    Fallback,
    /// The frame's inputs could not be read (or computed): constant
    /// velocity, the keyframe kept; the `note` column says why.
    Skipped,
}

impl FrameStatus {
    pub fn name(self) -> &'static str {
        match self {
            FrameStatus::Tracked => "tracked",
            FrameStatus::RotationOnly => "rotation-only",
            FrameStatus::Fallback => "fallback",
            FrameStatus::Skipped => "skipped",
        }
    }

    fn parse(s: &str) -> Option<FrameStatus> {
        [FrameStatus::Tracked, FrameStatus::RotationOnly, FrameStatus::Fallback, FrameStatus::Skipped].into_iter().find(|v| v.name() == s)
    }
}

/// One sidecar line.
#[derive(Clone, Debug, PartialEq)]
pub struct FrameRow {
    pub frame: usize,
    pub stamp: f64,
    pub status: FrameStatus,
    /// `Solver::name` of the track.
    pub solver: String,
    /// Which front end gave the correspondences (`oracle`, `net`, `klt`;
    /// `-` for a skipped frame).
    pub front_end: String,
    pub keyframe: bool,
    pub reference_keyframe: u64,
    pub correspondences: usize,
    pub inliers: usize,
    /// `T_w_c`.
    pub pose: Pose,
    /// Why a frame was skipped, or what else went wrong on it (empty when
    /// nothing did). Tabs and newlines are replaced by spaces.
    pub note: String,
}

impl FrameRow {
    fn to_line(&self) -> String {
        let pose: Vec<String> = self.pose.to_3x4().iter().map(|v| format!("{v:.17e}")).collect();
        let note: String = self.note.chars().map(|c| if c == '\t' || c == '\n' || c == '\r' { ' ' } else { c }).collect();
        format!(
            "{}\t{:.9}\t{}\t{}\t{}\t{}\t{}\t{}\t{}\t{}\t{}\n",
            self.frame,
            self.stamp,
            self.status.name(),
            self.solver,
            self.front_end,
            u8::from(self.keyframe),
            self.reference_keyframe,
            self.correspondences,
            self.inliers,
            pose.join("\t"),
            note
        )
    }

    fn parse(line: &str, path: &Path, n: usize) -> Result<FrameRow> {
        let f: Vec<&str> = line.split('\t').collect();
        if f.len() != 22 {
            bail!("{}:{n}: expected 22 tab-separated fields, found {} (a line written by another version, or not an ovo run sidecar)", path.display(), f.len());
        }
        let num = |i: usize, what: &str| -> Result<f64> {
            f[i].parse::<f64>().with_context(|| format!("{}:{n}: {what} {:?} is not a number", path.display(), f[i]))
        };
        let int = |i: usize, what: &str| -> Result<usize> {
            f[i].parse::<usize>().with_context(|| format!("{}:{n}: {what} {:?} is not a non-negative integer", path.display(), f[i]))
        };
        let mut m = [0.0f64; 12];
        for (j, v) in m.iter_mut().enumerate() {
            *v = num(9 + j, "pose value")?;
        }
        let pose = Pose::from_3x4(&m);
        if !pose.is_finite() {
            bail!("{}:{n}: the pose is not finite", path.display());
        }
        let status = FrameStatus::parse(f[2]).with_context(|| format!("{}:{n}: unknown status {:?}", path.display(), f[2]))?;
        let keyframe = match f[5] {
            "0" => false,
            "1" => true,
            other => bail!("{}:{n}: keyframe must be 0 or 1, found {other:?}", path.display()),
        };
        Ok(FrameRow {
            frame: int(0, "frame")?,
            stamp: num(1, "stamp")?,
            status,
            solver: f[3].to_string(),
            front_end: f[4].to_string(),
            keyframe,
            reference_keyframe: int(6, "reference keyframe")? as u64,
            correspondences: int(7, "correspondences")?,
            inliers: int(8, "inliers")?,
            pose,
            note: f[21].to_string(),
        })
    }
}

/// The trajectory format of `--out`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TrajectoryFormat {
    Kitti,
    Tum,
}

/// `<out>.frames.tsv`.
pub fn sidecar_path(out: &Path) -> PathBuf {
    let mut s = out.as_os_str().to_os_string();
    s.push(".frames.tsv");
    PathBuf::from(s)
}

/// The streaming writer of one run's outputs.
pub struct RunLog {
    trajectory: File,
    frames: File,
    format: TrajectoryFormat,
    trajectory_path: PathBuf,
    frames_path: PathBuf,
    last_stamp: Option<f64>,
}

impl RunLog {
    /// Creates (truncates) the trajectory and the sidecar and writes the
    /// sidecar's header: `meta` (one line, e.g. the sequence and mode, which
    /// `--resume` checks) and the column names. With `rows`, the lines of an
    /// earlier run's frames are written first (a resumed run).
    pub fn create(out: &Path, format: TrajectoryFormat, meta: &str, rows: &[FrameRow]) -> Result<RunLog> {
        let frames_path = sidecar_path(out);
        let open = |p: &Path| -> Result<File> {
            OpenOptions::new().write(true).create(true).truncate(true).open(p).with_context(|| format!("cannot write {}", p.display()))
        };
        let mut log = RunLog {
            trajectory: open(out)?,
            frames: open(&frames_path)?,
            format,
            trajectory_path: out.to_path_buf(),
            frames_path,
            last_stamp: None,
        };
        let meta: String = meta.chars().map(|c| if c == '\n' || c == '\r' { ' ' } else { c }).collect();
        let header = format!("# {meta}\n{COLUMNS}\n");
        log.frames.write_all(header.as_bytes()).with_context(|| format!("cannot write {}", log.frames_path.display()))?;
        for r in rows {
            log.write(r)?;
        }
        Ok(log)
    }

    /// Appends one frame to both files (one `write` each, sidecar first).
    pub fn write(&mut self, row: &FrameRow) -> Result<()> {
        let line = match self.format {
            TrajectoryFormat::Kitti => {
                let v: Vec<String> = row.pose.to_3x4().iter().map(|v| format!("{v:.17e}")).collect();
                format!("{}\n", v.join(" "))
            }
            TrajectoryFormat::Tum => {
                let q = row.pose.quaternion();
                let t = row.pose.t;
                let text = format!("{:.6} {:.17e} {:.17e} {:.17e} {:.17e} {:.17e} {:.17e} {:.17e}", row.stamp, t[0], t[1], t[2], q[0], q[1], q[2], q[3]);
                // A TUM file's stamps increase; a frame whose stamp does not
                // (a sensor fault) keeps its pose in the file, as a comment
                // that readers skip, and in the sidecar.
                if self.last_stamp.is_some_and(|last| !(row.stamp > last)) || !row.stamp.is_finite() {
                    format!("# frame {}: timestamp does not increase, pose not in the trajectory: {text}\n", row.frame)
                } else {
                    self.last_stamp = Some(row.stamp);
                    format!("{text}\n")
                }
            }
        };
        // The sidecar first: a kill between the two writes leaves it one
        // frame ahead of the trajectory, never behind (resuming reads it).
        self.frames.write_all(row.to_line().as_bytes()).with_context(|| format!("cannot write {}", self.frames_path.display()))?;
        self.trajectory.write_all(line.as_bytes()).with_context(|| format!("cannot write {}", self.trajectory_path.display()))?;
        Ok(())
    }
}

/// Reads a sidecar back: its metadata line (without `# `) and its rows.
/// The frames must be 0, 1, 2, ... in order; a last line without its
/// newline (impossible from [`RunLog`], possible from a copy) is an error.
pub fn read_sidecar(path: &Path) -> Result<(String, Vec<FrameRow>)> {
    let text = std::fs::read_to_string(path).with_context(|| format!("cannot read {} (the per-frame file of the run to resume)", path.display()))?;
    if !text.is_empty() && !text.ends_with('\n') {
        bail!("{}: the last line is incomplete", path.display());
    }
    let mut lines = text.lines().enumerate();
    let meta = match lines.next() {
        Some((_, l)) if l.starts_with("# ") => l[2..].to_string(),
        _ => bail!("{}:1: not an ovo run sidecar (expected a '# ' metadata line)", path.display()),
    };
    match lines.next() {
        Some((_, l)) if l == COLUMNS => {}
        _ => bail!("{}:2: expected the column line of an ovo run sidecar", path.display()),
    }
    let mut rows = Vec::new();
    for (i, line) in lines {
        let row = FrameRow::parse(line, path, i + 1)?;
        if row.frame != rows.len() {
            bail!("{}:{}: frame {} where frame {} was expected", path.display(), i + 1, row.frame, rows.len());
        }
        rows.push(row);
    }
    Ok((meta, rows))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(frame: usize, stamp: f64) -> FrameRow {
        let mut pose = Pose::from_3x4(&[1.0, 0.0, 0.0, 0.1, 0.0, 1.0, 0.0, -0.2, 0.0, 0.0, 1.0, 1.0 / 3.0]);
        pose.t[2] += frame as f64;
        FrameRow {
            frame,
            stamp,
            status: if frame == 1 { FrameStatus::Skipped } else { FrameStatus::Tracked },
            solver: "essential".into(),
            front_end: "klt".into(),
            keyframe: frame == 0,
            reference_keyframe: 0,
            correspondences: 12,
            inliers: 10,
            pose,
            note: if frame == 1 { "cannot decode\timage\nx".into() } else { String::new() },
        }
    }

    #[test]
    fn sidecar_round_trips_poses_exactly_and_cleans_notes() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("traj.txt");
        let rows: Vec<FrameRow> = (0..3).map(|i| row(i, i as f64 * 0.1)).collect();
        let mut log = RunLog::create(&out, TrajectoryFormat::Kitti, "sequence=x mode=oracle", &rows[..1]).unwrap();
        log.write(&rows[1]).unwrap();
        log.write(&rows[2]).unwrap();
        let (meta, back) = read_sidecar(&sidecar_path(&out)).unwrap();
        assert_eq!(meta, "sequence=x mode=oracle");
        assert_eq!(back.len(), 3);
        assert_eq!(back[2].pose, rows[2].pose);
        assert_eq!(back[1].note, "cannot decode image x");
        assert_eq!(crate::eval::trajectory::read_kitti(&out).unwrap().poses.len(), 3);
    }

    #[test]
    fn tum_frames_with_non_increasing_stamps_become_comments() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("traj.tum");
        let mut log = RunLog::create(&out, TrajectoryFormat::Tum, "m", &[]).unwrap();
        for (i, s) in [1.0, 2.0, 1.5, 3.0].iter().enumerate() {
            log.write(&row(i, *s)).unwrap();
        }
        let t = crate::eval::trajectory::read_tum(&out).unwrap();
        assert_eq!(t.stamps.unwrap(), vec![1.0, 2.0, 3.0]);
        assert_eq!(read_sidecar(&sidecar_path(&out)).unwrap().1.len(), 4);
    }

    #[test]
    fn truncated_sidecar_is_an_error_naming_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("t.txt");
        let mut log = RunLog::create(&out, TrajectoryFormat::Kitti, "m", &[]).unwrap();
        log.write(&row(0, 0.0)).unwrap();
        let p = sidecar_path(&out);
        let text = std::fs::read_to_string(&p).unwrap();
        std::fs::write(&p, &text[..text.len() - 5]).unwrap();
        let e = format!("{:#}", read_sidecar(&p).unwrap_err());
        assert!(e.contains("t.txt.frames.tsv") && e.contains("incomplete"), "{e}");
    }
}
