//! Umeyama alignment (least-squares similarity between two point sets),
//! with evo's conventions: `se3` (rotation + translation), `sim3` (plus
//! scale) and `scale` (scale only, evo's `correct_only_scale`: the Umeyama
//! scale, computed with rotation, applied to the translations alone).

use anyhow::{bail, Result};

use super::se3::{det, mat_mul, mat_vec, svd3, Mat3, Pose, Vec3};

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Alignment {
    None,
    Se3,
    Sim3,
    Scale,
}

impl Alignment {
    pub fn name(self) -> &'static str {
        match self {
            Alignment::None => "none",
            Alignment::Se3 => "se3",
            Alignment::Sim3 => "sim3",
            Alignment::Scale => "scale",
        }
    }
}

/// `y ≈ s r x + t`.
#[derive(Clone, Copy, Debug)]
pub struct Similarity {
    pub r: Mat3,
    pub t: Vec3,
    pub s: f64,
}

/// Umeyama (1991) eq. 34-43: the similarity that maps `x` onto `y`.
/// Fails on fewer than 3 points, different lengths or a covariance of
/// rank below 2 (a trajectory that is a point).
pub fn umeyama(x: &[Vec3], y: &[Vec3], with_scale: bool) -> Result<Similarity> {
    if x.len() != y.len() {
        bail!("Umeyama: {} points against {}", x.len(), y.len());
    }
    let n = x.len();
    if n < 3 {
        bail!("Umeyama needs at least 3 poses, got {n}");
    }
    let nf = n as f64;
    let mean = |p: &[Vec3]| {
        let mut m = [0.0; 3];
        for q in p {
            for k in 0..3 {
                m[k] += q[k];
            }
        }
        m.map(|v| v / nf)
    };
    let (mx, my) = (mean(x), mean(y));
    let mut sigma_x = 0.0;
    let mut cov = [[0.0; 3]; 3];
    for (a, b) in x.iter().zip(y) {
        let dx = [a[0] - mx[0], a[1] - mx[1], a[2] - mx[2]];
        let dy = [b[0] - my[0], b[1] - my[1], b[2] - my[2]];
        sigma_x += dx[0] * dx[0] + dx[1] * dx[1] + dx[2] * dx[2];
        for i in 0..3 {
            for j in 0..3 {
                cov[i][j] += dy[i] * dx[j];
            }
        }
    }
    sigma_x /= nf;
    let cov = cov.map(|row| row.map(|v| v / nf));
    let Some((u, d, v)) = svd3(&cov) else {
        bail!("degenerate covariance rank: Umeyama alignment is not possible (trajectory too short or a point)")
    };
    if d.iter().filter(|&&s| s > f64::EPSILON).count() < 2 {
        bail!("degenerate covariance rank: Umeyama alignment is not possible");
    }
    let sign = if det(&u) * det(&v) < 0.0 { -1.0 } else { 1.0 };
    let vt = super::se3::transpose(&v);
    let us = [
        [u[0][0], u[0][1], sign * u[0][2]],
        [u[1][0], u[1][1], sign * u[1][2]],
        [u[2][0], u[2][1], sign * u[2][2]],
    ];
    let r = mat_mul(&us, &vt);
    let s = if with_scale {
        (d[0] + d[1] + sign * d[2]) / sigma_x
    } else {
        1.0
    };
    let rm = mat_vec(&r, &mx);
    let t = [my[0] - s * rm[0], my[1] - s * rm[1], my[2] - s * rm[2]];
    Ok(Similarity { r, t, s })
}

/// Aligns `est` to `gt` (same length, associated) as evo's
/// `PosePath3D.align` does: translations scaled first, then the rigid part
/// applied on the left. Returns the aligned poses and the similarity.
pub fn align(gt: &[Pose], est: &[Pose], mode: Alignment) -> Result<(Vec<Pose>, Similarity)> {
    let identity = Similarity {
        r: super::se3::IDENTITY3,
        t: [0.0; 3],
        s: 1.0,
    };
    if mode == Alignment::None {
        return Ok((est.to_vec(), identity));
    }
    let x: Vec<Vec3> = est.iter().map(|p| p.t).collect();
    let y: Vec<Vec3> = gt.iter().map(|p| p.t).collect();
    let sim = umeyama(&x, &y, mode != Alignment::Se3)?;
    let out = est
        .iter()
        .map(|p| {
            let scaled = Pose {
                r: p.r,
                t: p.t.map(|v| v * sim.s),
            };
            match mode {
                Alignment::Scale => scaled,
                _ => Pose { r: sim.r, t: sim.t }.compose(&scaled),
            }
        })
        .collect();
    let used = match mode {
        Alignment::Scale => Similarity {
            s: sim.s,
            ..identity
        },
        Alignment::Se3 => Similarity { s: 1.0, ..sim },
        _ => sim,
    };
    Ok((out, used))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn umeyama_recovers_a_known_similarity() {
        let r = Pose::from_tum([0.0; 3], [0.2, -0.1, 0.3, 0.9]).unwrap().r;
        let (s, t) = (2.5, [1.0, -3.0, 0.5]);
        let x: Vec<Vec3> = (0..20)
            .map(|i| [i as f64 * 0.3, (i * i) as f64 * 0.01, (i as f64).sin()])
            .collect();
        let y: Vec<Vec3> = x
            .iter()
            .map(|p| {
                let q = mat_vec(&r, p);
                [s * q[0] + t[0], s * q[1] + t[1], s * q[2] + t[2]]
            })
            .collect();
        let sim = umeyama(&x, &y, true).unwrap();
        assert!((sim.s - s).abs() < 1e-12);
        for i in 0..3 {
            assert!((sim.t[i] - t[i]).abs() < 1e-11);
            for (a, b) in sim.r[i].iter().zip(&r[i]) {
                assert!((a - b).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn umeyama_rejects_a_point_trajectory() {
        let x = vec![[1.0, 2.0, 3.0]; 10];
        assert!(umeyama(&x, &x, true).is_err());
        assert!(umeyama(&x[..2], &x[..2], false).is_err());
    }
}
