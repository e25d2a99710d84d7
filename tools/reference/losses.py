#!/usr/bin/env python3
"""PyTorch float64 reference for ovo's online-adaptation losses
(core/src/learn/losses.rs).

Regenerate (from the repository root):

    venv/bin/python tools/reference/losses.py
    # --out DIR   (default fixtures/golden/losses)

Writes DIR/cases.json: per case the loss name, its parameters, the inputs
(float32-representable values, stored as float64), the float64 output and
the gradients with respect to every differentiable input. For a scalar loss
the gradient is that of the loss itself; for the rigid flow (a map) it is
that of L = sum(flow * grad_output).

The losses, written independently of the Rust code from their sources:
  * smoothness: Monodepth2 layers.py `get_smooth_loss` (|d G| * exp(-mean_c
    |d I|), mean over all entries, x plus y) with the trainer's optional
    `norm_disp = disp / (disp.mean(2, True).mean(3, True) + 1e-7)`;
  * depth NLL: mean over valid pixels of |1/D' - 1/D| / Sigma + log Sigma;
  * flow L1: mean over valid (pixel, channel) entries of |F - F'|;
  * photometric NLL: I_t sampled at p + F (grid_sample, bilinear, border,
    align_corners=True, pixel coordinates as RAFT's bilinear_sampler), mean
    over valid (pixel, channel) terms of |I_hat - I_k| / Gamma + log Gamma;
    valid: extra mask, p + F inside [-slack, W-1+slack] x [-slack, H-1+slack]
    (slack = ovo's photometric EDGE_SLACK), Gamma > 0;
  * rigid flow: X = R (K^-1 p) / rho + t, p' = (fx X/Z + cx, fy Y/Z + cy),
    flow = p' - p where rho > 0 and Z > min_depth, else 0;
  * sequence loss: princeton-vl/RAFT train.py `sequence_loss` (valid >= 0.5
    and |f_gt| < max_flow, weights gamma^(n-i-1), mean over all entries);
  * online: L = w_pho L_pho + w_d (L_d + s_d smooth(norm 1/D)) + w_f (L_flow
    + s_f smooth(F)), images of both smoothness terms = I_k.

Draws avoid kinks so that f32 and float64 agree on every discrete decision:
every |difference| of inputs under an |.| at least 1e-5 (1e-4 for
|I_hat - I_k|, which carries f32 rounding), every sampling coordinate at
least 0.05 px from an integer (hence from the image bounds), every |f_gt|
at least 1e-2 from max_flow. Before writing, autograd is checked against
central differences (h = 1e-6) on random elements of every differentiable
input; the script exits non-zero and writes nothing on a mismatch.
Deterministic (single thread, seeds from case names, Python float repr).
"""

import argparse
import json
import os
import sys
import zlib

import numpy as np
import torch
import torch.nn.functional as F

torch.set_default_dtype(torch.float64)
torch.set_num_threads(1)

EDGE_SLACK = float(np.float32(1e-3))
KINK = 1e-5  # |differences| of f32 inputs (exact sign in f32; FD step 1e-6)
SAMPLED_KINK = 1e-4  # |I_hat - I_k| (I_hat carries f32 rounding)
COORD_MARGIN = 0.05
DEFAULT_WEIGHTS = {"photometric": 1.0, "depth": 1.0, "flow": 1.0, "depth_smoothness": float(np.float32(1e-3)), "flow_smoothness": 1.0}


class Draw:
    def __init__(self, name):
        self.rng = np.random.default_rng(zlib.crc32(name.encode()))

    def uniform(self, shape, lo, hi):
        return torch.from_numpy(self.rng.uniform(lo, hi, size=shape).astype(np.float32).astype(np.float64))

    def non_integer(self, shape, lo, hi):
        """Uniform in [lo, hi], every value at least COORD_MARGIN from an
        integer (bilinear kinks; pixel + flow then is too)."""
        x = self.uniform(shape, lo, hi)
        frac = x - torch.floor(x)
        x = torch.where(frac < COORD_MARGIN, x + COORD_MARGIN, x)
        x = torch.where(frac > 1.0 - COORD_MARGIN, x - COORD_MARGIN, x)
        return x.float().double()

    def mask(self, shape, p):
        return torch.from_numpy((self.rng.uniform(0.0, 1.0, size=shape) < p).astype(np.float64))


def f32(v):
    return float(np.float32(v))


# ---------------------------------------------------------------------------
# The losses (float64).
# ---------------------------------------------------------------------------


def smoothness(g, img, normalise):
    if normalise:
        g = g / (g.mean(2, True).mean(3, True) + 1e-7)
    gx = torch.abs(g[:, :, :, :-1] - g[:, :, :, 1:])
    gy = torch.abs(g[:, :, :-1, :] - g[:, :, 1:, :])
    ix = torch.mean(torch.abs(img[:, :, :, :-1] - img[:, :, :, 1:]), 1, keepdim=True)
    iy = torch.mean(torch.abs(img[:, :, :-1, :] - img[:, :, 1:, :]), 1, keepdim=True)
    return (gx * torch.exp(-ix)).mean() + (gy * torch.exp(-iy)).mean()


def depth_nll(inv_depth, sigma, target, mask):
    m = mask != 0
    term = torch.abs(target - inv_depth) / sigma + torch.log(sigma)
    return term[m].mean()


def flow_l1(flow, target, mask):
    m = (mask != 0).expand(-1, 2, -1, -1)
    return torch.abs(flow - target)[m].mean()


def pixel_grid(n, h, w, like=None):
    # `like`: the tensor the grid is added to (its dtype and device), so that
    # tools/pretrain_torch.py can run these losses in float32 and on a GPU.
    dt, dev = (torch.float64, None) if like is None else (like.dtype, like.device)
    ys, xs = torch.meshgrid(torch.arange(h, dtype=dt, device=dev), torch.arange(w, dtype=dt, device=dev), indexing="ij")
    return torch.stack([xs, ys]).unsqueeze(0).expand(n, -1, -1, -1)


def sample_border(img, coords):
    """Bilinear at pixel coordinates coords [N,2,H,W] (x, y): RAFT's
    bilinear_sampler normalisation with align_corners=True, border padding."""
    h, w = img.shape[-2:]
    gx = 2.0 * coords[:, 0] / (w - 1) - 1.0
    gy = 2.0 * coords[:, 1] / (h - 1) - 1.0
    return F.grid_sample(img, torch.stack([gx, gy], dim=-1), mode="bilinear", padding_mode="border", align_corners=True)


def photometric_valid(image_k, flow, gamma, extra):
    n, c, h, w = image_k.shape
    coords = (pixel_grid(n, h, w, flow) + flow).detach()
    ok = (coords[:, 0] >= -EDGE_SLACK) & (coords[:, 0] <= w - 1 + EDGE_SLACK) & (coords[:, 1] >= -EDGE_SLACK) & (coords[:, 1] <= h - 1 + EDGE_SLACK)
    ok = ok & (gamma.detach() > 0).all(dim=1)
    if extra is not None:
        ok = ok & (extra[:, 0] != 0)
    return ok.unsqueeze(1).expand(-1, c, -1, -1)


def photometric_nll(image_k, image_t, flow, gamma, extra):
    n, c, h, w = image_k.shape
    valid = photometric_valid(image_k, flow, gamma, extra)
    sampled = sample_border(image_t, pixel_grid(n, h, w, flow) + flow)
    g = gamma.expand(-1, c, -1, -1)
    term = torch.abs(sampled - image_k) / g + torch.log(g)
    return term[valid].mean()


def rigid_flow(inv_depth, pose, cam, min_depth):
    fx, fy, cx, cy = cam
    f = pose.shape[0]
    _, _, h, w = inv_depth.shape
    grid = pixel_grid(1, h, w)[0]
    rays = torch.stack([(grid[0] - cx) / fx, (grid[1] - cy) / fy, torch.ones(h, w)]).reshape(3, -1)
    rho = inv_depth.reshape(-1)
    ok_rho = rho > 0
    rho_s = torch.where(ok_rho, rho, torch.ones_like(rho))
    xk = rays / rho_s
    p = pose.reshape(f, 3, 4)
    xt = p[:, :, :3] @ xk + p[:, :, 3:]
    z = xt[:, 2]
    ok = ok_rho.unsqueeze(0) & (z > min_depth)
    z_s = torch.where(ok, z, torch.ones_like(z))
    u = fx * xt[:, 0] / z_s + cx - grid[0].reshape(-1)
    v = fy * xt[:, 1] / z_s + cy - grid[1].reshape(-1)
    flow = torch.stack([torch.where(ok, u, torch.zeros_like(u)), torch.where(ok, v, torch.zeros_like(v))], dim=1)
    return flow.reshape(f, 2, h, w), ok.reshape(f, 1, h, w)


def sequence_loss(preds, gt, valid, gamma, max_flow):
    n_predictions = len(preds)
    flow_loss = 0.0
    mag = torch.sum(gt**2, dim=1).sqrt()
    v = (valid[:, 0] >= 0.5) & (mag < max_flow)
    for i in range(n_predictions):
        i_weight = gamma ** (n_predictions - i - 1)
        i_loss = (preds[i] - gt).abs()
        flow_loss = flow_loss + i_weight * (v[:, None] * i_loss).mean()
    return flow_loss


def online(t, p):
    w = p["weights"]
    lp = photometric_nll(t["image_k"], t["image_t"], t["warp_flow"], t["gamma"], t.get("warp_mask"))
    ld = depth_nll(t["inv_depth"], t["sigma"], t["target_inv_depth"], t["depth_mask"])
    sd = smoothness(t["inv_depth"], t["image_k"], True)
    lf = flow_l1(t["flow"], t["target_flow"], t["flow_mask"])
    sf = smoothness(t["flow"], t["image_k"], False)
    return w["photometric"] * lp + w["depth"] * (ld + w["depth_smoothness"] * sd) + w["flow"] * (lf + w["flow_smoothness"] * sf)


LOSSES = {
    "smoothness": lambda t, p: smoothness(t["g"], t["image"], p["normalise"]),
    "depth_nll": lambda t, p: depth_nll(t["inv_depth"], t["sigma"], t["target"], t["mask"]),
    "flow_l1": lambda t, p: flow_l1(t["flow"], t["target"], t["mask"]),
    "photometric_nll": lambda t, p: photometric_nll(t["image_k"], t["image_t"], t["flow"], t["gamma"], t.get("mask")),
    "rigid_flow": lambda t, p: rigid_flow(t["inv_depth"], t["pose"], p["camera"], p["min_depth"])[0],
    "sequence_loss": lambda t, p: sequence_loss([t[f"pred{i}"] for i in range(p["predictions"])], t["gt"], t["valid"], p["gamma"], p["max_flow"]),
    "online": online,
}

# ---------------------------------------------------------------------------
# Kink checks (a draw is redrawn until it passes).
# ---------------------------------------------------------------------------


def diffs_clear(x):
    return bool((x[..., 1:] - x[..., :-1]).abs().min() > KINK and (x[..., 1:, :] - x[..., :-1, :]).abs().min() > KINK)


def coords_clear(flow):
    n, _, h, w = flow.shape
    c = pixel_grid(n, h, w) + flow
    frac = c - torch.floor(c)
    return bool(((frac > COORD_MARGIN) & (frac < 1 - COORD_MARGIN)).all())


def photometric_clear(image_k, image_t, flow):
    n, c, h, w = image_k.shape
    s = sample_border(image_t, pixel_grid(n, h, w) + flow)
    return coords_clear(flow) and bool((s - image_k).abs().min() > SAMPLED_KINK)


# ---------------------------------------------------------------------------
# Cases: (name, loss, params, [(input, tensor, requires grad)]).
# ---------------------------------------------------------------------------


def redraw(name, make, clear):
    for attempt in range(1000):
        out = make(Draw(f"{name}/{attempt}"))
        if clear(out):
            return out
    raise SystemExit(f"{name}: no kink-free draw in 1000 attempts")


def cases():
    out = []
    for name, n, cg, ci, h, w, normalise, lo, hi in [
        ("smooth_disp_norm_n2_rgb", 2, 1, 3, 12, 16, True, 0.05, 1.0),
        ("smooth_flow_n2_rgb", 2, 2, 3, 12, 16, False, -3.0, 3.0),
        ("smooth_disp_gray_n1", 1, 1, 1, 9, 11, True, 0.05, 1.0),
        ("smooth_disp_raw_n1_rgb", 1, 1, 3, 9, 11, False, 0.05, 1.0),
    ]:
        g, img = redraw(name, lambda d: (d.uniform([n, cg, h, w], lo, hi), d.uniform([n, ci, h, w], 0.0, 1.0)), lambda t: diffs_clear(t[0]) and diffs_clear(t[1].mean(1, keepdim=True)) and all(diffs_clear(t[1][:, k : k + 1]) for k in range(ci)))
        out.append((name, "smoothness", {"normalise": normalise}, [("g", g, True), ("image", img, True)]))

    def nll_draw(d):
        s = [2, 1, 12, 16]
        return d.uniform(s, 0.05, 1.0), d.uniform(s, 0.1, 1.0), d.uniform(s, 0.05, 1.0), d.mask(s, 0.7)

    inv, sig, tgt, m = redraw("depth_nll_n2", nll_draw, lambda t: bool((t[2] - t[0]).abs().min() > KINK))
    out.append(("depth_nll_n2", "depth_nll", {}, [("inv_depth", inv, True), ("sigma", sig, True), ("target", tgt, False), ("mask", m, False)]))

    def l1_draw(d):
        return d.uniform([2, 2, 12, 16], -4.0, 4.0), d.uniform([2, 2, 12, 16], -4.0, 4.0), d.mask([2, 1, 12, 16], 0.6)

    fl, ft, fm = redraw("flow_l1_n2", l1_draw, lambda t: bool((t[0] - t[1]).abs().min() > KINK))
    out.append(("flow_l1_n2", "flow_l1", {}, [("flow", fl, True), ("target", ft, False), ("mask", fm, False)]))

    for name, n, c, h, w, with_mask, cg in [
        ("photometric_n2_rgb_mask", 2, 3, 12, 16, True, 1),
        ("photometric_n1_gray", 1, 1, 9, 11, False, 1),
        ("photometric_n1_rgb_gamma_per_channel", 1, 3, 9, 11, True, 3),
    ]:

        def ph_draw(d, n=n, c=c, h=h, w=w, cg=cg):
            ik = d.uniform([n, c, h, w], 0.0, 1.0)
            it = d.uniform([n, c, h, w], 0.0, 1.0)
            # Up to ~2.5 px: some pixels leave the image (masked).
            flow = d.non_integer([n, 2, h, w], -2.5, 2.5)
            gamma = d.uniform([n, cg, h, w], 0.2, 1.0)
            mask = d.mask([n, 1, h, w], 0.8)
            return ik, it, flow, gamma, mask

        ik, it, flow, gamma, mask = redraw(name, ph_draw, lambda t: photometric_clear(t[0], t[1], t[2]))
        ins = [("image_k", ik, True), ("image_t", it, True), ("flow", flow, True), ("gamma", gamma, True)]
        if with_mask:
            ins.append(("mask", mask, False))
        out.append((name, "photometric_nll", {}, ins))

    cam = [f32(14.0), f32(13.0), f32(7.5), f32(5.5)]
    d = Draw("rigid_flow_f2")
    rho = d.uniform([1, 1, 12, 16], 0.2, 0.6)
    rho.view(-1)[[5, 40, 77]] = torch.tensor([-0.3, -0.05, -1.0])  # masked pixels
    rho = rho.float().double()
    poses = []
    for k in range(2):
        xi = d.rng.uniform(-0.08, 0.08, size=6)
        hat = torch.zeros(4, 4)
        hat[:3, 3] = torch.tensor(xi[:3])
        wx, wy, wz = xi[3:]
        hat[:3, :3] = torch.tensor([[0.0, -wz, wy], [wz, 0.0, -wx], [-wy, wx, 0.0]])
        poses.append(torch.linalg.matrix_exp(hat)[:3].reshape(-1))
    pose = torch.stack(poses).float().double()
    out.append(("rigid_flow_f2", "rigid_flow", {"camera": cam, "min_depth": f32(1e-3)}, [("inv_depth", rho, True), ("pose", pose, True)]))

    for name, npred, max_flow in [("sequence_n2_p3_maxflow5", 3, 5.0), ("sequence_n1_p4_raft_max", 4, 400.0)]:
        nb = 2 if npred == 3 else 1

        def sq_draw(d, npred=npred, nb=nb):
            gt = d.uniform([nb, 2, 10, 12], -5.0, 5.0)
            preds = [d.uniform([nb, 2, 10, 12], -5.0, 5.0) for _ in range(npred)]
            valid = d.mask([nb, 1, 10, 12], 0.8)
            return gt, preds, valid

        def sq_clear(t, max_flow=max_flow):
            gt, preds, _ = t
            mag = torch.sum(gt**2, dim=1).sqrt()
            return bool((mag - max_flow).abs().min() > 1e-2) and all(bool((p - gt).abs().min() > KINK) for p in preds)

        gt, preds, valid = redraw(name, sq_draw, sq_clear)
        ins = [(f"pred{i}", p, True) for i, p in enumerate(preds)] + [("gt", gt, False), ("valid", valid, False)]
        out.append((name, "sequence_loss", {"predictions": npred, "gamma": f32(0.8), "max_flow": f32(max_flow)}, ins))

    def on_draw(d):
        n, c, h, w = 1, 3, 12, 16
        s1 = [n, 1, h, w]
        return {
            "image_k": d.uniform([n, c, h, w], 0.0, 1.0),
            "image_t": d.uniform([n, c, h, w], 0.0, 1.0),
            "inv_depth": d.uniform(s1, 0.05, 1.0),
            "sigma": d.uniform(s1, 0.1, 1.0),
            "flow": d.uniform([n, 2, h, w], -3.0, 3.0),
            "gamma": d.uniform(s1, 0.2, 1.0),
            "target_inv_depth": d.uniform(s1, 0.05, 1.0),
            "depth_mask": d.mask(s1, 0.7),
            "target_flow": d.uniform([n, 2, h, w], -3.0, 3.0),
            "flow_mask": d.mask(s1, 0.6),
            "warp_flow": d.non_integer([n, 2, h, w], -2.0, 2.0),
            "warp_mask": d.mask(s1, 0.9),
        }

    def on_clear(t):
        return (
            photometric_clear(t["image_k"], t["image_t"], t["warp_flow"])
            and diffs_clear(t["inv_depth"])
            and diffs_clear(t["flow"])
            and all(diffs_clear(t["image_k"][:, k : k + 1]) for k in range(3))
            and bool((t["target_inv_depth"] - t["inv_depth"]).abs().min() > KINK)
            and bool((t["target_flow"] - t["flow"]).abs().min() > KINK)
        )

    t = redraw("online_n1_rgb", on_draw, on_clear)
    grads = {"inv_depth", "sigma", "flow", "gamma", "warp_flow"}
    out.append(("online_n1_rgb", "online", {"weights": DEFAULT_WEIGHTS}, [(k, v, k in grads) for k, v in t.items()]))
    return out


# ---------------------------------------------------------------------------
# Evaluation, self-check, serialisation.
# ---------------------------------------------------------------------------


def tensor_json(t):
    t = t.detach().to(torch.float64).contiguous()
    return {"shape": list(t.shape), "data": [float(v) for v in t.reshape(-1).tolist()]}


def run(name, loss, params, inputs):
    for iname, t, _ in inputs:
        if not torch.equal(t, t.float().double()):
            raise SystemExit(f"{name}: input {iname} is not exactly representable in f32")
    fn = LOSSES[loss]
    leaves = {k: v.clone().requires_grad_(g) for k, v, g in inputs}
    out = fn(leaves, params)
    grad_output = None
    if out.dim() > 0:
        grad_output = Draw(name + "/grad_output").uniform(list(out.shape), -1.0, 1.0)
        scalar = torch.sum(out * grad_output)
    else:
        scalar = out
    wanted = [k for k, _, g in inputs if g]
    got = torch.autograd.grad(scalar, [leaves[k] for k in wanted])
    grads = dict(zip(wanted, got))

    # Central differences on random elements of every differentiable input.
    values = {k: v for k, v, _ in inputs}
    d = Draw(name + "/fd")
    hstep = 1e-6
    worst = 0.0

    def value(vals):
        with torch.no_grad():
            o = fn(vals, params)
            return (torch.sum(o * grad_output) if grad_output is not None else o).item()

    for k in wanted:
        for idx in d.rng.choice(values[k].numel(), size=min(6, values[k].numel()), replace=False):
            plus = {a: b.clone() for a, b in values.items()}
            minus = {a: b.clone() for a, b in values.items()}
            plus[k].view(-1)[idx] += hstep
            minus[k].view(-1)[idx] -= hstep
            fd = (value(plus) - value(minus)) / (2 * hstep)
            an = grads[k].reshape(-1)[idx].item()
            err = abs(fd - an) / (1.0 + abs(an))
            worst = max(worst, err)
            if err > 1e-6:
                raise SystemExit(f"SELF-CHECK FAILED, nothing written: {name}: d/d {k}[{idx}] autograd {an!r} vs FD {fd!r}")
    rec = {
        "name": name,
        "loss": loss,
        "params": params,
        "inputs": [{"name": k, **tensor_json(v), "grad": bool(g)} for k, v, g in inputs],
        "output": tensor_json(out),
        "grad_output": tensor_json(grad_output) if grad_output is not None else None,
        "grads": {k: tensor_json(v) for k, v in grads.items()},
    }
    return rec, worst


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default="fixtures/golden/losses")
    args = ap.parse_args()
    records = []
    for name, loss, params, inputs in cases():
        rec, worst = run(name, loss, params, inputs)
        out = rec["output"]["data"]
        print(f"{name:28s} {loss:16s} value[0] {out[0]:+.6e}  worst FD rel err {worst:.1e}")
        records.append(rec)
    doc = {"generator": "tools/reference/losses.py", "edge_slack": EDGE_SLACK, "cases": records}
    os.makedirs(args.out, exist_ok=True)
    path = os.path.join(args.out, "cases.json")
    text = json.dumps(doc, separators=(",", ":"), allow_nan=False) + "\n"
    with open(path, "w") as fh:
        fh.write(text)
    print(f"wrote {path}: {len(records)} cases, {len(text.encode()) / 1e6:.2f} MB")


if __name__ == "__main__":
    sys.exit(main())
