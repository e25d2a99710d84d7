//! Pretraining of FlowNet or DepthNet before online adaptation:
//! supervised on sequences with exact ground truth (ovo-synth's street
//! domain), or self-supervised on any video `ovo run` reads, with the
//! online loss and targets from the odometry's own geometry
//! ([`targets`]).
//!
//! - [`data`]: sequences read once through `datasets::open`, kept at the
//!   training size with their ground-truth flow / depth;
//! - [`augment`]: seeded brightness/contrast jitter and horizontal flip;
//! - [`nets`]: the loss of one step per network and the validation metric;
//! - [`checkpoint`]: weights (PyTorch names) + Adam moments + step, enough
//!   for `--resume` to continue bit for bit.
//!
//! Determinism: step `k` (0-based) draws its sample and augmentation from
//! `Pcg32::new(seed, k + 1)` only, the network starts from
//! `registry::initialise(seed)`, and every kernel is deterministic; so a run
//! of N steps equals a run of N/2 steps, a checkpoint, and a resumed run to
//! N, bit for bit. Setup allocates the tape, the loss workspace, Adam's
//! moments and the batch buffers once; a step writes only into them.
//!
//! A non-finite loss or gradient stops the run before Adam touches the
//! weights, with a checkpoint of the last good state saved and an error
//! that says where it is.

pub mod augment;
pub mod checkpoint;
pub mod data;
pub mod depth_table;
pub mod gap_table;
pub mod nets;
pub mod parallel;
pub mod schedule;
pub mod targets;
pub mod warm;

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{anyhow, bail, Context, Result};
use ovo_core::learn::adam::{Adam, AdamConfig};
use ovo_core::learn::losses::{LossConfig, Losses};
use ovo_core::nn::depthnet::{self, DepthNet, DepthNetConfig};
use ovo_core::nn::flownet::{self, FlowNet, FlowNetConfig};
use ovo_core::nn::NetPlan;
use ovo_core::rng::Pcg32;
use ovo_core::tape::liveness::{GradPlan, PlanBuf};
use ovo_core::tape::{Tape, TapeConfig};

use crate::weights;
use augment::Augment;
use data::{Need, SampleSet};
use nets::{Batch, Built, StepLoss, NODES};
use parallel::{Replica, Trainer};
pub use schedule::LrSchedule;

use crate::pool::{ThreadPool, ThreadSchedule};

/// The largest `--batch` (each sample keeps a gradient buffer).
pub const MAX_BATCH: usize = 64;

/// Which network to pretrain.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum NetKind {
    Flow,
    Depth,
}

impl NetKind {
    pub fn name(self) -> &'static str {
        match self {
            NetKind::Flow => "flow",
            NetKind::Depth => "depth",
        }
    }
}

/// What the network learns from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Objective {
    /// Ground-truth flow or depth (`nets.rs`).
    Supervised,
    /// The online loss against the odometry's targets (`targets.rs`).
    SelfSupervised,
}

/// Everything a run is given (the CLI's options).
#[derive(Clone, Debug)]
pub struct Options {
    pub data: Vec<PathBuf>,
    pub net: NetKind,
    /// Final weights (safetensors, PyTorch names).
    pub out: PathBuf,
    /// Total steps (a resumed run continues up to this count).
    pub steps: u64,
    pub lr: f32,
    pub height: usize,
    pub width: usize,
    /// FlowNet GRU iterations.
    pub iters: usize,
    /// DepthNet width multiplier.
    pub width_mult: f32,
    pub seed: u64,
    /// Start from these weights instead of the seeded initialisation
    /// (fresh Adam, step 0): fine-tuning, e.g. a second stage at a lower rate.
    pub init: Option<PathBuf>,
    pub resume: Option<PathBuf>,
    /// Save a checkpoint every N steps (0: only at the end and on failure).
    pub checkpoint_every: u64,
    pub val: Vec<PathBuf>,
    /// Validate every N steps (0: only before the first and after the last step).
    pub val_every: u64,
    /// At most this many validation samples (evenly spread), 0 = all.
    pub val_samples: usize,
    /// JSON lines: one per step and one per validation.
    pub log: Option<PathBuf>,
    pub augment: bool,
    /// Train on this one sample every step (overfitting checks).
    pub fixed_sample: Option<usize>,
    /// FlowNet: also train (and validate) on every pair reversed, `i -> i-1`
    /// (needs the backward flow ovo-synth writes).
    pub backward_pairs: bool,
    /// FlowNet: pairs at every gap 1..=max_gap frames (1: consecutive only).
    pub max_gap: usize,
    /// FlowNet: samples start from the warm starts the odometry gives
    /// (`warm.rs`).
    pub warm_start: bool,
    /// FlowNet: reversed samples too (`warm.rs`: off, as the odometry's
    /// F(t,k) starts cold).
    pub warm_start_backward: bool,
    /// FlowNet: the photometric augmentation (`augment.rs`).
    pub photometric: bool,
    /// How the learning rate moves over the steps (`--lr` is its peak).
    pub lr_schedule: LrSchedule,
    /// Print progress to stderr.
    pub verbose: bool,
    pub objective: Objective,
    /// Self-supervised: read the samples from this folder instead of
    /// running the odometry over `data`.
    pub targets: Option<PathBuf>,
    /// Self-supervised: write the samples to this folder (for the PyTorch
    /// trainer, or to reuse them).
    pub export_targets: Option<PathBuf>,
    /// Self-supervised: DepthNet for the odometry's keyframe priors
    /// (default: `init` when training DepthNet, else the shipped DepthNet).
    pub prior_depth: Option<PathBuf>,
    /// DepthNet's depth range (`disp_to_depth`); `None`: DepthNetConfig's
    /// default (0.1..100 m). Self-supervised runs take the range the
    /// odometry used on the data (indoor 0.1..10 m), as `ovo run` will.
    pub depth_range: Option<(f32, f32)>,
    /// Samples a step (their gradients averaged); changes the result and
    /// is recorded in the checkpoint.
    pub batch: usize,
    /// Threads: network replicas for a batch, or kernel workers for one
    /// sample ([`parallel`]); never changes a bit.
    pub threads: usize,
    /// Which steps run on all `threads` and which on the calling thread
    /// alone (`ovo bench pretrain`; the CLI always uses them all). A step
    /// alone computes its samples one after the other on replica 0, as a
    /// 1-thread run does; never changes a bit.
    pub thread_schedule: ThreadSchedule,
}

impl Options {
    /// Defaults for everything but the data, network and output.
    pub fn new(data: Vec<PathBuf>, net: NetKind, out: PathBuf) -> Options {
        Options {
            data,
            net,
            out,
            steps: 1000,
            lr: 1e-4,
            height: 128,
            width: 416,
            iters: 8,
            width_mult: 0.5,
            seed: 0,
            init: None,
            resume: None,
            checkpoint_every: 0,
            val: Vec::new(),
            val_every: 100,
            val_samples: 0,
            log: None,
            augment: true,
            fixed_sample: None,
            backward_pairs: false,
            max_gap: 1,
            warm_start: false,
            warm_start_backward: false,
            photometric: false,
            lr_schedule: LrSchedule::Constant,
            verbose: false,
            objective: Objective::Supervised,
            targets: None,
            export_targets: None,
            prior_depth: None,
            depth_range: None,
            batch: 1,
            threads: 1,
            thread_schedule: ThreadSchedule::All,
        }
    }

    /// The checkpoint this run writes: `OUT` with extension `.ckpt.safetensors`.
    pub fn checkpoint_path(&self) -> PathBuf {
        self.out.with_extension("ckpt.safetensors")
    }

    /// What must not change between a checkpoint and its resumption.
    fn settings(&self) -> Vec<(String, String)> {
        let data: Vec<String> = self.data.iter().map(|p| p.display().to_string()).collect();
        let mut s = vec![
            ("net", self.net.name().to_string()),
            ("size", format!("{}x{}", self.height, self.width)),
            ("lr", format!("{:e}", self.lr)),
            ("seed", self.seed.to_string()),
            ("augment", self.augments().to_string()),
            ("data", data.join(";")),
            ("fixed_sample", self.fixed_sample.map_or("none".to_string(), |k| k.to_string())),
            ("init", self.init.as_ref().map_or("none".to_string(), |p| p.display().to_string())),
        ];
        if self.backward_pairs {
            s.push(("backward_pairs", "true".to_string()));
        }
        if self.objective == Objective::SelfSupervised {
            s.push(("objective", "self-supervised".to_string()));
            if let Some(t) = &self.targets {
                s.push(("targets", t.display().to_string()));
            }
            if let Some(p) = &self.prior_depth {
                s.push(("prior_depth", p.display().to_string()));
            }
        }
        if self.max_gap != 1 {
            s.push(("max_gap", self.max_gap.to_string()));
        }
        // Each only when on, so that older checkpoints resume.
        if self.warm_start {
            s.push(("warm_start", "true".to_string()));
        }
        if self.warm_start_backward {
            s.push(("warm_start_backward", "true".to_string()));
        }
        if self.photometric {
            s.push(("photometric", "true".to_string()));
        }
        if self.lr_schedule != LrSchedule::Constant {
            // The schedule's shape depends on the total: a resumed run must end where this one does.
            s.push(("lr_schedule", format!("{}:{}", self.lr_schedule.name(), self.steps)));
        }
        // Only when not 1, so that checkpoints from before `--batch` resume.
        if self.batch != 1 {
            s.push(("batch", self.batch.to_string()));
        }
        match self.net {
            NetKind::Flow => s.push(("iters", self.iters.to_string())),
            NetKind::Depth => s.push(("width", format!("{}", self.width_mult))),
        }
        s.into_iter().map(|(k, v)| (k.to_string(), v)).collect()
    }

    /// Augmentation runs on supervised samples only: a flipped
    /// self-supervised sample would need its targets and camera flipped too.
    fn augments(&self) -> bool {
        self.augment && self.objective == Objective::Supervised
    }

    fn check(&self) -> Result<()> {
        match self.objective {
            Objective::Supervised => {
                if self.data.is_empty() {
                    bail!("no --data folder given");
                }
                if self.targets.is_some() || self.export_targets.is_some() || self.prior_depth.is_some() {
                    bail!("--targets, --export-targets and --prior-depth-weights are for --objective self-supervised");
                }
            }
            Objective::SelfSupervised => {
                if self.data.is_empty() && self.targets.is_none() {
                    bail!("--objective self-supervised needs --data (sequences to run the odometry on) or --targets (samples exported earlier)");
                }
                if !self.data.is_empty() && self.targets.is_some() {
                    bail!("give --data or --targets, not both (--targets already holds the samples)");
                }
                if self.backward_pairs || self.max_gap != 1 || self.warm_start || self.photometric {
                    bail!("--backward-pairs, --max-gap, --warm-start and --augment-photometric are for supervised FlowNet pairs; self-supervised pairs are the odometry's keyframe pairs");
                }
            }
        }
        // Zero steps: only the self-supervised samples are harvested and
        // written (for another trainer), nothing is trained.
        let export_only = self.objective == Objective::SelfSupervised && self.export_targets.is_some();
        if self.steps == 0 && !export_only {
            bail!("--steps must be at least 1");
        }
        if self.warm_start_backward && !self.warm_start {
            bail!("--warm-start-backward extends --warm-start to the reversed pairs: give both");
        }
        if self.batch == 0 || self.batch > MAX_BATCH {
            bail!("--batch must be 1..={MAX_BATCH}, got {}", self.batch);
        }
        if self.threads == 0 {
            bail!("--threads must be at least 1");
        }
        if !(self.lr.is_finite() && self.lr > 0.0) {
            bail!("--lr must be a positive number, got {}", self.lr);
        }
        match self.net {
            NetKind::Flow => {
                // At 1/8 resolution the correlation pyramid's 4 levels need
                // at least 8x8 cells: 64x64 pixels.
                if self.height < 64 || self.width < 64 || !self.height.is_multiple_of(8) || !self.width.is_multiple_of(8) {
                    bail!("--size {}x{}: FlowNet needs H and W multiples of 8 and at least 64 (e.g. 64x208, 128x416)", self.height, self.width);
                }
                if self.iters == 0 || self.iters > flownet::MAX_ITERS {
                    bail!("--iters must be 1..={}", flownet::MAX_ITERS);
                }
            }
            NetKind::Depth => {
                if self.backward_pairs || self.max_gap != 1 || self.warm_start || self.photometric {
                    bail!("--backward-pairs, --max-gap, --warm-start and --augment-photometric are for FlowNet (--net flow)");
                }
                if self.height < 32 || self.width < 32 || !self.height.is_multiple_of(32) || !self.width.is_multiple_of(32) {
                    bail!("--size {}x{}: DepthNet needs H and W multiples of 32 (e.g. 64x192, 128x416)", self.height, self.width);
                }
            }
        }
        Ok(())
    }
}

/// What a run did.
#[derive(Clone, Debug, Default)]
pub struct Report {
    /// The step the run started from (0, or the checkpoint's).
    pub start_step: u64,
    /// Loss terms of every step this run took, in order.
    pub losses: Vec<StepLoss>,
    /// (step, metric) of every validation: EPE (px) or abs_rel.
    pub val: Vec<(u64, f64)>,
    /// Mean wall time of a training step (seconds).
    pub seconds_per_step: f64,
    /// Wall time of each step this run took, in order (seconds).
    pub step_seconds: Vec<f64>,
    /// The tape's measured scratch high-water mark and its capacity (f32).
    pub scratch_used: usize,
    pub scratch_len: usize,
    /// Network replicas the steps ran on (`--threads` up to `--batch`).
    pub replicas: usize,
}

/// Parses `HxW`.
pub fn parse_size(s: &str) -> Result<(usize, usize)> {
    let (h, w) = s.split_once(['x', 'X']).ok_or_else(|| anyhow!("size `{s}` is not HxW (e.g. 128x416)"))?;
    let h: usize = h.trim().parse().map_err(|_| anyhow!("size `{s}`: bad height"))?;
    let w: usize = w.trim().parse().map_err(|_| anyhow!("size `{s}`: bad width"))?;
    Ok((h, w))
}

/// A JSON-lines log (or none).
struct Log(Option<std::io::BufWriter<std::fs::File>>);

impl Log {
    fn open(path: Option<&Path>, append: bool) -> Result<Log> {
        match path {
            None => Ok(Log(None)),
            Some(p) => {
                let f = std::fs::OpenOptions::new().create(true).append(append).write(true).truncate(!append).open(p).with_context(|| format!("cannot open log file {}", p.display()))?;
                Ok(Log(Some(std::io::BufWriter::new(f))))
            }
        }
    }
    fn line(&mut self, v: serde_json::Value) -> Result<()> {
        if let Some(w) = &mut self.0 {
            writeln!(w, "{v}").context("cannot write the log")?;
            w.flush().context("cannot write the log")?;
        }
        Ok(())
    }
}

/// Extra scratch the losses need on top of the network's plan (f32): a
/// generous bound of their tensors and gradients (sequence loss ~10
/// two-channel maps per iteration, photometric loss a few dozen maps);
/// the measured high-water mark is reported.
fn loss_scratch(net: NetKind, h: usize, w: usize, iters: usize) -> usize {
    let hw = h * w;
    match net {
        NetKind::Flow => (40 * iters + 200) * hw,
        NetKind::Depth => 200 * hw,
    }
}

/// The network's training step as planned with its gradients placed by
/// liveness (the trainer's tapes plan them: [`grad_plan_len`]).
fn plan_for(o: &Options) -> Result<NetPlan> {
    let mut bufs = vec![PlanBuf::default(); grad_plan_len()];
    match o.net {
        NetKind::Flow => flownet::training_plan(&FlowNetConfig::small(o.height, o.width, o.iters), &mut bufs),
        NetKind::Depth => depthnet::training_plan(&DepthNetConfig::new(o.height, o.width, o.width_mult), &mut bufs),
    }
    .map_err(|e| anyhow!("network configuration: {e:?}"))
}

/// `PlanBuf` entries a training tape's gradient plan needs
/// (`Tape::set_grad_plan`): one per node the trainer's tape can hold.
/// [`tape_config`] sizes the scratch for a tape that plans its gradients.
pub fn grad_plan_len() -> usize {
    GradPlan::buffers_for(NODES)
}

/// The training tape's sizes: the network's plan plus the losses' scratch
/// (and a check that the nodes fit [`NODES`]), for a tape whose gradients
/// are planned by liveness in [`grad_plan_len`] entries.
pub fn tape_config(o: &Options) -> Result<TapeConfig> {
    let plan = plan_for(o)?;
    let loss_nodes = 64 * o.iters + 256;
    if plan.nodes + loss_nodes > NODES {
        bail!("the network needs {} tape nodes plus about {loss_nodes} for the loss; the trainer has {NODES} (fewer --iters)", plan.nodes);
    }
    Ok(TapeConfig { persistent_len: plan.tape.persistent_len, scratch_len: plan.tape.scratch_len + loss_scratch(o.net, o.height, o.width, o.iters) })
}

/// Adam's configuration for `o`'s network.
pub fn adam_config(o: &Options) -> Result<AdamConfig> {
    Ok(AdamConfig::with_lr(o.lr, plan_for(o)?.param_len))
}

/// The network on `tape`, freshly initialised from `o.seed`.
pub fn build<const N: usize>(o: &Options, tape: &mut Tape<'_, N>) -> Result<Built> {
    let (h, w) = (o.height, o.width);
    Ok(match o.net {
        NetKind::Flow => Built::Flow(Box::new(FlowNet::new(tape, &FlowNetConfig::small(h, w, o.iters), o.seed).map_err(|e| anyhow!("FlowNet: {e:?}"))?)),
        NetKind::Depth => {
            let mut cfg = DepthNetConfig::new(h, w, o.width_mult);
            if let Some((lo, hi)) = o.depth_range {
                cfg.min_depth = lo;
                cfg.max_depth = hi;
            }
            Built::Depth(Box::new(DepthNet::new(tape, &cfg, o.seed).map_err(|e| anyhow!("DepthNet: {e:?}"))?))
        }
    })
}

/// What a step needs besides the network's state.
pub struct StepContext<'s> {
    pub seed: u64,
    pub fixed_sample: Option<usize>,
    pub width: usize,
    pub height: usize,
    pub need: Need,
    pub augment: Augment,
    pub train: &'s SampleSet,
    /// FlowNet samples start from the odometry's warm starts (`warm.rs`).
    pub warm_start: bool,
    /// Reversed samples too.
    pub warm_start_backward: bool,
    /// Self-supervised samples; when given they are trained on instead of `train`.
    pub targets: Option<&'s targets::TargetSet>,
}

/// Why a step did not update the weights.
#[derive(Debug)]
pub enum StepFailure {
    /// Non-finite loss or gradient, or a loss that cannot be formed
    /// (`what` says which); nothing was updated.
    NonFinite { sample: usize, what: String },
    /// Anything else (shapes, tape capacity, ...).
    Other(anyhow::Error),
}

/// Training step `step` (0-based) of a batch of one: draws its sample and
/// augmentation from `Pcg32::new(seed, step + 1)`, fills `batch`, records
/// forward, loss and backward on `tape` (reset first) and lets Adam update
/// the weights. Allocates nothing (on success). Returns the sample index and
/// the loss terms.
#[allow(clippy::too_many_arguments)]
pub fn train_step<const N: usize>(cx: &StepContext<'_>, built: &Built, tape: &mut Tape<'_, N>, losses: &mut Losses<'_>, adam: &mut Adam<'_>, batch: &mut Batch, step: u64) -> Result<(usize, StepLoss), StepFailure> {
    let r = sample_step(cx, built, tape, losses, batch, step)?;
    adam.step(tape).map_err(|e| StepFailure::Other(anyhow!("Adam: {e:?}")))?;
    Ok(r)
}

/// Sample `draw` of the run (step `k`'s sample `b` of a batch of `B` is
/// draw `k * B + b`): draws it and its augmentation from
/// `Pcg32::new(seed, draw + 1)`, fills `batch`, resets `tape` and records
/// forward, loss and backward, leaving the gradients on the tape. Refuses a
/// non-finite loss or gradient. Allocates nothing (on success).
pub fn sample_step<const N: usize>(cx: &StepContext<'_>, built: &Built, tape: &mut Tape<'_, N>, losses: &mut Losses<'_>, batch: &mut Batch, draw: u64) -> Result<(usize, StepLoss), StepFailure> {
    let (h, w) = (cx.height, cx.width);
    let mut rng = Pcg32::new(cx.seed, draw + 1);
    let count = cx.targets.map_or(cx.train.samples.len(), |t| t.samples.len());
    let idx = match cx.fixed_sample {
        Some(k) => k,
        None => rng.below(count as u32) as usize,
    };
    if let Some(t) = cx.targets {
        fill_targets(t, idx, batch).map_err(StepFailure::Other)?;
    } else {
        fill(cx.train, idx, cx.need, batch).map_err(StepFailure::Other)?;
        batch.warm.on = false;
        match cx.need {
            Need::Flow => {
                // Draw order: sample, jitter and flip, warm start, photometric
                // (each only when on, so older runs keep their bits).
                let flipped = cx.augment.pair(&mut rng, w, &mut batch.img1, &mut batch.img2, &mut batch.flow, &mut batch.valid);
                if cx.warm_start {
                    warm::draw(cx.train, &cx.train.samples[idx], cx.warm_start_backward, &mut rng, &mut batch.warm);
                    if batch.warm.on && flipped {
                        warm::flip(&mut batch.warm.init, w / 8);
                    }
                }
                cx.augment.photometric_pair(&mut rng, w, &mut batch.img1, &mut batch.img2, &mut batch.tmp);
            }
            Need::Depth => cx.augment.frame(&mut rng, w, &mut batch.img1, &mut batch.depth),
        }
    }
    tape.reset();
    let l = if cx.targets.is_some() { built.train_step_self_supervised(tape, losses, batch, h, w) } else { built.train_step(tape, losses, batch, h, w) };
    let finite_grads = (0..tape.param_count()).all(|k| tape.param_value_grad_mut(k).is_none_or(|(_, g)| g.iter().all(|x| x.is_finite())));
    match l {
        Ok(l) if l.total.is_finite() && finite_grads => Ok((idx, l)),
        Ok(l) => Err(StepFailure::NonFinite { sample: idx, what: format!("the loss is {} or a gradient is not finite", l.total) }),
        // A NaN Gamma or depth leaves no valid pixel: the loss cannot be formed.
        Err(e) => Err(StepFailure::NonFinite { sample: idx, what: format!("the loss could not be computed ({e:#}; a network output is probably not finite)") }),
    }
}

/// Runs the pretraining described by `o` (in a thread with a large stack:
/// the tape's node list lives inline).
pub fn run(o: &Options) -> Result<Report> {
    o.check()?;
    std::thread::scope(|s| {
        std::thread::Builder::new()
            .name("ovo-pretrain".into())
            .stack_size(256 << 20)
            .spawn_scoped(s, || run_inner(o))
            .context("cannot start the training thread")?
            .join()
            .map_err(|_| anyhow!("the training thread panicked"))?
    })
}

fn registry(b: &Built) -> &ovo_core::nn::registry::Registry<ovo_core::tape::TensorId> {
    match b {
        Built::Flow(n) => &n.registry,
        Built::Depth(n) => &n.registry,
    }
}

/// Copies sample `idx` of `set` into the batch.
fn fill(set: &SampleSet, idx: usize, need: Need, b: &mut Batch) -> Result<()> {
    let sample = *set.samples.get(idx).ok_or_else(|| anyhow!("sample {idx} out of range ({} samples)", set.samples.len()))?;
    let seq = &set.sequences[sample.sequence];
    let i = sample.frame;
    let f = &seq.frames[i];
    b.img1.copy_from_slice(&f.image);
    match need {
        Need::Flow => {
            b.img2.copy_from_slice(&seq.frames[sample.other_frame()].image);
            data::sample_flow(seq, &sample, set.width, set.height, &mut b.flow, &mut b.valid);
        }
        Need::Depth => b.depth.copy_from_slice(&f.depth),
    }
    Ok(())
}

/// Copies self-supervised sample `idx` into the batch.
fn fill_targets(set: &targets::TargetSet, idx: usize, b: &mut Batch) -> Result<()> {
    let s = set.samples.get(idx).ok_or_else(|| anyhow!("sample {idx} out of range ({} samples)", set.samples.len()))?;
    b.img1.copy_from_slice(&set.images[s.image_k]);
    b.img2.copy_from_slice(&set.images[s.image_t]);
    b.inv_depth.copy_from_slice(&s.inv_depth);
    b.depth_mask.copy_from_slice(&s.depth_mask);
    b.target_flow.copy_from_slice(&s.flow);
    b.flow_mask.copy_from_slice(&s.flow_mask);
    Ok(())
}

fn save_checkpoint<const N: usize>(o: &Options, built: &Built, tape: &Tape<'_, N>, adam: &Adam<'_>, step: u64) -> Result<PathBuf> {
    let p = o.checkpoint_path();
    let (m, v) = adam.moments();
    checkpoint::write_adam(&p, step, adam.steps(), m, v)?;
    let md = checkpoint::metadata(step, &o.settings());
    let md: Vec<(&str, &str)> = md.iter().map(|(k, v)| (k.as_str(), v.as_str())).collect();
    weights::save(&p, registry(built), tape, &md)?;
    Ok(p)
}

fn run_inner(o: &Options) -> Result<Report> {
    let mut owned = o.clone();
    let o = &mut owned;
    let (h, w) = (o.height, o.width);
    let need = match o.net {
        NetKind::Flow => Need::Flow,
        NetKind::Depth => Need::Depth,
    };
    let t_load = Instant::now();
    let (train, target_set) = match o.objective {
        Objective::Supervised => (data::load_set_gaps(&o.data, need, w, h, o.backward_pairs, o.max_gap)?, None),
        Objective::SelfSupervised => {
            let set = match &o.targets {
                Some(dir) => {
                    let set = targets::TargetSet::read(dir)?;
                    if (set.height, set.width) != (h, w) {
                        bail!("{}: samples are {}x{}, the training size is {h}x{w}", dir.display(), set.height, set.width);
                    }
                    set
                }
                None => {
                    let prior = match (&o.prior_depth, o.net, &o.init) {
                        (Some(p), _, _) => p.clone(),
                        (None, NetKind::Depth, Some(p)) => p.clone(),
                        _ => crate::cli::run::shipped_weights("depthnet-street.safetensors")?,
                    };
                    let width = if o.net == NetKind::Depth { o.width_mult } else { 0.5 };
                    targets::harvest(&o.data, h, w, width, &prior, o.seed, o.threads, o.verbose)?
                }
            };
            if let Some(dir) = &o.export_targets {
                set.write(dir)?;
                if o.verbose {
                    eprintln!("ovo pretrain: wrote {} self-supervised samples to {}", set.samples.len(), dir.display());
                }
                if o.steps == 0 {
                    return Ok(Report::default());
                }
            }
            if o.depth_range.is_none() {
                o.depth_range = Some((set.min_depth, set.max_depth));
            }
            let empty = SampleSet { height: h, width: w, sequences: Vec::new(), samples: Vec::new() };
            (empty, Some(set))
        }
    };
    let count = target_set.as_ref().map_or(train.samples.len(), |t| t.samples.len());
    if count == 0 {
        bail!("the training data holds no sample");
    }
    if let Some(k) = o.fixed_sample {
        if k >= count {
            bail!("fixed sample {k} out of range ({count} samples)");
        }
    }
    let val = if o.val.is_empty() { None } else { Some(data::load_set_gaps(&o.val, need, w, h, o.backward_pairs, o.max_gap)?) };
    let val_idx: Vec<usize> = match &val {
        None => Vec::new(),
        Some(v) => {
            let n = v.samples.len();
            let k = if o.val_samples == 0 { n } else { o.val_samples.min(n) };
            (0..k).map(|j| j * n / k).collect()
        }
    };
    if o.verbose {
        eprintln!(
            "ovo pretrain: {} training samples from {} sequence(s), {} validation samples, loaded in {:.1} s",
            count,
            if target_set.is_some() { o.data.len().max(1) } else { train.sequences.len() },
            val_idx.len(),
            t_load.elapsed().as_secs_f64()
        );
    }

    // Setup: every buffer a step uses, once per replica (see `parallel`).
    let plan = plan_for(o)?;
    let cfg = tape_config(o)?;
    let replica_count = if o.batch > 1 { o.threads.min(o.batch) } else { 1 };
    let pool = if replica_count > 1 { ThreadPool::with_stack(replica_count, 0, 256 << 20)? } else { ThreadPool::for_kernels(o.threads)? };
    let lcfg = LossConfig { batch: 1, channels: 3, height: h, width: w };
    let loss_len = Losses::memory_len(&lcfg).map_err(|e| anyhow!("losses: {e:?}"))?;
    let mut mems: Vec<Vec<f32>> = (0..replica_count).map(|_| vec![0.0f32; Tape::<NODES>::memory_len(&cfg)]).collect();
    let mut lmems: Vec<Vec<f32>> = (0..replica_count).map(|_| vec![0.0f32; loss_len]).collect();
    let mut gmems: Vec<Vec<PlanBuf>> = (0..replica_count).map(|_| vec![PlanBuf::default(); grad_plan_len()]).collect();
    let mut replicas = Vec::with_capacity(replica_count);
    for ((mem, lmem), gmem) in mems.iter_mut().zip(lmems.iter_mut()).zip(gmems.iter_mut()) {
        let mut tape = Tape::<NODES>::new(&cfg, mem).map_err(|e| anyhow!("tape: {e:?}"))?;
        tape.set_grad_plan(Some(gmem));
        if replica_count == 1 {
            tape.set_executor(&pool);
        }
        let built = build(o, &mut tape)?;
        if let Some(p) = &o.init {
            weights::load(p, registry(&built), &mut tape).with_context(|| format!("--init {}", p.display()))?;
        }
        let losses = Losses::new(&lcfg, lmem).map_err(|e| anyhow!("losses: {e:?}"))?;
        replicas.push(Replica { tape, losses, batch: Batch::new(h, w), built });
    }
    let mut trainer = Trainer::new(replicas, &pool, o.batch)?;
    let acfg = adam_config(o)?;
    let mut amem = vec![0.0f32; Adam::memory_len(&acfg)];

    let settings = o.settings();
    let (start, mut adam) = match &o.resume {
        None => (0, Adam::new(&acfg, &mut amem).map_err(|e| anyhow!("Adam: {e:?}"))?),
        Some(p) => {
            let st = checkpoint::read_state(p, &settings, plan.param_len)?;
            let main = trainer.main();
            weights::load(p, registry(&main.built), &mut main.tape)?;
            trainer.sync_weights();
            if st.step > o.steps {
                bail!("{}: checkpoint is at step {}, beyond --steps {}", p.display(), st.step, o.steps);
            }
            amem[..plan.param_len].copy_from_slice(&st.m);
            amem[plan.param_len..2 * plan.param_len].copy_from_slice(&st.v);
            (st.step, Adam::resume(&acfg, &mut amem, st.adam_steps).map_err(|e| anyhow!("Adam: {e:?}"))?)
        }
    };
    let mut log = Log::open(o.log.as_deref(), o.resume.is_some())?;
    let aug = Augment { enabled: o.augments(), photometric: o.photometric };
    let mut report = Report { start_step: start, scratch_len: cfg.scratch_len, replicas: replica_count, ..Report::default() };
    report.losses.reserve((o.steps - start) as usize);
    report.step_seconds.reserve((o.steps - start) as usize);
    let metric = match o.net {
        NetKind::Flow => "epe",
        NetKind::Depth => "abs_rel",
    };

    let validate = |r: &mut Replica<'_>, step: u64, report: &mut Report, log: &mut Log| -> Result<()> {
        let Some(v) = &val else { return Ok(()) };
        let t0 = Instant::now();
        let mut sum = 0.0;
        for &k in &val_idx {
            fill(v, k, need, &mut r.batch)?;
            sum += r.built.validate(&mut r.tape, &mut r.batch, h, w)?.0;
        }
        let m = sum / val_idx.len() as f64;
        report.val.push((step, m));
        log.line(serde_json::json!({"step": step, "val": metric, "value": m, "samples": val_idx.len(), "seconds": t0.elapsed().as_secs_f64()}))?;
        if o.verbose {
            eprintln!("ovo pretrain: step {step}: validation {metric} {m:.4} ({} samples)", val_idx.len());
        }
        Ok(())
    };

    if start == 0 {
        validate(trainer.main(), 0, &mut report, &mut log)?;
    }
    let mut samples = Vec::with_capacity(o.batch);
    let cx = StepContext { seed: o.seed, fixed_sample: o.fixed_sample, width: w, height: h, need, augment: aug, train: &train, warm_start: o.warm_start, warm_start_backward: o.warm_start_backward, targets: target_set.as_ref() };
    let t_train = Instant::now();
    for step in start..o.steps {
        let t0 = Instant::now();
        adam.set_lr(o.lr_schedule.lr(o.lr, step, o.steps));
        pool.set_alone(o.thread_schedule.alone_at(step as usize));
        let l = match trainer.step(&cx, &mut adam, step, &mut samples) {
            Ok(l) => l,
            Err(StepFailure::Other(e)) => return Err(e.context(format!("step {step}"))),
            Err(StepFailure::NonFinite { sample, what }) => {
                let main = trainer.main();
                let p = save_checkpoint(o, &main.built, &main.tape, &adam, step)?;
                bail!(
                    "step {step} (sample {sample}): {what}; stopped before updating the weights. The last good state (step {step}) is saved in {} (resume with --resume {0} after lowering --lr)",
                    p.display()
                );
            }
        };
        let dt = t0.elapsed().as_secs_f64();
        report.losses.push(l);
        report.step_seconds.push(dt);
        report.scratch_used = report.scratch_used.max(trainer.main().tape.scratch_high_water());
        let s = step + 1;
        let line = if o.batch == 1 {
            serde_json::json!({"step": s, "sample": samples[0], "loss": l.total, "main": l.main, "aux": l.aux, "seconds": dt})
        } else {
            serde_json::json!({"step": s, "samples": samples, "loss": l.total, "main": l.main, "aux": l.aux, "seconds": dt})
        };
        log.line(line)?;
        if o.verbose && (s % 10 == 0 || s == o.steps) {
            eprintln!("ovo pretrain: step {s}/{}: loss {:.4} (main {:.4}, aux {:.4}), {:.2} s/step", o.steps, l.total, l.main, l.aux, dt);
        }
        if o.checkpoint_every > 0 && s % o.checkpoint_every == 0 && s < o.steps {
            let main = trainer.main();
            save_checkpoint(o, &main.built, &main.tape, &adam, s)?;
        }
        if o.val_every > 0 && s % o.val_every == 0 && s < o.steps {
            validate(trainer.main(), s, &mut report, &mut log)?;
        }
    }
    pool.set_alone(false);
    let ran = o.steps - start;
    if ran > 0 {
        report.seconds_per_step = t_train.elapsed().as_secs_f64() / ran as f64;
        validate(trainer.main(), o.steps, &mut report, &mut log)?;
    }
    let main = trainer.main();
    save_checkpoint(o, &main.built, &main.tape, &adam, o.steps)?;
    let md = [("format", "pytorch state_dict"), ("net", o.net.name()), ("producer", "ovo pretrain")];
    let steps = o.steps.to_string();
    let mut md: Vec<(&str, &str)> = md.to_vec();
    md.push(("step", &steps));
    weights::save(&o.out, registry(&main.built), &main.tape, &md)?;
    if o.verbose {
        eprintln!("ovo pretrain: wrote {} and checkpoint {}", o.out.display(), o.checkpoint_path().display());
    }
    Ok(report)
}
