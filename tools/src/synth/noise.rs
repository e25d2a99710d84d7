//! Seeded hashing and value noise: the randomness of textures and sampling.
//!
//! Everything is a pure function of integer coordinates and a seed, so a pixel
//! renders identically whichever thread computes it and in whatever order.

/// SplitMix64 finaliser: a well-mixed 64-bit hash of `x`.
pub fn mix64(mut x: u64) -> u64 {
    x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    x = (x ^ (x >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    x = (x ^ (x >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    x ^ (x >> 31)
}

/// Hash of three integers and a seed.
pub fn hash3(a: i64, b: i64, c: i64, seed: u64) -> u64 {
    let h = mix64(seed ^ (a as u64).wrapping_mul(0x8CB9_2BA7_2F3D_8DD7));
    let h = mix64(h ^ (b as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15));
    mix64(h ^ (c as u64).wrapping_mul(0xD6E8_FEB8_6659_FD93))
}

/// Uniform in `[0, 1)` from a hash.
pub fn unit(h: u64) -> f64 {
    (h >> 11) as f64 * (1.0 / 9_007_199_254_740_992.0)
}

fn fade(t: f64) -> f64 {
    t * t * t * (t * (t * 6.0 - 15.0) + 10.0)
}

/// 2D value noise in `[0, 1]`, smooth (C2 fade), lattice spacing 1.
pub fn value2(x: f64, y: f64, seed: u64) -> f64 {
    let (xf, yf) = (x.floor(), y.floor());
    let (ix, iy) = (xf as i64, yf as i64);
    let (tx, ty) = (fade(x - xf), fade(y - yf));
    let c = |dx: i64, dy: i64| unit(hash3(ix + dx, iy + dy, 0, seed));
    let a = c(0, 0) + (c(1, 0) - c(0, 0)) * tx;
    let b = c(0, 1) + (c(1, 1) - c(0, 1)) * tx;
    a + (b - a) * ty
}

/// Fractal sum of `octaves` value-noise layers, in `[0, 1]`.
pub fn fbm2(x: f64, y: f64, seed: u64, octaves: u32) -> f64 {
    let (mut sum, mut amp, mut freq, mut norm) = (0.0, 1.0, 1.0, 0.0);
    for o in 0..octaves {
        sum += amp * value2(x * freq + 17.3 * o as f64, y * freq - 9.1 * o as f64, seed.wrapping_add(o as u64));
        norm += amp;
        amp *= 0.5;
        freq *= 2.03;
    }
    sum / norm
}

/// Integer cell index and fractional position of `x` on a grid of `step`.
pub fn cell(x: f64, step: f64) -> (i64, f64) {
    let q = x / step;
    let f = q.floor();
    (f as i64, q - f)
}

/// Small seeded generator for scene layout (not per pixel).
pub struct LayoutRng(ovo_core::rng::Pcg32);

impl LayoutRng {
    pub fn new(seed: u64, stream: u64) -> Self {
        LayoutRng(ovo_core::rng::Pcg32::new(seed, stream))
    }
    /// Uniform in `[lo, hi)` with 32 random bits.
    pub fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * (self.0.next_u32() as f64 / 4_294_967_296.0)
    }
    pub fn below(&mut self, n: u32) -> u32 {
        self.0.below(n)
    }
    pub fn chance(&mut self, p: f64) -> bool {
        self.range(0.0, 1.0) < p
    }
    pub fn u64(&mut self) -> u64 {
        ((self.0.next_u32() as u64) << 32) | self.0.next_u32() as u64
    }
}
