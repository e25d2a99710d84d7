// f64 rigid-motion helpers shared by the tests of `refine` (photometric,
// Gauss-Newton): independent of the core's f32 SE(3) code on purpose, so the
// tests do not check the core against itself. Row-major 3x4 `[R | t]`,
// `X_b = R X_a + t`; `xi = (v, w)`, translation first, as `refine` uses.
//
// Included by path (`#[path = ...] mod rigid;`) from `core/tests/*` and with
// `include!` from `refine::photometric`'s unit tests: one copy for all of
// them (so no inner attributes or `//!` docs in this file).

/// `exp(xi^)` as `[R | t]` by the power series (small and moderate `xi`).
pub fn exp_se3(xi: &[f64; 6]) -> [f64; 12] {
    let (v, w) = (&xi[..3], &xi[3..]);
    let hat = [[0.0, -w[2], w[1], v[0]], [w[2], 0.0, -w[0], v[1]], [-w[1], w[0], 0.0, v[2]], [0.0; 4]];
    let mut out = [[0.0f64; 4]; 4];
    let mut term = out;
    for i in 0..4 {
        out[i][i] = 1.0;
        term[i][i] = 1.0;
    }
    for n in 1..30 {
        let mut next = [[0.0; 4]; 4];
        for i in 0..4 {
            for j in 0..4 {
                next[i][j] = (0..4).map(|m| term[i][m] * hat[m][j]).sum::<f64>() / n as f64;
            }
        }
        term = next;
        for i in 0..4 {
            for j in 0..4 {
                out[i][j] += term[i][j];
            }
        }
    }
    let mut t = [0.0; 12];
    for i in 0..3 {
        t[4 * i..4 * i + 4].copy_from_slice(&out[i]);
    }
    t
}

/// `a * b` for 3x4 rigid transforms (apply `b` first).
pub fn compose(a: &[f64; 12], b: &[f64; 12]) -> [f64; 12] {
    let mut out = [0.0; 12];
    for i in 0..3 {
        for j in 0..4 {
            out[4 * i + j] = (0..3).map(|m| a[4 * i + m] * b[4 * m + j]).sum::<f64>() + if j == 3 { a[4 * i + 3] } else { 0.0 };
        }
    }
    out
}
