//! Spans of the caller's buffer and the borrow-splitting that lets a kernel
//! write one span while reading any others.
//!
//! The tape keeps every value, saved statistic and gradient in one `&mut
//! [f32]`. A kernel call writes one span and reads others; [`carve`] splits
//! the buffer around the written span so the rest can be shared read-only,
//! and a read that overlaps the written span is an error, not aliasing.

use super::TapeError;

/// `len` f32 starting at `off` in the tape's buffer.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub struct Span {
    pub off: usize,
    pub len: usize,
}

impl Span {
    pub const EMPTY: Span = Span { off: 0, len: 0 };
    pub fn end(&self) -> usize {
        self.off + self.len
    }
}

/// Read-only access to everything outside the written span(s).
#[derive(Clone, Copy)]
pub struct Reader<'m> {
    lo: &'m [f32],
    mid: &'m [f32],
    mid_start: usize,
    hi: &'m [f32],
    hi_start: usize,
}

impl<'m> Reader<'m> {
    /// The values of `s`, which must lie wholly below, between or above the
    /// written span(s).
    pub fn get(&self, s: Span) -> Result<&'m [f32], TapeError> {
        if s.len == 0 {
            return Ok(&[]);
        }
        if s.end() <= self.lo.len() {
            return self.lo.get(s.off..s.end()).ok_or(TapeError::Internal);
        }
        if s.off >= self.mid_start && s.end() <= self.mid_start + self.mid.len() {
            let o = s.off - self.mid_start;
            return self.mid.get(o..o + s.len).ok_or(TapeError::Internal);
        }
        if s.off >= self.hi_start {
            let o = s.off - self.hi_start;
            return self.hi.get(o..o + s.len).ok_or(TapeError::Internal);
        }
        Err(TapeError::Internal)
    }
}

/// Splits `mem` into the mutable span `w` and a reader of the rest.
pub fn carve(mem: &mut [f32], w: Span) -> Result<(Reader<'_>, &mut [f32]), TapeError> {
    if w.end() > mem.len() {
        return Err(TapeError::Internal);
    }
    let (lo, rest) = mem.split_at_mut(w.off);
    let (mid, hi) = rest.split_at_mut(w.len);
    Ok((Reader { lo, mid: &[], mid_start: 0, hi, hi_start: w.end() }, mid))
}

/// Splits `mem` into two disjoint mutable spans `a` and `b` (in either
/// order; an empty one may sit anywhere) and a reader of the rest.
pub fn carve2(mem: &mut [f32], a: Span, b: Span) -> Result<(Reader<'_>, &mut [f32], &mut [f32]), TapeError> {
    if a.end() > mem.len() || b.end() > mem.len() {
        return Err(TapeError::Internal);
    }
    if b.len == 0 {
        let (r, x) = carve(mem, a)?;
        return Ok((r, x, &mut []));
    }
    if a.len == 0 {
        let (r, y) = carve(mem, b)?;
        return Ok((r, &mut [], y));
    }
    let (first, second, swapped) = if a.off <= b.off { (a, b, false) } else { (b, a, true) };
    if first.end() > second.off {
        return Err(TapeError::Internal);
    }
    let (lo, rest) = mem.split_at_mut(first.off);
    let (x, rest) = rest.split_at_mut(first.len);
    let (mid, rest) = rest.split_at_mut(second.off - first.end());
    let (y, hi) = rest.split_at_mut(second.len);
    let reader = Reader { lo, mid, mid_start: first.end(), hi, hi_start: second.end() };
    Ok(if swapped { (reader, y, x) } else { (reader, x, y) })
}

/// A reader of the first `end` values only (everything else unreachable).
pub fn prefix(mem: &[f32], end: usize) -> Result<Reader<'_>, TapeError> {
    let lo = mem.get(..end).ok_or(TapeError::Internal)?;
    Ok(Reader { lo, mid: &[], mid_start: 0, hi: &[], hi_start: end })
}
