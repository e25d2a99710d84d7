//! `ovo pretrain`: pretraining of FlowNet or DepthNet, supervised on
//! sequences with ground truth or self-supervised on any video (see
//! `ovo::pretrain` and docs/pretrain.md).

use std::path::PathBuf;

use clap::Parser;

use crate::pretrain::{self, NetKind, Options};

#[derive(Parser, Debug)]
#[command(name = "ovo pretrain", bin_name = "ovo pretrain", about = "Pretrain FlowNet or DepthNet: supervised on sequences with ground-truth flow / depth (ovo-synth output), or self-supervised on any sequence ovo run reads (the online loss, with targets from the odometry's own geometry)")]
struct Args {
    /// Training sequence folder (repeatable): supervised, ovo-synth output with gt flow (flow) or gt depth (depth); self-supervised, any sequence ovo run reads (no ground truth used).
    #[arg(long)]
    data: Vec<PathBuf>,
    /// supervised (ground truth) or self-supervised (the online loss of the paper against the odometry's targets: the sparse tracker's poses and the depth filter's MAP depth; no augmentation)
    #[arg(long, value_parser = ["supervised", "self-supervised"], default_value = "supervised")]
    objective: String,
    /// Self-supervised: train on the samples of this folder (written by --export-targets) instead of running the odometry over --data.
    #[arg(long)]
    targets: Option<PathBuf>,
    /// Self-supervised: write the samples to this folder (targets.json + .npy), for tools/pretrain_torch.py or a later --targets; with --steps 0 nothing is trained.
    #[arg(long)]
    export_targets: Option<PathBuf>,
    /// Self-supervised: DepthNet weights for the odometry's keyframe priors (default: --init when training DepthNet, else the shipped depthnet-street.safetensors).
    #[arg(long)]
    prior_depth_weights: Option<PathBuf>,
    /// Which network: flow or depth.
    #[arg(long, value_parser = ["flow", "depth"])]
    net: String,
    /// Final weights file (safetensors, PyTorch state_dict names); not needed with --steps 0 --export-targets.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Total training steps (a resumed run continues up to this count; 0 only with --export-targets).
    #[arg(long, default_value_t = 1000)]
    steps: u64,
    /// Adam learning rate.
    #[arg(long, default_value_t = 1e-4)]
    lr: f32,
    #[command(flatten)]
    shape: super::NetShapeArgs,
    /// Seed of the initial weights, the sampling and the augmentation.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Start from these weights (fresh optimiser, step 0) instead of a seeded initialisation.
    #[arg(long)]
    init: Option<PathBuf>,
    /// Continue from a checkpoint (OUT.ckpt.safetensors of an earlier run with the same settings).
    #[arg(long)]
    resume: Option<PathBuf>,
    /// Write the checkpoint OUT.ckpt.safetensors every N steps (0: only at the end).
    #[arg(long, default_value_t = 0)]
    checkpoint_every: u64,
    /// Held-out validation sequence (repeatable): EPE (flow) or abs_rel (depth).
    #[arg(long)]
    val: Vec<PathBuf>,
    /// Validate every N steps (0: only at the start and the end).
    #[arg(long, default_value_t = 100)]
    val_every: u64,
    /// Use at most N validation samples, evenly spread (0: all).
    #[arg(long, default_value_t = 0)]
    val_samples: usize,
    /// JSON-lines log (appended to when resuming).
    #[arg(long)]
    log: Option<PathBuf>,
    /// Turn augmentation (jitter, flip) off.
    #[arg(long)]
    no_augment: bool,
    /// Train on this one sample every step (overfitting check).
    #[arg(long)]
    overfit: Option<usize>,
    /// FlowNet: also train and validate on every pair reversed (frame i ->
    /// i-1), with the backward flow ovo-synth writes; the odometry runs the
    /// network both ways for its forward-backward check.
    #[arg(long)]
    backward_pairs: bool,
    /// FlowNet: also pairs 2..=K frames apart (ground truth chained from the
    /// one-frame flows), as the odometry's keyframe pairs are.
    #[arg(long, default_value_t = 1)]
    max_gap: usize,
    /// FlowNet: start each forward pair k -> k+g from the warm start the
    /// odometry gives it (the perturbed ground truth of k -> k+g-1; 1 in 5
    /// cold), so the GRU learns to refine a guess. Reversed pairs start
    /// cold, as the odometry's F(t,k) does.
    #[arg(long)]
    warm_start: bool,
    /// FlowNet, with --warm-start: reversed pairs too, from the forward
    /// truth splatted (as `ovo run --backward-warm-start`; measured to
    /// defeat the forward-backward check, docs/pretrain.md).
    #[arg(long)]
    warm_start_backward: bool,
    /// FlowNet: photometric augmentation on top of the jitter and flip
    /// (gamma, colour gains, blur; per image exposure and noise).
    #[arg(long)]
    augment_photometric: bool,
    /// Learning-rate schedule: constant, or one-cycle (RAFT's: up from
    /// lr/25 over the first 5% of the steps, then linearly down).
    #[arg(long, value_parser = ["constant", "one-cycle"], default_value = "constant")]
    lr_schedule: String,
    /// Samples a step, their gradients averaged (changes the result; recorded
    /// in the checkpoint).
    #[arg(long, default_value_t = 1)]
    batch: usize,
    /// Threads (default: `OVO_THREADS` or the machine's cores): network replicas for a batch,
    /// else kernel workers. Never changes a bit of the result.
    #[arg(long)]
    threads: Option<usize>,
    /// No progress on stderr.
    #[arg(long)]
    quiet: bool,
}

/// Parses `args` (`args[0]` is `pretrain`) and runs the training.
pub fn run(args: &[String]) -> anyhow::Result<()> {
    let Some(a) = super::parse_args::<Args>(args)? else { return Ok(()) };
    let net = if a.net == "flow" { NetKind::Flow } else { NetKind::Depth };
    let (height, width) = pretrain::parse_size(&a.shape.size)?;
    let export_only = a.steps == 0 && a.export_targets.is_some();
    let out = match (a.out.clone(), export_only) {
        (Some(p), _) => p,
        (None, true) => PathBuf::from("unused.safetensors"),
        (None, false) => anyhow::bail!("--out is required (the final weights file)"),
    };
    let mut o = Options::new(a.data, net, out);
    o.steps = a.steps;
    o.lr = a.lr;
    o.height = height;
    o.width = width;
    o.iters = a.shape.iters;
    o.width_mult = a.shape.width;
    o.seed = a.seed;
    o.init = a.init;
    o.resume = a.resume;
    o.checkpoint_every = a.checkpoint_every;
    o.val = a.val;
    o.val_every = a.val_every;
    o.val_samples = a.val_samples;
    o.log = a.log;
    o.augment = !a.no_augment;
    o.fixed_sample = a.overfit;
    o.backward_pairs = a.backward_pairs;
    o.max_gap = a.max_gap;
    o.warm_start = a.warm_start;
    o.warm_start_backward = a.warm_start_backward;
    o.photometric = a.augment_photometric;
    o.lr_schedule = if a.lr_schedule == "one-cycle" { pretrain::LrSchedule::OneCycle } else { pretrain::LrSchedule::Constant };
    o.verbose = !a.quiet;
    o.objective = if a.objective == "self-supervised" { pretrain::Objective::SelfSupervised } else { pretrain::Objective::Supervised };
    o.targets = a.targets;
    o.export_targets = a.export_targets;
    o.prior_depth = a.prior_depth_weights;
    o.batch = a.batch;
    o.threads = a.threads.unwrap_or_else(crate::pool::default_threads);
    let r = pretrain::run(&o)?;
    if export_only {
        println!("wrote the self-supervised samples to {} (--steps 0: nothing trained)", o.export_targets.as_ref().map(|p| p.display().to_string()).unwrap_or_default());
        return Ok(());
    }
    println!(
        "steps {}..{}: {:.3} s/step ({:.2} samples/s, batch {} on {} replica(s), {} thread(s)); final loss {:.4}; validation {}",
        r.start_step,
        o.steps,
        r.seconds_per_step,
        o.batch as f64 / r.seconds_per_step,
        o.batch,
        r.replicas,
        o.threads,
        r.losses.last().map_or(f32::NAN, |l| l.total),
        r.val.iter().map(|(s, v)| format!("{s}:{v:.4}")).collect::<Vec<_>>().join(" ")
    );
    Ok(())
}
