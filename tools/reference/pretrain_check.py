#!/usr/bin/env python3
"""Checks that tools/pretrain_torch.py trains what `ovo pretrain` trains and
writes weights ovo loads.

    venv/bin/python tools/reference/pretrain_check.py all
    venv/bin/python tools/reference/pretrain_check.py equivalence|distributed|roundtrip|inputs
    # --ovo / --ovo-synth: the binaries (default target/release/...), --keep DIR

Each check prints what it compares and the numbers; the script exits 1 if
any check fails. The binaries are copied to a temporary folder first (they
may be rebuilt while this runs). Every case is tiny (64x64, FlowNet 2 GRU
iterations, DepthNet width 0.25, a 4-frame ovo-synth street sequence):

  equivalence: from the same seeded init (models.seeded_flownet /
      seeded_depthnet, float32), one `ovo pretrain --steps 1 --overfit 0
      --no-augment` step against pretrain_torch.py in float64 on sample 0:
      the step-1 loss (|ovo - torch| / |torch| <= 1e-4) and the weights
      after one Adam step, in units of the step (max |w_torch - w_init| =
      lr): within 1e-2 of it on every element but the few whose Adam step
      float32 cannot decide (compare_step says which and why), which must
      be <= 1e-4 of the elements. Per network, supervised and (with
      `ovo pretrain --export-targets` on a 64x192 sequence) self-supervised.
      Also 3 drawn steps (no --overfit) on a TUM-layout sequence: the same
      sample indices as ovo and losses within 1e-4.
  distributed: `torchrun --nproc_per_node 2` (gloo, CPU), 3 steps, global
      batch 2, against one process with batch 2: the weights agree within
      1e-3 of the size of the update (float32).
  roundtrip: weights written by pretrain_torch.py load in `ovo run`
      (strict: an extra or a missing tensor is refused), and the first
      keyframe's DepthNet depth and Sigma and FlowNet's Gamma that `ovo run
      --keyframe-depths` writes match PyTorch (float64) within
      check_ovo_weights.py's 1e-4 (max |ovo - torch| / max |torch|).
  inputs: bad input gives a clear error (wrong --size, missing folder,
      missing targets.json, a batch the processes do not divide).
"""

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time

import numpy as np
import torch

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(os.path.dirname(HERE))
sys.path.insert(0, HERE)
sys.path.insert(0, os.path.dirname(HERE))
import models  # noqa: E402
import pretrain_torch as pt  # noqa: E402

SIZE = (64, 64)  # FlowNet's smallest: its 4th correlation level is then 1x1 px
SS_SIZE = (64, 192)  # self-supervised: the smallest where ovo's odometry measures a frame
ITERS = 2
WIDTH = 0.25
LOSS_TOL = 1e-4
STEP_TOL = 1e-2
# float32-sized perturbation of the weights (about float32's rounding after
# the networks' depth of accumulation, 8 ulps) and how many draws.
PERTURB, PERTURB_DRAWS = 1e-6, 8
DIST_TOL = 1e-3
FORWARD_TOL = 1e-4  # check_ovo_weights.py's


class Failure(Exception):
    pass


def sh(cmd, ok=True, env=None, timeout=300):
    r = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=timeout)
    if ok and r.returncode != 0:
        raise Failure(f"command failed ({r.returncode}): {' '.join(cmd)}\n{r.stderr.strip()[-2000:]}")
    return r


class Setup:
    """Temp folder with the copied binaries, a tiny sequence and seeded inits."""

    def __init__(self, args):
        self.dir = args.keep or tempfile.mkdtemp(prefix="ovo-pretrain-check-")
        os.makedirs(self.dir, exist_ok=True)
        self.ovo = self._copy(args.ovo, "ovo")
        self.synth = self._copy(args.ovo_synth, "ovo-synth")
        self.seq = self.path("street64")
        if not os.path.isdir(self.seq):
            sh([self.synth, "--domain", "street", "--frames", "4", "--seed", "1", "--format", "kitti", "--out", self.seq,
                "--size", f"{SIZE[0]}x{SIZE[1]}", "--supersampling", "1"])
        self.init = {"flow": self.path("flow_init.safetensors"), "depth": self.path("depth_init.safetensors")}
        models.save_safetensors(models.weights_dict(models.seeded_flownet()), self.init["flow"], {})
        models.save_safetensors(models.weights_dict(models.seeded_depthnet(WIDTH)), self.init["depth"], {})
        self.help = sh([self.ovo, "pretrain", "--help"]).stdout
        # The copied ovo looks its shipped weights up here (not beside itself).
        self.env = dict(os.environ, OVO_WEIGHTS=os.path.join(ROOT, "fixtures", "weights"))

    def _copy(self, src, name):
        if not os.path.isfile(src):
            raise Failure(f"{src}: missing (cargo build --release -p ovo -p ovo-tools, or pass --ovo/--ovo-synth)")
        dst = os.path.join(self.dir, name)
        shutil.copy2(src, dst)
        return dst

    def path(self, *p):
        return os.path.join(self.dir, *p)

    def net_flags(self, net):
        return ["--iters", str(ITERS)] if net == "flow" else ["--width", str(WIDTH)]


def size_arg(size=SIZE):
    return f"{size[0]}x{size[1]}"


def torch_args(net, data, out, extra=(), size=SIZE):
    a = ["--net", net, "--size", size_arg(size), "--out", out, "--quiet"]
    for d in data:
        a += ["--data", d]
    a += ["--iters", str(ITERS)] if net == "flow" else ["--width", str(WIDTH)]
    return a + list(extra)


def read_log(path):
    with open(path) as fh:
        return [json.loads(l) for l in fh if l.strip()]


def step_records(path):
    return [r for r in read_log(path) if "loss" in r and "val" not in r]


def weights_of(model):
    """Every tensor of the weights file, at the model's precision (float64
    here: weights_dict would round to float32)."""
    out = {n: p.detach().double() for n, p in model.named_parameters()}
    out.update({n: b.detach().double() for n, b in model.named_buffers() if not n.endswith("num_batches_tracked")})
    return out


def load64(path):
    from safetensors.torch import load_file

    return {k: v.double() for k, v in load_file(path).items()}


def compare_step(label, w_ovo, w64, sens, w_init, g64, zero):
    """ovo's weights after one Adam step against PyTorch float64's, in units
    of the step max |w64 - w_init| (= lr: Adam's first step is
    lr * g / (|g| + eps) per element).

    That per-element map turns a float32 gradient error into a step error
    of up to 2 lr (a sign flip) wherever float32 cannot resolve the sign or
    the size of g against eps, so no float32 engine meets a bound on every
    element (PyTorch float32 flips the same elements as ovo: measured). So
    ovo must be within STEP_TOL of the step on every element except where
    float32 cannot decide the step, and those exceptions must be few:
      (a) the parameters whose exact gradient is 0 (models.zero_gradient_params:
          fnet's biases before an instance norm; float64 leaves ~1e-17 there);
      (b) 0 < |g64| < 10 eps: Adam's slope lr eps / (|g| + eps)^2 turns the
          ~1e-8 float32 gradient error there into up to ~1e-2 lr and more;
      (c) where the float64 step itself moves by > STEP_TOL under float32-
          sized perturbations (`sens`: PyTorch float32, and float64 with the
          weights perturbed by PERTURB relative noise): a ReLU input or
          another kink within float32 rounding of its switch point, whose
          flip moves these gradients (measured: one such flip reverses 5
          cnet weight gradients of the self-supervised FlowNet case at once;
          fnet's gradients carry ~2e-3 relative float32 error).
    Elements of (b) and (c) where ovo is off: <= 1e-4 of all (isolated, so
    they cannot hide a wrong gradient of a whole tensor)."""
    if set(w_ovo) != set(w64):
        raise Failure(f"{label}: ovo's weights have other tensors: {sorted(set(w_ovo) ^ set(w64))[:5]}")
    step = max((w64[k] - w_init[k]).abs().max().item() for k in w64)
    raw, clean, n_all = 0.0, 0.0, 0
    off = {"a": 0, "b": 0, "c": 0, "none": 0}
    unexplained = []
    for k in w64:
        d = (w_ovo[k] - w64[k]).abs()
        raw = max(raw, d.max().item())
        n_all += d.numel()
        if k not in g64:  # BN running statistics: frozen, must not move
            if not torch.equal(w_ovo[k], w_init[k]):
                raise Failure(f"{label}: ovo changed the frozen buffer {k}")
            continue
        bad = d > STEP_TOL * step
        if k in zero:
            off["a"] += int(bad.sum())
            continue
        g = g64[k].abs()
        b = (g > 0) & (g < 10 * pt.ADAM_EPS)
        c = ~b & sens[k]
        off["b"] += int((bad & b).sum())
        off["c"] += int((bad & c).sum())
        n = int((bad & ~b & ~c).sum())
        off["none"] += n
        if n:
            unexplained.append(k)
        well = g >= 100 * pt.ADAM_EPS
        if well.any():
            clean = max(clean, d[well].max().item())
    n_off = sum(off.values())
    print(f"  {label}: step max|w64 - w_init| = {step:.3e}; max|w_ovo - w64| = {raw / step:.2e} of the step over all "
          f"{n_all:,} elements, {clean / step:.2e} over those with |g| >= 100 eps; off by > {STEP_TOL:g} of the step: "
          f"{n_off} = (a) {off['a']} zero-gradient params + (b) {off['b']} with 0 < |g| < 10 eps + (c) {off['c']} of the "
          f"{sum(int(v.sum()) for k, v in sens.items() if k not in zero)} that float32-sized perturbations move as much + {off['none']} unexplained")
    if off["none"] or off["b"] + off["c"] > 1e-4 * n_all:
        raise Failure(f"{label}: ovo's step differs from float64's by > {STEP_TOL:g} of the step at {off['none']} elements "
                      f"float32 rounding does not explain (in {unexplained[:5]}), or at too many that it does "
                      f"({off['b'] + off['c']} > 1e-4 of {n_all:,})")
    return raw / step


def perturbed_steps(net, objective, data, size, init, g64, a_lr):
    """Per parameter, where Adam's first step (lr * g / (|g| + eps)) moves
    by > STEP_TOL * lr when the float64 gradient is recomputed with every
    weight multiplied by 1 + PERTURB * U(-1, 1): the elements whose step a
    float32 engine's rounding can decide."""
    from safetensors.torch import load_file

    d = pt.SupervisedData(data, net, size) if objective == "supervised" else pt.TargetsData(data, net, size)
    rng = (pt.SUPERVISED_MIN_DEPTH, pt.SUPERVISED_MAX_DEPTH) if objective == "supervised" else d.range
    step = lambda g: a_lr * g / (g.abs() + pt.ADAM_EPS)
    out = {k: torch.zeros_like(v, dtype=torch.bool) for k, v in g64.items()}
    like = torch.zeros((), dtype=torch.float64)
    sample = d.sample(0)
    for draw in range(PERTURB_DRAWS):
        m = models.FlowNet(**models.FLOWNET_DEFAULT) if net == "flow" else models.DepthNet(WIDTH)
        m = models.load_weights(m, load_file(init)).double()
        gen = torch.Generator().manual_seed(1000 + draw)
        with torch.no_grad():
            for p in m.parameters():
                p.mul_(1.0 + PERTURB * (2.0 * torch.rand(p.shape, generator=gen, dtype=torch.float64) - 1.0))
        total, _ = pt.sample_loss(net, objective, m, sample, ITERS, rng, like)
        total.backward()
        for n, p in m.named_parameters():
            g = p.grad if p.grad is not None else torch.zeros_like(p)
            out[n] |= (step(g) - step(g64[n])).abs() > STEP_TOL * a_lr
    return out


def one_step(s, net, objective, data, tag, size=SIZE):
    """ovo's and PyTorch's (float64) first step from the same init."""
    o_out, o_log = s.path(f"{tag}_ovo.safetensors"), s.path(f"{tag}_ovo.jsonl")
    cmd = [s.ovo, "pretrain", "--net", net, "--size", size_arg(size), "--steps", "1", "--overfit", "0", "--no-augment",
           "--init", s.init[net], "--out", o_out, "--log", o_log, "--quiet"] + s.net_flags(net)
    if objective == "supervised":
        for d in data:
            cmd += ["--data", d]
    else:
        cmd += ["--objective", "self-supervised"]
        for d in data:
            cmd += ["--targets", d]
    t0 = time.time()
    sh(cmd)
    t_ovo = time.time() - t0
    rec = step_records(o_log)
    if not rec or rec[0].get("step") != 1:
        raise Failure(f"{o_log}: no step-1 record")
    ovo_loss = rec[0]["loss"]
    extra = ["--objective", objective, "--steps", "1", "--overfit", "0", "--init", s.init[net]]
    t0 = time.time()
    model, recs = pt.run(pt.parser().parse_args(torch_args(net, data, s.path(f"{tag}_torch.safetensors"), extra + ["--float64"], size)))
    t_torch = time.time() - t0
    model32, _ = pt.run(pt.parser().parse_args(torch_args(net, data, s.path(f"{tag}_torch32.safetensors"), extra, size)))
    # After one step the float64 gradient is still in .grad (zeroed only at the next step).
    g64 = {n: p.grad.detach().double() for n, p in model.named_parameters() if p.grad is not None}
    g64.update({n: torch.zeros_like(p, dtype=torch.float64) for n, p in model.named_parameters() if p.grad is None})
    zero = set(models.zero_gradient_params(model))
    tl = recs[0]["loss"]
    rel = abs(ovo_loss - tl) / abs(tl)
    terms = {k: v for k, v in recs[0].items() if k not in ("step", "samples", "seconds", "loss")}
    if objective == "self-supervised":
        # ovo logs main = photometric / depth NLL, aux = the rest unweighted
        # (flow: L1 + smoothness; depth: smoothness).
        terms = {"main": terms.get("photometric", terms.get("depth_nll")),
                 "aux": terms["flow_l1"] + terms["flow_smoothness"] if net == "flow" else terms["depth_smoothness"]}
    shown = ", ".join(f"{k} ovo {rec[0][k]:.7g} torch {v:.7g}" for k, v in terms.items() if k in rec[0])
    print(f"  {net} {objective}: step-1 loss ovo {ovo_loss:.8g} (float32) vs torch {tl:.10g} (float64): "
          f"rel err {rel:.2e} (tolerance {LOSS_TOL:g}); {shown}; ovo {t_ovo:.1f} s, torch {t_torch:.1f} s")
    if not rel <= LOSS_TOL:
        raise Failure(f"{net} {objective}: step-1 loss differs by {rel:.2e}")
    w64, w_init = weights_of(model), load64(s.init[net])
    step = max((w64[k] - w_init[k]).abs().max().item() for k in w64)
    sens = {k: (v - w64[k]).abs() > STEP_TOL * step for k, v in weights_of(model32).items()}
    t0 = time.time()
    for k, v in perturbed_steps(net, objective, data, size, s.init[net], g64, a_lr=step).items():
        sens[k] |= v
    print(f"  {net} {objective}: {PERTURB_DRAWS} perturbed float64 gradients in {time.time() - t0:.1f} s")
    compare_step(f"{net} {objective}", load64(o_out), w64, sens, w_init, g64, zero)


def sampling(s):
    """Drawn samples (no --overfit) on a TUM-layout sequence: the same
    indices as ovo (its Pcg32 stream) and the same losses step after step."""
    tum = s.path("indoor64_tum")
    if not os.path.isdir(tum):
        sh([s.synth, "--domain", "indoor", "--frames", "4", "--seed", "2", "--format", "tum", "--out", tum,
            "--size", size_arg(), "--supersampling", "1"])
    for net in ("flow", "depth"):
        log = s.path(f"smp_{net}_ovo.jsonl")
        sh([s.ovo, "pretrain", "--net", net, "--data", tum, "--size", size_arg(), "--steps", "3", "--seed", "4", "--no-augment",
            "--init", s.init[net], "--out", s.path(f"smp_{net}_ovo.safetensors"), "--log", log, "--quiet"] + s.net_flags(net))
        ovo = step_records(log)
        _, recs = pt.run(pt.parser().parse_args(torch_args(net, [tum], s.path(f"smp_{net}_torch.safetensors"),
                                                           ["--steps", "3", "--seed", "4", "--float64", "--init", s.init[net]])))
        same = [r["sample"] for r in ovo] == [r["samples"][0] for r in recs]
        rel = max(abs(o["loss"] - t["loss"]) / abs(t["loss"]) for o, t in zip(ovo, recs))
        print(f"  {net} supervised, TUM layout, 3 drawn steps (--seed 4): samples ovo {[r['sample'] for r in ovo]} torch "
              f"{[r['samples'][0] for r in recs]}; max loss rel err {rel:.2e} (tolerance {LOSS_TOL:g})")
        if not same or len(ovo) != 3 or not rel <= LOSS_TOL:
            raise Failure(f"{net}: drawn samples or losses differ from ovo's")


def write_gt_targets(s, folder):
    """A targets folder (targets.json format) from the sequence's ground
    truth, for the torch side's format smoke test."""
    os.makedirs(folder, exist_ok=True)
    data = pt.SupervisedData([s.seq], "flow", SIZE)
    samples = []
    for k in range(len(data)):
        f = data.sample(k)
        _, i = data.samples[k]
        d = pt.read_depth(data.sequences[0].depths[i], 256.0)
        ok = (d >= 0.1) & (d <= 100.0)
        arrays = {"image_k": f["img1"], "image_t": f["img2"], "flow": f["flow"], "flow_mask": f["valid"],
                  "inv_depth": np.where(ok, 1.0 / np.where(ok, d, 1.0), 0.0).astype(np.float32),
                  "depth_mask": ok.astype(np.float32)}
        rec = {"sequence": "street64", "keyframe": i, "frame": i + 1, "pose": [1.0, 0, 0, 0, 0, 1.0, 0, 0, 0, 0, 1.0, 0]}
        for name, arr in arrays.items():
            rec[name] = f"{k:06d}.{name}.npy"
            np.save(os.path.join(folder, rec[name]), arr.astype(np.float32))
        samples.append(rec)
    doc = {"format": pt.TARGETS_FORMAT, "height": SIZE[0], "width": SIZE[1], "min_depth": 0.1, "max_depth": 100.0,
           "camera": [50.0, 50.0, 31.5, 31.5], "samples": samples}
    with open(os.path.join(folder, "targets.json"), "w") as fh:
        json.dump(doc, fh)


def check_equivalence(s):
    print("equivalence: one ovo pretrain step (float32) vs pretrain_torch.py (float64), same init, sample 0")
    for net in ("flow", "depth"):
        one_step(s, net, "supervised", [s.seq], f"eq_{net}")
    sampling(s)
    gt_t = s.path("gt_targets")
    write_gt_targets(s, gt_t)
    for net in ("flow", "depth"):
        a = pt.parser().parse_args(torch_args(net, [gt_t], s.path(f"ss_{net}_torch.safetensors"),
                                              ["--objective", "self-supervised", "--steps", "1", "--float64",
                                               "--init", s.init[net]]))
        _, recs = pt.run(a)
        terms = {k: v for k, v in recs[0].items() if k not in ("step", "samples", "seconds")}
        if not all(np.isfinite(list(terms.values()))):
            raise Failure(f"self-supervised {net} smoke test: non-finite loss {terms}")
        print(f"  {net} self-supervised, torch side only (format smoke test on ground-truth targets): "
              + ", ".join(f"{k} {v:.6g}" for k, v in terms.items()))
    if "--objective" not in s.help or "--export-targets" not in s.help:
        print("  SKIPPED self-supervised equivalence: `ovo pretrain --help` lists no --objective / --export-targets yet")
        return
    # The odometry (sparse tracker) measures no frame at 64x64; at 64x192 it
    # measures the last frame of 8. Its DepthNet priors: the shipped weights.
    seq = s.path("street64x192")
    if not os.path.isdir(seq):
        sh([s.synth, "--domain", "street", "--frames", "8", "--seed", "1", "--format", "kitti", "--out", seq,
            "--size", size_arg(SS_SIZE), "--supersampling", "1"])
    t = s.path("ovo_targets")
    shutil.rmtree(t, ignore_errors=True)
    sh([s.ovo, "pretrain", "--net", "flow", "--objective", "self-supervised", "--data", seq, "--size", size_arg(SS_SIZE),
        "--iters", str(ITERS), "--steps", "1", "--export-targets", t, "--out", s.path("export.safetensors"), "--quiet"],
       env=s.env)
    n = len(json.load(open(os.path.join(t, "targets.json")))["samples"])
    if n == 0:
        raise Failure(f"{t}: ovo exported no self-supervised sample")
    print(f"  ovo pretrain --export-targets: {n} sample(s) from an 8-frame {size_arg(SS_SIZE)} sequence")
    for net in ("flow", "depth"):
        one_step(s, net, "self-supervised", [t], f"ss_{net}", SS_SIZE)


def torchrun():
    exe = os.path.join(os.path.dirname(sys.executable), "torchrun")
    return [exe] if os.path.isfile(exe) else [sys.executable, "-m", "torch.distributed.run"]


def check_distributed(s):
    print("distributed: torchrun --nproc_per_node 2 (gloo, CPU) vs one process, global batch 2, 3 steps, float32")
    script = os.path.join(os.path.dirname(HERE), "pretrain_torch.py")
    # One thread per process in both runs, so that each sample's kernels
    # reduce in the same order.
    env = dict(os.environ, OMP_NUM_THREADS="1")
    t_all = time.time()
    for net in ("flow", "depth"):
        common = ["--steps", "3", "--batch", "2", "--seed", "3", "--init", s.init[net]]
        one, two = s.path(f"d1_{net}.safetensors"), s.path(f"d2_{net}.safetensors")
        t0 = time.time()
        sh([sys.executable, script] + torch_args(net, [s.seq], one, common + ["--log", one + ".jsonl"]), env=env)
        t1 = time.time()
        sh(torchrun() + ["--standalone", "--nproc_per_node", "2", script]
           + torch_args(net, [s.seq], two, common + ["--log-file", two + ".jsonl"]), env=env)
        t2 = time.time()
        w1, w2, w0 = load64(one), load64(two), load64(s.init[net])
        step = max((w1[k] - w0[k]).abs().max().item() for k in w1)
        diff = max((w1[k] - w2[k]).abs().max().item() for k in w1)
        l1 = [r["loss"] for r in read_log(one + ".jsonl")]
        l2 = [r["loss"] for r in read_log(two + ".jsonl")]
        samples = [r["samples"] for r in read_log(one + ".jsonl")]
        ldiff = max(abs(a - b) / abs(a) for a, b in zip(l1, l2))
        print(f"  {net}: samples per step {samples}; losses 1 process {[f'{v:.6f}' for v in l1]}, 2 processes "
              f"{[f'{v:.6f}' for v in l2]} (max rel diff {ldiff:.1e}); update size max|w - w_init| {step:.3e}, "
              f"max|w_2proc - w_1proc| {diff:.3e} ({diff / step:.1e} of it, tolerance {DIST_TOL:g}); "
              f"1 process {t1 - t0:.1f} s, torchrun {t2 - t1:.1f} s")
        if set(w1) != set(w2) or diff > DIST_TOL * step or ldiff > 1e-5:
            raise Failure(f"{net}: 2 processes differ from 1 by {diff / step:.1e} of the update")
    print(f"  distributed check took {time.time() - t_all:.1f} s")


def check_roundtrip(s):
    print("roundtrip: pretrain_torch.py weights in `ovo run` (strict load) and its outputs vs PyTorch float64")
    w = {}
    for net in ("flow", "depth"):
        w[net] = s.path(f"rt_{net}.safetensors")
        sh([sys.executable, os.path.join(os.path.dirname(HERE), "pretrain_torch.py")]
           + torch_args(net, [s.seq], w[net], ["--steps", "2", "--seed", "5"]))
        from safetensors import safe_open

        with safe_open(w[net], "pt") as f:
            names = set(f.keys())
            dtypes = {f.get_slice(k).get_dtype() for k in names}
        ref = models.FlowNet(**models.FLOWNET_DEFAULT) if net == "flow" else models.DepthNet(WIDTH)
        want = models.weights_dict(ref)
        shapes_ok = all(tuple(load64(w[net])[k].shape) == tuple(v.shape) for k, v in want.items() if k in names)
        print(f"  {net}: {len(names)} tensors, dtypes {sorted(dtypes)}, names = weights_dict's: {names == set(want)}, shapes ok: {shapes_ok}")
        if names != set(want) or dtypes != {"F32"} or not shapes_ok:
            raise Failure(f"{w[net]}: not exactly weights_dict's tensors in float32")
    kd = s.path("rt_keyframes")
    shutil.rmtree(kd, ignore_errors=True)
    base = [s.ovo, "run", "--sequence", s.seq, "--flow", "net", "--depth", "net", "--size", size_arg(), "--iters", str(ITERS),
            "--depth-width", str(WIDTH), "--adapt", "off", "--frames", "2", "--scene", "outdoor"]
    sh(base + ["--flow-weights", w["flow"], "--depth-weights", w["depth"], "--keyframe-depths", kd])
    print("  ovo run --flow-weights/--depth-weights: loaded and ran (exit 0)")
    # Strictness: one extra tensor, one missing tensor.
    from safetensors.torch import load_file

    t = load_file(w["depth"])
    extra, missing = s.path("rt_extra.safetensors"), s.path("rt_missing.safetensors")
    models.save_safetensors(dict(t, **{"decoder.99.bias": torch.zeros(1)}), extra, {})
    models.save_safetensors({k: v for k, v in t.items() if k != "sigma_head.bias"}, missing, {})
    for bad, why in ((extra, "unexpected tensor"), (missing, "missing")):
        r = sh(base + ["--flow-weights", w["flow"], "--depth-weights", bad], ok=False)
        if r.returncode == 0 or why not in r.stderr:
            raise Failure(f"ovo run accepted {bad} (expected an error saying `{why}`): {r.stderr.strip()[-300:]}")
        print(f"  strict: a weights file with one {'extra' if bad == extra else 'missing'} tensor is refused: "
              f"{r.stderr.strip().splitlines()[-1][:150]}")
    index = json.load(open(os.path.join(kd, "index.json")))
    k0, g = index["first_keyframe"], index["gamma_frame"]
    if k0 != 0 or g != 1:
        raise Failure(f"{kd}/index.json: first keyframe {k0}, Gamma of frame {g}; expected 0 and 1")
    img0 = torch.from_numpy(pt.read_rgb(os.path.join(s.seq, "image_2", "000000.png"))).double()[None]
    img1 = torch.from_numpy(pt.read_rgb(os.path.join(s.seq, "image_2", "000001.png"))).double()[None]
    flow = models.load_weights(models.FlowNet(**models.FLOWNET_DEFAULT).double(), load_file(w["flow"]))
    depth = models.load_weights(models.DepthNet(WIDTH, 0.1, 100.0).double(), load_file(w["depth"]))
    with torch.no_grad():
        # ovo feeds float32(image * 255); Gamma of F(k, t), cold start.
        fo = flow((img0.float() * 255.0).double(), (img1.float() * 255.0).double(), iters=ITERS)
        do = depth(img0)
    # ovo sanitises what it hands the depth filter: depth clamped to the
    # range, Sigma to [1e-6, 1e6] (core/src/vo/adapt.rs).
    refs = {"depth": do["depth"].clamp(0.1, 100.0), "sigma": do["sigma"].clamp(1e-6, 1e6), "gamma": fo["gamma"]}
    worst = 0.0
    for name, ref in refs.items():
        got = torch.from_numpy(np.load(os.path.join(kd, f"kf-000000.{name}.npy")).astype(np.float64))
        ref = ref.reshape(got.shape)
        err = ((got - ref).abs().max() / ref.abs().max()).item()
        worst = max(worst, err)
        print(f"  {name} (kf-000000.{name}.npy, {tuple(got.shape)}): max|ovo - torch| / max|torch| = {err:.2e} "
              f"(range {ref.min().item():.3g} .. {ref.max().item():.3g})")
    if not worst <= FORWARD_TOL:
        raise Failure(f"ovo's outputs with these weights differ from PyTorch by {worst:.2e} (tolerance {FORWARD_TOL:g})")


def check_inputs(s):
    print("inputs: bad input gives a clear error")
    script = os.path.join(os.path.dirname(HERE), "pretrain_torch.py")
    out = s.path("bad.safetensors")
    cases = [
        ("wrong --size", torch_args("flow", [s.seq], out, ["--size", "64x128"]), "--size is 64x128"),
        ("missing folder", torch_args("depth", [s.path("nowhere")], out), "no such data folder"),
        ("missing targets.json", torch_args("depth", [s.seq], out, ["--objective", "self-supervised"]), "targets.json: missing"),
        ("batch 3 on 2 processes", torch_args("depth", [s.seq], out, ["--batch", "3"]), "not divisible"),
        ("FlowNet size too small", torch_args("flow", [s.seq], out, ["--size", "32x64"]), "at least 64"),
    ]
    for what, a, expect in cases:
        env = dict(os.environ, WORLD_SIZE="2") if "processes" in what else None
        r = sh([sys.executable, script] + a, ok=False, env=env)
        msg = r.stderr.strip().splitlines()[-1] if r.stderr.strip() else ""
        print(f"  {what}: exit {r.returncode}: {msg[:160]}")
        if r.returncode == 0 or expect not in r.stderr or "Traceback" in r.stderr:
            raise Failure(f"{what}: expected a one-line error containing `{expect}`")


CHECKS = {"equivalence": check_equivalence, "distributed": check_distributed, "roundtrip": check_roundtrip, "inputs": check_inputs}


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("check", choices=list(CHECKS) + ["all"])
    ap.add_argument("--ovo", default=os.path.join(ROOT, "target", "release", "ovo"))
    ap.add_argument("--ovo-synth", default=os.path.join(ROOT, "target", "release", "ovo-synth"))
    ap.add_argument("--keep", metavar="DIR", help="work in DIR and keep it (default: a temporary folder, removed)")
    args = ap.parse_args()
    torch.set_num_threads(1)
    failed = []
    try:
        s = Setup(args)
    except Failure as e:
        print(f"SETUP FAILED: {e}", file=sys.stderr)
        sys.exit(1)
    try:
        for name in (list(CHECKS) if args.check == "all" else [args.check]):
            try:
                CHECKS[name](s)
                print(f"{name}: ok")
            except (Failure, pt.DataError) as e:
                print(f"{name}: FAILED: {e}", file=sys.stderr)
                failed.append(name)
    finally:
        if not args.keep:
            shutil.rmtree(s.dir, ignore_errors=True)
    print("all ok" if not failed else f"FAILED: {', '.join(failed)}")
    sys.exit(1 if failed else 0)


if __name__ == "__main__":
    main()
