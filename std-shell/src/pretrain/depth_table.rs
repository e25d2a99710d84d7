//! DepthNet's abs_rel on sequences with ground-truth depth (`ovo eval-nets
//! --net depth`): metric, as pretraining validates it (the network is
//! trained to metric depth on the street domain), and median-scaled, the
//! Monodepth2 convention that forgives a wrong global scale (what a
//! monocular odometry can still use on an unseen domain).

use std::path::{Path, PathBuf};

use anyhow::{anyhow, bail, Context, Result};
use ovo_core::tape::{Shape, Tape};

use super::data::{self, Need};
use super::nets::{Built, NODES};
use super::{build, tape_config, NetKind, Options};
use crate::eval::depth::{evaluate_image, Crop, DepthEvalOptions};
use crate::pool::ThreadPool;
use crate::weights;

/// One sequence's means over its frames.
#[derive(Clone, Debug, serde::Serialize)]
pub struct DepthRow {
    pub sequence: String,
    pub frames: usize,
    pub abs_rel_metric: f64,
    pub abs_rel_median_scaled: f64,
}

/// abs_rel of `weights` (DepthNet at `width_mult`, run at `h x w`) per
/// sequence, ground truth in the network's depth range.
pub fn evaluate(weights_file: &Path, dirs: &[PathBuf], h: usize, w: usize, width_mult: f32, threads: usize) -> Result<Vec<DepthRow>> {
    crate::pool::on_large_stack("ovo-nets", 64 << 20, || evaluate_here(weights_file, dirs, h, w, width_mult, threads))
}

fn evaluate_here(weights_file: &Path, dirs: &[PathBuf], h: usize, w: usize, width_mult: f32, threads: usize) -> Result<Vec<DepthRow>> {
    if dirs.is_empty() {
        bail!("no --data sequence given");
    }
    if h < 32 || w < 32 || !h.is_multiple_of(32) || !w.is_multiple_of(32) {
        bail!("--size {h}x{w}: DepthNet needs H and W multiples of 32");
    }
    let mut po = Options::new(Vec::new(), NetKind::Depth, PathBuf::new());
    (po.height, po.width, po.width_mult) = (h, w, width_mult);
    let cfg = tape_config(&po)?;
    let mut mem = vec![0.0f32; Tape::<NODES>::memory_len(&cfg)];
    let pool = ThreadPool::for_kernels(threads.max(1))?;
    let mut tape = Tape::<NODES>::new(&cfg, &mut mem).map_err(|e| anyhow!("tape: {e:?}"))?;
    tape.set_executor(&pool);
    let Built::Depth(net) = build(&po, &mut tape)? else { unreachable!("built a DepthNet") };
    weights::load(weights_file, &net.registry, &mut tape).with_context(|| format!("DepthNet weights {}", weights_file.display()))?;
    let c = net.config;
    let mut rows = Vec::with_capacity(dirs.len());
    for dir in dirs {
        let seq = data::load_sequence(dir, Need::Depth, w, h)?;
        let (mut metric, mut scaled) = (0.0, 0.0);
        for f in &seq.frames {
            tape.reset();
            tape.set_grad_enabled(false);
            let x = tape.input(Shape::nchw(1, 3, h, w), &f.image).map_err(|e| anyhow!("input: {e:?}"))?;
            let out = net.forward(&mut tape, x).map_err(|e| anyhow!("DepthNet forward: {e:?}"))?;
            let d = tape.value(out.depth).map_err(|e| anyhow!("depth: {e:?}"))?;
            for (median_scaling, acc) in [(false, &mut metric), (true, &mut scaled)] {
                let opts = DepthEvalOptions { min_depth: c.min_depth as f64, max_depth: c.max_depth as f64, crop: Crop::None, median_scaling };
                *acc += evaluate_image(&f.depth, d, h, w, &opts).with_context(|| format!("{}", seq.name))?.metrics.abs_rel;
            }
        }
        let n = seq.frames.len();
        rows.push(DepthRow { sequence: seq.name.clone(), frames: n, abs_rel_metric: metric / n as f64, abs_rel_median_scaled: scaled / n as f64 });
    }
    Ok(rows)
}
