//! Forward differences between neighbouring pixels of NCHW planes: the image
//! gradients of edge-aware smoothness losses (Monodepth2's
//! `get_smooth_loss`).
//!
//! Along x, plane `h x w` becomes `h x (w - 1)` with
//! `out[i][j] = x[i][j + 1] - x[i][j]`; along y, `(h - 1) x w` with
//! `out[i][j] = x[i + 1][j] - x[i][j]`. One subtraction per output, so the
//! result is exactly rounded and independent of the target. The backward
//! adds `g` to the later neighbour and subtracts it from the earlier one
//! (in that order, output by output in row-major order).

use super::pool::{Planes, PoolError};
use crate::exec::{for_each_part, split_count, Executor, SEQUENTIAL};

/// Which neighbours are differenced.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DiffAxis {
    /// Along a row (width shrinks by one).
    X,
    /// Along a column (height shrinks by one).
    Y,
}

/// The planes of the output, or `TooSmall` when the differenced dimension
/// has fewer than 2 entries.
pub fn diff_shape(p: Planes, axis: DiffAxis) -> Result<Planes, PoolError> {
    match axis {
        DiffAxis::X if p.w >= 2 => Ok(p.with_size(p.h, p.w - 1)),
        DiffAxis::Y if p.h >= 2 => Ok(p.with_size(p.h - 1, p.w)),
        _ => Err(PoolError::TooSmall),
    }
}

/// Index of the two neighbours of output `(i, j)` within one input plane.
#[inline]
fn neighbours(axis: DiffAxis, w: usize, i: usize, j: usize) -> (usize, usize) {
    match axis {
        DiffAxis::X => (i * w + j + 1, i * w + j),
        DiffAxis::Y => ((i + 1) * w + j, i * w + j),
    }
}

fn check(p: Planes, axis: DiffAxis, x_len: usize, out_len: usize) -> Result<Planes, PoolError> {
    let o = diff_shape(p, axis)?;
    if p.len() != Some(x_len) || o.len() != Some(out_len) {
        return Err(PoolError::LengthMismatch);
    }
    Ok(o)
}

/// `out = x[later] - x[earlier]` for every output element.
pub fn diff_forward(p: Planes, axis: DiffAxis, x: &[f32], out: &mut [f32]) -> Result<(), PoolError> {
    diff_forward_par(&SEQUENTIAL, p, axis, x, out)
}

/// `dx[later] += g`, `dx[earlier] -= g` for every output element.
pub fn diff_backward(p: Planes, axis: DiffAxis, g: &[f32], dx: &mut [f32]) -> Result<(), PoolError> {
    diff_backward_par(&SEQUENTIAL, p, axis, g, dx)
}

/// Runs `f(plane, i, row)` for every row `i` of every plane of `out`
/// (`planes` planes of `h` rows of `w` values), split over `exec` by whole
/// rows when the work is worth it.
fn for_each_row(exec: &dyn Executor, out: &mut [f32], h: usize, w: usize, f: &(dyn Fn(usize, usize, &mut [f32]) + Sync)) {
    let rows_of = |first: usize, part: &mut [f32]| {
        for (r, row) in part.chunks_exact_mut(w.max(1)).enumerate() {
            f((first + r) / h.max(1), (first + r) % h.max(1), row);
        }
    };
    let rows = out.len() / w.max(1);
    let tasks = split_count(exec, out.len()).min(rows);
    if tasks < 2 || w == 0 {
        rows_of(0, out);
        return;
    }
    let per = rows.div_ceil(tasks);
    for_each_part(exec, out, per * w, &|t, part, _| rows_of(t * per, part));
}

/// [`diff_forward`] split over `exec` by output rows (each output reads
/// only its two inputs: same bits).
pub fn diff_forward_par(exec: &dyn Executor, p: Planes, axis: DiffAxis, x: &[f32], out: &mut [f32]) -> Result<(), PoolError> {
    let o = check(p, axis, x.len(), out.len())?;
    let ip = p.h * p.w;
    for_each_row(exec, out, o.h, o.w, &|plane, i, row| {
        let xs = &x[plane * ip..plane * ip + ip];
        for (j, v) in row.iter_mut().enumerate() {
            let (a, b) = neighbours(axis, p.w, i, j);
            *v = xs.get(a).copied().unwrap_or(f32::NAN) - xs.get(b).copied().unwrap_or(f32::NAN);
        }
    });
    Ok(())
}

/// [`diff_backward`] split over `exec` by rows of `dx`. Written as a
/// gather: each element of `dx` takes, in the order the output-by-output
/// loop of the definition reaches them, `+g` of the output it is the later
/// neighbour of and then `-g` of the output it is the earlier one of, so
/// every element sees the same additions in the same order (same bits).
pub fn diff_backward_par(exec: &dyn Executor, p: Planes, axis: DiffAxis, g: &[f32], dx: &mut [f32]) -> Result<(), PoolError> {
    let o = check(p, axis, dx.len(), g.len())?;
    let op = o.h * o.w;
    for_each_row(exec, dx, p.h, p.w, &|plane, i, row| {
        let gs = &g[plane * op..plane * op + op];
        for (j, d) in row.iter_mut().enumerate() {
            // The output whose later neighbour is (i, j), then the one whose earlier neighbour it is.
            let (later_of, earlier_of) = match axis {
                DiffAxis::X => ((j >= 1).then(|| i * o.w + j - 1), (j < o.w).then(|| i * o.w + j)),
                DiffAxis::Y => ((i >= 1).then(|| (i - 1) * o.w + j), (i < o.h).then(|| i * o.w + j)),
            };
            if let Some(gv) = later_of.and_then(|k| gs.get(k)) {
                *d += gv;
            }
            if let Some(gv) = earlier_of.and_then(|k| gs.get(k)) {
                *d -= gv;
            }
        }
    });
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn differences_and_their_adjoint() {
        let p = Planes { count: 1, h: 2, w: 3 };
        let x = [1.0, 2.0, 4.0, 8.0, 16.0, 32.0];
        let mut dx = [0.0; 4];
        diff_forward(p, DiffAxis::X, &x, &mut dx).unwrap();
        assert_eq!(dx, [1.0, 2.0, 8.0, 16.0]);
        let mut dy = [0.0; 3];
        diff_forward(p, DiffAxis::Y, &x, &mut dy).unwrap();
        assert_eq!(dy, [7.0, 14.0, 28.0]);
        // <D x, g> == <x, D^T g> for the adjoint.
        let g = [0.5, -1.0, 2.0];
        let mut back = [0.0; 6];
        diff_backward(p, DiffAxis::Y, &g, &mut back).unwrap();
        let lhs: f32 = dy.iter().zip(&g).map(|(a, b)| a * b).sum();
        let rhs: f32 = x.iter().zip(&back).map(|(a, b)| a * b).sum();
        assert_eq!(lhs, rhs);
    }

    #[test]
    fn one_pixel_wide_planes_are_refused() {
        let p = Planes { count: 1, h: 3, w: 1 };
        assert_eq!(diff_shape(p, DiffAxis::X), Err(PoolError::TooSmall));
        let mut out = [0.0; 2];
        assert_eq!(diff_forward(p, DiffAxis::Y, &[0.0; 4], &mut out), Err(PoolError::LengthMismatch));
    }
}
