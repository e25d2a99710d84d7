//! Elementwise kernels: binary ops with optional per-channel broadcast, and
//! unary functions, each with the gradient contributions they pass back.
//!
//! Backward functions *accumulate* (`grad += ...`) because a tensor used
//! more than once receives one contribution per use.

use super::KernelError;

/// The four binary arithmetic ops.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BinaryKind {
    Add,
    Sub,
    Mul,
    Div,
}

/// How `b` lines up with `a`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Broadcast {
    /// `b` has the same length as `a`.
    None,
    /// `a` is `[outer, channels, inner]` flattened and `b` has `channels`
    /// values: `b[c]` applies to every element of channel `c`
    /// (PyTorch's `b.view(1, C, 1, 1)` for NCHW with `inner = H * W`).
    Channel { channels: usize, inner: usize },
}

fn check_binary(a: &[f32], b: &[f32], bc: Broadcast, out_len: usize) -> Result<(), KernelError> {
    let ok = match bc {
        Broadcast::None => b.len() == a.len(),
        Broadcast::Channel { channels, inner } => {
            channels > 0 && inner > 0 && b.len() == channels && a.len().is_multiple_of(channels * inner)
        }
    };
    if ok && out_len == a.len() {
        Ok(())
    } else {
        Err(KernelError::LengthMismatch)
    }
}

#[inline]
fn apply(kind: BinaryKind, x: f32, y: f32) -> f32 {
    match kind {
        BinaryKind::Add => x + y,
        BinaryKind::Sub => x - y,
        BinaryKind::Mul => x * y,
        BinaryKind::Div => x / y,
    }
}

/// `out = a (op) b`.
pub fn binary(kind: BinaryKind, a: &[f32], b: &[f32], bc: Broadcast, out: &mut [f32]) -> Result<(), KernelError> {
    check_binary(a, b, bc, out.len())?;
    match bc {
        Broadcast::None => {
            for ((o, &x), &y) in out.iter_mut().zip(a).zip(b) {
                *o = apply(kind, x, y);
            }
        }
        Broadcast::Channel { channels, inner } => {
            for (p, (oc, ac)) in out.chunks_mut(inner).zip(a.chunks(inner)).enumerate() {
                let y = b.get(p % channels).copied().ok_or(KernelError::LengthMismatch)?;
                for (o, &x) in oc.iter_mut().zip(ac) {
                    *o = apply(kind, x, y);
                }
            }
        }
    }
    Ok(())
}

#[inline]
fn d_da(kind: BinaryKind, g: f32, y: f32) -> f32 {
    match kind {
        BinaryKind::Add | BinaryKind::Sub => g,
        BinaryKind::Mul => g * y,
        BinaryKind::Div => g / y,
    }
}

#[inline]
fn d_db(kind: BinaryKind, g: f32, x: f32, y: f32) -> f32 {
    match kind {
        BinaryKind::Add => g,
        BinaryKind::Sub => -g,
        BinaryKind::Mul => g * x,
        BinaryKind::Div => -g * x / (y * y),
    }
}

/// `ga += dL/da` given `g = dL/dout`.
pub fn binary_grad_a(kind: BinaryKind, a: &[f32], b: &[f32], bc: Broadcast, g: &[f32], ga: &mut [f32]) -> Result<(), KernelError> {
    check_binary(a, b, bc, g.len())?;
    if ga.len() != a.len() {
        return Err(KernelError::LengthMismatch);
    }
    match bc {
        Broadcast::None => {
            for ((d, &gi), &y) in ga.iter_mut().zip(g).zip(b) {
                *d += d_da(kind, gi, y);
            }
        }
        Broadcast::Channel { channels, inner } => {
            for (p, (dc, gc)) in ga.chunks_mut(inner).zip(g.chunks(inner)).enumerate() {
                let y = b.get(p % channels).copied().ok_or(KernelError::LengthMismatch)?;
                for (d, &gi) in dc.iter_mut().zip(gc) {
                    *d += d_da(kind, gi, y);
                }
            }
        }
    }
    Ok(())
}

/// `gb += dL/db` given `g = dL/dout`; with channel broadcast each `gb[c]`
/// receives the sum over its planes, plane by plane in memory order.
pub fn binary_grad_b(kind: BinaryKind, a: &[f32], b: &[f32], bc: Broadcast, g: &[f32], gb: &mut [f32]) -> Result<(), KernelError> {
    check_binary(a, b, bc, g.len())?;
    if gb.len() != b.len() {
        return Err(KernelError::LengthMismatch);
    }
    match bc {
        Broadcast::None => {
            for (((d, &gi), &x), &y) in gb.iter_mut().zip(g).zip(a).zip(b) {
                *d += d_db(kind, gi, x, y);
            }
        }
        Broadcast::Channel { channels, inner } => {
            for (p, (gc, ac)) in g.chunks(inner).zip(a.chunks(inner)).enumerate() {
                let c = p % channels;
                let y = b.get(c).copied().ok_or(KernelError::LengthMismatch)?;
                let mut s = 0.0f32;
                for (&gi, &x) in gc.iter().zip(ac) {
                    s += d_db(kind, gi, x, y);
                }
                if let Some(d) = gb.get_mut(c) {
                    *d += s;
                }
            }
        }
    }
    Ok(())
}

/// The unary functions (scalar ops carry their constant).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum UnaryKind {
    Relu,
    /// ELU with alpha = 1.
    Elu,
    Sigmoid,
    Tanh,
    /// Softplus with beta = 1 and threshold 20 (PyTorch's defaults: above
    /// 20 the input passes through unchanged).
    Softplus,
    Exp,
    Log,
    Abs,
    Sqrt,
    Square,
    AddScalar(f32),
    MulScalar(f32),
}

/// The logistic function, in the form that never overflows `expf`.
#[inline]
pub fn sigmoid(x: f32) -> f32 {
    if x >= 0.0 {
        1.0 / (1.0 + libm::expf(-x))
    } else {
        let e = libm::expf(x);
        e / (1.0 + e)
    }
}

#[inline]
fn unary_one(kind: UnaryKind, x: f32) -> f32 {
    match kind {
        UnaryKind::Relu => {
            if x > 0.0 {
                x
            } else {
                0.0
            }
        }
        UnaryKind::Elu => {
            if x > 0.0 {
                x
            } else {
                libm::expm1f(x)
            }
        }
        UnaryKind::Sigmoid => sigmoid(x),
        UnaryKind::Tanh => libm::tanhf(x),
        UnaryKind::Softplus => {
            if x > 20.0 {
                x
            } else {
                libm::log1pf(libm::expf(x))
            }
        }
        UnaryKind::Exp => libm::expf(x),
        UnaryKind::Log => libm::logf(x),
        UnaryKind::Abs => libm::fabsf(x),
        UnaryKind::Sqrt => libm::sqrtf(x),
        UnaryKind::Square => x * x,
        UnaryKind::AddScalar(s) => x + s,
        UnaryKind::MulScalar(s) => x * s,
    }
}

/// `dout/dx` times `g`, from the input `x` and the output `y = f(x)`.
#[inline]
fn unary_d(kind: UnaryKind, x: f32, y: f32, g: f32) -> f32 {
    match kind {
        // From the output: `relu(x) > 0` exactly when `x > 0` (NaN and -0
        // included), so the bits are those of the input's test, and the
        // input need not be kept for backward.
        UnaryKind::Relu => {
            if y > 0.0 {
                g
            } else {
                0.0
            }
        }
        UnaryKind::Elu => {
            if x > 0.0 {
                g
            } else {
                g * (y + 1.0)
            }
        }
        UnaryKind::Sigmoid => g * y * (1.0 - y),
        UnaryKind::Tanh => g * (1.0 - y * y),
        UnaryKind::Softplus => {
            if x > 20.0 {
                g
            } else {
                g * sigmoid(x)
            }
        }
        UnaryKind::Exp => g * y,
        UnaryKind::Log => g / x,
        UnaryKind::Abs => {
            if x > 0.0 {
                g
            } else if x < 0.0 {
                -g
            } else {
                0.0
            }
        }
        UnaryKind::Sqrt => g * 0.5 / y,
        UnaryKind::Square => g * 2.0 * x,
        UnaryKind::AddScalar(_) => g,
        UnaryKind::MulScalar(s) => g * s,
    }
}

/// `out = f(x)`.
pub fn unary(kind: UnaryKind, x: &[f32], out: &mut [f32]) -> Result<(), KernelError> {
    if x.len() != out.len() {
        return Err(KernelError::LengthMismatch);
    }
    // One loop per kind (the kind is a constant inside each), so the cheap
    // ones vectorise; every element is still `unary_one(kind, x)`.
    fn map(out: &mut [f32], x: &[f32], f: impl Fn(f32) -> f32) {
        for (o, &v) in out.iter_mut().zip(x) {
            *o = f(v);
        }
    }
    use UnaryKind as K;
    match kind {
        K::Relu => map(out, x, |v| unary_one(K::Relu, v)),
        K::Elu => map(out, x, |v| unary_one(K::Elu, v)),
        K::Sigmoid => map(out, x, |v| unary_one(K::Sigmoid, v)),
        K::Tanh => map(out, x, |v| unary_one(K::Tanh, v)),
        K::Softplus => map(out, x, |v| unary_one(K::Softplus, v)),
        K::Exp => map(out, x, |v| unary_one(K::Exp, v)),
        K::Log => map(out, x, |v| unary_one(K::Log, v)),
        K::Abs => map(out, x, |v| unary_one(K::Abs, v)),
        K::Sqrt => map(out, x, |v| unary_one(K::Sqrt, v)),
        K::Square => map(out, x, |v| unary_one(K::Square, v)),
        K::AddScalar(c) => map(out, x, |v| unary_one(K::AddScalar(c), v)),
        K::MulScalar(c) => map(out, x, |v| unary_one(K::MulScalar(c), v)),
    }
    Ok(())
}

/// `gx += f'(x) * g`, with `y = f(x)` the forward output.
pub fn unary_grad(kind: UnaryKind, x: &[f32], y: &[f32], g: &[f32], gx: &mut [f32]) -> Result<(), KernelError> {
    if x.len() != y.len() || x.len() != g.len() || x.len() != gx.len() {
        return Err(KernelError::LengthMismatch);
    }
    // One loop per kind, as in `unary`; every element is still `unary_d`.
    fn map(gx: &mut [f32], x: &[f32], y: &[f32], g: &[f32], f: impl Fn(f32, f32, f32) -> f32) {
        for (((d, &xv), &yv), &gv) in gx.iter_mut().zip(x).zip(y).zip(g) {
            *d += f(xv, yv, gv);
        }
    }
    use UnaryKind as K;
    match kind {
        K::Relu => map(gx, x, y, g, |a, b, c| unary_d(K::Relu, a, b, c)),
        K::Elu => map(gx, x, y, g, |a, b, c| unary_d(K::Elu, a, b, c)),
        K::Sigmoid => map(gx, x, y, g, |a, b, c| unary_d(K::Sigmoid, a, b, c)),
        K::Tanh => map(gx, x, y, g, |a, b, c| unary_d(K::Tanh, a, b, c)),
        K::Softplus => map(gx, x, y, g, |a, b, c| unary_d(K::Softplus, a, b, c)),
        K::Exp => map(gx, x, y, g, |a, b, c| unary_d(K::Exp, a, b, c)),
        K::Log => map(gx, x, y, g, |a, b, c| unary_d(K::Log, a, b, c)),
        K::Abs => map(gx, x, y, g, |a, b, c| unary_d(K::Abs, a, b, c)),
        K::Sqrt => map(gx, x, y, g, |a, b, c| unary_d(K::Sqrt, a, b, c)),
        K::Square => map(gx, x, y, g, |a, b, c| unary_d(K::Square, a, b, c)),
        K::AddScalar(s) => map(gx, x, y, g, |a, b, c| unary_d(K::AddScalar(s), a, b, c)),
        K::MulScalar(s) => map(gx, x, y, g, |a, b, c| unary_d(K::MulScalar(s), a, b, c)),
    }
    Ok(())
}

impl UnaryKind {
    /// Which of `(x, y)` (input, output) the gradient of `kind` reads; the
    /// other slice passed to [`unary_grad`] is only length-checked. A
    /// training step keeps for backward only what is read (`nn::graph`).
    pub fn grad_reads(self) -> (bool, bool) {
        use UnaryKind as K;
        match self {
            K::Relu | K::Sigmoid | K::Tanh | K::Exp | K::Sqrt => (false, true),
            K::Elu => (true, true),
            K::Softplus | K::Log | K::Abs | K::Square => (true, false),
            K::AddScalar(_) | K::MulScalar(_) => (false, false),
        }
    }
}

impl BinaryKind {
    /// Whether the gradients of `kind` read the operands' values (`Add`
    /// and `Sub` pass `g` through; their operand slices are only
    /// length-checked).
    pub fn grad_reads_values(self) -> bool {
        matches!(self, BinaryKind::Mul | BinaryKind::Div)
    }
}

/// Relative cost of one element of `kind` (a transcendental is about 16
/// cheap operations), for deciding whether splitting pays.
fn unary_cost(kind: UnaryKind) -> usize {
    use UnaryKind as K;
    match kind {
        K::Elu | K::Sigmoid | K::Tanh | K::Softplus | K::Exp | K::Log => 16,
        _ => 1,
    }
}

/// Calls `f(i, b_value)` for the elements `start..start + len` of a
/// checked binary call, `i` counted from `start`: the `b` each element is
/// combined with, with or without channel broadcast.
#[inline]
fn with_b(b: &[f32], bc: Broadcast, start: usize, len: usize, mut f: impl FnMut(usize, f32)) {
    match bc {
        Broadcast::None => {
            for (i, &y) in b[start..start + len].iter().enumerate() {
                f(i, y);
            }
        }
        Broadcast::Channel { channels, inner } => {
            for i in 0..len {
                f(i, b[((start + i) / inner) % channels]);
            }
        }
    }
}

/// [`binary`] split over `exec`'s workers by element ranges (same bits).
pub fn binary_par(exec: &dyn crate::exec::Executor, kind: BinaryKind, a: &[f32], b: &[f32], bc: Broadcast, out: &mut [f32]) -> Result<(), KernelError> {
    check_binary(a, b, bc, out.len())?;
    if crate::exec::split_count(exec, out.len()) < 2 {
        return binary(kind, a, b, bc, out);
    }
    crate::exec::for_each_range(exec, out, 1, &|s, o| {
        let a = &a[s..s + o.len()];
        with_b(b, bc, s, o.len(), |i, y| o[i] = apply(kind, a[i], y));
    });
    Ok(())
}

/// [`binary_grad_a`] split over `exec`'s workers by element ranges: each
/// `ga[i]` gets its one term, as in the sequential kernel (same bits).
pub fn binary_grad_a_par(exec: &dyn crate::exec::Executor, kind: BinaryKind, a: &[f32], b: &[f32], bc: Broadcast, g: &[f32], ga: &mut [f32]) -> Result<(), KernelError> {
    check_binary(a, b, bc, g.len())?;
    if ga.len() != a.len() {
        return Err(KernelError::LengthMismatch);
    }
    if crate::exec::split_count(exec, ga.len()) < 2 {
        return binary_grad_a(kind, a, b, bc, g, ga);
    }
    crate::exec::for_each_range(exec, ga, 1, &|s, d| {
        let g = &g[s..s + d.len()];
        with_b(b, bc, s, d.len(), |i, y| d[i] += d_da(kind, g[i], y));
    });
    Ok(())
}

/// [`binary_grad_b`] split over `exec`'s workers by elements of `gb`: each
/// `gb[i]` (or, with channel broadcast, each channel's sum over its planes,
/// plane by plane in memory order) is formed exactly as sequentially.
pub fn binary_grad_b_par(exec: &dyn crate::exec::Executor, kind: BinaryKind, a: &[f32], b: &[f32], bc: Broadcast, g: &[f32], gb: &mut [f32]) -> Result<(), KernelError> {
    check_binary(a, b, bc, g.len())?;
    if gb.len() != b.len() {
        return Err(KernelError::LengthMismatch);
    }
    let tasks = crate::exec::split_count(exec, g.len()).min(gb.len());
    if tasks < 2 {
        return binary_grad_b(kind, a, b, bc, g, gb);
    }
    match bc {
        Broadcast::None => crate::exec::for_each_range(exec, gb, 1, &|s, d| {
            let e = s + d.len();
            for (((d, &gi), &x), &y) in d.iter_mut().zip(&g[s..e]).zip(&a[s..e]).zip(&b[s..e]) {
                *d += d_db(kind, gi, x, y);
            }
        }),
        Broadcast::Channel { channels, inner } => {
            let per = channels.div_ceil(tasks);
            crate::exec::for_each_part(exec, gb, per, &|t, d, _| {
                let c0 = t * per;
                for (p, (gc, ac)) in g.chunks(inner).zip(a.chunks(inner)).enumerate() {
                    let c = p % channels;
                    if c < c0 || c >= c0 + d.len() {
                        continue;
                    }
                    let y = b[c];
                    let mut s = 0.0f32;
                    for (&gi, &x) in gc.iter().zip(ac) {
                        s += d_db(kind, gi, x, y);
                    }
                    d[c - c0] += s;
                }
            });
        }
    }
    Ok(())
}

/// [`unary`] split over `exec`'s workers (same bits).
pub fn unary_par(exec: &dyn crate::exec::Executor, kind: UnaryKind, x: &[f32], out: &mut [f32]) -> Result<(), KernelError> {
    if x.len() != out.len() {
        return Err(KernelError::LengthMismatch);
    }
    crate::exec::for_each_range(exec, out, unary_cost(kind), &|s, o| {
        let _ = unary(kind, &x[s..s + o.len()], o);
    });
    Ok(())
}

/// [`unary_grad`] split over `exec`'s workers (same bits).
pub fn unary_grad_par(exec: &dyn crate::exec::Executor, kind: UnaryKind, x: &[f32], y: &[f32], g: &[f32], gx: &mut [f32]) -> Result<(), KernelError> {
    if x.len() != y.len() || x.len() != g.len() || x.len() != gx.len() {
        return Err(KernelError::LengthMismatch);
    }
    crate::exec::for_each_range(exec, gx, unary_cost(kind), &|s, d| {
        let e = s + d.len();
        let _ = unary_grad(kind, &x[s..e], &y[s..e], &g[s..e], d);
    });
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn channel_broadcast_adds_the_channel_value_to_each_plane() {
        let a = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0];
        let b = [10.0, 20.0];
        let mut out = [0.0; 8];
        binary(BinaryKind::Add, &a, &b, Broadcast::Channel { channels: 2, inner: 2 }, &mut out).unwrap();
        assert_eq!(out, [11.0, 12.0, 23.0, 24.0, 15.0, 16.0, 27.0, 28.0]);
        let mut gb = [0.0; 2];
        binary_grad_b(BinaryKind::Add, &a, &b, Broadcast::Channel { channels: 2, inner: 2 }, &[1.0; 8], &mut gb).unwrap();
        assert_eq!(gb, [4.0, 4.0]);
    }

    #[test]
    fn mismatched_lengths_are_an_error_not_a_panic() {
        let mut out = [0.0; 3];
        assert_eq!(binary(BinaryKind::Mul, &[1.0; 3], &[1.0; 2], Broadcast::None, &mut out), Err(KernelError::LengthMismatch));
        assert_eq!(unary(UnaryKind::Exp, &[1.0; 2], &mut out), Err(KernelError::LengthMismatch));
    }

    #[test]
    fn sigmoid_is_finite_for_large_magnitudes() {
        assert_eq!(sigmoid(-200.0), 0.0);
        assert_eq!(sigmoid(200.0), 1.0);
    }
}
