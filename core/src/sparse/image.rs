//! Image helpers of the tracker: grey conversion, the pyramid, Scharr
//! gradients and window sampling. Borders are replicated everywhere;
//! out-of-range reads cannot happen (indices are clamped) and would read as
//! NaN, which the tracker treats as a lost point.

use super::{KltError, MAX_LEVELS, MAX_WINDOW_RADIUS};

/// Size and offset of each pyramid level inside one pyramid buffer.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub(crate) struct Level {
    pub width: usize,
    pub height: usize,
    pub offset: usize,
}

/// The levels of a `width` x `height` pyramid with `levels` downsamplings
/// and the buffer length of the whole pyramid.
pub(crate) fn plan_levels(width: usize, height: usize, levels: usize) -> Option<([Level; MAX_LEVELS + 1], usize)> {
    let mut out = [Level::default(); MAX_LEVELS + 1];
    let (mut w, mut h, mut offset) = (width, height, 0usize);
    for (l, slot) in out.iter_mut().enumerate().take(levels + 1) {
        if l > 0 {
            w = w.div_ceil(2);
            h = h.div_ceil(2);
        }
        *slot = Level { width: w, height: h, offset };
        offset = offset.checked_add(w.checked_mul(h)?)?;
    }
    Some((out, offset))
}

/// Planar RGB `[3, H, W]` (the networks' input) to grey, `0.299 R + 0.587 G
/// + 0.114 B` (ITU-R BT.601, as OpenCV's `cvtColor`), evaluated unfused
/// left to right: `(0.299 * r + 0.587 * g) + 0.114 * b`, each product
/// rounded to f32. Errors: `rgb` not `3 * width * height` or `gray` not
/// `width * height` values (nothing written).
pub fn rgb_planar_to_gray(rgb: &[f32], width: usize, height: usize, gray: &mut [f32]) -> Result<(), KltError> {
    let n = width.checked_mul(height).ok_or(KltError::BadConfig)?;
    let expected = n.checked_mul(3).ok_or(KltError::BadConfig)?;
    if rgb.len() != expected {
        return Err(KltError::LengthMismatch { expected, got: rgb.len() });
    }
    if gray.len() != n {
        return Err(KltError::LengthMismatch { expected: n, got: gray.len() });
    }
    let (r, rest) = rgb.split_at(n);
    let (g, b) = rest.split_at(n);
    for (((o, r), g), b) in gray.iter_mut().zip(r).zip(g).zip(b) {
        let rg = 0.299f32 * *r + 0.587f32 * *g;
        *o = rg + 0.114f32 * *b;
    }
    Ok(())
}

#[inline]
fn clamp_index(i: isize, n: usize) -> usize {
    if i < 0 {
        0
    } else if i as usize >= n {
        n.saturating_sub(1)
    } else {
        i as usize
    }
}

/// One 2x downsampling: `dst` (`dw x dh`) from `src` (`sw x sh`) with the
/// 5-tap binomial blur centred on the even source pixels, rows first into
/// `tmp` (`dw x sh`). Taps are summed outermost first: `((a + e) + 4 (b +
/// d)) + 6 c`, then multiplied by 1/16 (exact in binary). Where a tap is
/// not finite, the finite taps' weighted sum is rescaled to weight 16 (NaN
/// only when all five are non-finite).
pub(crate) fn downsample(src: &[f32], sw: usize, sh: usize, dst: &mut [f32], dw: usize, dh: usize, tmp: &mut [f32]) {
    let tap = |a: f32, b: f32, c: f32, d: f32, e: f32| {
        if a.is_finite() && b.is_finite() && c.is_finite() && d.is_finite() && e.is_finite() {
            return ((a + e) + 4.0 * (b + d)) + 6.0 * c;
        }
        // Non-finite taps are left out and the finite ones renormalised,
        // so one bad pixel does not spread over a whole coarse level (a
        // point whose level-0 window touches it is still lost there).
        let (mut sum, mut weight) = (0.0f32, 0.0f32);
        for (v, k) in [(a, 1.0f32), (b, 4.0), (c, 6.0), (d, 4.0), (e, 1.0)] {
            if v.is_finite() {
                sum += k * v;
                weight += k;
            }
        }
        if weight > 0.0 {
            sum * (16.0 / weight)
        } else {
            f32::NAN
        }
    };
    let norm = 1.0f32 / 16.0;
    for y in 0..sh {
        let row = |x: isize| src.get(y * sw + clamp_index(x, sw)).copied().unwrap_or(f32::NAN);
        for x in 0..dw {
            let cx = 2 * x as isize;
            let v = tap(row(cx - 2), row(cx - 1), row(cx), row(cx + 1), row(cx + 2)) * norm;
            if let Some(o) = tmp.get_mut(y * dw + x) {
                *o = v;
            }
        }
    }
    for y in 0..dh {
        let cy = 2 * y as isize;
        for x in 0..dw {
            let col = |yy: isize| tmp.get(clamp_index(yy, sh) * dw + x).copied().unwrap_or(f32::NAN);
            let v = tap(col(cy - 2), col(cy - 1), col(cy), col(cy + 1), col(cy + 2)) * norm;
            if let Some(o) = dst.get_mut(y * dw + x) {
                *o = v;
            }
        }
    }
}

/// Builds every level of a pyramid in `pyr` (level 0 is a copy of `gray`).
pub(crate) fn build_pyramid(gray: &[f32], levels: &[Level], pyr: &mut [f32], tmp: &mut [f32]) {
    let Some(first) = levels.first() else { return };
    let n0 = first.width * first.height;
    if let (Some(dst), Some(src)) = (pyr.get_mut(..n0), gray.get(..n0)) {
        dst.copy_from_slice(src);
    }
    for pair in levels.windows(2) {
        let [a, b] = [pair[0], pair[1]];
        let (done, rest) = pyr.split_at_mut(b.offset);
        let (Some(src), Some(dst)) = (done.get(a.offset..a.offset + a.width * a.height), rest.get_mut(..b.width * b.height)) else { return };
        downsample(src, a.width, a.height, dst, b.width, b.height, tmp);
    }
}

/// Scharr gradients (divided by 32) of one image, borders replicated.
/// Each is `(3 (a + c) + 10 b)` of the column or row differences.
pub(crate) fn scharr(img: &[f32], w: usize, h: usize, gx: &mut [f32], gy: &mut [f32]) {
    let at = |x: isize, y: isize| img.get(clamp_index(y, h) * w + clamp_index(x, w)).copied().unwrap_or(f32::NAN);
    for y in 0..h as isize {
        for x in 0..w as isize {
            let dx = |yy: isize| at(x + 1, yy) - at(x - 1, yy);
            let dy = |xx: isize| at(xx, y + 1) - at(xx, y - 1);
            let vx = (3.0 * (dx(y - 1) + dx(y + 1)) + 10.0 * dx(y)) * (1.0 / 32.0);
            let vy = (3.0 * (dy(x - 1) + dy(x + 1)) + 10.0 * dy(x)) * (1.0 / 32.0);
            let i = y as usize * w + x as usize;
            if let (Some(a), Some(b)) = (gx.get_mut(i), gy.get_mut(i)) {
                *a = vx;
                *b = vy;
            }
        }
    }
}

/// Gradients of every level of a pyramid.
pub(crate) fn pyramid_gradients(pyr: &[f32], levels: &[Level], gx: &mut [f32], gy: &mut [f32]) {
    for l in levels {
        let r = l.offset..l.offset + l.width * l.height;
        let (Some(img), Some(a), Some(b)) = (pyr.get(r.clone()), gx.get_mut(r.clone()), gy.get_mut(r)) else { return };
        scharr(img, l.width, l.height, a, b);
    }
}

/// Window side at most, and pixels at most.
pub(crate) const MAX_SIDE: usize = 2 * MAX_WINDOW_RADIUS + 1;
pub(crate) const MAX_WINDOW: usize = MAX_SIDE * MAX_SIDE;

/// Bilinear sampling of a `(2 r + 1)^2` window centred at a sub-pixel
/// point: the fractional part is the same for every window pixel, so the
/// four weights are computed once; the clamped row and column indices of
/// the window (and their +1 neighbours) are tabulated once.
pub(crate) struct WindowSampler {
    cols: [(usize, usize); MAX_SIDE],
    rows: [(usize, usize); MAX_SIDE],
    /// Whether the window column / row's sample position lies inside the
    /// image (outside, the sample is the replicated border, which is not
    /// the scene: LK leaves those pixels out).
    col_in: [bool; MAX_SIDE],
    row_in: [bool; MAX_SIDE],
    weights: [f32; 4],
    side: usize,
}

impl WindowSampler {
    /// The sampler for centre `(cx, cy)` of a `w x h` image, or `None` when
    /// the centre is not finite. Callers keep the centre inside the image;
    /// window pixels beyond the border read the replicated border.
    pub fn new(cx: f32, cy: f32, radius: usize, w: usize, h: usize) -> Option<Self> {
        if !(cx.is_finite() && cy.is_finite()) || radius > MAX_WINDOW_RADIUS {
            return None;
        }
        let (fx, fy) = (libm::floorf(cx), libm::floorf(cy));
        let (ax, ay) = (cx - fx, cy - fy);
        let (x0, y0) = (fx as isize, fy as isize);
        let mut s = WindowSampler {
            cols: [(0, 0); MAX_SIDE],
            rows: [(0, 0); MAX_SIDE],
            col_in: [false; MAX_SIDE],
            row_in: [false; MAX_SIDE],
            weights: [(1.0 - ax) * (1.0 - ay), ax * (1.0 - ay), (1.0 - ax) * ay, ax * ay],
            side: 2 * radius + 1,
        };
        let r = radius as isize;
        for (k, (c, rw)) in s.cols.iter_mut().zip(s.rows.iter_mut()).take(2 * radius + 1).enumerate() {
            let d = k as isize - r;
            *c = (clamp_index(x0 + d, w), clamp_index(x0 + d + 1, w));
            let (ra, rb) = (clamp_index(y0 + d, h), clamp_index(y0 + d + 1, h));
            *rw = (ra * w, rb * w);
        }
        let (wl, hl) = ((w - 1) as f32, (h - 1) as f32);
        for (k, (ci, ri)) in s.col_in.iter_mut().zip(s.row_in.iter_mut()).take(2 * radius + 1).enumerate() {
            let d = k as f32 - radius as f32;
            let (x, y) = (cx + d, cy + d);
            *ci = x >= 0.0 && x <= wl;
            *ri = y >= 0.0 && y <= hl;
        }
        Some(s)
    }

    /// Whether window pixel `(i, j)` samples inside the image.
    #[inline]
    pub fn inside(&self, i: usize, j: usize) -> bool {
        self.col_in.get(i).copied().unwrap_or(false) && self.row_in.get(j).copied().unwrap_or(false)
    }

    pub fn side(&self) -> usize {
        self.side
    }

    /// The window pixel `(i, j)` (column i, row j) of `img`:
    /// `((w00 v00 + w10 v10) + w01 v01) + w11 v11`, NaN if out of range.
    #[inline]
    pub fn at(&self, img: &[f32], i: usize, j: usize) -> f32 {
        let (Some(&(c0, c1)), Some(&(r0, r1))) = (self.cols.get(i), self.rows.get(j)) else { return f32::NAN };
        let v = |k: usize| img.get(k).copied().unwrap_or(f32::NAN);
        let [w00, w10, w01, w11] = self.weights;
        ((w00 * v(r0 + c0) + w10 * v(r0 + c1)) + w01 * v(r1 + c0)) + w11 * v(r1 + c1)
    }
}
