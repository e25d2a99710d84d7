//! Deterministic GEMM: `C = [C +] A * B`.
//!
//! The contract that makes golden files portable: every output `c[i][j]` is
//! accumulated over `p = 0..k` in increasing order, one `libm::fmaf` per term,
//! starting from `c[i][j]` (when accumulating) or from `0.0`. Any faster path
//! must give the same bits (it vectorises across outputs, never along `k`).

/// A read-only strided matrix view: element `(i, j)` is `data[i * rs + j * cs]`.
/// Transposes are views with swapped strides.
#[derive(Clone, Copy, Debug)]
pub struct MatRef<'a> {
    pub data: &'a [f32],
    pub rows: usize,
    pub cols: usize,
    pub rs: usize,
    pub cs: usize,
}

impl<'a> MatRef<'a> {
    /// Row-major `rows x cols` with contiguous rows.
    pub fn row_major(data: &'a [f32], rows: usize, cols: usize) -> Self {
        MatRef { data, rows, cols, rs: cols, cs: 1 }
    }
    /// The transpose, without copying.
    pub fn t(self) -> Self {
        MatRef { data: self.data, rows: self.cols, cols: self.rows, rs: self.cs, cs: self.rs }
    }
    fn fits(&self) -> bool {
        if self.rows == 0 || self.cols == 0 {
            return true;
        }
        let last = (self.rows - 1) * self.rs + (self.cols - 1) * self.cs;
        last < self.data.len()
    }
}

/// Why a GEMM call was refused (nothing is written then).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum GemmError {
    /// `a.cols != b.rows` or `c` is not `a.rows x b.cols`.
    ShapeMismatch,
    /// A view or `c` points past the end of its slice.
    OutOfBounds,
    /// The packing buffer is shorter than [`PACK_LEN`].
    PackTooSmall,
}

/// f32 elements of packing scratch a [`gemm`] call needs, whatever the shape.
pub const PACK_LEN: usize = 0;

/// `c = [c +] a * b` where `c` is row-major `a.rows x b.cols` with row stride `ldc`.
pub fn gemm(a: MatRef, b: MatRef, c: &mut [f32], ldc: usize, accumulate: bool, pack: &mut [f32]) -> Result<(), GemmError> {
    let (m, k, n) = (a.rows, a.cols, b.cols);
    if b.rows != k || ldc < n {
        return Err(GemmError::ShapeMismatch);
    }
    if !a.fits() || !b.fits() || (m > 0 && n > 0 && (m - 1) * ldc + n > c.len()) {
        return Err(GemmError::OutOfBounds);
    }
    if pack.len() < PACK_LEN {
        return Err(GemmError::PackTooSmall);
    }
    for i in 0..m {
        for j in 0..n {
            let mut acc = if accumulate { c[i * ldc + j] } else { 0.0 };
            for p in 0..k {
                acc = libm::fmaf(a.data[i * a.rs + p * a.cs], b.data[p * b.rs + j * b.cs], acc);
            }
            c[i * ldc + j] = acc;
        }
    }
    Ok(())
}
