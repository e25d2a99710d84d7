//! Seeded augmentation of one training sample, in place in the step's
//! preallocated buffers (nothing allocates).
//!
//! - Brightness/contrast jitter `x' = clamp(c x + b, 0, 1)`, `c` in
//!   [0.8, 1.2], `b` in [-0.1, 0.1], the SAME for both images of a pair: the
//!   Gamma head learns the photometric residual of the ground-truth warp,
//!   and an asymmetric jitter would teach it a residual the scene does not
//!   have.
//! - Horizontal flip with probability 1/2: images, flow, its validity and
//!   depth mirrored, the flow's `u` negated (a point moving right moves left
//!   in the mirror). The intrinsics would become `cx' = W - 1 - cx`; no
//!   pretraining loss uses them (flow and depth are supervised directly).
//! - Photometric (`--augment-photometric`, FlowNet pairs, drawn after
//!   everything above so runs without it keep their bits): for the step
//!   from rendered to real images. Both images: gamma `x^g`, `g` in
//!   [0.7, 1.5]; a colour gain per channel in [0.85, 1.15]; with
//!   probability 1/4 a 3x3 binomial blur. Each image on its own: an
//!   exposure gain in [0.95, 1.05] (auto exposure changes between frames,
//!   so this one residual is real) and uniform noise of a standard
//!   deviation drawn in [0, 0.02]. Clamped to [0, 1].

use ovo_core::rng::Pcg32;

/// What augmentation draws.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Augment {
    pub enabled: bool,
    /// The photometric augmentation of FlowNet pairs (module docs).
    pub photometric: bool,
}

/// Mirrors every `[.., H, W]` plane of `x` left to right.
fn flip_planes(x: &mut [f32], w: usize) {
    for row in x.chunks_exact_mut(w) {
        row.reverse();
    }
}

/// Jitter parameters and the flip decision, drawn in a fixed order.
fn draw(rng: &mut Pcg32) -> (f32, f32, bool) {
    let c = rng.uniform(0.8, 1.2);
    let b = rng.uniform(-0.1, 0.1);
    let flip = rng.below(2) == 1;
    (c, b, flip)
}

/// The separable 3x3 binomial blur `[1 2 1] / 4` of one `[H, W]` plane,
/// the border replicated; `tmp` holds the horizontal pass.
fn blur3(plane: &mut [f32], w: usize, tmp: &mut [f32]) {
    let h = plane.len() / w;
    for y in 0..h {
        let row = &plane[y * w..(y + 1) * w];
        for x in 0..w {
            let (l, r) = (row[x.saturating_sub(1)], row[(x + 1).min(w - 1)]);
            tmp[y * w + x] = 0.25 * l + 0.5 * row[x] + 0.25 * r;
        }
    }
    for y in 0..h {
        let (up, down) = (y.saturating_sub(1), (y + 1).min(h - 1));
        for x in 0..w {
            plane[y * w + x] = 0.25 * tmp[up * w + x] + 0.5 * tmp[y * w + x] + 0.25 * tmp[down * w + x];
        }
    }
}

fn jitter(x: &mut [f32], c: f32, b: f32) {
    for v in x.iter_mut() {
        *v = (c * *v + b).clamp(0.0, 1.0);
    }
}

impl Augment {
    /// A flow pair: `img1`, `img2` `[3, H, W]`, `flow` `[2, H, W]`, `valid`
    /// `[H, W]`. Returns whether the pair was flipped.
    pub fn pair(&self, rng: &mut Pcg32, w: usize, img1: &mut [f32], img2: &mut [f32], flow: &mut [f32], valid: &mut [f32]) -> bool {
        if !self.enabled {
            return false;
        }
        let (c, b, flip) = draw(rng);
        jitter(img1, c, b);
        jitter(img2, c, b);
        if flip {
            flip_planes(img1, w);
            flip_planes(img2, w);
            flip_planes(flow, w);
            flip_planes(valid, w);
            let hw = valid.len();
            for u in flow.iter_mut().take(hw) {
                *u = -*u;
            }
        }
        flip
    }

    /// The photometric augmentation of a flow pair (module docs), when
    /// enabled; `tmp` is `[H, W]` scratch for the blur.
    pub fn photometric_pair(&self, rng: &mut Pcg32, w: usize, img1: &mut [f32], img2: &mut [f32], tmp: &mut [f32]) {
        if !(self.enabled && self.photometric) {
            return;
        }
        let g = rng.uniform(0.7, 1.5);
        let gains = [rng.uniform(0.85, 1.15), rng.uniform(0.85, 1.15), rng.uniform(0.85, 1.15)];
        let blur = rng.below(4) == 0;
        let hw = img1.len() / 3;
        for img in [&mut *img1, &mut *img2] {
            for (c, plane) in img.chunks_exact_mut(hw).enumerate() {
                for x in plane.iter_mut() {
                    *x = (gains[c] * libm::powf(x.clamp(0.0, 1.0), g)).clamp(0.0, 1.0);
                }
                if blur {
                    blur3(plane, w, tmp);
                }
            }
        }
        for img in [img1, img2] {
            let exposure = rng.uniform(0.95, 1.05);
            // Uniform on [-a, a] has standard deviation a / sqrt(3).
            let a = rng.uniform(0.0, 0.02) * libm::sqrtf(3.0);
            for x in img.iter_mut() {
                *x = (exposure * *x + rng.uniform(-a, a)).clamp(0.0, 1.0);
            }
        }
    }

    /// A depth frame: `img` `[3, H, W]`, `depth` `[H, W]`.
    pub fn frame(&self, rng: &mut Pcg32, w: usize, img: &mut [f32], depth: &mut [f32]) {
        if !self.enabled {
            return;
        }
        let (c, b, flip) = draw(rng);
        jitter(img, c, b);
        if flip {
            flip_planes(img, w);
            flip_planes(depth, w);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A flipped flow field must still map each mirrored pixel to the mirror
    /// of its target: x' = W-1-x, target' = W-1-(x+u) = x' - u.
    #[test]
    fn flip_negates_u_and_mirrors_the_planes() {
        let w = 3;
        let mut flow = vec![1.0, 2.0, 3.0, 10.0, 20.0, 30.0];
        let mut valid = vec![1.0, 0.0, 1.0];
        let mut i1 = vec![0.5; 9];
        let mut i2 = vec![0.5; 9];
        // Find a seed that flips.
        let mut seed = 0;
        loop {
            let mut r = Pcg32::new(seed, 0);
            if draw(&mut r).2 {
                break;
            }
            seed += 1;
        }
        Augment { enabled: true, photometric: false }.pair(&mut Pcg32::new(seed, 0), w, &mut i1, &mut i2, &mut flow, &mut valid);
        assert_eq!(flow, vec![-3.0, -2.0, -1.0, 30.0, 20.0, 10.0]);
        assert_eq!(valid, vec![1.0, 0.0, 1.0]);
        assert!(i1.iter().zip(&i2).all(|(a, b)| a == b));
    }

    /// The photometric augmentation keeps images in [0, 1], draws the same
    /// bits from the same stream, and does nothing unless asked for.
    #[test]
    fn photometric_stays_in_range_and_is_opt_in() {
        let (h, w) = (4, 5);
        let img: Vec<f32> = (0..3 * h * w).map(|i| (i % 7) as f32 / 6.0).collect();
        let mut tmp = vec![0.0; h * w];
        let (mut a1, mut a2) = (img.clone(), img.clone());
        Augment { enabled: true, photometric: false }.photometric_pair(&mut Pcg32::new(1, 1), w, &mut a1, &mut a2, &mut tmp);
        assert_eq!(a1, img);
        let on = Augment { enabled: true, photometric: true };
        on.photometric_pair(&mut Pcg32::new(1, 1), w, &mut a1, &mut a2, &mut tmp);
        assert_ne!(a1, img);
        assert!(a1.iter().chain(&a2).all(|x| (0.0..=1.0).contains(x)));
        let (mut b1, mut b2) = (img.clone(), img.clone());
        on.photometric_pair(&mut Pcg32::new(1, 1), w, &mut b1, &mut b2, &mut tmp);
        assert_eq!((a1, a2), (b1, b2));
    }

    #[test]
    fn blur_keeps_a_constant_plane_and_spreads_a_spike() {
        let w = 3;
        let mut tmp = vec![0.0; 9];
        let mut flat = vec![0.5; 9];
        blur3(&mut flat, w, &mut tmp);
        assert!(flat.iter().all(|&x| x == 0.5));
        let mut spike = vec![0.0; 9];
        spike[4] = 1.0;
        blur3(&mut spike, w, &mut tmp);
        assert_eq!(spike[4], 0.25);
        assert_eq!(spike[0], 0.0625);
        assert!((spike.iter().sum::<f32>() - 1.0).abs() < 1e-6);
    }
}
