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

/// Read-only access to everything outside the written span.
#[derive(Clone, Copy)]
pub struct Reader<'m> {
    lo: &'m [f32],
    hi: &'m [f32],
    hi_start: usize,
}

impl<'m> Reader<'m> {
    /// The values of `s`, which must lie wholly below or wholly above the
    /// written span.
    pub fn get(&self, s: Span) -> Result<&'m [f32], TapeError> {
        if s.len == 0 {
            return Ok(&[]);
        }
        if s.end() <= self.lo.len() {
            return self.lo.get(s.off..s.end()).ok_or(TapeError::Internal);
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
    Ok((Reader { lo, hi, hi_start: w.end() }, mid))
}

/// A reader of the first `end` values only (everything else unreachable).
pub fn prefix(mem: &[f32], end: usize) -> Result<Reader<'_>, TapeError> {
    let lo = mem.get(..end).ok_or(TapeError::Internal)?;
    Ok(Reader { lo, hi: &[], hi_start: end })
}
