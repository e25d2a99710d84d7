#!/usr/bin/env python3
"""Pretrain ovo's FlowNet or DepthNet in PyTorch, with the losses of `ovo
pretrain`, on one or many GPUs (or CPUs). The weights it writes load
strictly in `ovo run --flow-weights / --depth-weights`.

    venv/bin/python tools/pretrain_torch.py --net flow --data SEQ --size 128x416 --out flow.safetensors
    venv/bin/torchrun --nproc_per_node 4 tools/pretrain_torch.py --device cuda --batch 16 ...

The networks are tools/reference/models.py (the PyTorch twins of ovo's Rust
networks, same state_dict names), the losses tools/reference/losses.py
(ovo's loss formulas). Per network and objective (weights as ovo's):

  supervised, FlowNet:  sequence_loss(every iteration, gamma 0.8, max flow
      400, valid) + photometric_nll(I1, I2, ground-truth flow, Gamma, valid);
  supervised, DepthNet: depth_nll(rho, Sigma, 1/D, mask) + 1e-3 *
      smoothness(rho, I, normalised), rho = 1/max + (1/min - 1/max) disp[0],
      mask = min <= D <= max (range 0.1 .. 100 m, as `ovo pretrain`);
  self-supervised, FlowNet (cold, no flow_init): photometric_nll(I_k, I_t,
      last flow, Gamma) + flow_l1(last flow, target flow, flow mask) +
      smoothness(last flow, I_k);
  self-supervised, DepthNet: depth_nll(rho, Sigma, target 1/D, mask) +
      1e-3 * smoothness(rho, I_k, normalised), range from targets.json.

FlowNet sees images * 255, every loss images in [0, 1].

Data (`--data DIR`, repeatable, read at their native size, which must equal
`--size`: nothing is resized):
  supervised: ovo-synth output folders (`ovo-synth --help`), KITTI layout
      (calib.txt, times.txt, image_2/%06d.png, depth_2/%06d.png uint16
      metres*256, flow_2/%06d.png KITTI flow PNG from frame i to i+1) or TUM
      layout (rgb.txt, depth.txt associated as TUM's associate.py, depth
      uint16 / 5000, flow/<name or timestamp>.png).
      Samples in ovo's order: FlowNet the pairs (i, i+1) sequence by
      sequence, DepthNet the frames in order.
  self-supervised: folders written by `ovo pretrain --objective
      self-supervised --export-targets DIR` (DIR/targets.json + .npy files;
      `--targets DIR` is accepted too); samples in the order of the list.
      This script does not run the odometry to harvest targets: ovo does.

Sampling: step k (0-based) draws the global batch's B sample indices
uniformly, with replacement, from ovo's Pcg32(seed, k + 1) (`below(n)` B
times), so `--batch 1` trains on the sample sequence `ovo pretrain --seed`
does. Every rank draws the same indices and takes its B/N slice; the loss
is the mean over the global batch, so N processes give the weights of one
(measured: bit for bit on CPU with one thread per process). models.py's
networks take batch 1, so a process runs its B/N samples one after
another, accumulating gradients (one graph in memory at a time). Under torchrun write `--log-file`: torchrun's
own parser takes `--log` for an abbreviation of its --log-dir and stops.

NOT as `ovo pretrain`: no augmentation (ovo's default jitter and flip; run
ovo with --no-augment to compare), no validation, no checkpoints/resume, no
backward pairs or frame gaps; the seeded initialisation is PyTorch's
(models.py: RAFT / torchvision init from torch.manual_seed(seed)), not ovo's
own seeded draw: pass --init to start both from the same weights.
Adam: torch.optim.Adam with ovo's settings (betas 0.9, 0.999, eps 1e-8, no
weight decay). TF32 is off on GPUs (ovo computes in float32) unless --tf32.
"""

import argparse
import json
import math
import os
import sys
import time
from functools import lru_cache

import numpy as np
import torch

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "reference"))
import models  # noqa: E402

_default_dtype = torch.get_default_dtype()
import losses  # noqa: E402  (it makes float64 the default dtype for its fixtures)

torch.set_default_dtype(_default_dtype)

RAFT_GAMMA = 0.8
RAFT_MAX_FLOW = 400.0
DEPTH_SMOOTHNESS = 1e-3
FLOW_SMOOTHNESS = 1.0
# ovo pretrain's DepthNet range (DepthNetConfig::new).
SUPERVISED_MIN_DEPTH, SUPERVISED_MAX_DEPTH = 0.1, 100.0
ADAM_BETAS, ADAM_EPS = (0.9, 0.999), 1e-8
TARGETS_FORMAT = "ovo self-supervised targets v1"


class DataError(Exception):
    """Bad input data: reported as one line, exit status 2."""


# ---------------------------------------------------------------------------
# ovo's Pcg32 (core/src/rng.rs): the sampling stream of each step.
# ---------------------------------------------------------------------------

_M64 = (1 << 64) - 1


class Pcg32:
    MULTIPLIER = 6364136223846793005

    def __init__(self, seed, stream):
        self.state = 0
        self.inc = ((stream << 1) | 1) & _M64
        self.next_u32()
        self.state = (self.state + seed) & _M64
        self.next_u32()

    def next_u32(self):
        old = self.state
        self.state = (old * self.MULTIPLIER + self.inc) & _M64
        xorshifted = (((old >> 18) ^ old) >> 27) & 0xFFFFFFFF
        rot = old >> 59
        return ((xorshifted >> rot) | (xorshifted << ((-rot) & 31))) & 0xFFFFFFFF

    def below(self, bound):
        if bound == 0:
            return 0
        threshold = ((1 << 32) - bound) % bound
        while True:
            r = self.next_u32()
            if r >= threshold:
                return r % bound


def step_indices(seed, step, batch, n, overfit):
    if overfit is not None:
        return [overfit] * batch
    rng = Pcg32(seed, step + 1)
    return [rng.below(n) for _ in range(batch)]


# ---------------------------------------------------------------------------
# Readers (the same numbers as ovo's std-shell/src/datasets + imageio).
# ---------------------------------------------------------------------------


def _imread(path, flags):
    import cv2

    img = cv2.imread(path, flags)
    if img is None:
        raise DataError(f"{path}: cannot read the image (missing or not a PNG)")
    return img


def read_rgb(path):
    """[3, H, W] float32 in [0, 1] (v / 255 in float32, as ovo's to_f32)."""
    import cv2

    img = _imread(path, cv2.IMREAD_COLOR)
    if img.dtype != np.uint8:
        raise DataError(f"{path}: expected an 8-bit image, found {img.dtype}")
    return np.ascontiguousarray(img[:, :, ::-1].transpose(2, 0, 1)).astype(np.float32) / np.float32(255.0)


def read_depth(path, per_metre):
    """[H, W] float32 metres, 0 invalid."""
    import cv2

    raw = _imread(path, cv2.IMREAD_UNCHANGED)
    if raw.dtype != np.uint16 or raw.ndim != 2:
        raise DataError(f"{path}: expected a single-channel 16-bit depth PNG, found {raw.dtype} with shape {raw.shape}")
    return raw.astype(np.float32) / np.float32(per_metre)


def read_flow(path):
    """KITTI flow PNG -> ([2, H, W] float32 with 0 at invalid pixels, [H, W] 1/0)."""
    import cv2

    raw = _imread(path, cv2.IMREAD_UNCHANGED)
    if raw.dtype != np.uint16 or raw.ndim != 3 or raw.shape[2] != 3:
        raise DataError(f"{path}: expected a 16-bit RGB KITTI flow PNG, found {raw.dtype} with shape {raw.shape}")
    # OpenCV gives BGR: B = valid, G = v, R = u.
    valid = (raw[:, :, 0] > 0).astype(np.float32)
    u = (raw[:, :, 2].astype(np.float32) - np.float32(32768.0)) / np.float32(64.0)
    v = (raw[:, :, 1].astype(np.float32) - np.float32(32768.0)) / np.float32(64.0)
    flow = np.stack([u, v]) * valid[None]
    if not np.isfinite(flow).all():
        raise DataError(f"{path}: flow is not finite")
    return flow.astype(np.float32), valid


def _png_size(path):
    import cv2

    img = _imread(path, cv2.IMREAD_UNCHANGED)
    return img.shape[0], img.shape[1]


def _data_lines(path):
    with open(path) as fh:
        for n, line in enumerate(fh, 1):
            s = line.strip()
            if s and not s.startswith("#"):
                yield n, s


def read_file_list(path):
    out = []
    for n, s in _data_lines(path):
        parts = s.split()
        if len(parts) != 2:
            raise DataError(f"{path}:{n}: expected `timestamp filename`")
        try:
            t = float(parts[0])
        except ValueError:
            raise DataError(f"{path}:{n}: `{parts[0]}` is not a timestamp") from None
        out.append((t, parts[1]))
    return out


def associate(a, b, max_diff=0.02):
    """TUM associate.py (as ovo's datasets/tum.rs): greedy one-to-one
    matching closest first; returns for each index of a the index of b."""
    cands = []
    for i, t in enumerate(a):
        for j, s in enumerate(b):
            d = abs(t - s)
            if d < max_diff:
                cands.append((d, t, s, i, j))
    cands.sort()
    out = [None] * len(a)
    used = set()
    for _, _, _, i, j in cands:
        if out[i] is None and j not in used:
            out[i] = j
            used.add(j)
    return out


class Sequence:
    """One supervised sequence folder: per frame the image path, and the
    depth and forward-flow paths (None where there is none)."""

    def __init__(self, folder):
        if not os.path.isdir(folder):
            raise DataError(f"{folder}: no such data folder")
        self.dir = folder
        if os.path.isfile(os.path.join(folder, "calib.txt")) and (
                os.path.isdir(os.path.join(folder, "image_2")) or os.path.isdir(os.path.join(folder, "image_0"))):
            self._open_kitti()
        elif os.path.isfile(os.path.join(folder, "rgb.txt")):
            self._open_tum()
        else:
            raise DataError(f"{folder}: not a KITTI (calib.txt with image_2/ or image_0/) or TUM (rgb.txt) folder")
        for p in self.images:
            if not os.path.isfile(p):
                raise DataError(f"{p}: missing image of {folder}")
        self.height, self.width = _png_size(self.images[0])

    def _open_kitti(self):
        d = self.dir
        cam = 2 if os.path.isdir(os.path.join(d, "image_2")) else 0
        times = os.path.join(d, "times.txt")
        if not os.path.isfile(times):
            raise DataError(f"{times}: missing (KITTI layout)")
        n = sum(1 for _ in _data_lines(times))
        if n == 0:
            raise DataError(f"{times}: no frames")
        self.depth_per_metre = 256.0
        self.images = [os.path.join(d, f"image_{cam}", f"{i:06d}.png") for i in range(n)]
        has_depth = os.path.isdir(os.path.join(d, f"depth_{cam}"))
        has_flow = os.path.isdir(os.path.join(d, f"flow_{cam}"))
        self.depths = [os.path.join(d, f"depth_{cam}", f"{i:06d}.png") if has_depth else None for i in range(n)]
        self.flows = [os.path.join(d, f"flow_{cam}", f"{i:06d}.png") if has_flow and i + 1 < n else None for i in range(n)]

    def _open_tum(self):
        d = self.dir
        rgb = read_file_list(os.path.join(d, "rgb.txt"))
        if not rgb:
            raise DataError(f"{os.path.join(d, 'rgb.txt')}: no frames")
        stamps = [t for t, _ in rgb]
        if any(b <= a for a, b in zip(stamps, stamps[1:])):
            raise DataError(f"{os.path.join(d, 'rgb.txt')}: timestamps do not increase")
        self.depth_per_metre = 5000.0
        self.images = [os.path.join(d, f) for _, f in rgb]
        depth_txt = os.path.join(d, "depth.txt")
        if os.path.isfile(depth_txt):
            dl = read_file_list(depth_txt)
            m = associate(stamps, [t for t, _ in dl])
            self.depths = [os.path.join(d, dl[j][1]) if j is not None else None for j in m]
        else:
            self.depths = [None] * len(rgb)
        self.flows = []
        for i, (t, f) in enumerate(rgb):
            stem = os.path.splitext(os.path.basename(f))[0]
            cands = [os.path.join(d, "flow", f"{stem}.png"), os.path.join(d, "flow", f"{t:.6f}.png")]
            found = next((p for p in cands if os.path.isfile(p)), None)
            self.flows.append(found if i + 1 < len(rgb) else None)

    def __len__(self):
        return len(self.images)


class SupervisedData:
    def __init__(self, folders, net, size):
        self.net = net
        self.samples = []  # (sequence, frame)
        self.sequences = []
        for s, folder in enumerate(folders):
            seq = Sequence(folder)
            if (seq.height, seq.width) != tuple(size):
                raise DataError(f"{folder}: images are {seq.height}x{seq.width}, --size is {size[0]}x{size[1]} "
                                "(this script does not resize: render or export the data at the training size)")
            n = len(seq)
            if net == "flow":
                if n < 2:
                    raise DataError(f"{folder}: {n} frame(s); FlowNet pretraining needs at least two")
                for i in range(n - 1):
                    if seq.flows[i] is None:
                        raise DataError(f"{folder}: no ground-truth flow for frame {i} -> {i + 1} "
                                        "(FlowNet needs ovo-synth output with flow_2/ or flow/)")
                    if not os.path.isfile(seq.flows[i]):
                        raise DataError(f"{seq.flows[i]}: missing (ground-truth flow of frame {i} -> {i + 1})")
                self.samples += [(s, i) for i in range(n - 1)]
            else:
                for i in range(n):
                    if seq.depths[i] is None:
                        raise DataError(f"{folder}: no ground-truth depth for frame {i} (DepthNet needs depth_2/ or depth.txt)")
                    if not os.path.isfile(seq.depths[i]):
                        raise DataError(f"{seq.depths[i]}: missing (ground-truth depth of frame {i})")
                self.samples += [(s, i) for i in range(n)]
            self.sequences.append(seq)

    def __len__(self):
        return len(self.samples)

    @lru_cache(maxsize=256)
    def _image(self, s, i):
        img = read_rgb(self.sequences[s].images[i])
        seq = self.sequences[s]
        if img.shape[1:] != (seq.height, seq.width):
            raise DataError(f"{seq.images[i]}: image is {img.shape[1]}x{img.shape[2]}, the sequence's are {seq.height}x{seq.width}")
        return img

    def sample(self, k):
        """Float32 numpy arrays: flow: img1, img2, flow, valid; depth:
        image, inv_depth, depth_mask (the target at DepthNet's range)."""
        s, i = self.samples[k]
        seq = self.sequences[s]
        shape = (seq.height, seq.width)
        if self.net == "flow":
            flow, valid = read_flow(seq.flows[i])
            if flow.shape[1:] != shape:
                raise DataError(f"{seq.flows[i]}: flow is {flow.shape[1]}x{flow.shape[2]}, the images are {shape[0]}x{shape[1]}")
            if not valid.any():
                raise DataError(f"{seq.flows[i]}: ground-truth flow has no valid pixel")
            return {"img1": self._image(s, i), "img2": self._image(s, i + 1), "flow": flow, "valid": valid}
        d = read_depth(seq.depths[i], seq.depth_per_metre)
        if d.shape != shape:
            raise DataError(f"{seq.depths[i]}: depth is {d.shape[0]}x{d.shape[1]}, the images are {shape[0]}x{shape[1]}")
        ok = np.isfinite(d) & (d >= np.float32(SUPERVISED_MIN_DEPTH)) & (d <= np.float32(SUPERVISED_MAX_DEPTH))
        with np.errstate(divide="ignore"):
            inv = np.where(ok, np.float32(1.0) / np.where(ok, d, np.float32(1.0)), np.float32(0.0)).astype(np.float32)
        return {"image": self._image(s, i), "inv_depth": inv, "depth_mask": ok.astype(np.float32)}


class TargetsData:
    """Folders of `ovo pretrain --export-targets` (format in the module doc)."""

    KEYS = {"flow": ("image_k", "image_t", "flow", "flow_mask"), "depth": ("image_k", "inv_depth", "depth_mask")}

    def __init__(self, folders, net, size):
        self.net = net
        self.samples = []  # (folder, record)
        self.range = None
        h, w = size
        for folder in folders:
            if not os.path.isdir(folder):
                raise DataError(f"{folder}: no such targets folder")
            path = os.path.join(folder, "targets.json")
            if not os.path.isfile(path):
                raise DataError(f"{path}: missing (self-supervised data is a folder written by "
                                "`ovo pretrain --objective self-supervised --export-targets DIR`)")
            try:
                with open(path) as fh:
                    doc = json.load(fh)
            except json.JSONDecodeError as e:
                raise DataError(f"{path}: not JSON ({e})") from None
            if doc.get("format") != TARGETS_FORMAT:
                raise DataError(f"{path}: format {doc.get('format')!r}, expected {TARGETS_FORMAT!r}")
            for key in ("height", "width", "min_depth", "max_depth", "samples"):
                if key not in doc:
                    raise DataError(f"{path}: `{key}` missing")
            if (doc["height"], doc["width"]) != (h, w):
                raise DataError(f"{path}: targets are {doc['height']}x{doc['width']}, --size is {h}x{w} (no resizing)")
            rng = (float(doc["min_depth"]), float(doc["max_depth"]))
            if not (0 < rng[0] < rng[1] and math.isfinite(rng[1])):
                raise DataError(f"{path}: bad depth range {rng}")
            if self.range is not None and rng != self.range:
                raise DataError(f"{path}: depth range {rng} differs from the other targets folders' {self.range}")
            self.range = rng
            for n, rec in enumerate(doc["samples"]):
                for key in self.KEYS[net]:
                    if key not in rec:
                        raise DataError(f"{path}: sample {n} has no `{key}`")
                    if not os.path.isfile(os.path.join(folder, rec[key])):
                        raise DataError(f"{os.path.join(folder, rec[key])}: missing (sample {n} of {path})")
                self.samples.append((folder, rec))
        if not self.samples:
            raise DataError("the targets folders hold no sample")
        self.size = (h, w)

    def __len__(self):
        return len(self.samples)

    def _load(self, folder, name, shape):
        p = os.path.join(folder, name)
        try:
            a = np.load(p, allow_pickle=False)
        except (OSError, ValueError) as e:
            raise DataError(f"{p}: not a .npy array ({e})") from None
        if a.dtype != np.float32 or a.shape != shape:
            raise DataError(f"{p}: {a.dtype} {a.shape}, expected float32 {shape}")
        if not np.isfinite(a).all():
            raise DataError(f"{p}: holds values that are not finite")
        return a

    def sample(self, k):
        folder, rec = self.samples[k]
        h, w = self.size
        shapes = {"image_k": (3, h, w), "image_t": (3, h, w), "flow": (2, h, w), "flow_mask": (h, w), "inv_depth": (h, w), "depth_mask": (h, w)}
        return {key: self._load(folder, rec[key], shapes[key]) for key in self.KEYS[self.net]}


# ---------------------------------------------------------------------------
# Losses of one sample (batch 1: models.py's networks are batch-1 only).
# ---------------------------------------------------------------------------


def _t(a, like):
    """numpy [C,H,W] or [H,W] -> [1,C,H,W] tensor with `like`'s dtype/device."""
    t = torch.from_numpy(np.ascontiguousarray(a))
    if t.dim() == 2:
        t = t.unsqueeze(0)
    return t.unsqueeze(0).to(device=like.device, dtype=like.dtype)


def inverse_depth(disp, min_depth, max_depth):
    lo, hi = 1.0 / max_depth, 1.0 / min_depth
    return lo + (hi - lo) * disp


def sample_loss(net, objective, model, s, iters, depth_range, like):
    """(total, {term: value}) of one sample `s` (numpy float32 arrays)."""
    if net == "flow":
        i1 = s["img1"] if objective == "supervised" else s["image_k"]
        i2 = s["img2"] if objective == "supervised" else s["image_t"]
        # The network input is image * 255 rounded to float32, as ovo feeds it.
        out = model(_t(i1 * np.float32(255.0), like), _t(i2 * np.float32(255.0), like), iters=iters)
        k, t = _t(i1, like), _t(i2, like)
        if objective == "supervised":
            gt, valid = _t(s["flow"], like), _t(s["valid"], like)
            seq = losses.sequence_loss(out["flows"], gt, valid, RAFT_GAMMA, RAFT_MAX_FLOW)
            pho = losses.photometric_nll(k, t, gt, out["gamma"], valid)
            return seq + pho, {"main": seq, "aux": pho}
        last = out["flows"][-1]
        pho = losses.photometric_nll(k, t, last, out["gamma"], None)
        l1 = losses.flow_l1(last, _t(s["flow"], like), _t(s["flow_mask"], like))
        sm = losses.smoothness(last, k, False)
        return pho + l1 + FLOW_SMOOTHNESS * sm, {"photometric": pho, "flow_l1": l1, "flow_smoothness": sm}
    img = _t(s["image"] if objective == "supervised" else s["image_k"], like)
    out = model(img)
    rho = inverse_depth(out["disp"][0], *depth_range)
    nll = losses.depth_nll(rho, out["sigma"], _t(s["inv_depth"], like), _t(s["depth_mask"], like))
    sm = losses.smoothness(rho, img, True)
    total = nll + DEPTH_SMOOTHNESS * sm
    if objective == "supervised":
        return total, {"main": nll, "aux": sm}
    return total, {"depth_nll": nll, "depth_smoothness": sm}


# ---------------------------------------------------------------------------
# Training.
# ---------------------------------------------------------------------------


def parse_size(s):
    try:
        h, w = s.lower().split("x")
        return int(h), int(w)
    except ValueError:
        raise argparse.ArgumentTypeError(f"size `{s}` is not HxW (e.g. 128x416)") from None


def parser():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter,
                                 epilog="See the module docstring (losses, data, what differs from ovo pretrain) and tools/reference/README.md.")
    ap.add_argument("--net", choices=("flow", "depth"), required=True)
    ap.add_argument("--objective", choices=("supervised", "self-supervised"), default="supervised")
    ap.add_argument("--data", action="append", metavar="DIR",
                    help="sequence folder (supervised) or targets folder (self-supervised); repeatable")
    ap.add_argument("--targets", action="append", dest="data", metavar="DIR",
                    help="the same as --data (ovo pretrain's name for a targets folder)")
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--lr", type=float, default=1e-4)
    ap.add_argument("--batch", type=int, default=1, help="global batch (split over the torchrun processes)")
    ap.add_argument("--size", type=parse_size, default=(128, 416), help="HxW, the data's native size")
    ap.add_argument("--iters", type=int, default=8, help="FlowNet GRU iterations")
    ap.add_argument("--width", type=float, default=0.5, help="DepthNet width multiplier")
    ap.add_argument("--seed", type=int, default=0, help="seed of the initial weights (without --init) and the sampling")
    ap.add_argument("--init", metavar="FILE", help="start weights (safetensors, strict)")
    ap.add_argument("--out", metavar="FILE", required=True, help="final weights (safetensors, float32)")
    ap.add_argument("--device", choices=("cpu", "cuda"), default="cpu")
    ap.add_argument("--float64", action="store_true", help="compute in float64 (equivalence checks)")
    ap.add_argument("--tf32", action="store_true", help="allow TF32 matmuls/convolutions on GPUs (faster, less exact)")
    ap.add_argument("--overfit", type=int, metavar="K", help="train on sample K every step")
    # torchrun's own parser reads `--log` as an ambiguous abbreviation of its
    # --log-dir / --logs-specs and stops: under torchrun write --log-file.
    ap.add_argument("--log", "--log-file", dest="log", metavar="FILE", help="JSON lines, one per step (under torchrun: --log-file)")
    ap.add_argument("--quiet", action="store_true")
    return ap


def check_args(a):
    h, w = a.size
    if not a.data:
        raise DataError("no --data folder given")
    if a.steps < 1:
        raise DataError("--steps must be at least 1")
    if not (a.lr > 0 and math.isfinite(a.lr)):
        raise DataError(f"--lr must be a positive number, got {a.lr}")
    if a.batch < 1:
        raise DataError("--batch must be at least 1")
    if a.net == "flow":
        # FlowNet: H, W multiples of 8; the 4-level correlation pyramid needs
        # H/8, W/8 >= 8 (its coarsest level at least 1 px), as ovo.
        if h % 8 or w % 8 or h < 64 or w < 64:
            raise DataError(f"--size {h}x{w}: FlowNet needs H and W multiples of 8 and at least 64")
        if a.iters < 1:
            raise DataError("--iters must be at least 1")
    else:
        if h % 32 or w % 32 or h < 32 or w < 32:
            raise DataError(f"--size {h}x{w}: DepthNet needs H and W multiples of 32")
        if not a.width > 0:
            raise DataError("--width must be positive")
    if a.init and not os.path.isfile(a.init):
        raise DataError(f"--init {a.init}: no such file")


def build_model(a, dtype, device):
    torch.manual_seed(a.seed)
    model = models.FlowNet(**models.FLOWNET_DEFAULT) if a.net == "flow" else models.DepthNet(a.width)
    if a.init:
        from safetensors.torch import load_file

        try:
            tensors = load_file(a.init)
        except Exception as e:  # safetensors raises its own error types
            raise DataError(f"--init {a.init}: not a safetensors file ({e})") from None
        want = {k: tuple(v.shape) for k, v in models.weights_dict(model).items()}
        missing = [k for k in want if k not in tensors]
        extra = [k for k in tensors if k not in want and not k.endswith("num_batches_tracked")]
        shape = [f"{k} {tuple(tensors[k].shape)} (expected {want[k]})" for k in want if k in tensors and tuple(tensors[k].shape) != want[k]]
        if missing or extra or shape:
            what = "FlowNet" if a.net == "flow" else f"DepthNet width {a.width}"
            raise DataError(f"--init {a.init}: not {what} weights: {len(missing)} tensors missing {missing[:3]}, "
                            f"{len(extra)} unexpected {extra[:3]}, {len(shape)} of another shape {shape[:2]}")
        models.load_weights(model, tensors)
    return model.to(device=device, dtype=dtype)


class Dist:
    """torchrun's environment, or one process."""

    def __init__(self, device):
        self.world = int(os.environ.get("WORLD_SIZE", "1"))
        self.rank = int(os.environ.get("RANK", "0"))
        self.local_rank = int(os.environ.get("LOCAL_RANK", "0"))
        self.on = self.world > 1
        if device == "cuda":
            if not torch.cuda.is_available():
                raise DataError("--device cuda: no CUDA device is visible")
            torch.cuda.set_device(self.local_rank)
            self.device = torch.device("cuda", self.local_rank)
        else:
            self.device = torch.device("cpu")
        if self.on:
            import torch.distributed as dist

            dist.init_process_group("nccl" if device == "cuda" else "gloo")

    def sum(self, values):
        """Sum of a list of floats over the ranks (float64)."""
        t = torch.tensor(values, dtype=torch.float64, device=self.device if self.device.type == "cuda" else "cpu")
        if self.on:
            import torch.distributed as dist

            dist.all_reduce(t)
        return t.tolist()

    def close(self):
        if self.on:
            import torch.distributed as dist

            dist.destroy_process_group()


def run(a):
    """Trains as `a` says; returns (model unwrapped, list of log records)."""
    check_args(a)
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if a.batch % world:
        raise DataError(f"--batch {a.batch} is not divisible by the {world} processes (torchrun --nproc_per_node x --nnodes)")
    dist = Dist(a.device)
    try:
        return _train(a, dist)
    finally:
        dist.close()


def _train(a, dist):
    local = a.batch // dist.world
    dtype = torch.float64 if a.float64 else torch.float32
    if dist.device.type == "cuda" and not a.tf32:
        torch.backends.cuda.matmul.allow_tf32 = False
        torch.backends.cudnn.allow_tf32 = False
    if a.objective == "supervised":
        data = SupervisedData(a.data, a.net, a.size)
        depth_range = (SUPERVISED_MIN_DEPTH, SUPERVISED_MAX_DEPTH)
    else:
        data = TargetsData(a.data, a.net, a.size)
        depth_range = data.range
    if len(data) == 0:
        raise DataError("the training data holds no sample")
    if a.overfit is not None and not 0 <= a.overfit < len(data):
        raise DataError(f"--overfit {a.overfit} out of range ({len(data)} samples)")
    model = build_model(a, dtype, dist.device)
    if a.net == "depth":
        model.min_depth, model.max_depth = depth_range
    train_model = model
    if dist.on:
        from torch.nn.parallel import DistributedDataParallel as DDP

        # find_unused_parameters: DepthNet's coarser dispconvs (decoder.11-13)
        # feed no loss term (ovo's Adam leaves them unchanged too); the BN
        # running statistics are frozen, nothing to broadcast.
        import inspect

        no_sync_buffers = ({"forward_sync_buffers": False} if "forward_sync_buffers" in inspect.signature(DDP).parameters
                           else {"broadcast_buffers": False})
        train_model = DDP(model, device_ids=[dist.local_rank] if dist.device.type == "cuda" else None,
                          find_unused_parameters=(a.net == "depth"), **no_sync_buffers)
    opt = torch.optim.Adam(model.parameters(), lr=a.lr, betas=ADAM_BETAS, eps=ADAM_EPS, weight_decay=0.0)
    like = torch.zeros((), dtype=dtype, device=dist.device)
    main = dist.rank == 0
    log = open(a.log, "w") if (a.log and main) else None
    if main and not a.quiet:
        print(f"pretrain_torch: {a.net} {a.objective}, {len(data)} samples, {dist.world} process(es), "
              f"batch {a.batch} ({local} per process), {dtype}, {dist.device}", file=sys.stderr, flush=True)
    records = []
    for step in range(a.steps):
        t0 = time.time()
        idx = step_indices(a.seed, step, a.batch, len(data), a.overfit)
        mine = idx[dist.rank * local:(dist.rank + 1) * local]
        opt.zero_grad(set_to_none=True)
        sums = {}
        for j, k in enumerate(mine):
            # The loss of this process is the mean over its slice; DDP then
            # averages over the processes: the mean over the global batch.
            # No gradient sync but at the slice's last backward.
            sync = j + 1 == len(mine) or not dist.on
            ctx = train_model.no_sync() if (dist.on and not sync) else _Nothing()
            with ctx:
                total, terms = sample_loss(a.net, a.objective, train_model, data.sample(k), a.iters, depth_range, like)
                (total / local).backward()
            for name, v in {"loss": total, **terms}.items():
                sums[name] = sums.get(name, 0.0) + v.item()
        names = sorted(sums)
        glob = dict(zip(names, dist.sum([sums[n] for n in names])))
        rec = {"step": step + 1, "samples": idx, **{n: glob[n] / a.batch for n in names}}
        bad = [n for n, v in rec.items() if isinstance(v, float) and not math.isfinite(v)]
        finite = all(p.grad is None or torch.isfinite(p.grad).all().item() for p in model.parameters())
        if bad or not finite:
            # As ovo: stop before Adam touches the weights.
            raise DataError(f"step {step + 1} (samples {idx}): the loss or a gradient is not finite; nothing was updated "
                            "at this step and nothing was written (lower --lr)")
        opt.step()
        rec["seconds"] = time.time() - t0
        records.append(rec)
        if log:
            log.write(json.dumps(rec) + "\n")
            log.flush()
        if main and not a.quiet and ((step + 1) % 10 == 0 or step + 1 == a.steps):
            print(f"pretrain_torch: step {step + 1}/{a.steps}: loss {rec['loss']:.4f}, {rec['seconds']:.2f} s/step",
                  file=sys.stderr, flush=True)
    if log:
        log.close()
    if main:
        save(model, a)
        if not a.quiet:
            print(f"pretrain_torch: wrote {a.out}", file=sys.stderr)
    return model, records


class _Nothing:
    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False


def save(model, a):
    meta = {"format": "pytorch state_dict", "net": a.net, "producer": "tools/pretrain_torch.py", "step": str(a.steps),
            "objective": a.objective}
    if a.net == "flow":
        meta["iters"] = str(a.iters)
    else:
        meta["width"] = repr(a.width)
    tmp = a.out + ".partial"
    models.save_safetensors({k: v.cpu() for k, v in models.weights_dict(model).items()}, tmp, meta)
    os.replace(tmp, a.out)


def main(argv=None):
    a = parser().parse_args(argv)
    try:
        run(a)
    except DataError as e:
        print(f"pretrain_torch: error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
