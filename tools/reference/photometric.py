#!/usr/bin/env python3
"""PyTorch float64 reference for ovo's photometric kernels
(core/src/refine/photometric.rs): warp, Gamma-weighted residuals, their
Jacobians with respect to the pose increment and the inverse depth, the
Laplacian NLL and its gradients.

Regenerate (from the repository root):

    venv/bin/python tools/reference/photometric.py
    # --out DIR   (default fixtures/golden/photometric)

Writes DIR/cases.json. Conventions, as the Rust module documents them:
  * camera (fx, fy, cx, cy) in pixels, pixel centres at integers;
  * pose of the keyframe in frame t, row-major [R | t], X_t = R X_k + t;
  * pose increment T(xi) = expm(xi^) T, xi = (v, w), translation first,
    differentiated at xi = 0 (torch.linalg.matrix_exp, so nothing here shares
    the Rust closed-form Jacobian);
  * image t sampled by F.grid_sample(bilinear, padding_mode="border",
    align_corners=True) at the warped keyframe pixel;
  * r_c(p) = (I_t,c(p') - I_k,c(p)) / Gamma_c(p), Gamma on the keyframe grid,
    one plane shared by all channels ("shared") or one per channel;
  * loss = mean over valid (pixel, channel) terms of |r| + log Gamma;
  * status codes 0 valid, 1 bad inverse depth, 2 behind camera (Z <=
    min_depth), 3 outside [-slack, W-1+slack] x [-slack, H-1+slack],
    4 bad value.
Residual Jacobians come from torch.autograd.functional.jacobian (pose: all 6
columns; inverse depth: the diagonal), loss gradients from backward().

Inputs are drawn as float32 values (so ovo reads the same numbers) from a
seeded numpy generator. A draw is accepted only if it is safe to compare an
f32 implementation with it: every valid p' at least 1e-4 px from an integer
(bilinear kinks) and from the mask edges, every valid |I_t(p') - I_k(p)| at
least 1e-4 (the kink of |.|), every Z at least 1e-3 from min_depth. Before
writing, the script checks autograd against central differences (h = 1e-6)
of the loss in the pose increment and of a few residuals in rho, and
exits non-zero (writing nothing) if they disagree. Deterministic: single
thread, fixed seeds, Python's repr of floats; reruns are byte-identical.
"""

import argparse
import json
import os
import sys

import numpy as np
import torch
import torch.nn.functional as F

torch.set_default_dtype(torch.float64)
torch.set_num_threads(1)

EDGE_SLACK = float(np.float32(1e-3))  # ovo's photometric::EDGE_SLACK, as f32
MARGIN = 1e-4


def f32(a):
    return np.asarray(a, dtype=np.float32).astype(np.float64)


def hat(xi):
    z = torch.zeros((), dtype=xi.dtype)
    v, w = xi[:3], xi[3:]
    return torch.stack([
        torch.stack([z, -w[2], w[1], v[0]]),
        torch.stack([w[2], z, -w[0], v[1]]),
        torch.stack([-w[1], w[0], z, v[2]]),
        torch.stack([z, z, z, z]),
    ])


def warp(case, xi, rho):
    """X_t and p' for every keyframe pixel, and the mask of finite positive rho."""
    H, W = case["height"], case["width"]
    fx, fy, cx, cy = case["camera"]
    T = torch.cat([torch.tensor(case["pose"]).reshape(3, 4), torch.tensor([[0.0, 0.0, 0.0, 1.0]])])
    T = torch.linalg.matrix_exp(hat(xi)) @ T
    v, u = torch.meshgrid(torch.arange(H, dtype=torch.float64), torch.arange(W, dtype=torch.float64), indexing="ij")
    good_rho = torch.isfinite(rho) & (rho > 0)
    safe = torch.where(good_rho, rho, torch.ones_like(rho))
    xk = torch.stack([(u - cx) / fx / safe, (v - cy) / fy / safe, 1.0 / safe])  # [3, H, W]
    xt = torch.einsum("ij,jhw->ihw", T[:3, :3], xk) + T[:3, 3].reshape(3, 1, 1)
    return xt, good_rho


def forward(case, xi, rho, image_t, gamma):
    """Residuals [C, H, W] (0 where invalid), status [H, W], log Gamma per term, p'."""
    C, H, W = case["channels"], case["height"], case["width"]
    fx, fy, cx, cy = case["camera"]
    ik = torch.tensor(case["image_k"]).reshape(C, H, W)
    xt, good_rho = warp(case, xi, rho)
    z = xt[2]
    front = good_rho & (z > case["min_depth"])
    zs = torch.where(front, z, torch.ones_like(z))
    pu = fx * xt[0] / zs + cx
    pv = fy * xt[1] / zs + cy
    inside = front & (pu >= -EDGE_SLACK) & (pu <= W - 1 + EDGE_SLACK) & (pv >= -EDGE_SLACK) & (pv <= H - 1 + EDGE_SLACK)
    pus = torch.where(inside, pu, torch.zeros_like(pu))
    pvs = torch.where(inside, pv, torch.zeros_like(pv))
    grid = torch.stack([2.0 * pus / (W - 1) - 1.0, 2.0 * pvs / (H - 1) - 1.0], dim=-1)[None]
    s = F.grid_sample(image_t.reshape(1, C, H, W), grid, mode="bilinear", padding_mode="border", align_corners=True)[0]
    g = gamma.reshape(-1, H, W).expand(C, H, W)
    ok_vals = torch.isfinite(s).all(0) & torch.isfinite(ik).all(0) & (torch.isfinite(g) & (g > 0)).all(0)
    valid = inside & ok_vals
    status = torch.full((H, W), 4, dtype=torch.int64)
    status[valid] = 0
    status[~inside] = 3
    status[~front] = 2
    status[~good_rho] = 1
    gs = torch.where(valid, g, torch.ones_like(g))
    r = torch.where(valid, (s - ik) / gs, torch.zeros_like(s))
    return r, status, valid, torch.log(gs), (pu, pv, z), s - ik


def loss_of(case, xi, rho, image_t, gamma):
    r, _, valid, log_g, _, _ = forward(case, xi, rho, image_t, gamma)
    m = valid.expand_as(r)
    return (r.abs() + log_g)[m].sum() / m.sum()


def safe_to_compare(case):
    """Whether f32 and f64 agree on every discrete decision (module docstring)."""
    C, H, W = case["channels"], case["height"], case["width"]
    xi = torch.zeros(6)
    rho = torch.tensor(case["inv_depth"]).reshape(H, W)
    it = torch.tensor(case["image_t"]).reshape(C, H, W)
    gm = torch.tensor(case["gamma"])
    _, status, valid, _, (pu, pv, z), diff = forward(case, xi, rho, it, gm)
    good = torch.isfinite(rho) & (rho > 0)
    if ((z[good] - case["min_depth"]).abs() < 1e-3).any():
        return False
    front = good & (z > case["min_depth"])
    for c, n in ((pu, W), (pv, H)):
        cf = c[front]
        for edge in (-EDGE_SLACK, n - 1 + EDGE_SLACK):
            if ((cf - edge).abs() < MARGIN).any():
                return False
        cv = c[valid]
        frac = cv - torch.floor(cv)
        if ((frac < MARGIN) | (frac > 1 - MARGIN)).any():
            return False
    if (diff.abs()[valid.expand_as(diff)] < MARGIN).any():
        return False
    return (status == 0).sum() >= H * W // 2 and (status == 3).any()


def make_case(name, channels, gamma_layout, seed):
    H, W = 12, 16
    for attempt in range(1000):
        rng = np.random.default_rng([seed, attempt])
        xi0 = rng.uniform(-1, 1, 6) * np.array([0.15, 0.15, 0.1, 0.04, 0.04, 0.04])
        xi0[2] = -abs(xi0[2]) - 0.1  # frame t moves forward: near points end behind it
        base = torch.eye(4)
        T = torch.linalg.matrix_exp(hat(torch.tensor(xi0))) @ base
        rho = f32(rng.uniform(0.25, 0.7, H * W))
        # Bad inverse depths, and points so near that they end behind camera t.
        rho[5], rho[40], rho[77] = 0.0, -0.5, -3.0
        rho[100], rho[130] = 25.0, 40.0
        gsize = H * W if gamma_layout == "shared" else channels * H * W
        case = {
            "name": name,
            "channels": channels,
            "height": H,
            "width": W,
            "gamma_layout": gamma_layout,
            "min_depth": float(np.float32(1e-3)),
            "camera": [float(v) for v in f32([14.0, 13.0, 7.5, 5.5])],
            "pose": [float(v) for v in f32(T[:3].reshape(-1).numpy())],
            "image_k": [float(v) for v in f32(rng.uniform(0, 1, channels * H * W))],
            "image_t": [float(v) for v in f32(rng.uniform(0, 1, channels * H * W))],
            "inv_depth": [float(v) for v in rho],
            "gamma": [float(v) for v in f32(rng.uniform(0.1, 1.0, gsize))],
        }
        if safe_to_compare(case):
            return case, attempt
    raise SystemExit(f"{name}: no safe draw in 1000 attempts")


def expected(case):
    C, H, W = case["channels"], case["height"], case["width"]
    rho = torch.tensor(case["inv_depth"]).reshape(H, W).requires_grad_(True)
    it = torch.tensor(case["image_t"]).reshape(C, H, W).requires_grad_(True)
    gm = torch.tensor(case["gamma"]).requires_grad_(True)
    ik = torch.tensor(case["image_k"])
    xi = torch.zeros(6, requires_grad=True)
    r, status, valid, _, _, _ = forward(case, xi, rho, it, gm)
    loss = loss_of(case, xi, rho, it, gm)
    loss.backward()
    # d loss / d I_k: I_k enters r with the sign opposite to I_t(p').
    m = valid.expand_as(r)
    g = gm.detach().reshape(-1, H, W).expand(C, H, W)
    d_ik = torch.where(m, -torch.sign(r.detach()) / g, torch.zeros_like(r)) / m.sum()
    jac_xi = torch.autograd.functional.jacobian(lambda x: forward(case, x, rho.detach(), it.detach(), gm.detach())[0], torch.zeros(6))
    jac_rho = torch.autograd.functional.jacobian(lambda q: forward(case, torch.zeros(6), q.reshape(H, W), it.detach(), gm.detach())[0], rho.detach().reshape(-1))
    jac_rho = jac_rho.reshape(C, H * W, H * W).diagonal(dim1=1, dim2=2)  # [C, HW]
    jac = torch.cat([jac_xi.reshape(C * H * W, 6), jac_rho.reshape(C * H * W, 1)], dim=1)
    check(case, xi.grad, jac, rho.detach(), it.detach(), gm.detach())
    del ik
    lst = lambda t: [float(v) for v in t.detach().reshape(-1)]
    return {
        "status": [int(v) for v in status.reshape(-1)],
        "valid_pixels": int(valid.sum()),
        "residuals": lst(r),
        "jacobians": lst(jac),
        "loss": float(loss.detach()),
        "d_pose": lst(xi.grad),
        "d_inv_depth": lst(rho.grad),
        "d_image_t": lst(it.grad),
        "d_image_k": lst(d_ik),
        "d_gamma": lst(gm.grad),
    }


def check(case, d_xi, jac, rho, it, gm):
    """Autograd against central differences in float64; exits on disagreement."""
    h = 1e-6
    C, H, W = case["channels"], case["height"], case["width"]
    for i in range(6):
        e = torch.zeros(6)
        e[i] = h
        fd = (loss_of(case, e, rho, it, gm) - loss_of(case, -e, rho, it, gm)) / (2 * h)
        if abs(fd - d_xi[i]) > 1e-6 * max(1.0, abs(float(fd))):
            sys.exit(f"{case['name']}: d loss/d xi[{i}] autograd {float(d_xi[i])} vs fd {float(fd)}")
    flat = rho.reshape(-1)
    for k in range(0, H * W, 17):
        e = torch.zeros(H * W)
        e[k] = h
        up = forward(case, torch.zeros(6), (flat + e).reshape(H, W), it, gm)[0].reshape(C, -1)[:, k]
        dn = forward(case, torch.zeros(6), (flat - e).reshape(H, W), it, gm)[0].reshape(C, -1)[:, k]
        fd = (up - dn) / (2 * h)
        got = jac.reshape(C, H * W, 7)[:, k, 6]
        if ((fd - got).abs() > 1e-5 * fd.abs().clamp(min=1.0)).any():
            sys.exit(f"{case['name']}: d r/d rho at pixel {k}: jacobian {got.tolist()} vs fd {fd.tolist()}")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="fixtures/golden/photometric")
    args = ap.parse_args()
    cases = []
    for name, c, layout, seed in (("rgb_shared_gamma", 3, "shared", 1), ("gray", 1, "shared", 2), ("two_channels_per_channel_gamma", 2, "per_channel", 3)):
        case, attempt = make_case(name, c, layout, seed)
        case["expected"] = expected(case)
        case["draw_attempt"] = attempt
        cases.append(case)
        e = case["expected"]
        counts = np.bincount(e["status"], minlength=5).tolist()
        print(f"{name}: draw {attempt}, status counts {counts}, loss {e['loss']:.6f}", file=sys.stderr)
    os.makedirs(args.out, exist_ok=True)
    doc = {"generator": "tools/reference/photometric.py", "edge_slack": EDGE_SLACK, "cases": cases}
    with open(os.path.join(args.out, "cases.json"), "w") as f:
        json.dump(doc, f, separators=(",", ":"))
        f.write("\n")


if __name__ == "__main__":
    main()
