//! Warm starts for FlowNet pretraining, drawn the way the odometry gives
//! them (`--warm-start`).
//!
//! The odometry asks for F(k,t) with `flow_init` = its own F(k,t-1) at 1/8
//! resolution (cold at t = k+1, after a new keyframe), and for F(t,k) cold
//! (or, with `ovo run --backward-warm-start`, from that F(k,t) negated and
//! splatted to frame t, `ovo_core::kernels::splat`). A network that only
//! ever saw cold starts has not learnt to refine a guess. So a supervised
//! sample `k -> k+g` starts from the ground truth of `k -> k+g-1` (none at
//! g = 1), through [`perturb`]: the odometry's guesses are a network's,
//! not the truth. One sample in [`COLD_FRACTION`] starts cold anyway, so
//! cold queries stay trained. Reversed samples start cold, as the
//! odometry's F(t,k) does, unless `backward` (`--warm-start-backward`)
//! gives them the splat of the perturbed forward truth `t-g -> t`.
//!
//! Why the backward query stays cold (measured, `docs/pretrain.md`): a
//! backward flow started from the forward one agrees with it whether or
//! not either is right, and the forward-backward check is the odometry's
//! only evidence that a correspondence is right. Trained that way (2000
//! steps), the share of pixels passing the 0.1 px check rose from 1% to
//! 5-12% while the backward EPE at a 4-frame gap was 7.0 px warm against
//! 5.3 px cold, and `ovo run` on the bundled held-out street sequence went
//! from ATE 0.66 m to 3.86 m with the shipped FlowNet.
//!
//! The ground truth reaches 1/8 resolution as the mean of each 8x8 block's
//! valid pixels, divided by 8 (RAFT's `flow_init` unit is a 1/8 cell);
//! blocks without a valid pixel are filled from their nearest valid blocks
//! (`kernels::splat::fill_from_neighbours`), so the guess is dense as the
//! network's own is. (The chained truth of a long gap is invalid exactly
//! where the flow is largest, near objects and at the border: a global
//! mean there put the splatted backward guess at 0.38x the true flow.)

use ovo_core::rng::Pcg32;

use super::data::{sample_flow, Sample, SampleSet};

/// Share of warm-startable samples that start cold anyway.
pub const COLD_FRACTION: f32 = 0.2;

/// Range of the random global scale of a guess.
pub const SCALE_RANGE: (f32, f32) = (0.85, 1.15);

/// Half-width of the uniform per-cell noise of a guess (1/8 cells: 2 px at
/// full resolution).
pub const CELL_NOISE: f32 = 0.25;

/// The buffers a warm start is built in (allocated once with the batch).
#[derive(Clone, Debug)]
pub struct WarmBuffers {
    /// `[2, H/8, W/8]`: the `flow_init` of the step, when `on`.
    pub init: Vec<f32>,
    pub on: bool,
    flow: Vec<f32>,
    valid: Vec<f32>,
    low: Vec<f32>,
    weight: Vec<f32>,
}

impl WarmBuffers {
    pub fn new(h: usize, w: usize) -> WarmBuffers {
        let (hw, low) = (h * w, (h / 8) * (w / 8));
        WarmBuffers { init: vec![0.0; 2 * low], on: false, flow: vec![0.0; 2 * hw], valid: vec![0.0; hw], low: vec![0.0; 2 * low], weight: vec![0.0; low] }
    }
}

/// `out` (`[2, H/8, W/8]`) = the block means of the valid pixels of
/// `flow` (`[2, H, W]`), in 1/8 cells; empty blocks are filled from their
/// nearest valid ones (zero when none is valid). `known` (`[H/8, W/8]`)
/// is scratch.
pub fn downsample(flow: &[f32], valid: &[f32], h: usize, w: usize, out: &mut [f32], known: &mut [f32]) {
    let (h8, w8) = (h / 8, w / 8);
    let (hw, low) = (h * w, h8 * w8);
    for by in 0..h8 {
        for bx in 0..w8 {
            let (mut u, mut v, mut n) = (0.0f64, 0.0f64, 0usize);
            for y in 8 * by..8 * by + 8 {
                for x in 8 * bx..8 * bx + 8 {
                    let p = y * w + x;
                    if valid[p] != 0.0 {
                        u += flow[p] as f64;
                        v += flow[hw + p] as f64;
                        n += 1;
                    }
                }
            }
            let q = by * w8 + bx;
            if n > 0 {
                out[q] = (u / n as f64 / 8.0) as f32;
                out[low + q] = (v / n as f64 / 8.0) as f32;
                known[q] = 1.0;
            } else {
                out[q] = 0.0;
                out[low + q] = 0.0;
                known[q] = 0.0;
            }
        }
    }
    // Cannot fail: both buffers have the (h/8, w/8) grid's sizes.
    let _ = ovo_core::kernels::splat::fill_from_neighbours(out, known, h8, w8);
}

/// A network's guess rather than the truth: one random scale for the whole
/// field, then independent uniform noise per cell.
pub fn perturb(rng: &mut Pcg32, low: &mut [f32]) {
    let s = rng.uniform(SCALE_RANGE.0, SCALE_RANGE.1);
    for x in low.iter_mut() {
        *x = s * *x + rng.uniform(-CELL_NOISE, CELL_NOISE);
    }
}

/// Mirrors a `[2, H/8, W/8]` guess left to right and negates its `u` (the
/// horizontal flip of the sample it belongs to).
pub fn flip(low: &mut [f32], w8: usize) {
    for row in low.chunks_exact_mut(w8) {
        row.reverse();
    }
    let half = low.len() / 2;
    for u in low.iter_mut().take(half) {
        *u = -*u;
    }
}

/// Draws the warm start of sample `s` into `wb.init` (module docs) and sets
/// `wb.on`; reversed samples only with `backward`. Draws nothing from `rng`
/// for a sample that cannot be warm started (forward at gap 1, reversed
/// without `backward`). Allocates nothing.
pub fn draw(set: &SampleSet, s: &Sample, backward: bool, rng: &mut Pcg32, wb: &mut WarmBuffers) {
    let (h, w) = (set.height, set.width);
    wb.on = false;
    if (!s.backward && s.gap == 1) || (s.backward && !backward) {
        return;
    }
    if rng.next_f32() < COLD_FRACTION {
        return;
    }
    let seq = &set.sequences[s.sequence];
    if s.backward {
        // The odometry's F(k,t) for this pair: k = t - g, forward.
        let fwd = Sample { sequence: s.sequence, frame: s.frame - s.gap, backward: false, gap: s.gap };
        sample_flow(seq, &fwd, w, h, &mut wb.flow, &mut wb.valid);
        downsample(&wb.flow, &wb.valid, h, w, &mut wb.low, &mut wb.weight);
        perturb(rng, &mut wb.low);
        // Cannot fail: every buffer has the size of the (h/8, w/8) grid.
        let _ = ovo_core::kernels::splat::backward_from_forward(&wb.low, h / 8, w / 8, &mut wb.init, &mut wb.weight);
    } else {
        let prev = Sample { gap: s.gap - 1, ..*s };
        sample_flow(seq, &prev, w, h, &mut wb.flow, &mut wb.valid);
        downsample(&wb.flow, &wb.valid, h, w, &mut wb.init, &mut wb.weight);
        perturb(rng, &mut wb.init);
    }
    wb.on = true;
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn downsample_averages_valid_pixels_and_fills_empty_blocks() {
        let (h, w) = (8, 16);
        let hw = h * w;
        let mut flow = vec![0.0f32; 2 * hw];
        let mut valid = vec![0.0f32; hw];
        // Block 0: half its pixels valid with u = 16, v = -8; block 1 empty.
        for y in 0..8 {
            for x in 0..4 {
                flow[y * w + x] = 16.0;
                flow[hw + y * w + x] = -8.0;
                valid[y * w + x] = 1.0;
            }
            for x in 4..8 {
                flow[y * w + x] = 1000.0; // invalid: ignored
            }
        }
        let (mut out, mut known) = (vec![0.0f32; 4], vec![0.0f32; 2]);
        downsample(&flow, &valid, h, w, &mut out, &mut known);
        assert_eq!(out, vec![2.0, 2.0, -1.0, -1.0]);
    }

    #[test]
    fn flip_mirrors_cells_and_negates_u() {
        let mut low = vec![1.0, 2.0, 3.0, 10.0, 20.0, 30.0];
        flip(&mut low, 3);
        assert_eq!(low, vec![-3.0, -2.0, -1.0, 30.0, 20.0, 10.0]);
    }
}
