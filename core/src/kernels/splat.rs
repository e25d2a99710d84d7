//! The warm start of a backward flow from the forward one.
//!
//! The odometry asks FlowNet for F(k,t) and then for F(t,k) on the same two
//! images. F(k,t) is defined on the keyframe's pixel grid; F(t,k) on frame
//! t's. Where a keyframe point `p` lands at `q = p + F(k,t)(p)`, the
//! backward flow is `F(t,k)(q) = -F(k,t)(p)`, so the forward flow, negated
//! and forward-splatted to where it lands, is a dense guess of the backward
//! flow on frame t's grid: RAFT's `flow_init` for the second query.
//!
//! The splat is bilinear: each source cell adds `-f` with the four bilinear
//! weights of its landing point to the cells around it, and each cell's
//! guess is the weighted mean of what landed there. Cells that received
//! less than [`MIN_WEIGHT`] in total (disocclusions, the image border a
//! backward motion uncovers) are filled from their neighbours, ring by ring
//! ([`fill_from_neighbours`]), and are zero when nothing landed inside at
//! all: a dense, finite start the GRU refines. Sources whose flow is not finite add nothing. Cells are visited
//! in row-major order and every sum runs in that order, so the result is
//! the same bits on every target.

use super::KernelError;

/// Total splat weight below which a cell counts as uncovered.
pub const MIN_WEIGHT: f32 = 0.05;

/// `out` (`[2, h, w]` planar) = the forward flow `fwd` (`[2, h, w]`
/// planar, in cells of this grid), negated and splatted to where it lands;
/// `weight` (`[h, w]`) is scratch (afterwards 1 at the covered cells, 0
/// at the filled ones). Returns the number of covered cells (weight at
/// least [`MIN_WEIGHT`]).
///
/// # Errors
/// [`KernelError::LengthMismatch`] when a slice does not have the length
/// `h` and `w` give it.
pub fn backward_from_forward(fwd: &[f32], h: usize, w: usize, out: &mut [f32], weight: &mut [f32]) -> Result<usize, KernelError> {
    let hw = h.checked_mul(w).ok_or(KernelError::LengthMismatch)?;
    if fwd.len() != 2 * hw || out.len() != 2 * hw || weight.len() != hw {
        return Err(KernelError::LengthMismatch);
    }
    out.fill(0.0);
    weight.fill(0.0);
    let (out_u, out_v) = out.split_at_mut(hw);
    for p in 0..hw {
        let (u, v) = (fwd[p], fwd[hw + p]);
        if !u.is_finite() || !v.is_finite() {
            continue;
        }
        let tx = (p % w) as f32 + u;
        let ty = (p / w) as f32 + v;
        // Far outside the grid: nothing lands (also keeps the casts exact).
        if !(tx > -1.0 && ty > -1.0 && tx < w as f32 && ty < h as f32) {
            continue;
        }
        let (fx, fy) = (libm::floorf(tx), libm::floorf(ty));
        let (ax, ay) = (tx - fx, ty - fy);
        let (x0, y0) = (fx as i64, fy as i64);
        let corners = [(0, 0, (1.0 - ax) * (1.0 - ay)), (1, 0, ax * (1.0 - ay)), (0, 1, (1.0 - ax) * ay), (1, 1, ax * ay)];
        for (dx, dy, wt) in corners {
            let (x, y) = (x0 + dx, y0 + dy);
            if x < 0 || y < 0 || x >= w as i64 || y >= h as i64 || wt <= 0.0 {
                continue;
            }
            let q = y as usize * w + x as usize;
            out_u[q] += wt * -u;
            out_v[q] += wt * -v;
            weight[q] += wt;
        }
    }
    let mut covered = 0usize;
    for q in 0..hw {
        if weight[q] >= MIN_WEIGHT {
            out_u[q] /= weight[q];
            out_v[q] /= weight[q];
            weight[q] = 1.0;
            covered += 1;
        } else {
            out_u[q] = 0.0;
            out_v[q] = 0.0;
            weight[q] = 0.0;
        }
    }
    fill_from_neighbours(out, weight, h, w)?;
    Ok(covered)
}

/// Fills the holes of a `[2, h, w]` planar field: `known` (`[h, w]`) is
/// 1 where the field is known and 0 at a hole. In each pass every hole
/// with a known 4-neighbour takes their mean (neighbours filled in the
/// same pass do not count), so a hole gets the values of its nearest known
/// cells; passes repeat until no hole is left. Holes stay 0 when nothing
/// is known. Afterwards `known` is 1 where the field was known and 0 where
/// it was filled.
///
/// # Errors
/// [`KernelError::LengthMismatch`] when a slice does not have the length
/// `h` and `w` give it.
pub fn fill_from_neighbours(field: &mut [f32], known: &mut [f32], h: usize, w: usize) -> Result<(), KernelError> {
    let hw = h.checked_mul(w).ok_or(KernelError::LengthMismatch)?;
    if field.len() != 2 * hw || known.len() != hw {
        return Err(KernelError::LengthMismatch);
    }
    // States in `known`: 1 known, 0 hole, 2 filled in an earlier pass, 3
    // filled in this pass (counts from the next one).
    let usable = |k: f32| k == 1.0 || k == 2.0;
    loop {
        let mut filled = 0usize;
        let mut holes = 0usize;
        for q in 0..hw {
            if known[q] != 0.0 {
                continue;
            }
            holes += 1;
            let (x, y) = (q % w, q / w);
            let (mut u, mut v, mut n) = (0.0f32, 0.0f32, 0u32);
            let mut take = |r: usize| {
                if usable(known[r]) {
                    u += field[r];
                    v += field[hw + r];
                    n += 1;
                }
            };
            if x > 0 {
                take(q - 1);
            }
            if x + 1 < w {
                take(q + 1);
            }
            if y > 0 {
                take(q - w);
            }
            if y + 1 < h {
                take(q + w);
            }
            if n > 0 {
                field[q] = u / n as f32;
                field[hw + q] = v / n as f32;
                known[q] = 3.0;
                filled += 1;
            }
        }
        for k in known.iter_mut() {
            if *k == 3.0 {
                *k = 2.0;
            }
        }
        if holes == 0 || filled == 0 {
            break;
        }
    }
    for k in known.iter_mut() {
        *k = if *k == 1.0 { 1.0 } else { 0.0 };
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn planar(h: usize, w: usize, f: impl Fn(usize, usize) -> (f32, f32)) -> [f32; 2 * 6 * 8] {
        let mut o = [0.0f32; 2 * 6 * 8];
        assert_eq!(h * w, 48);
        for y in 0..h {
            for x in 0..w {
                let (u, v) = f(x, y);
                o[y * w + x] = u;
                o[h * w + y * w + x] = v;
            }
        }
        o
    }

    /// A constant integer shift: every covered cell gets exactly the negated
    /// shift, and the strip it uncovers its neighbours' (the same value).
    #[test]
    fn integer_shift_inverts_exactly() {
        let (h, w) = (6, 8);
        let fwd = planar(h, w, |_, _| (2.0, -1.0));
        let mut out = [0.0f32; 96];
        let mut wt = [0.0f32; 48];
        let covered = backward_from_forward(&fwd, h, w, &mut out, &mut wt).unwrap();
        // Targets x in 2..8, y in 0..5: 6 * 5 cells.
        assert_eq!(covered, 30);
        assert!(out[..48].iter().all(|&u| u == -2.0));
        assert!(out[48..].iter().all(|&v| v == 1.0));
    }

    /// A sub-cell shift of a linear field: the splat of `-f` round-trips, i.e.
    /// `b(p + f(p)) ~ -f(p)` in the interior, within the field's variation
    /// over one cell.
    #[test]
    fn linear_field_round_trips_in_the_interior() {
        let (h, w) = (6, 8);
        let f = |x: usize, y: usize| (0.3 + 0.05 * x as f32, -0.2 + 0.04 * y as f32);
        let fwd = planar(h, w, f);
        let mut out = [0.0f32; 96];
        let mut wt = [0.0f32; 48];
        backward_from_forward(&fwd, h, w, &mut out, &mut wt).unwrap();
        for y in 1..h - 1 {
            for x in 1..w - 1 {
                let (u, v) = f(x, y);
                let q = y * w + x;
                assert!((out[q] + u).abs() < 0.06, "u at {x},{y}: {} vs {}", out[q], -u);
                assert!((out[48 + q] + v).abs() < 0.06, "v at {x},{y}: {} vs {}", out[48 + q], -v);
            }
        }
    }

    /// Non-finite sources and flows that leave the grid add nothing; with
    /// nothing covered the guess is zero, never NaN.
    #[test]
    fn non_finite_or_outside_sources_leave_a_finite_zero_guess() {
        let (h, w) = (6, 8);
        let fwd = planar(h, w, |x, _| if x % 2 == 0 { (f32::NAN, 0.0) } else { (1e9, 0.0) });
        let mut out = [1.0f32; 96];
        let mut wt = [0.0f32; 48];
        assert_eq!(backward_from_forward(&fwd, h, w, &mut out, &mut wt).unwrap(), 0);
        assert!(out.iter().all(|&x| x == 0.0));
        assert_eq!(backward_from_forward(&fwd[..95], h, w, &mut out, &mut wt), Err(KernelError::LengthMismatch));
    }

    /// A hole takes its nearest known cells' values: a field known only in
    /// its left column fills row by row with that column's value.
    #[test]
    fn holes_fill_from_the_nearest_known_cells() {
        let (h, w) = (3, 4);
        let mut field = [0.0f32; 24];
        let mut known = [0.0f32; 12];
        for y in 0..h {
            field[y * w] = y as f32;
            field[12 + y * w] = -(y as f32);
            known[y * w] = 1.0;
        }
        fill_from_neighbours(&mut field, &mut known, h, w).unwrap();
        for y in 0..h {
            for x in 0..w {
                assert_eq!(field[y * w + x], y as f32, "u at {x},{y}");
                assert_eq!(field[12 + y * w + x], -(y as f32), "v at {x},{y}");
            }
        }
        assert_eq!(known.iter().sum::<f32>(), 3.0);
    }
}
