//! Small dense linear algebra: `x = A^{-1} b` for `A` up to 24x24 (the
//! Schur-reduced pose system of four frames), by LU with partial pivoting on a
//! stack copy, and the gradients of a general solve.
//!
//! The gradients are those of the mathematical solve, whatever the
//! factorisation: `db = A^{-T} g` and `dA = -A^{-T} g x^T`. They are
//! computed one right-hand column at a time, so nothing beyond a few stack
//! arrays is needed however many columns `b` has.

use super::KernelError;

/// Largest `n` of [`solve`].
pub const MAX_SOLVE: usize = 24;

/// An LU factorisation `P A = L U` (unit lower `L`), stored in one array.
#[derive(Clone, Debug)]
pub struct Lu {
    lu: [f32; MAX_SOLVE * MAX_SOLVE],
    perm: [usize; MAX_SOLVE],
    n: usize,
}

impl Lu {
    /// Factorises the row-major `n x n` matrix `a` (or its transpose).
    /// Fails with `Singular` when a pivot is zero or not finite.
    pub fn factor(a: &[f32], n: usize, transpose: bool) -> Result<Lu, KernelError> {
        if n == 0 || n > MAX_SOLVE {
            return Err(KernelError::TooLarge);
        }
        if a.len() != n * n {
            return Err(KernelError::LengthMismatch);
        }
        let mut lu = [0.0f32; MAX_SOLVE * MAX_SOLVE];
        for i in 0..n {
            for j in 0..n {
                let src = if transpose { a[j * n + i] } else { a[i * n + j] };
                lu[i * MAX_SOLVE + j] = src;
            }
        }
        let mut perm = [0usize; MAX_SOLVE];
        for (i, p) in perm.iter_mut().enumerate() {
            *p = i;
        }
        for k in 0..n {
            // Pivot: largest magnitude, first index on ties.
            let mut p = k;
            let mut best = libm::fabsf(lu[k * MAX_SOLVE + k]);
            for i in k + 1..n {
                let v = libm::fabsf(lu[i * MAX_SOLVE + k]);
                if v > best {
                    best = v;
                    p = i;
                }
            }
            if best == 0.0 || !best.is_finite() {
                return Err(KernelError::Singular);
            }
            if p != k {
                for j in 0..n {
                    lu.swap(k * MAX_SOLVE + j, p * MAX_SOLVE + j);
                }
                perm.swap(k, p);
            }
            let pivot = lu[k * MAX_SOLVE + k];
            for i in k + 1..n {
                let l = lu[i * MAX_SOLVE + k] / pivot;
                lu[i * MAX_SOLVE + k] = l;
                for j in k + 1..n {
                    lu[i * MAX_SOLVE + j] -= l * lu[k * MAX_SOLVE + j];
                }
            }
        }
        Ok(Lu { lu, perm, n })
    }

    /// Solves for one right-hand side held in the first `n` entries of `rhs`.
    #[allow(clippy::needless_range_loop)] // triangular loops read clearer with indices
    pub fn solve_column(&self, rhs: &[f32; MAX_SOLVE]) -> [f32; MAX_SOLVE] {
        let n = self.n;
        let mut y = [0.0f32; MAX_SOLVE];
        for i in 0..n {
            let mut s = rhs[self.perm[i]];
            for j in 0..i {
                s -= self.lu[i * MAX_SOLVE + j] * y[j];
            }
            y[i] = s;
        }
        for i in (0..n).rev() {
            let mut s = y[i];
            for j in i + 1..n {
                s -= self.lu[i * MAX_SOLVE + j] * y[j];
            }
            y[i] = s / self.lu[i * MAX_SOLVE + i];
        }
        y
    }
}

fn check(a: &[f32], n: usize, b: &[f32], m: usize, out: &[f32]) -> Result<(), KernelError> {
    if n == 0 || n > MAX_SOLVE {
        return Err(KernelError::TooLarge);
    }
    if a.len() != n * n || b.len() != n * m || out.len() != n * m {
        return Err(KernelError::LengthMismatch);
    }
    Ok(())
}

fn column(b: &[f32], m: usize, n: usize, k: usize) -> [f32; MAX_SOLVE] {
    let mut c = [0.0f32; MAX_SOLVE];
    for (i, v) in c.iter_mut().enumerate().take(n) {
        *v = b.get(i * m + k).copied().unwrap_or(0.0);
    }
    c
}

/// `x = A^{-1} b` with `A` row-major `n x n` and `b`, `x` row-major `n x m`.
pub fn solve(a: &[f32], n: usize, b: &[f32], m: usize, x: &mut [f32]) -> Result<(), KernelError> {
    check(a, n, b, m, x)?;
    let lu = Lu::factor(a, n, false)?;
    for k in 0..m {
        let col = lu.solve_column(&column(b, m, n, k));
        for (i, &v) in col.iter().enumerate().take(n) {
            if let Some(o) = x.get_mut(i * m + k) {
                *o = v;
            }
        }
    }
    Ok(())
}

/// `gb += A^{-T} g`.
pub fn solve_grad_b(a: &[f32], n: usize, m: usize, g: &[f32], gb: &mut [f32]) -> Result<(), KernelError> {
    check(a, n, g, m, gb)?;
    let lut = Lu::factor(a, n, true)?;
    for k in 0..m {
        let y = lut.solve_column(&column(g, m, n, k));
        for (i, &v) in y.iter().enumerate().take(n) {
            if let Some(o) = gb.get_mut(i * m + k) {
                *o += v;
            }
        }
    }
    Ok(())
}

/// `ga += -(A^{-T} g) x^T`, with `x` the forward solution; the sum over the
/// `m` columns runs in increasing column order.
pub fn solve_grad_a(a: &[f32], n: usize, m: usize, x: &[f32], g: &[f32], ga: &mut [f32]) -> Result<(), KernelError> {
    check(a, n, g, m, x)?;
    if ga.len() != n * n {
        return Err(KernelError::LengthMismatch);
    }
    let lut = Lu::factor(a, n, true)?;
    let mut acc = [0.0f32; MAX_SOLVE * MAX_SOLVE];
    for k in 0..m {
        let y = lut.solve_column(&column(g, m, n, k));
        let xk = column(x, m, n, k);
        for i in 0..n {
            for j in 0..n {
                acc[i * MAX_SOLVE + j] += y[i] * xk[j];
            }
        }
    }
    for i in 0..n {
        for j in 0..n {
            if let Some(o) = ga.get_mut(i * n + j) {
                *o -= acc[i * MAX_SOLVE + j];
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn solve_needs_pivoting_on_a_zero_leading_entry() {
        // [[0, 1], [2, 0]] x = [3, 4]  ->  x = [2, 3]
        let mut x = [0.0; 2];
        solve(&[0.0, 1.0, 2.0, 0.0], 2, &[3.0, 4.0], 1, &mut x).unwrap();
        assert_eq!(x, [2.0, 3.0]);
    }

    #[test]
    fn singular_and_oversized_systems_are_errors() {
        let mut x = [0.0; 2];
        assert_eq!(solve(&[1.0, 2.0, 2.0, 4.0], 2, &[1.0, 1.0], 1, &mut x), Err(KernelError::Singular));
        let n = MAX_SOLVE + 1;
        let a = [0.0; (MAX_SOLVE + 1) * (MAX_SOLVE + 1)];
        let mut x = [0.0; MAX_SOLVE + 1];
        assert_eq!(solve(&a, n, &[0.0; MAX_SOLVE + 1], 1, &mut x), Err(KernelError::TooLarge));
    }
}
