//! Small dense linear algebra in f64 for the geometry solvers: 3-vectors,
//! 3x3 matrices, a one-sided Jacobi SVD for any fixed `M x N`, and a
//! Gaussian-elimination solve for small square systems.
//!
//! Geometry runs in f64 (like OpenCV): the five-point solver's polynomial
//! elimination loses too many digits in f32. Every square root goes through
//! `libm`, sums run in a fixed index order, and nothing allocates.

pub type Vec3 = [f64; 3];
pub type Mat3 = [[f64; 3]; 3];

pub const IDENTITY: Mat3 = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];

pub fn dot(a: &Vec3, b: &Vec3) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

pub fn cross(a: &Vec3, b: &Vec3) -> Vec3 {
    [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
}

pub fn add(a: &Vec3, b: &Vec3) -> Vec3 {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}

pub fn sub(a: &Vec3, b: &Vec3) -> Vec3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

pub fn scale(a: &Vec3, s: f64) -> Vec3 {
    [a[0] * s, a[1] * s, a[2] * s]
}

pub fn norm(a: &Vec3) -> f64 {
    libm::sqrt(dot(a, a))
}

/// `a / |a|`, or `None` when `a` is zero or not finite.
pub fn normalized(a: &Vec3) -> Option<Vec3> {
    let n = norm(a);
    if n > 0.0 && n.is_finite() {
        Some(scale(a, 1.0 / n))
    } else {
        None
    }
}

pub fn mat_vec(m: &Mat3, v: &Vec3) -> Vec3 {
    [dot(&m[0], v), dot(&m[1], v), dot(&m[2], v)]
}

/// `m^T v`.
pub fn mat_t_vec(m: &Mat3, v: &Vec3) -> Vec3 {
    [
        m[0][0] * v[0] + m[1][0] * v[1] + m[2][0] * v[2],
        m[0][1] * v[0] + m[1][1] * v[1] + m[2][1] * v[2],
        m[0][2] * v[0] + m[1][2] * v[1] + m[2][2] * v[2],
    ]
}

pub fn mat_mul(a: &Mat3, b: &Mat3) -> Mat3 {
    let mut c = [[0.0; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            c[i][j] = a[i][0] * b[0][j] + a[i][1] * b[1][j] + a[i][2] * b[2][j];
        }
    }
    c
}

pub fn transpose(a: &Mat3) -> Mat3 {
    [[a[0][0], a[1][0], a[2][0]], [a[0][1], a[1][1], a[2][1]], [a[0][2], a[1][2], a[2][2]]]
}

pub fn det(a: &Mat3) -> f64 {
    dot(&a[0], &cross(&a[1], &a[2]))
}

/// The cross-product matrix: `skew(a) * b == cross(a, b)`.
pub fn skew(a: &Vec3) -> Mat3 {
    [[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]]
}

pub fn mat_scale(a: &Mat3, s: f64) -> Mat3 {
    let mut c = *a;
    for row in c.iter_mut() {
        for x in row.iter_mut() {
            *x *= s;
        }
    }
    c
}

pub fn frobenius(a: &Mat3) -> f64 {
    let mut s = 0.0;
    for row in a {
        for x in row {
            s += x * x;
        }
    }
    libm::sqrt(s)
}

pub fn is_finite_mat(a: &Mat3) -> bool {
    a.iter().all(|r| r.iter().all(|x| x.is_finite()))
}

/// One-sided (Hestenes) Jacobi SVD of `a` (M x N), in place.
///
/// On return the columns of `a` are `U_j * sigma_j`, `v` holds the right
/// singular vectors as columns and `sigma` the singular values, all sorted
/// by decreasing singular value (ties by column index). Works for M < N too
/// (then N - M singular values are zero): that is how null spaces are found.
/// Jacobi is slower than Golub-Kahan but accurate for small singular values,
/// short, and has a fixed operation order.
pub fn svd_jacobi<const M: usize, const N: usize>(
    a: &mut [[f64; N]; M],
    v: &mut [[f64; N]; N],
    sigma: &mut [f64; N],
) {
    for (i, row) in v.iter_mut().enumerate() {
        for (j, x) in row.iter_mut().enumerate() {
            *x = if i == j { 1.0 } else { 0.0 };
        }
    }
    for _sweep in 0..60 {
        let mut rotated = false;
        for p in 0..N {
            for q in (p + 1)..N {
                let mut alpha = 0.0;
                let mut beta = 0.0;
                let mut gamma = 0.0;
                for row in a.iter() {
                    alpha += row[p] * row[p];
                    beta += row[q] * row[q];
                    gamma += row[p] * row[q];
                }
                if gamma == 0.0 || libm::fabs(gamma) <= 1e-15 * libm::sqrt(alpha * beta) {
                    continue;
                }
                rotated = true;
                let zeta = (beta - alpha) / (2.0 * gamma);
                let sign = if zeta >= 0.0 { 1.0 } else { -1.0 };
                let t = sign / (libm::fabs(zeta) + libm::sqrt(1.0 + zeta * zeta));
                let c = 1.0 / libm::sqrt(1.0 + t * t);
                let s = c * t;
                for row in a.iter_mut() {
                    let (x, y) = (row[p], row[q]);
                    row[p] = c * x - s * y;
                    row[q] = s * x + c * y;
                }
                for row in v.iter_mut() {
                    let (x, y) = (row[p], row[q]);
                    row[p] = c * x - s * y;
                    row[q] = s * x + c * y;
                }
            }
        }
        if !rotated {
            break;
        }
    }
    for (j, s) in sigma.iter_mut().enumerate() {
        let mut n = 0.0;
        for row in a.iter() {
            n += row[j] * row[j];
        }
        *s = libm::sqrt(n);
    }
    // Selection sort by decreasing sigma, ties by index (stable, no alloc).
    for i in 0..N {
        let mut best = i;
        for j in (i + 1)..N {
            if sigma[j].total_cmp(&sigma[best]).is_gt() {
                best = j;
            }
        }
        if best != i {
            sigma.swap(i, best);
            for row in a.iter_mut() {
                row.swap(i, best);
            }
            for row in v.iter_mut() {
                row.swap(i, best);
            }
        }
    }
}

/// Full SVD of a 3x3 matrix: `a = U diag(s) V^T`, singular values decreasing.
/// `U`'s columns for zero singular values are completed to an orthonormal
/// basis (needed when decomposing an essential matrix, whose third singular
/// value is zero).
pub fn svd3(a: &Mat3) -> (Mat3, Vec3, Mat3) {
    let mut work = *a;
    let mut v = [[0.0; 3]; 3];
    let mut s = [0.0; 3];
    svd_jacobi(&mut work, &mut v, &mut s);
    let col = |m: &Mat3, j: usize| [m[0][j], m[1][j], m[2][j]];
    let mut u_cols = [[0.0; 3]; 3];
    let tiny = 1e-12 * s[0].max(1e-300);
    let u0 = if s[0] > 0.0 { scale(&col(&work, 0), 1.0 / s[0]) } else { [1.0, 0.0, 0.0] };
    u_cols[0] = u0;
    let u1 = if s[1] > tiny {
        scale(&col(&work, 1), 1.0 / s[1])
    } else {
        any_orthogonal(&u0)
    };
    u_cols[1] = u1;
    // The third column: from the data when it is well defined, otherwise the
    // cross product (which is also what makes U a rotation up to sign).
    let u2 = if s[2] > tiny {
        scale(&col(&work, 2), 1.0 / s[2])
    } else {
        normalized(&cross(&u0, &u1)).unwrap_or([0.0, 0.0, 1.0])
    };
    u_cols[2] = u2;
    let u = transpose(&u_cols);
    (u, s, v)
}

/// A unit vector orthogonal to unit `a`.
pub fn any_orthogonal(a: &Vec3) -> Vec3 {
    let pick = if libm::fabs(a[0]) < 0.9 { [1.0, 0.0, 0.0] } else { [0.0, 1.0, 0.0] };
    normalized(&cross(a, &pick)).unwrap_or([0.0, 0.0, 1.0])
}

/// The rotation closest to `a` in Frobenius norm (projection onto SO(3)).
pub fn nearest_rotation(a: &Mat3) -> Mat3 {
    let (u, _, v) = svd3(a);
    let mut r = mat_mul(&u, &transpose(&v));
    if det(&r) < 0.0 {
        let mut u2 = u;
        for row in u2.iter_mut() {
            row[2] = -row[2];
        }
        r = mat_mul(&u2, &transpose(&v));
    }
    r
}

/// Solves `a x = b` (N x N) by Gaussian elimination with partial pivoting.
/// `None` when the matrix is singular to working precision or not finite.
pub fn solve<const N: usize>(a: &[[f64; N]; N], b: &[f64; N]) -> Option<[f64; N]> {
    let mut m = *a;
    let mut x = *b;
    let mut scale_max = 0.0f64;
    for row in m.iter() {
        for v in row {
            scale_max = scale_max.max(libm::fabs(*v));
        }
    }
    if !(scale_max > 0.0 && scale_max.is_finite()) {
        return None;
    }
    for col in 0..N {
        let mut piv = col;
        for r in (col + 1)..N {
            if libm::fabs(m[r][col]) > libm::fabs(m[piv][col]) {
                piv = r;
            }
        }
        if libm::fabs(m[piv][col]) <= 1e-14 * scale_max {
            return None;
        }
        m.swap(col, piv);
        x.swap(col, piv);
        for r in (col + 1)..N {
            let f = m[r][col] / m[col][col];
            if f != 0.0 {
                for c in col..N {
                    m[r][c] -= f * m[col][c];
                }
                x[r] -= f * x[col];
            }
        }
    }
    for col in (0..N).rev() {
        let mut s = x[col];
        for c in (col + 1)..N {
            s -= m[col][c] * x[c];
        }
        x[col] = s / m[col][col];
    }
    if x.iter().all(|v| v.is_finite()) {
        Some(x)
    } else {
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn svd_reconstructs_a_general_matrix() {
        let a: Mat3 = [[2.0, -1.0, 0.5], [0.3, 4.0, 1.0], [-2.0, 0.1, 3.0]];
        let (u, s, v) = svd3(&a);
        let us = [
            [u[0][0] * s[0], u[0][1] * s[1], u[0][2] * s[2]],
            [u[1][0] * s[0], u[1][1] * s[1], u[1][2] * s[2]],
            [u[2][0] * s[0], u[2][1] * s[1], u[2][2] * s[2]],
        ];
        let b = mat_mul(&us, &transpose(&v));
        for i in 0..3 {
            for j in 0..3 {
                assert!(libm::fabs(a[i][j] - b[i][j]) < 1e-12);
            }
        }
        assert!(s[0] >= s[1] && s[1] >= s[2]);
    }

    #[test]
    fn svd_finds_the_null_space_of_a_wide_matrix() {
        let mut a = [[1.0, 2.0, 3.0, 4.0], [0.0, 1.0, -1.0, 2.0]];
        let orig = a;
        let mut v = [[0.0; 4]; 4];
        let mut s = [0.0; 4];
        svd_jacobi(&mut a, &mut v, &mut s);
        for k in 2..4 {
            for row in orig.iter() {
                let r: f64 = (0..4).map(|j| row[j] * v[j][k]).sum();
                assert!(libm::fabs(r) < 1e-12);
            }
        }
    }

    #[test]
    fn solve_rejects_a_singular_system() {
        let a = [[1.0, 2.0], [2.0, 4.0]];
        assert!(solve(&a, &[1.0, 1.0]).is_none());
        let x = solve(&[[2.0, 1.0], [1.0, 3.0]], &[3.0, 5.0]).unwrap();
        assert!(libm::fabs(x[0] - 0.8) < 1e-12 && libm::fabs(x[1] - 1.4) < 1e-12);
    }
}
