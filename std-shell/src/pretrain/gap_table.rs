//! FlowNet measured on the queries the odometry makes (`ovo eval-flow`).
//!
//! The odometry holds a keyframe `k` and asks, for every later frame `t`
//! until the next keyframe, for F(k,t) warm started from its F(k,t-1)
//! (cold at t = k+1) and for F(t,k) cold (with `ovo run
//! --backward-warm-start`, from that F(k,t) negated and splatted,
//! `ovo_core::kernels::splat`). This replays that on sequences with
//! ground truth, keyframes every `max_gap` frames, so every gap
//! 1..=max_gap is asked equally often, and reports per gap:
//!
//! - the mean end-point error of F(k,t) warm and cold and of F(t,k) cold
//!   and splat-warm, against the ground truth chained along each pixel's
//!   path (`data::sample_flow`), mean over each pair's valid pixels then
//!   over the pairs;
//! - the share of keyframe pixels that pass the odometry's
//!   forward-backward check, `|F(t,k)(p + F(k,t)(p)) + F(k,t)(p)| <
//!   threshold` with F(t,k) sampled bilinearly, over all `H x W` pixels
//!   (a pixel whose F(k,t) leaves the image fails): as `ovo run` asks
//!   (forward warm, backward cold), both cold, and forward warm with the
//!   splat-warm backward;
//! - the median ground-truth flow of the gap (how far pixels move).

use std::path::{Path, PathBuf};

use anyhow::{anyhow, bail, Context, Result};
use ovo_core::nn::flownet::FlowNet;
use ovo_core::tape::{Shape, Tape, TensorId};

use super::data::{self, Need, Sample, SequenceData};
use super::nets::{Built, NODES};
use super::{build, tape_config, NetKind, Options};
use crate::pool::ThreadPool;
use crate::weights;

/// What to measure.
#[derive(Clone, Debug)]
pub struct GapOptions {
    pub height: usize,
    pub width: usize,
    pub iters: usize,
    /// Keyframe every `max_gap` frames: gaps 1..=max_gap.
    pub max_gap: usize,
    /// Forward-backward threshold (px), the odometry's `--fb-threshold`.
    pub fb_threshold: f32,
    pub threads: usize,
}

/// One gap's numbers (means over its pairs).
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct GapRow {
    pub gap: usize,
    pub pairs: usize,
    pub median_flow: f64,
    pub forward_warm: f64,
    pub forward_cold: f64,
    /// F(t,k) warm started from F(k,t) splatted.
    pub backward_warm: f64,
    pub backward_cold: f64,
    /// Forward warm, backward cold: what `ovo run` checks.
    pub fb_pass: f64,
    pub fb_pass_cold: f64,
    /// Forward warm, backward splat-warm.
    pub fb_pass_splat: f64,
}

/// The network's outputs for one query.
struct Query {
    flow: Vec<f32>,
    low: Vec<f32>,
}

struct Runner<'m> {
    tape: Tape<'m, NODES>,
    net: Box<FlowNet<TensorId>>,
    h: usize,
    w: usize,
}

impl Runner<'_> {
    fn run(&mut self, a: &[f32], b: &[f32], init: Option<&[f32]>, q: &mut Query) -> Result<()> {
        let (h, w) = (self.h, self.w);
        let t = &mut self.tape;
        t.reset();
        t.set_grad_enabled(false);
        let e = |what: &'static str| move |err: ovo_core::tape::TapeError| anyhow!("{what}: {err:?}");
        let img = Shape::nchw(1, 3, h, w);
        let ia = t.input_with(img, |v| v.iter_mut().zip(a).for_each(|(o, x)| *o = 255.0 * x)).map_err(e("input"))?;
        let ib = t.input_with(img, |v| v.iter_mut().zip(b).for_each(|(o, x)| *o = 255.0 * x)).map_err(e("input"))?;
        let init = match init {
            Some(f) => Some(t.input(Shape::nchw(1, 2, h / 8, w / 8), f).map_err(e("input"))?),
            None => None,
        };
        let out = self.net.forward(t, ia, ib, init).map_err(|err| anyhow!("FlowNet forward: {err:?}"))?;
        let last = *out.flows.last().ok_or_else(|| anyhow!("FlowNet returned no flow"))?;
        q.flow.copy_from_slice(t.value(last).map_err(e("flow"))?);
        q.low.copy_from_slice(t.value(out.flow_low).map_err(e("flow"))?);
        Ok(())
    }
}

/// Mean end-point error over the valid pixels.
fn epe(f: &[f32], gt: &[f32], valid: &[f32]) -> Option<f64> {
    let hw = valid.len();
    let (mut s, mut n) = (0.0f64, 0usize);
    for p in 0..hw {
        if valid[p] != 0.0 {
            s += ((f[p] - gt[p]) as f64).hypot((f[hw + p] - gt[hw + p]) as f64);
            n += 1;
        }
    }
    (n > 0).then(|| s / n as f64)
}

/// Share of the `w x h` pixels passing the forward-backward check.
fn fb_pass(fwd: &[f32], bwd: &[f32], h: usize, w: usize, threshold: f32) -> f64 {
    let hw = h * w;
    let mut pass = 0usize;
    for p in 0..hw {
        let (u, v) = (fwd[p], fwd[hw + p]);
        let (x, y) = ((p % w) as f32 + u, (p / w) as f32 + v);
        if !(x >= 0.0 && y >= 0.0 && x <= (w - 1) as f32 && y <= (h - 1) as f32) {
            continue;
        }
        let (x0, y0) = ((x as usize).min(w - 2), (y as usize).min(h - 2));
        let (ax, ay) = (x - x0 as f32, y - y0 as f32);
        let at = |plane: usize, xx: usize, yy: usize| bwd[plane * hw + yy * w + xx];
        let sample = |plane: usize| {
            (1.0 - ax) * (1.0 - ay) * at(plane, x0, y0) + ax * (1.0 - ay) * at(plane, x0 + 1, y0) + (1.0 - ax) * ay * at(plane, x0, y0 + 1) + ax * ay * at(plane, x0 + 1, y0 + 1)
        };
        let (bu, bv) = (sample(0), sample(1));
        if (bu + u).hypot(bv + v) < threshold {
            pass += 1;
        }
    }
    pass as f64 / hw as f64
}

fn median_flow(gt: &[f32], valid: &[f32], scratch: &mut Vec<f64>) -> f64 {
    let hw = valid.len();
    scratch.clear();
    scratch.extend((0..hw).filter(|&p| valid[p] != 0.0).map(|p| (gt[p] as f64).hypot(gt[hw + p] as f64)));
    if scratch.is_empty() {
        return 0.0;
    }
    scratch.sort_by(f64::total_cmp);
    scratch[scratch.len() / 2]
}

/// Sums of one gap's numbers.
#[derive(Default)]
struct Acc {
    n: usize,
    sums: [f64; 8],
}

fn check(o: &GapOptions) -> Result<()> {
    if o.max_gap == 0 || o.max_gap > data::MAX_GAP {
        bail!("--max-gap must be 1..={}, got {}", data::MAX_GAP, o.max_gap);
    }
    if !(o.fb_threshold.is_finite() && o.fb_threshold > 0.0) {
        bail!("--fb-threshold must be a positive number of pixels, got {}", o.fb_threshold);
    }
    if o.height < 64 || o.width < 64 || !o.height.is_multiple_of(8) || !o.width.is_multiple_of(8) {
        bail!("--size {}x{}: FlowNet needs H and W multiples of 8 and at least 64", o.height, o.width);
    }
    if o.threads == 0 {
        bail!("--threads must be at least 1");
    }
    Ok(())
}

/// The table for `weights` over the sequences `dirs` (each needs
/// ground-truth flow both ways: ovo-synth output).
pub fn evaluate(weights_file: &Path, dirs: &[PathBuf], o: &GapOptions) -> Result<Vec<GapRow>> {
    crate::pool::on_large_stack("ovo-nets", 64 << 20, || evaluate_here(weights_file, dirs, o))
}

fn evaluate_here(weights_file: &Path, dirs: &[PathBuf], o: &GapOptions) -> Result<Vec<GapRow>> {
    check(o)?;
    if dirs.is_empty() {
        bail!("no --data sequence given");
    }
    let (h, w) = (o.height, o.width);
    let mut po = Options::new(Vec::new(), NetKind::Flow, PathBuf::new());
    (po.height, po.width, po.iters) = (h, w, o.iters);
    let cfg = tape_config(&po)?;
    let mut mem = vec![0.0f32; Tape::<NODES>::memory_len(&cfg)];
    let pool = ThreadPool::for_kernels(o.threads)?;
    let mut tape = Tape::<NODES>::new(&cfg, &mut mem).map_err(|e| anyhow!("tape: {e:?}"))?;
    tape.set_executor(&pool);
    let Built::Flow(net) = build(&po, &mut tape)? else { unreachable!("built a FlowNet") };
    weights::load(weights_file, &net.registry, &mut tape).with_context(|| format!("FlowNet weights {}", weights_file.display()))?;
    let mut runner = Runner { tape, net, h, w };
    let mut accs: Vec<Acc> = (0..o.max_gap).map(|_| Acc::default()).collect();
    for dir in dirs {
        let seq = data::load_sequence_with(dir, Need::Flow, w, h, true)?;
        table_of_sequence(&mut runner, &seq, o, &mut accs)?;
    }
    Ok(accs
        .iter()
        .enumerate()
        .map(|(i, a)| {
            let m = |k: usize| if a.n > 0 { a.sums[k] / a.n as f64 } else { f64::NAN };
            GapRow { gap: i + 1, pairs: a.n, median_flow: m(0), forward_warm: m(1), forward_cold: m(2), backward_warm: m(3), backward_cold: m(4), fb_pass: m(5), fb_pass_cold: m(6), fb_pass_splat: m(7) }
        })
        .collect())
}

fn table_of_sequence(r: &mut Runner<'_>, seq: &SequenceData, o: &GapOptions, accs: &mut [Acc]) -> Result<()> {
    let (h, w) = (o.height, o.width);
    let (hw, low) = (h * w, 2 * (h / 8) * (w / 8));
    let q = || Query { flow: vec![0.0; 2 * hw], low: vec![0.0; low] };
    let (mut fw, mut fc, mut bw, mut bc) = (q(), q(), q(), q());
    let (mut gt_f, mut val_f, mut gt_b, mut val_b) = (vec![0.0; 2 * hw], vec![0.0; hw], vec![0.0; 2 * hw], vec![0.0; hw]);
    let (mut prev, mut splat, mut weight) = (vec![0.0f32; low], vec![0.0f32; low], vec![0.0f32; low / 2]);
    let mut scratch = Vec::with_capacity(hw);
    let n = seq.frames.len();
    let mut k = 0;
    while k + 1 < n {
        for t in k + 1..(k + o.max_gap + 1).min(n) {
            let g = t - k;
            let fwd = Sample { sequence: 0, frame: k, backward: false, gap: g };
            let bwd = Sample { sequence: 0, frame: t, backward: true, gap: g };
            data::sample_flow(seq, &fwd, w, h, &mut gt_f, &mut val_f);
            data::sample_flow(seq, &bwd, w, h, &mut gt_b, &mut val_b);
            let (ik, it) = (&seq.frames[k].image, &seq.frames[t].image);
            r.run(ik, it, (g > 1).then_some(&prev[..]), &mut fw)?;
            prev.copy_from_slice(&fw.low);
            ovo_core::kernels::splat::backward_from_forward(&fw.low, h / 8, w / 8, &mut splat, &mut weight).map_err(|e| anyhow!("splat: {e:?}"))?;
            r.run(it, ik, Some(&splat), &mut bw)?;
            if g == 1 {
                // Both start cold at the first gap.
                fc.flow.copy_from_slice(&fw.flow);
            } else {
                r.run(ik, it, None, &mut fc)?;
            }
            r.run(it, ik, None, &mut bc)?;
            let (Some(a), Some(b), Some(c), Some(d)) = (epe(&fw.flow, &gt_f, &val_f), epe(&fc.flow, &gt_f, &val_f), epe(&bw.flow, &gt_b, &val_b), epe(&bc.flow, &gt_b, &val_b)) else {
                continue;
            };
            let acc = &mut accs[g - 1];
            acc.n += 1;
            let thr = o.fb_threshold;
            let vals = [median_flow(&gt_f, &val_f, &mut scratch), a, b, c, d, fb_pass(&fw.flow, &bc.flow, h, w, thr), fb_pass(&fc.flow, &bc.flow, h, w, thr), fb_pass(&fw.flow, &bw.flow, h, w, thr)];
            for (s, v) in acc.sums.iter_mut().zip(vals) {
                *s += v;
            }
        }
        k += o.max_gap;
    }
    Ok(())
}

/// The table as markdown.
pub fn markdown(rows: &[GapRow], threshold: f32) -> String {
    let mut s = format!(
        "| gap | pairs | median flow (px) | forward EPE, warm | forward EPE, cold | backward EPE, cold | backward EPE, splat-warm | pass {threshold} px f-b check (ovo run) | both cold | backward splat-warm |\n|---|---|---|---|---|---|---|---|---|---|\n"
    );
    for r in rows {
        s.push_str(&format!(
            "| {} | {} | {:.1} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2}% | {:.2}% | {:.2}% |\n",
            r.gap,
            r.pairs,
            r.median_flow,
            r.forward_warm,
            r.forward_cold,
            r.backward_cold,
            r.backward_warm,
            100.0 * r.fb_pass,
            100.0 * r.fb_pass_cold,
            100.0 * r.fb_pass_splat
        ));
    }
    s
}
