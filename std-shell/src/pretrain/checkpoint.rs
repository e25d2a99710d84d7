//! Checkpoints: everything `--resume` needs to continue bit for bit.
//!
//! A checkpoint `P` is two safetensors files:
//! - `P` itself: the network's weights under their PyTorch `state_dict`
//!   names (so `tools/reference/models.py` and `weights::load` read it
//!   strictly), with metadata: format, network, step, and the run's
//!   settings that must not change on resume;
//! - `P` with extension `.adam.safetensors`: Adam's moments `adam.m`,
//!   `adam.v` (parameter after parameter, canonical order) and its step
//!   count.
//!
//! There is no RNG state to save: step `k` draws its sample and its
//! augmentation from `Pcg32::new(seed, k + 1)`, so the step count is the
//! generator's state.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};

use crate::weights;

/// The format tag in a checkpoint's metadata.
pub const FORMAT: &str = "ovo-pretrain-checkpoint-1";

/// The moments file of checkpoint `p`.
pub fn adam_path(p: &Path) -> PathBuf {
    p.with_extension("adam.safetensors")
}

/// What a checkpoint holds besides the weights.
#[derive(Clone, Debug, PartialEq)]
pub struct State {
    pub step: u64,
    /// Settings that must match on resume (name -> value).
    pub settings: Vec<(String, String)>,
    pub adam_steps: u32,
    pub m: Vec<f32>,
    pub v: Vec<f32>,
}

/// Writes the moments file, then returns the metadata for the weights file.
pub fn write_adam(p: &Path, step: u64, adam_steps: u32, m: &[f32], v: &[f32]) -> Result<()> {
    let n = [m.len()];
    let steps = adam_steps.to_string();
    let step = step.to_string();
    weights::write_f32(&adam_path(p), &[("adam.m", &n, m), ("adam.v", &n, v)], &[("format", FORMAT), ("adam_steps", &steps), ("step", &step)])
}

/// The weights-file metadata of a checkpoint at `step`.
pub fn metadata(step: u64, settings: &[(String, String)]) -> Vec<(String, String)> {
    let mut md = vec![("format".to_string(), FORMAT.to_string()), ("step".to_string(), step.to_string())];
    md.extend(settings.iter().cloned());
    md
}

fn get<'a>(md: &'a HashMap<String, String>, key: &str, file: &Path) -> Result<&'a str> {
    md.get(key).map(String::as_str).with_context(|| format!("{}: not an ovo pretrain checkpoint (metadata `{key}` missing)", file.display()))
}

/// Reads the non-weight state of checkpoint `p` and checks it against the
/// current run's `settings` (any difference is an error naming the setting).
pub fn read_state(p: &Path, settings: &[(String, String)], param_len: usize) -> Result<State> {
    let md = weights::read_metadata(p)?;
    if get(&md, "format", p)? != FORMAT {
        bail!("{}: checkpoint format `{}`, expected `{FORMAT}`", p.display(), md["format"]);
    }
    let step: u64 = get(&md, "step", p)?.parse().with_context(|| format!("{}: bad `step`", p.display()))?;
    for (k, v) in settings {
        let saved = get(&md, k, p)?;
        if saved != v {
            bail!("{}: checkpoint was made with {k} = `{saved}`, this run has `{v}` (resuming needs the same settings)", p.display());
        }
    }
    let ap = adam_path(p);
    let amd = weights::read_metadata(&ap)?;
    if get(&amd, "format", &ap)? != FORMAT {
        bail!("{}: not an ovo pretrain moments file", ap.display());
    }
    let astep: u64 = get(&amd, "step", &ap)?.parse().with_context(|| format!("{}: bad `step`", ap.display()))?;
    if astep != step {
        bail!("{}: moments are from step {astep}, the weights {} from step {step}", ap.display(), p.display());
    }
    let adam_steps: u32 = get(&amd, "adam_steps", &ap)?.parse().with_context(|| format!("{}: bad `adam_steps`", ap.display()))?;
    let mut t = weights::read_f32(&ap)?;
    let mut take = |name: &str| -> Result<Vec<f32>> {
        let x = t.remove(name).with_context(|| format!("{}: tensor `{name}` missing", ap.display()))?;
        if x.shape != [param_len] {
            bail!("{}: tensor `{name}` has shape {:?}, the network has {param_len} parameter values", ap.display(), x.shape);
        }
        Ok(x.data)
    };
    let m = take("adam.m")?;
    let v = take("adam.v")?;
    if let Some(extra) = t.keys().next() {
        bail!("{}: unexpected tensor `{extra}`", ap.display());
    }
    Ok(State { step, settings: settings.to_vec(), adam_steps, m, v })
}
