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

use ovo_core::rng::Pcg32;

/// What augmentation draws.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Augment {
    pub enabled: bool,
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

fn jitter(x: &mut [f32], c: f32, b: f32) {
    for v in x.iter_mut() {
        *v = (c * *v + b).clamp(0.0, 1.0);
    }
}

impl Augment {
    /// A flow pair: `img1`, `img2` `[3, H, W]`, `flow` `[2, H, W]`, `valid` `[H, W]`.
    pub fn pair(&self, rng: &mut Pcg32, w: usize, img1: &mut [f32], img2: &mut [f32], flow: &mut [f32], valid: &mut [f32]) {
        if !self.enabled {
            return;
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
        Augment { enabled: true }.pair(&mut Pcg32::new(seed, 0), w, &mut i1, &mut i2, &mut flow, &mut valid);
        assert_eq!(flow, vec![-3.0, -2.0, -1.0, 30.0, 20.0, 10.0]);
        assert_eq!(valid, vec![1.0, 0.0, 1.0]);
        assert!(i1.iter().zip(&i2).all(|(a, b)| a == b));
    }
}
