//! Reductions to a scalar in a fixed order.
//!
//! The order is two-level and independent of the target: consecutive blocks
//! of [`BLOCK`] elements are summed left to right, then the block sums are
//! added left to right. Blocking keeps the rounding error of long sums (a
//! loss over a whole image) far below that of one running sum, while every
//! machine still adds the same numbers in the same order.

use super::KernelError;

/// Elements per partial sum.
pub const BLOCK: usize = 256;

/// `sum(x)`.
pub fn sum(x: &[f32]) -> f32 {
    let mut total = 0.0f32;
    for block in x.chunks(BLOCK) {
        let mut s = 0.0f32;
        for &v in block {
            s += v;
        }
        total += s;
    }
    total
}

/// `sum(x) / len`; 0 for an empty slice.
pub fn mean(x: &[f32]) -> f32 {
    if x.is_empty() {
        0.0
    } else {
        sum(x) / x.len() as f32
    }
}

/// `sum(x * w)`, each product fused into its block's running sum.
pub fn weighted_sum(x: &[f32], w: &[f32]) -> Result<f32, KernelError> {
    if x.len() != w.len() {
        return Err(KernelError::LengthMismatch);
    }
    let mut total = 0.0f32;
    for (bx, bw) in x.chunks(BLOCK).zip(w.chunks(BLOCK)) {
        let mut s = 0.0f32;
        for (&a, &b) in bx.iter().zip(bw) {
            s = libm::fmaf(a, b, s);
        }
        total += s;
    }
    Ok(total)
}

/// `gx += g * scale` for every element (the backward of `sum` with
/// `scale = 1` and of `mean` with `scale = 1 / len`).
pub fn fill_grad(g: f32, scale: f32, gx: &mut [f32]) {
    let d = g * scale;
    for v in gx.iter_mut() {
        *v += d;
    }
}

/// `gx += g * w` (the backward of `weighted_sum` with respect to `x`; call
/// with the roles swapped for `w`).
pub fn weighted_sum_grad(g: f32, w: &[f32], gx: &mut [f32]) -> Result<(), KernelError> {
    if w.len() != gx.len() {
        return Err(KernelError::LengthMismatch);
    }
    for (d, &v) in gx.iter_mut().zip(w) {
        *d += g * v;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn blocked_sums_add_every_element() {
        let ones = [1.0f32; 1000];
        assert_eq!(sum(&ones), 1000.0);
        assert_eq!(mean(&ones), 1.0);
        assert_eq!(weighted_sum(&ones, &ones), Ok(1000.0));
    }
}
