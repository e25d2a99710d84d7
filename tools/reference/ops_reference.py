#!/usr/bin/env python3
"""PyTorch float64 reference fixtures for every op of ovo's engine (OPSPEC.md).

Regenerate (from the repository root):

    venv/bin/python tools/reference/ops_reference.py
    # or: ... ops_reference.py --out fixtures/golden/ops   (the default)
    # --only OP [OP ...] runs a subset (debugging)

Writes one file per op, fixtures/golden/ops/<op>.json, in the format of
OPSPEC.md: inputs drawn as float32 from a seeded torch.Generator (one seed per
op/case, derived from the names, so adding a case never changes another),
cast to float64; output and gradients of L = sum(output * grad_output)
computed by PyTorch autograd in float64.

Why a self-check: a fixture is only as good as the reference that made it.
Before writing anything, every case is checked by
  * central finite differences of L on a few random elements of every
    differentiable input (float64, h = 1e-6), against autograd; and
  * for grid_sample, corr_volume and corr_lookup, an independent naive
    forward evaluation (explicit loops over pixels / bilinear weights) at a
    few output elements, and for adam a hand-written Adam loop, so that a wrong coordinate convention or channel
    order cannot slip in unnoticed even though its gradients are consistent.
The script exits non-zero (and writes nothing) if any check fails.

Deterministic: single thread, seeds derived from names, JSON written with
a fixed key order and Python's repr of floats. Running it twice
gives byte-identical files.
"""

import argparse
import json
import math
import os
import sys
import zlib

import numpy as np
import torch
import torch.nn.functional as F

torch.set_default_dtype(torch.float64)
torch.set_num_threads(1)

GENERATOR_NAME = "tools/reference/ops_reference.py"

# ---------------------------------------------------------------------------
# Random inputs: float32 values (exactly representable in f32), then float64.
# ---------------------------------------------------------------------------


class Draw:
    """Seeded source of float32-representable float64 tensors for one case."""

    def __init__(self, op, case):
        self.g = torch.Generator().manual_seed(zlib.crc32(f"{op}/{case}".encode()))

    def uniform(self, shape, lo=-1.0, hi=1.0):
        u = torch.rand(shape, generator=self.g, dtype=torch.float32)
        return (u * np.float32(hi - lo) + np.float32(lo)).to(torch.float32).double()

    def away_from_zero(self, shape, lo=0.1, hi=2.0):
        """|x| in [lo, hi] with a random sign (relu/abs kinks, div denominators)."""
        mag = self.uniform(shape, lo, hi)
        sign = torch.where(torch.rand(shape, generator=self.g, dtype=torch.float32) < 0.5, -1.0, 1.0)
        return (mag * sign).float().double()

    def non_integer(self, shape, lo, hi, margin=0.05):
        """Uniform in [lo, hi] with every value at least `margin` from an integer
        (bilinear sampling is not differentiable at integer coordinates)."""
        x = self.uniform(shape, lo, hi)
        frac = x - torch.floor(x)
        x = torch.where(frac < margin, x + margin, x)
        x = torch.where(frac > 1.0 - margin, x - margin, x)
        return x.float().double()

    def int_choice(self, n, k):
        return torch.randperm(n, generator=self.g)[:k].tolist()


def f32(v):
    """A Python float that is exactly an f32 (for scalar params)."""
    return float(np.float32(v))


# ---------------------------------------------------------------------------
# Op implementations (all float64 PyTorch). Each takes (inputs dict, params)
# and returns the output tensor.
# ---------------------------------------------------------------------------


def binary(fn):
    def run(t, p):
        b = t["b"]
        if p["broadcast"] == "channel":
            b = b.view(1, -1, 1, 1)
        return fn(t["a"], b)

    return run


def conv2d_op(t, p):
    x, w = t["x"], t["w"]
    b = t["b"] if p["bias"] else None
    s, pad = p["stride"], p["padding"]
    if p["padding_mode"] == "reflect":
        # Monodepth2's Conv3x3: ReflectionPad2d then an unpadded conv.
        x = F.pad(x, (pad, pad, pad, pad), mode="reflect")
        return F.conv2d(x, w, b, stride=s, padding=0)
    return F.conv2d(x, w, b, stride=s, padding=pad)


def pixel_grid_sample(img, coords_xy_last, padding):
    """Bilinear sampling at pixel coordinates, RAFT's bilinear_sampler
    (core/utils/utils.py, `bilinear_sampler`): x normalised by (W-1), y by
    (H-1), i.e. grid = 2*coord/(size-1) - 1, F.grid_sample with
    align_corners=True. coords_xy_last: [N, Ho, Wo, 2], x first."""
    h, w = img.shape[-2:]
    gx = 2.0 * coords_xy_last[..., 0:1] / (w - 1) - 1.0
    gy = 2.0 * coords_xy_last[..., 1:2] / (h - 1) - 1.0
    grid = torch.cat([gx, gy], dim=-1)
    return F.grid_sample(img, grid, mode="bilinear", padding_mode=padding, align_corners=True)


def grid_sample_op(t, p):
    coords = t["coords"].permute(0, 2, 3, 1)  # [N,2,Ho,Wo] -> [N,Ho,Wo,2]
    return pixel_grid_sample(t["x"], coords, p["padding"])


def raft_corr(f1, f2):
    """RAFT core/corr.py, CorrBlock.corr: fmaps viewed [B, D, H*W],
    matmul(fmap1^T, fmap2) -> [B, H*W, H*W], divided by sqrt(D).
    RAFT computes sqrt(D) in float32 (torch.tensor(dim).float()); here it is
    float64 (a difference below one f32 ulp, irrelevant at f32 tolerance)."""
    b, d, h, w = f1.shape
    c = torch.matmul(f1.reshape(b, d, h * w).transpose(1, 2), f2.reshape(b, d, h * w))
    return c / math.sqrt(d)


def corr_volume_op(t, p):
    f1, f2 = t["f1"], t["f2"]
    _, _, h, w = f1.shape
    # RAFT CorrBlock.__init__: corr viewed [B,H,W,1,H,W] then reshaped to
    # [B*H*W, 1, H, W] (batch 1 here).
    return raft_corr(f1, f2).reshape(h * w, 1, h, w)


def corr_lookup_op(t, p):
    levels, r = p["levels"], p["radius"]
    f1, f2, coords = t["f1"], t["f2"], t["coords"]
    _, _, h, w = f1.shape
    # CorrBlock.__init__: level 0 = all-pairs volume [H*W, 1, H, W];
    # each further level = F.avg_pool2d(previous, 2, stride=2).
    pyramid = [raft_corr(f1, f2).reshape(h * w, 1, h, w)]
    for _ in range(levels - 1):
        pyramid.append(F.avg_pool2d(pyramid[-1], 2, stride=2))
    # CorrBlock.__call__: coords permuted to [B,H,W,2], per level
    # centroid = coords.reshape(B*H*W,1,1,2) / 2**i.
    cxy = coords.permute(0, 2, 3, 1).reshape(h * w, 1, 1, 2)
    # delta = stack(meshgrid(dy, dx), -1) with dy = dx = linspace(-r, r):
    # delta[a, b] = (-r + a, -r + b) and it is ADDED to (x, y), so the first
    # window index a offsets x and the second b offsets y ("x-offset major").
    offs = torch.arange(-r, r + 1, dtype=torch.float64)
    delta = torch.stack(torch.meshgrid(offs, offs, indexing="ij"), dim=-1).view(1, 2 * r + 1, 2 * r + 1, 2)
    out = []
    for lvl in range(levels):
        # bilinear_sampler(corr, centroid/2**i + delta): zero padding,
        # align_corners=True, normalised by (W_l-1), (H_l-1) of that level.
        sampled = pixel_grid_sample(pyramid[lvl], cxy / 2**lvl + delta, "zeros")
        # [H*W, 1, 2r+1, 2r+1] -> view [B, H, W, (2r+1)^2]: channel a*(2r+1)+b.
        out.append(sampled.view(1, h, w, -1))
    # torch.cat(out_pyramid, -1).permute(0, 3, 1, 2) -> [1, L*(2r+1)^2, H, W]
    # (RAFT's final .float() is omitted: the reference stays float64).
    return torch.cat(out, dim=-1).permute(0, 3, 1, 2).contiguous()


def solve_op(t, p):
    # General solve: its autograd gives dA = -A^{-T} g x^T, db = A^{-T} g.
    return torch.linalg.solve(t["A"], t["b"])


OPS = {
    "add": binary(lambda a, b: a + b),
    "sub": binary(lambda a, b: a - b),
    "mul": binary(lambda a, b: a * b),
    "div": binary(lambda a, b: a / b),
    "add_scalar": lambda t, p: t["x"] + p["s"],
    "mul_scalar": lambda t, p: t["x"] * p["s"],
    "relu": lambda t, p: F.relu(t["x"]),
    "elu": lambda t, p: F.elu(t["x"], alpha=1.0),
    "sigmoid": lambda t, p: torch.sigmoid(t["x"]),
    "tanh": lambda t, p: torch.tanh(t["x"]),
    "softplus": lambda t, p: F.softplus(t["x"], beta=1.0, threshold=20.0),
    "exp": lambda t, p: torch.exp(t["x"]),
    "log": lambda t, p: torch.log(t["x"]),
    "abs": lambda t, p: torch.abs(t["x"]),
    "sqrt": lambda t, p: torch.sqrt(t["x"]),
    "square": lambda t, p: torch.square(t["x"]),
    "conv2d": conv2d_op,
    "instance_norm": lambda t, p: F.instance_norm(t["x"], eps=p["eps"]),
    "avg_pool2": lambda t, p: F.avg_pool2d(t["x"], 2, stride=2),
    "max_pool2d": lambda t, p: F.max_pool2d(t["x"], p["kernel"], stride=p["stride"], padding=p["padding"]),
    "upsample_nearest2": lambda t, p: F.interpolate(t["x"], scale_factor=2, mode="nearest"),
    "resize_bilinear": lambda t, p: F.interpolate(
        t["x"], size=(p["out_h"], p["out_w"]), mode="bilinear", align_corners=p["align_corners"]
    ),
    "concat": lambda t, p: torch.cat([t[k] for k in ("a", "b", "c") if k in t], dim=1),
    "slice_channels": lambda t, p: t["x"][:, p["start"] : p["start"] + p["len"]],
    "grid_sample": grid_sample_op,
    "corr_volume": corr_volume_op,
    "corr_lookup": corr_lookup_op,
    "sum": lambda t, p: torch.sum(t["x"]),
    "mean": lambda t, p: torch.mean(t["x"]),
    "weighted_sum": lambda t, p: torch.sum(t["x"] * t["w"]),
    "matmul": lambda t, p: torch.matmul(t["a"], t["b"]),
    "solve": solve_op,
    # Forward differences (smoothness losses): x[..., 1:] - x[..., :-1].
    "diff_x": lambda t, p: t["x"][:, :, :, 1:] - t["x"][:, :, :, :-1],
    "diff_y": lambda t, p: t["x"][:, :, 1:, :] - t["x"][:, :, :-1, :],
}


def adam_run(p0, grads, params):
    """p after T steps of torch.optim.Adam fed grads[0..T] (no autograd)."""
    p = p0.clone().requires_grad_(True)
    opt = torch.optim.Adam(
        [p],
        lr=params["lr"],
        betas=(params["beta1"], params["beta2"]),
        eps=params["eps"],
        weight_decay=0.0,
        amsgrad=False,
        foreach=False,
    )
    for step in range(params["steps"]):
        p.grad = grads[step].clone()
        opt.step()
    return p.detach()


# ---------------------------------------------------------------------------
# Cases. Each is (name, params, [(input name, tensor, requires grad)]).
# ---------------------------------------------------------------------------


def cases_binary(op):
    out = []
    for name, bshape, shape in [
        ("none_n2_odd", "none", [2, 3, 3, 5]),
        ("none_rank2_7x9", "none", [7, 9]),
        ("channel_n2_odd", "channel", [2, 3, 3, 5]),
        ("channel_c4_5x7", "channel", [1, 4, 5, 7]),
    ]:
        d = Draw(op, name)
        a = d.uniform(shape, -2.0, 2.0)
        b_shape = [shape[1]] if bshape == "channel" else shape
        b = d.away_from_zero(b_shape, 0.5, 2.0) if op == "div" else d.uniform(b_shape, -2.0, 2.0)
        out.append((name, {"broadcast": bshape}, [("a", a, True), ("b", b, True)]))
    return out


def cases_scalar(op):
    out = []
    for name, s, shape in [("neg_n2_odd", -0.75, [2, 2, 3, 5]), ("pos_9x13", 1.3, [1, 2, 9, 13])]:
        d = Draw(op, name)
        out.append((name, {"s": f32(s)}, [("x", d.uniform(shape, -2.0, 2.0), True)]))
    return out


UNARY_DOMAIN = {
    # (draw kind, lo, hi); kinks and domains per OPSPEC.
    "relu": ("away", 0.1, 2.0),
    "abs": ("away", 0.1, 2.0),
    "elu": ("away", 0.05, 3.0),
    "sigmoid": ("uniform", -6.0, 6.0),
    "tanh": ("uniform", -3.0, 3.0),
    "softplus": ("uniform", -6.0, 6.0),
    "exp": ("uniform", -3.0, 3.0),
    "log": ("uniform", 0.1, 3.0),
    "sqrt": ("uniform", 0.1, 3.0),
    "square": ("uniform", -2.0, 2.0),
}


def cases_unary(op):
    kind, lo, hi = UNARY_DOMAIN[op]
    specs = [("n2_c2_3x5", [2, 2, 3, 5]), ("c1_9x13", [1, 1, 9, 13]), ("rank1_11", [11])]
    if op == "softplus":
        # Beyond threshold 20 torch returns x itself: exercise both branches
        # (values stay at least 0.05 away from +-20).
        specs.append(("wide_threshold", [1, 2, 4, 6]))
    out = []
    for name, shape in specs:
        d = Draw(op, name)
        if name == "wide_threshold":
            x = d.away_from_zero(shape, 14.0, 26.0)
            x = torch.where((x.abs() - 20.0).abs() < 0.05, x * 1.01, x).float().double()
        elif kind == "away":
            x = d.away_from_zero(shape, lo, hi)
        else:
            x = d.uniform(shape, lo, hi)
        out.append((name, {}, [("x", x, True)]))
    return out


def cases_conv2d(op):
    # (name, N, Cin, H, W, Cout, k, stride, pad, mode, bias)
    specs = [
        ("k3_s1_p1", 1, 3, 7, 9, 4, 3, 1, 1, "zeros", True),
        ("k3_s2_p1_odd", 1, 3, 9, 13, 4, 3, 2, 1, "zeros", True),
        ("k7_s2_p3_stem", 1, 3, 11, 13, 4, 7, 2, 3, "zeros", True),
        ("k1_s1_p0_n2", 2, 5, 5, 7, 3, 1, 1, 0, "zeros", True),
        ("k3_reflect_p1", 1, 3, 7, 9, 3, 3, 1, 1, "reflect", True),
        ("k3_s2_reflect_p1_odd", 1, 2, 9, 11, 3, 3, 2, 1, "reflect", True),
        ("k5_p2_head", 1, 4, 7, 9, 2, 5, 1, 2, "zeros", True),
        ("k3_s1_p1_nobias", 1, 2, 5, 7, 3, 3, 1, 1, "zeros", False),
        ("k3_s1_p1_n2", 2, 2, 6, 7, 3, 3, 1, 1, "zeros", True),
    ]
    out = []
    for name, n, cin, h, w, cout, k, s, pad, mode, bias in specs:
        d = Draw(op, name)
        x = d.uniform([n, cin, h, w])
        wt = d.uniform([cout, cin, k, k], -0.5, 0.5)
        ins = [("x", x, True), ("w", wt, True)]
        if bias:
            ins.append(("b", d.uniform([cout], -0.5, 0.5), True))
        params = {"stride": s, "padding": pad, "padding_mode": mode, "bias": bias}
        out.append((name, params, ins))
    return out


def cases_instance_norm(op):
    out = []
    for name, shape, lo, hi in [
        ("n2_c3_5x7", [2, 3, 5, 7], -1.0, 1.0),
        ("c4_7x9_offset", [1, 4, 7, 9], 2.0, 4.0),
    ]:
        d = Draw(op, name)
        out.append((name, {"eps": 1e-5}, [("x", d.uniform(shape, lo, hi), True)]))
    return out


def cases_shape_only(op, specs):
    out = []
    for name, shape in specs:
        d = Draw(op, name)
        out.append((name, {}, [("x", d.uniform(shape), True)]))
    return out


def cases_max_pool(op):
    """The ResNet stem's 3x3 / stride 2 / padding 1 (odd and even sizes,
    batch 2) and a plain 2x2 / stride 2. Values are continuous draws, so no
    window has a tie (ties are pinned by the kernel's unit test)."""
    out = []
    for name, shape, k, s, pad in (
        ("k3_s2_p1_c3_7x9", [1, 3, 7, 9], 3, 2, 1),
        ("k3_s2_p1_n2_c2_8x6", [2, 2, 8, 6], 3, 2, 1),
        ("k2_s2_p0_c2_5x6", [1, 2, 5, 6], 2, 2, 0),
    ):
        d = Draw(op, name)
        out.append((name, {"kernel": k, "stride": s, "padding": pad}, [("x", d.uniform(shape), True)]))
    return out


def cases_resize(op):
    specs = [
        ("up_ac_true", [1, 2, 5, 7], 9, 13, True),
        ("up_ac_false", [1, 2, 5, 7], 9, 13, False),
        ("down_ac_true", [1, 2, 9, 13], 4, 6, True),
        ("down_ac_false", [1, 2, 9, 13], 4, 6, False),
        ("up_x2_ac_false_n2", [2, 2, 3, 4], 6, 8, False),
        ("mixed_ac_true_n2", [2, 1, 6, 5], 3, 11, True),
    ]
    out = []
    for name, shape, oh, ow, ac in specs:
        d = Draw(op, name)
        params = {"out_h": oh, "out_w": ow, "align_corners": ac}
        out.append((name, params, [("x", d.uniform(shape), True)]))
    return out


def cases_concat(op):
    out = []
    d = Draw(op, "two_c2_c3")
    out.append(("two_c2_c3", {}, [("a", d.uniform([1, 2, 5, 7]), True), ("b", d.uniform([1, 3, 5, 7]), True)]))
    d = Draw(op, "three_n2")
    out.append(
        (
            "three_n2",
            {},
            [("a", d.uniform([2, 1, 3, 4]), True), ("b", d.uniform([2, 2, 3, 4]), True), ("c", d.uniform([2, 3, 3, 4]), True)],
        )
    )
    return out


def cases_slice(op):
    out = []
    for name, shape, start, length in [
        ("mid_n2", [2, 5, 3, 4], 1, 3),
        ("head", [1, 6, 5, 7], 0, 2),
        ("tail", [1, 6, 5, 7], 4, 2),
    ]:
        d = Draw(op, name)
        out.append((name, {"start": start, "len": length}, [("x", d.uniform(shape), True)]))
    return out


def cases_grid_sample(op):
    out = []
    for name, shape, ho, wo, padding in [
        ("border_c3_7x9", [1, 3, 7, 9], 5, 6, "border"),
        ("zeros_c3_7x9", [1, 3, 7, 9], 5, 6, "zeros"),
        ("border_n2_c2_6x5", [2, 2, 6, 5], 4, 3, "border"),
        ("zeros_n2_c2_6x5", [2, 2, 6, 5], 4, 3, "zeros"),
    ]:
        d = Draw(op, name)
        n, _, h, w = shape
        x = d.uniform(shape)
        # Pixel coordinates reaching ~2 px outside on every side.
        cx = d.non_integer([n, 1, ho, wo], -2.0, w + 1.0)
        cy = d.non_integer([n, 1, ho, wo], -2.0, h + 1.0)
        coords = torch.cat([cx, cy], dim=1)
        out.append((name, {"padding": padding}, [("x", x, True), ("coords", coords, True)]))
    return out


def cases_corr_volume(op):
    out = []
    for name, d_, h, w in [("d4_5x3", 4, 5, 3), ("d3_4x5", 3, 4, 5)]:
        d = Draw(op, name)
        out.append((name, {}, [("f1", d.uniform([1, d_, h, w]), True), ("f2", d.uniform([1, d_, h, w]), True)]))
    return out


def cases_corr_lookup(op):
    out = []
    for name, dim, h, w, levels, r in [
        ("l4_r1_16x16", 3, 16, 16, 4, 1),
        ("l2_r2_5x6", 3, 5, 6, 2, 2),
    ]:
        d = Draw(op, name)
        f1 = d.uniform([1, dim, h, w])
        f2 = d.uniform([1, dim, h, w])
        # Pixel coordinates around the identity grid plus a flow of up to
        # ~3 px, so some windows reach outside (zero padding). Non-integer
        # at level 0, hence at every level (coords/2^l integer => coords integer).
        cx = d.non_integer([1, 1, h, w], -3.0, 3.0) + torch.arange(w, dtype=torch.float64).view(1, 1, 1, w)
        cy = d.non_integer([1, 1, h, w], -3.0, 3.0) + torch.arange(h, dtype=torch.float64).view(1, 1, h, 1)
        coords = torch.cat([cx, cy], dim=1).float().double()
        params = {"levels": levels, "radius": r}
        out.append((name, params, [("f1", f1, True), ("f2", f2, True), ("coords", coords, True)]))
    return out


def cases_reduction(op):
    out = []
    for name, shape in [("n2_c2_3x5", [2, 2, 3, 5]), ("rank2_9x13", [9, 13]), ("rank1_7", [7])]:
        d = Draw(op, name)
        ins = [("x", d.uniform(shape), True)]
        if op == "weighted_sum":
            ins.append(("w", d.uniform(shape), True))
        out.append((name, {}, ins))
    return out


def cases_matmul(op):
    out = []
    for name, m, k, n in [("7x9_9x5", 7, 9, 5), ("1x3_3x1", 1, 3, 1), ("16x17_17x12", 16, 17, 12)]:
        d = Draw(op, name)
        out.append((name, {}, [("a", d.uniform([m, k]), True), ("b", d.uniform([k, n]), True)]))
    return out


def cases_solve(op):
    out = []
    for name, n, m in [("n1_m1", 1, 1), ("n2_m3", 2, 3), ("n3_m1", 3, 1), ("n6_m2", 6, 2), ("n12_m2", 12, 2), ("n24_m3", 24, 3)]:
        d = Draw(op, name)
        g = d.uniform([n, n])
        # SPD: G G^T + n I (well conditioned), rounded to f32 elementwise
        # (keeps exact symmetry), so A is exactly representable in f32.
        a = (g @ g.T + n * torch.eye(n)).float().double()
        b = d.uniform([n, m], -2.0, 2.0)
        out.append((name, {}, [("A", a, True), ("b", b, True)]))
    return out


def cases_adam(op):
    out = []
    for name, n, t, lr, b1, b2, eps, gscale in [
        ("defaults_n7_t5", 7, 5, 1e-3, 0.9, 0.999, 1e-8, 1.0),
        ("custom_n5_t10", 5, 10, 1e-2, 0.8, 0.99, 1e-6, 1.0),
        ("tiny_grads_eps_n4_t6", 4, 6, 1e-3, 0.9, 0.999, 1e-4, 1e-4),
    ]:
        d = Draw(op, name)
        p = d.uniform([n])
        g = (d.uniform([t, n]) * gscale).float().double()
        params = {"lr": f32(lr), "beta1": f32(b1), "beta2": f32(b2), "eps": f32(eps), "steps": t}
        out.append((name, params, [("p", p, False), ("g", g, False)]))
    return out


CASES = {
    **{op: cases_binary for op in ("add", "sub", "mul", "div")},
    "add_scalar": cases_scalar,
    "mul_scalar": cases_scalar,
    **{op: cases_unary for op in UNARY_DOMAIN},
    "conv2d": cases_conv2d,
    "instance_norm": cases_instance_norm,
    "avg_pool2": lambda op: cases_shape_only(op, [("even_c3_6x8", [1, 3, 6, 8]), ("odd_n2_c2_7x9", [2, 2, 7, 9])]),
    "upsample_nearest2": lambda op: cases_shape_only(op, [("c3_5x7", [1, 3, 5, 7]), ("n2_c2_4x3", [2, 2, 4, 3])]),
    "max_pool2d": cases_max_pool,
    "resize_bilinear": cases_resize,
    "concat": cases_concat,
    "slice_channels": cases_slice,
    "grid_sample": cases_grid_sample,
    "corr_volume": cases_corr_volume,
    "corr_lookup": cases_corr_lookup,
    "sum": cases_reduction,
    "mean": cases_reduction,
    "weighted_sum": cases_reduction,
    "matmul": cases_matmul,
    "solve": cases_solve,
    "adam": cases_adam,
    **{op: lambda op: cases_shape_only(op, [("n2_c2_5x7", [2, 2, 5, 7]), ("c1_2x2", [1, 1, 2, 2])]) for op in ("diff_x", "diff_y")},
}

# Order of the files / printout: the order of OPSPEC.md.
OP_ORDER = [
    "add", "sub", "mul", "div", "add_scalar", "mul_scalar",
    "relu", "elu", "sigmoid", "tanh", "softplus", "exp", "log", "abs", "sqrt", "square",
    "conv2d", "instance_norm", "avg_pool2", "upsample_nearest2", "resize_bilinear",
    "max_pool2d", "concat", "slice_channels", "grid_sample", "corr_volume", "corr_lookup",
    "sum", "mean", "weighted_sum", "matmul", "solve", "adam", "diff_x", "diff_y",
]  # fmt: skip

# ---------------------------------------------------------------------------
# Evaluation, self-check, serialisation.
# ---------------------------------------------------------------------------


def tensor_json(t):
    t = t.detach().to(torch.float64).contiguous()
    return {"shape": list(t.shape), "data": [float(v) for v in t.reshape(-1).tolist()]}


def loss_of(fn, values, params, grad_output):
    return torch.sum(fn(values, params) * grad_output)


class CheckFailure(Exception):
    pass


def finite_difference_check(op, case, fn, values, params, grad_output, grads, draw):
    """Central differences of L on up to 3 random elements per differentiable input."""
    h = 1e-6
    worst = 0.0
    for name, g in grads.items():
        base = values[name]
        for idx in draw.int_choice(base.numel(), 3):
            plus = {k: v.clone() for k, v in values.items()}
            minus = {k: v.clone() for k, v in values.items()}
            plus[name].view(-1)[idx] += h
            minus[name].view(-1)[idx] -= h
            with torch.no_grad():
                fd = (loss_of(fn, plus, params, grad_output) - loss_of(fn, minus, params, grad_output)).item() / (2 * h)
            an = g.reshape(-1)[idx].item()
            err = abs(fd - an) / (1.0 + abs(an))
            worst = max(worst, err)
            if err > 1e-6:
                raise CheckFailure(f"{op}/{case}: d L/d {name}[{idx}] autograd {an!r} vs central difference {fd!r}")
    return worst


def bilinear_naive(img2d, x, y, padding):
    """Textbook bilinear value of a 2-D array at pixel (x, y)."""
    h, w = len(img2d), len(img2d[0])
    if padding == "border":
        x = min(max(x, 0.0), w - 1.0)
        y = min(max(y, 0.0), h - 1.0)
    x0, y0 = math.floor(x), math.floor(y)
    total = 0.0
    for yy, wy in ((y0, 1.0 - (y - y0)), (y0 + 1, y - y0)):
        for xx, wx in ((x0, 1.0 - (x - x0)), (x0 + 1, x - x0)):
            if 0 <= xx < w and 0 <= yy < h:
                total += wy * wx * img2d[yy][xx]
    return total


def naive_forward_check(op, case, values, params, output, draw):
    """Independent loop-level evaluation of a few output elements of the ops
    whose index conventions matter most (and that FD cannot catch)."""
    out = output.detach()
    if op == "grid_sample":
        x, c = values["x"], values["coords"]
        n, ch, ho, wo = out.shape
        for flat in draw.int_choice(out.numel(), 6):
            b, k, i, j = (int(v) for v in np.unravel_index(flat, out.shape))
            ref = bilinear_naive(x[b, k].tolist(), c[b, 0, i, j].item(), c[b, 1, i, j].item(), params["padding"])
            if abs(ref - out[b, k, i, j].item()) > 1e-12:
                raise CheckFailure(f"{op}/{case}: naive bilinear {ref!r} vs {out[b, k, i, j].item()!r} at {(b, k, i, j)}")
    elif op == "corr_volume":
        f1, f2 = values["f1"][0], values["f2"][0]
        dim, h, w = f1.shape
        for flat in draw.int_choice(out.numel(), 6):
            p, _, y, x = (int(v) for v in np.unravel_index(flat, out.shape))
            i, j = divmod(int(p), w)
            ref = sum(f1[d, i, j].item() * f2[d, y, x].item() for d in range(dim)) / math.sqrt(dim)
            if abs(ref - out[p, 0, y, x].item()) > 1e-12:
                raise CheckFailure(f"{op}/{case}: naive corr {ref!r} vs {out[p, 0, y, x].item()!r}")
    elif op == "corr_lookup":
        f1, f2, c = values["f1"][0], values["f2"][0], values["coords"][0]
        dim, h, w = f1.shape
        r = params["radius"]
        win = 2 * r + 1
        for flat in draw.int_choice(out.numel(), 8):
            _, ch, i, j = (int(v) for v in np.unravel_index(flat, out.shape))
            lvl, rem = divmod(int(ch), win * win)
            a, b = divmod(rem, win)  # a offsets x, b offsets y (RAFT's order)
            # Level-l volume of pixel (i, j): 2^l x 2^l block means of the
            # level-0 correlation row, floor on odd sizes.
            row = [
                [sum(f1[d, i, j].item() * f2[d, yy, xx].item() for d in range(dim)) / math.sqrt(dim) for xx in range(w)]
                for yy in range(h)
            ]
            for _ in range(lvl):
                hh, ww = len(row) // 2, len(row[0]) // 2
                row = [
                    [(row[2 * y][2 * x] + row[2 * y][2 * x + 1] + row[2 * y + 1][2 * x] + row[2 * y + 1][2 * x + 1]) / 4.0 for x in range(ww)]
                    for y in range(hh)
                ]
            sx = c[0, i, j].item() / 2**lvl + (a - r)
            sy = c[1, i, j].item() / 2**lvl + (b - r)
            ref = bilinear_naive(row, sx, sy, "zeros")
            got = out[0, ch, i, j].item()
            if abs(ref - got) > 1e-12:
                raise CheckFailure(f"{op}/{case}: naive lookup {ref!r} vs {got!r} at channel {ch} pixel {(i, j)}")


def adam_naive_check(op, case, values, params, out):
    """Adam of Kingma & Ba with PyTorch's placement of eps (outside the sqrt of
    the bias-corrected second moment), written out element by element."""
    p = values["p"].tolist()
    m = [0.0] * len(p)
    v = [0.0] * len(p)
    b1, b2 = params["beta1"], params["beta2"]
    for t in range(1, params["steps"] + 1):
        g = values["g"][t - 1].tolist()
        for i in range(len(p)):
            m[i] = b1 * m[i] + (1.0 - b1) * g[i]
            v[i] = b2 * v[i] + (1.0 - b2) * g[i] * g[i]
            m_hat = m[i] / (1.0 - b1**t)
            v_hat = v[i] / (1.0 - b2**t)
            p[i] -= params["lr"] * m_hat / (math.sqrt(v_hat) + params["eps"])
    for i, (ref, got) in enumerate(zip(p, out.tolist())):
        if abs(ref - got) > 1e-12 * (1.0 + abs(ref)):
            raise CheckFailure(f"{op}/{case}: naive Adam p[{i}] {ref!r} vs torch {got!r}")


def run_case(op, case, params, inputs):
    draw = Draw(op, case + "/check")
    values = {name: t for name, t, _ in inputs}
    record = {
        "name": case,
        "params": params,
        "inputs": [{"name": name, **tensor_json(t), "grad": bool(g)} for name, t, g in inputs],
    }
    for name, t, _ in inputs:
        if not torch.equal(t, t.float().double()):
            raise CheckFailure(f"{op}/{case}: input {name} is not exactly representable in f32")
    if op == "adam":
        out = adam_run(values["p"], values["g"], params)
        adam_naive_check(op, case, values, params, out)
        record.update({"output": tensor_json(out), "grad_output": None, "grads": {}})
        return record, 0.0

    fn = OPS[op]
    leaves = {name: t.clone().requires_grad_(bool(g)) for name, t, g in inputs}
    out = fn(leaves, params)
    go_draw = Draw(op, case + "/grad_output")
    grad_output = go_draw.uniform(list(out.shape))
    loss = torch.sum(out * grad_output)
    wanted = [name for name, _, g in inputs if g]
    got = torch.autograd.grad(loss, [leaves[n] for n in wanted])
    grads = {n: g.detach() for n, g in zip(wanted, got)}

    worst = finite_difference_check(op, case, fn, values, params, grad_output, grads, draw)
    naive_forward_check(op, case, values, params, out, draw)

    record.update(
        {
            "output": tensor_json(out),
            "grad_output": tensor_json(grad_output),
            "grads": {n: tensor_json(g) for n, g in grads.items()},
        }
    )
    return record, worst


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default="fixtures/golden/ops", help="output folder (default: fixtures/golden/ops)")
    ap.add_argument("--only", nargs="*", help="only these ops (for debugging)")
    args = ap.parse_args()

    assert set(OP_ORDER) == set(CASES), "every op needs cases"
    assert set(OP_ORDER) - {"adam"} == set(OPS), "every op needs an implementation"

    docs = {}
    failures = []
    for op in OP_ORDER:
        if args.only and op not in args.only:
            continue
        records = []
        worst = 0.0
        failed_before = len(failures)
        for case, params, inputs in CASES[op](op):
            try:
                rec, err = run_case(op, case, params, inputs)
            except CheckFailure as e:
                failures.append(str(e))
                continue
            records.append(rec)
            worst = max(worst, err)
        docs[op] = {"op": op, "generator": GENERATOR_NAME, "cases": records}
        fd = "no grads; vs naive Adam" if op == "adam" else f"worst FD rel err {worst:.1e}"
        n_failed = len(failures) - failed_before
        status = f"self-check FAILED in {n_failed} cases" if n_failed else "self-check ok"
        print(f"{op:18s} {len(records):2d} cases   {status} ({fd})")

    if failures:
        print("SELF-CHECK FAILED, nothing written:", file=sys.stderr)
        for f in failures:
            print("  " + f, file=sys.stderr)
        sys.exit(1)

    os.makedirs(args.out, exist_ok=True)
    total = 0
    for op, doc in docs.items():
        path = os.path.join(args.out, f"{op}.json")
        text = json.dumps(doc, separators=(",", ":"), allow_nan=False) + "\n"
        with open(path, "w") as fh:
            fh.write(text)
        total += len(text.encode())
    print(f"wrote {len(docs)} files to {args.out}, {total} bytes total ({total / 1e6:.2f} MB)")


if __name__ == "__main__":
    main()
