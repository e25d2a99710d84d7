//! Polynomials for the five-point solver: trivariate polynomials of degree
//! at most 3 in (x, y, z) with 20 monomials, univariate products, and the
//! real roots of a univariate polynomial.
//!
//! The monomial order is Nister's (2004): after Gauss-Jordan elimination of
//! the first ten columns, rows 4/5, 6/7 and 8/9 differ by a factor z in their
//! leading monomial, which is what lets z be hidden in a 3x3 determinant.

/// Exponents (x, y, z) of each monomial, in elimination order.
pub const EXPONENTS: [[u8; 3]; 20] = [
    [3, 0, 0], [0, 3, 0], [2, 1, 0], [1, 2, 0], [2, 0, 1], [2, 0, 0], [0, 2, 1], [0, 2, 0],
    [1, 1, 1], [1, 1, 0], [1, 0, 2], [1, 0, 1], [1, 0, 0], [0, 1, 2], [0, 1, 1], [0, 1, 0],
    [0, 0, 3], [0, 0, 2], [0, 0, 1], [0, 0, 0],
];

/// Monomial indices sorted by total degree: the first 1, 4, 10, 20 entries
/// are the monomials of degree <= 0, 1, 2, 3.
const BY_DEGREE: [usize; 20] = [19, 12, 15, 18, 5, 7, 9, 11, 14, 17, 0, 1, 2, 3, 4, 6, 8, 10, 13, 16];
const COUNT_UP_TO: [usize; 4] = [1, 4, 10, 20];

const fn build_index() -> [[[u8; 4]; 4]; 4] {
    let mut t = [[[255u8; 4]; 4]; 4];
    let mut i = 0;
    while i < 20 {
        let e = EXPONENTS[i];
        t[e[0] as usize][e[1] as usize][e[2] as usize] = i as u8;
        i += 1;
    }
    t
}
const INDEX: [[[u8; 4]; 4]; 4] = build_index();

/// A polynomial of degree <= 3 in (x, y, z), with its degree bound.
#[derive(Clone, Copy, Debug)]
pub struct Poly3 {
    pub c: [f64; 20],
    pub degree: usize,
}

impl Poly3 {
    pub const ZERO: Poly3 = Poly3 { c: [0.0; 20], degree: 0 };

    /// `a x + b y + c z + d`.
    pub fn linear(a: f64, b: f64, c: f64, d: f64) -> Self {
        let mut p = Poly3::ZERO;
        p.c[12] = a;
        p.c[15] = b;
        p.c[18] = c;
        p.c[19] = d;
        p.degree = 1;
        p
    }

    /// Product; terms above degree 3 cannot occur because callers only
    /// multiply degrees that sum to at most 3.
    pub fn mul(&self, o: &Poly3) -> Poly3 {
        let mut r = Poly3::ZERO;
        r.degree = (self.degree + o.degree).min(3);
        for &i in &BY_DEGREE[..COUNT_UP_TO[self.degree]] {
            let a = self.c[i];
            if a == 0.0 {
                continue;
            }
            let ei = EXPONENTS[i];
            for &j in &BY_DEGREE[..COUNT_UP_TO[o.degree]] {
                let ej = EXPONENTS[j];
                let (x, y, z) = (ei[0] + ej[0], ei[1] + ej[1], ei[2] + ej[2]);
                if x + y + z > 3 {
                    continue;
                }
                let k = INDEX[x as usize][y as usize][z as usize] as usize;
                r.c[k] += a * o.c[j];
            }
        }
        r
    }

    pub fn add(&self, o: &Poly3) -> Poly3 {
        let mut r = *self;
        for k in 0..20 {
            r.c[k] += o.c[k];
        }
        r.degree = self.degree.max(o.degree);
        r
    }

    pub fn sub(&self, o: &Poly3) -> Poly3 {
        let mut r = *self;
        for k in 0..20 {
            r.c[k] -= o.c[k];
        }
        r.degree = self.degree.max(o.degree);
        r
    }

    pub fn scaled(&self, s: f64) -> Poly3 {
        let mut r = *self;
        for k in 0..20 {
            r.c[k] *= s;
        }
        r
    }
}

/// Product of ascending-coefficient univariate polynomials `a` (degree
/// `A - 1`) and `b` into `out` (which must hold `A + B - 1` coefficients).
pub fn mul_1d(a: &[f64], b: &[f64], out: &mut [f64]) {
    for o in out.iter_mut() {
        *o = 0.0;
    }
    for (i, x) in a.iter().enumerate() {
        for (j, y) in b.iter().enumerate() {
            if let Some(o) = out.get_mut(i + j) {
                *o += x * y;
            }
        }
    }
}

/// Horner evaluation of ascending coefficients.
pub fn eval_1d(c: &[f64], x: f64) -> f64 {
    let mut r = 0.0;
    for k in (0..c.len()).rev() {
        r = r * x + c[k];
    }
    r
}

#[derive(Clone, Copy)]
struct Complex {
    re: f64,
    im: f64,
}

impl Complex {
    fn mul(self, o: Complex) -> Complex {
        Complex { re: self.re * o.re - self.im * o.im, im: self.re * o.im + self.im * o.re }
    }
    fn sub(self, o: Complex) -> Complex {
        Complex { re: self.re - o.re, im: self.im - o.im }
    }
    fn div(self, o: Complex) -> Option<Complex> {
        let d = o.re * o.re + o.im * o.im;
        if !(d > 0.0) {
            return None;
        }
        Some(Complex { re: (self.re * o.re + self.im * o.im) / d, im: (self.im * o.re - self.re * o.im) / d })
    }
    fn abs(self) -> f64 {
        libm::hypot(self.re, self.im)
    }
}

/// Real roots of the polynomial with ascending coefficients `c` (degree at
/// most 10), written to `roots`; returns how many were found.
///
/// All complex roots by Aberth-Ehrlich iteration from fixed
/// starting points, then roots with a small imaginary part are kept and
/// polished by Newton steps on the real polynomial. Deterministic; a root
/// that is real but lost to rounding only costs RANSAC one hypothesis.
pub fn real_roots(c: &[f64], roots: &mut [f64; 10]) -> usize {
    let mut deg = c.len().min(11);
    let scale_max = c.iter().fold(0.0f64, |m, v| m.max(libm::fabs(*v)));
    if !(scale_max > 0.0 && scale_max.is_finite()) {
        return 0;
    }
    while deg > 1 && libm::fabs(c[deg - 1]) <= 1e-13 * scale_max {
        deg -= 1;
    }
    let n = deg - 1; // polynomial degree
    if n == 0 {
        return 0;
    }
    let lead = c[n];
    let mut monic = [0.0; 11];
    for k in 0..=n {
        monic[k] = c[k] / lead;
    }
    // Cauchy bound on the root moduli.
    let mut bound = 0.0f64;
    for k in 0..n {
        bound = bound.max(libm::fabs(monic[k]));
    }
    let radius = 1.0 + bound;
    let mut z = [Complex { re: 0.0, im: 0.0 }; 10];
    let seed = Complex { re: 0.4, im: 0.9 };
    let mut p = Complex { re: 1.0, im: 0.0 };
    // Starting points spread on a circle well inside the bound.
    let r0 = libm::fmin(radius, 1.0 + libm::sqrt(bound));
    for zk in z.iter_mut().take(n) {
        p = p.mul(seed);
        let a = p.abs();
        *zk = Complex { re: p.re / a * r0, im: p.im / a * r0 };
    }
    // p(x) and p'(x) of the monic polynomial, by Horner.
    let eval2 = |x: Complex| {
        let mut p = Complex { re: 1.0, im: 0.0 };
        let mut d = Complex { re: 0.0, im: 0.0 };
        for k in (0..n).rev() {
            d = d.mul(x);
            d.re += p.re;
            d.im += p.im;
            p = p.mul(x);
            p.re += monic[k];
        }
        (p, d)
    };
    // Aberth-Ehrlich iteration (cubic convergence for simple roots).
    for _ in 0..80 {
        let mut max_step = 0.0f64;
        for i in 0..n {
            let (p, d) = eval2(z[i]);
            let Some(w) = p.div(d) else { continue };
            let mut s = Complex { re: 0.0, im: 0.0 };
            for j in 0..n {
                if i != j {
                    if let Some(inv) = (Complex { re: 1.0, im: 0.0 }).div(z[i].sub(z[j])) {
                        s.re += inv.re;
                        s.im += inv.im;
                    }
                }
            }
            let den = Complex { re: 1.0, im: 0.0 }.sub(w.mul(s));
            let Some(step) = w.div(den) else { continue };
            if !(step.re.is_finite() && step.im.is_finite()) {
                continue;
            }
            z[i] = z[i].sub(step);
            max_step = max_step.max(step.abs() / (1.0 + z[i].abs()));
        }
        if max_step < 1e-13 {
            break;
        }
    }
    let mut count = 0;
    for zk in z.iter().take(n) {
        if !(zk.re.is_finite() && zk.im.is_finite()) {
            continue;
        }
        if libm::fabs(zk.im) > 1e-4 * (1.0 + libm::fabs(zk.re)) {
            continue;
        }
        let mut x = zk.re;
        for _ in 0..3 {
            let f = eval_1d(&monic[..=n], x);
            let mut df = 0.0;
            for k in (1..=n).rev() {
                df = df * x + (k as f64) * monic[k];
            }
            if df == 0.0 {
                break;
            }
            let nx = x - f / df;
            if !nx.is_finite() {
                break;
            }
            x = nx;
        }
        if count < roots.len() {
            roots[count] = x;
            count += 1;
        }
    }
    count
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn finds_the_real_roots_of_a_product() {
        // (x - 1)(x + 2)(x - 0.5)(x^2 + 1)
        let mut a = [0.0; 3];
        mul_1d(&[-1.0, 1.0], &[2.0, 1.0], &mut a);
        let mut b = [0.0; 4];
        mul_1d(&a, &[-0.5, 1.0], &mut b);
        let mut c = [0.0; 6];
        mul_1d(&b, &[1.0, 0.0, 1.0], &mut c);
        let mut roots = [0.0; 10];
        let n = real_roots(&c, &mut roots);
        assert_eq!(n, 3);
        for want in [1.0, -2.0, 0.5] {
            assert!(roots[..n].iter().any(|r| libm::fabs(r - want) < 1e-10), "{roots:?}");
        }
    }

    #[test]
    fn trivariate_product_matches_expansion() {
        let p = Poly3::linear(1.0, 2.0, 0.0, 1.0); // x + 2y + 1
        let q = p.mul(&p).mul(&Poly3::linear(0.0, 0.0, 1.0, 0.0)); // (x+2y+1)^2 z
        assert_eq!(q.c[INDEX[2][0][1] as usize], 1.0);
        assert_eq!(q.c[INDEX[1][1][1] as usize], 4.0);
        assert_eq!(q.c[INDEX[0][0][1] as usize], 1.0);
        assert_eq!(q.c[INDEX[0][0][0] as usize], 0.0);
    }
}
