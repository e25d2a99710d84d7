//! Text files of correspondences for `ovo pose2` / `ovo pnp`, parsed with
//! errors that name the file and line.
//!
//! One record per line, whitespace-separated numbers; blank lines and lines
//! starting with `#` are skipped. Matches: `x0 y0 x1 y1` (pixels). Points:
//! `X Y Z x y` (X in the reference camera, x y pixels in the other).

use anyhow::{bail, Context, Result};
use std::path::Path;

/// Pixel correspondences `(p0, p1)` of two views.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Matches {
    pub x0: Vec<[f64; 2]>,
    pub x1: Vec<[f64; 2]>,
}

/// 3D-2D correspondences.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Points3d2d {
    pub world: Vec<[f64; 3]>,
    pub pixels: Vec<[f64; 2]>,
}

fn parse_records<const K: usize>(path: &Path, text: &str, mut push: impl FnMut([f64; K])) -> Result<usize> {
    let mut count = 0;
    for (lineno, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let mut rec = [0.0f64; K];
        let mut fields = line.split_whitespace();
        for (k, slot) in rec.iter_mut().enumerate() {
            let Some(tok) = fields.next() else {
                bail!("{}:{}: expected {K} numbers, found {k}", path.display(), lineno + 1);
            };
            let v: f64 = tok
                .parse()
                .with_context(|| format!("{}:{}: `{tok}` is not a number", path.display(), lineno + 1))?;
            if !v.is_finite() {
                bail!("{}:{}: value `{tok}` is not finite", path.display(), lineno + 1);
            }
            *slot = v;
        }
        if let Some(extra) = fields.next() {
            bail!("{}:{}: expected {K} numbers, found more (`{extra}`)", path.display(), lineno + 1);
        }
        push(rec);
        count += 1;
    }
    Ok(count)
}

fn read(path: &Path) -> Result<String> {
    let bytes = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
    String::from_utf8(bytes).with_context(|| format!("{}: not UTF-8 text", path.display()))
}

/// Parses `x0 y0 x1 y1` lines.
pub fn parse_matches(path: &Path, text: &str) -> Result<Matches> {
    let mut m = Matches::default();
    parse_records::<4>(path, text, |r| {
        m.x0.push([r[0], r[1]]);
        m.x1.push([r[2], r[3]]);
    })?;
    if m.x0.is_empty() {
        bail!("{}: no matches (expected lines of `x0 y0 x1 y1`)", path.display());
    }
    Ok(m)
}

pub fn read_matches(path: &Path) -> Result<Matches> {
    parse_matches(path, &read(path)?)
}

/// Parses `X Y Z x y` lines.
pub fn parse_points(path: &Path, text: &str) -> Result<Points3d2d> {
    let mut p = Points3d2d::default();
    parse_records::<5>(path, text, |r| {
        p.world.push([r[0], r[1], r[2]]);
        p.pixels.push([r[3], r[4]]);
    })?;
    if p.world.is_empty() {
        bail!("{}: no points (expected lines of `X Y Z x y`)", path.display());
    }
    Ok(p)
}

pub fn read_points(path: &Path) -> Result<Points3d2d> {
    parse_points(path, &read(path)?)
}

/// `fx,fy,cx,cy`.
pub fn parse_intrinsics(s: &str) -> Result<[f64; 4]> {
    let parts: Vec<&str> = s.split(',').map(str::trim).collect();
    if parts.len() != 4 {
        bail!("--intrinsics wants fx,fy,cx,cy (4 numbers), got `{s}`");
    }
    let mut k = [0.0f64; 4];
    for (slot, p) in k.iter_mut().zip(&parts) {
        *slot = p.parse().with_context(|| format!("--intrinsics: `{p}` is not a number"))?;
        if !slot.is_finite() {
            bail!("--intrinsics: `{p}` is not finite");
        }
    }
    if k[0] <= 0.0 || k[1] <= 0.0 {
        bail!("--intrinsics: focal lengths must be positive, got fx={} fy={}", k[0], k[1]);
    }
    Ok(k)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn errors_name_file_and_line() {
        let p = Path::new("m.txt");
        let e = parse_matches(p, "# header\n1 2 3 4\n\n1 2 x 4\n").unwrap_err();
        assert!(format!("{e:#}").contains("m.txt:4"), "{e:#}");
        let e = parse_matches(p, "1 2 3\n").unwrap_err();
        assert!(format!("{e:#}").contains("m.txt:1: expected 4 numbers, found 3"), "{e:#}");
        let e = parse_matches(p, "1 2 3 NaN\n").unwrap_err();
        assert!(format!("{e:#}").contains("not finite"), "{e:#}");
        let e = parse_points(p, "1 2 3 4 5 6\n").unwrap_err();
        assert!(format!("{e:#}").contains("found more"), "{e:#}");
        let m = parse_matches(p, "1 2 3 4\n5 6 7 8").unwrap();
        assert_eq!(m.x1, vec![[3.0, 4.0], [7.0, 8.0]]);
    }

    #[test]
    fn intrinsics_are_checked() {
        assert_eq!(parse_intrinsics("1,2,3,4").unwrap(), [1.0, 2.0, 3.0, 4.0]);
        assert!(parse_intrinsics("1,2,3").is_err());
        assert!(parse_intrinsics("0,2,3,4").is_err());
        assert!(parse_intrinsics("1,2,inf,4").is_err());
    }
}
