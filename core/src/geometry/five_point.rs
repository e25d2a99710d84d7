//! The minimal five-point essential-matrix solver (Nister 2004, the method
//! behind OpenCV's `findEssentialMat`), written from the paper's algebra.
//!
//! 1. The five epipolar constraints `x1^T E x0 = 0` leave a 4-dim null
//!    space: `E = x X + y Y + z Z + W`.
//! 2. `det E = 0` and `E E^T E - tr(E E^T) E / 2 = 0` give 10 cubic
//!    equations in (x, y, z); Gauss-Jordan elimination on 20 monomials.
//! 3. Three differences of eliminated rows are linear in (x, y, 1) with
//!    coefficients polynomial in z; their 3x3 determinant is a degree-10
//!    polynomial in z whose real roots give up to 10 essential matrices.

use super::linalg::{self, Mat3};
use super::poly::{self, Poly3};

/// Up to ten essential matrices (unit Frobenius norm) with
/// `x1^T E x0 = 0` for the five normalised correspondences; returns the count.
/// A degenerate sample (rank-deficient constraints, singular elimination)
/// gives zero solutions, never a panic.
pub fn solve(x0: &[[f64; 2]; 5], x1: &[[f64; 2]; 5], out: &mut [Mat3; 10]) -> usize {
    // Constraint rows: coefficient of E[i][j] is x1_i * x0_j.
    let mut a = [[0.0f64; 9]; 5];
    for k in 0..5 {
        let p = [x0[k][0], x0[k][1], 1.0];
        let q = [x1[k][0], x1[k][1], 1.0];
        for i in 0..3 {
            for j in 0..3 {
                a[k][3 * i + j] = q[i] * p[j];
            }
        }
    }
    let Some(basis) = null_space_5x9(&a) else { return 0 };
    // Null-space basis X, Y, Z, W: E = x X + y Y + z Z + W.
    let mut e = [[Poly3::ZERO; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            let r = 3 * i + j;
            e[i][j] = Poly3::linear(basis[0][r], basis[1][r], basis[2][r], basis[3][r]);
        }
    }
    let mut m = [[0.0f64; 20]; 10];
    // det(E)
    let minor = |a: usize, b: usize, c: usize, d: usize| -> Poly3 {
        e[1][a].mul(&e[2][b]).sub(&e[1][c].mul(&e[2][d]))
    };
    let det = e[0][0]
        .mul(&minor(1, 2, 2, 1))
        .sub(&e[0][1].mul(&minor(0, 2, 2, 0)))
        .add(&e[0][2].mul(&minor(0, 1, 1, 0)));
    m[0] = det.c;
    // E E^T (degree 2) and its trace.
    let mut eet = [[Poly3::ZERO; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            let mut s = Poly3::ZERO;
            for k in 0..3 {
                s = s.add(&e[i][k].mul(&e[j][k]));
            }
            eet[i][j] = s;
        }
    }
    let half_trace = eet[0][0].add(&eet[1][1]).add(&eet[2][2]).scaled(0.5);
    for i in 0..3 {
        for j in 0..3 {
            let mut s = Poly3::ZERO;
            for k in 0..3 {
                s = s.add(&eet[i][k].mul(&e[k][j]));
            }
            s = s.sub(&half_trace.mul(&e[i][j]));
            m[1 + 3 * i + j] = s.c;
        }
    }
    if !gauss_jordan(&mut m) {
        return 0;
    }
    // Row pairs whose leading monomials differ by z: (x^2 z, x^2), (y^2 z, y^2), (xyz, xy).
    let mut b = [[[0.0f64; 5]; 3]; 3]; // b[row][col] ascending in z; cols: x, y, 1
    for (row, (ra, rb)) in [(4usize, 5usize), (6, 7), (8, 9)].into_iter().enumerate() {
        let (ca, cb) = (&m[ra], &m[rb]);
        b[row][0] = [ca[12], ca[11] - cb[12], ca[10] - cb[11], -cb[10], 0.0];
        b[row][1] = [ca[15], ca[14] - cb[15], ca[13] - cb[14], -cb[13], 0.0];
        b[row][2] = [ca[19], ca[18] - cb[19], ca[17] - cb[18], ca[16] - cb[17], -cb[16]];
    }
    // det B(z): degree 3 + 3 + 4 = 10.
    let cof = |r1: usize, r2: usize, c1: usize, c2: usize| -> [f64; 9] {
        let mut p = [0.0; 9];
        let mut q = [0.0; 9];
        poly::mul_1d(&b[r1][c1], &b[r2][c2], &mut p);
        poly::mul_1d(&b[r1][c2], &b[r2][c1], &mut q);
        let mut d = [0.0; 9];
        for k in 0..9 {
            d[k] = p[k] - q[k];
        }
        d
    };
    let mut detz = [0.0f64; 11];
    let terms = [(0usize, cof(1, 2, 1, 2), 1.0), (1, cof(1, 2, 0, 2), -1.0), (2, cof(1, 2, 0, 1), 1.0)];
    for (col, minor, sign) in terms {
        let mut prod = [0.0; 14];
        poly::mul_1d(&b[0][col], &minor, &mut prod);
        for k in 0..11 {
            detz[k] += sign * prod[k];
        }
    }
    let mut zs = [0.0f64; 10];
    let nz = poly::real_roots(&detz, &mut zs);
    let mut count = 0;
    for &z in &zs[..nz] {
        let mut rows = [[0.0f64; 3]; 3];
        for r in 0..3 {
            for c in 0..3 {
                rows[r][c] = poly::eval_1d(&b[r][c], z);
            }
        }
        // (x, y, 1) spans the null space of B(z): the largest cross product.
        let cands = [
            linalg::cross(&rows[0], &rows[1]),
            linalg::cross(&rows[0], &rows[2]),
            linalg::cross(&rows[1], &rows[2]),
        ];
        let mut best = cands[0];
        for c in &cands[1..] {
            if linalg::norm(c) > linalg::norm(&best) {
                best = *c;
            }
        }
        if !(libm::fabs(best[2]) > 1e-300 * linalg::norm(&best)) || best[2] == 0.0 {
            continue;
        }
        let (x, y) = (best[0] / best[2], best[1] / best[2]);
        let mut em = [[0.0; 3]; 3];
        for i in 0..3 {
            for j in 0..3 {
                let r = 3 * i + j;
                em[i][j] = x * basis[0][r] + y * basis[1][r] + z * basis[2][r] + basis[3][r];
            }
        }
        let n = linalg::frobenius(&em);
        if !(n > 0.0 && n.is_finite()) || count >= out.len() {
            continue;
        }
        out[count] = linalg::mat_scale(&em, 1.0 / n);
        count += 1;
    }
    count
}

/// Orthonormal basis of the null space of the 5x9 constraint matrix, by
/// Householder QR of its transpose (the last four columns of Q). `None`
/// when the five constraints are not independent (degenerate sample).
/// Much cheaper than an SVD, which matters: it runs once per hypothesis.
pub fn null_space_5x9(a: &[[f64; 9]; 5]) -> Option<[[f64; 9]; 4]> {
    // m = a^T, 9 x 5, stored by columns: col[k] = a[k].
    let mut col = *a;
    let mut vs = [[0.0f64; 9]; 5];
    let mut first = 0.0f64;
    for k in 0..5 {
        let mut norm2 = 0.0;
        for i in k..9 {
            norm2 += col[k][i] * col[k][i];
        }
        let norm = libm::sqrt(norm2);
        if k == 0 {
            first = norm;
        }
        if !(norm > 1e-10 * first) || !norm.is_finite() {
            return None;
        }
        let alpha = if col[k][k] >= 0.0 { -norm } else { norm };
        let mut v = [0.0f64; 9];
        v[k..].copy_from_slice(&col[k][k..]);
        v[k] -= alpha;
        let mut vn2 = 0.0;
        for i in k..9 {
            vn2 += v[i] * v[i];
        }
        if !(vn2 > 0.0) {
            return None;
        }
        let inv = 1.0 / libm::sqrt(vn2);
        for i in k..9 {
            v[i] *= inv;
        }
        for c in col.iter_mut().skip(k) {
            let mut d = 0.0;
            for i in k..9 {
                d += v[i] * c[i];
            }
            for i in k..9 {
                c[i] -= 2.0 * d * v[i];
            }
        }
        vs[k] = v;
    }
    let mut out = [[0.0f64; 9]; 4];
    for (j, q) in out.iter_mut().enumerate() {
        q[5 + j] = 1.0;
        for k in (0..5).rev() {
            let v = &vs[k];
            let mut d = 0.0;
            for i in k..9 {
                d += v[i] * q[i];
            }
            for i in k..9 {
                q[i] -= 2.0 * d * v[i];
            }
        }
    }
    Some(out)
}

/// Gauss-Jordan elimination with partial pivoting on the first 10 columns,
/// leaving the identity there; `false` when a pivot vanishes.
fn gauss_jordan(m: &mut [[f64; 20]; 10]) -> bool {
    let mut scale_max = 0.0f64;
    for row in m.iter() {
        for x in row {
            scale_max = scale_max.max(libm::fabs(*x));
        }
    }
    if !(scale_max > 0.0 && scale_max.is_finite()) {
        return false;
    }
    for col in 0..10 {
        let mut piv = col;
        for r in (col + 1)..10 {
            if libm::fabs(m[r][col]) > libm::fabs(m[piv][col]) {
                piv = r;
            }
        }
        let p = m[piv][col];
        if libm::fabs(p) <= 1e-14 * scale_max {
            return false;
        }
        m.swap(col, piv);
        let inv = 1.0 / p;
        for c in col..20 {
            m[col][c] *= inv;
        }
        for r in 0..10 {
            if r == col {
                continue;
            }
            let f = m[r][col];
            if f != 0.0 {
                for c in col..20 {
                    m[r][c] -= f * m[col][c];
                }
            }
        }
    }
    true
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::se3::so3_exp;
    use crate::rng::Pcg32;

    #[test]
    fn recovers_the_true_essential_matrix_among_its_solutions() {
        let mut rng = Pcg32::new(3, 0);
        for _trial in 0..20 {
            let r = so3_exp(&[rng.uniform(-0.3, 0.3) as f64, rng.uniform(-0.3, 0.3) as f64, rng.uniform(-0.3, 0.3) as f64]);
            let t = linalg::normalized(&[rng.uniform(-1.0, 1.0) as f64, rng.uniform(-1.0, 1.0) as f64, rng.uniform(-1.0, 1.0) as f64]).unwrap();
            let e_true = linalg::mat_mul(&linalg::skew(&t), &r);
            let e_true = linalg::mat_scale(&e_true, 1.0 / linalg::frobenius(&e_true));
            let mut x0 = [[0.0; 2]; 5];
            let mut x1 = [[0.0; 2]; 5];
            for k in 0..5 {
                let p = [rng.uniform(-1.0, 1.0) as f64, rng.uniform(-1.0, 1.0) as f64, rng.uniform(2.0, 8.0) as f64];
                let q = linalg::add(&linalg::mat_vec(&r, &p), &t);
                x0[k] = [p[0] / p[2], p[1] / p[2]];
                x1[k] = [q[0] / q[2], q[1] / q[2]];
            }
            let mut out = [[[0.0; 3]; 3]; 10];
            let n = solve(&x0, &x1, &mut out);
            assert!(n > 0);
            let best = out[..n]
                .iter()
                .map(|e| {
                    let mut d1 = 0.0f64;
                    let mut d2 = 0.0f64;
                    for i in 0..3 {
                        for j in 0..3 {
                            d1 = d1.max(libm::fabs(e[i][j] - e_true[i][j]));
                            d2 = d2.max(libm::fabs(e[i][j] + e_true[i][j]));
                        }
                    }
                    d1.min(d2)
                })
                .fold(f64::INFINITY, f64::min);
            assert!(best < 1e-6, "closest solution off by {best}");
        }
    }

    #[test]
    fn identical_points_give_no_solution() {
        let x = [[0.1, 0.2]; 5];
        let mut out = [[[0.0; 3]; 3]; 10];
        assert_eq!(solve(&x, &x, &mut out), 0);
    }
}
