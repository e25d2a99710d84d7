#!/usr/bin/env python3
"""PyTorch float64 reference for ovo's differentiable Gauss-Newton layer
(core/src/refine/gauss_newton.rs): the same unrolled iterations, with
gradients of a loss after the layer by autograd.

Regenerate (from the repository root):

    venv/bin/python tools/reference/gauss_newton.py
    # --out DIR   (default fixtures/golden/gauss_newton)

Writes DIR/cases.json. What is computed (the Rust module docs define it):
  * per (frame f, keyframe pixel p): X = R_f ray_p / rho_p + t_f,
    p' = (fx X/Z + cx, fy Y/Z + cy), r = (I_f(p') - I_k(p)) / Gamma_f(p),
    I_f and its central-difference gradient images sampled bilinearly with
    border clipping (written out with gathers so autograd can differentiate
    the sampled gradient with respect to p');
  * the Jacobians of r in the left increment xi = (v, w) and in rho (the
    photometric module's formulas with the sampled gradient images);
  * damped normal equations (diagonal h -> (1 + lambda) h + epsilon, plus
    an optional inverse-depth prior w (rho - rho0)^2), depths eliminated by
    the Schur complement, the 6F x 6F pose system solved by
    torch.linalg.solve, depths back-substituted;
  * T <- expm(xi^) T with torch.linalg.matrix_exp (independent of the Rust
    closed-form exp and its hand-written gradient);
  * masks (valid inverse depth, Z > min_depth, p' inside the image with
    1e-3 px slack, Gamma > 0) as constants, computed from the values.
Loss after the layer: L = sum(a * pose_final) + sum(b * rho_final) with
fixed random a, b; the fixture holds every state and dL/d(gamma, rho0, pose0,
prior weight).

Self-checks before anything is written (the script exits non-zero and
writes nothing if one fails):
  * on a linear image (where central differences are the exact gradient and
    bilinear interpolation is exact) the Jacobian formulas equal autograd's
    derivative of the residual in xi (at 0) and in rho;
  * one Schur-reduced step equals the solve of the full damped normal
    equations (pose and depth unknowns together);
  * autograd's dL/d(inputs) agrees with central differences (h = 1e-6) on a
    few elements of every input, to 1e-5 relative + 1e-7 absolute;
  * the problem is safe to compare with f32 (the first seed from 11 up
    that is): every valid p' of every iteration at least 1e-5 px from an
    integer (bilinear kinks) and 1e-4 px from the mask edges, every Z at
    least 1e-3 from min_depth.
Inputs are float32 values (so ovo reads the same numbers), the scene a
textured plane seen by 2 frames at 12x16. Deterministic: single thread,
fixed seeds, Python's repr of floats; reruns are byte-identical.
"""

import argparse
import json
import math
import os
import sys

import numpy as np
import torch

torch.set_default_dtype(torch.float64)
torch.set_num_threads(1)

GENERATOR = "tools/reference/gauss_newton.py"
EDGE_SLACK = 1e-3


def f32(x):
    return torch.as_tensor(np.asarray(x, dtype=np.float32), dtype=torch.float64)


def central_difference(img, vertical):
    """img [F, H, W]; clamped neighbours, (I[+1] - I[-1]) / 2."""
    F, H, W = img.shape
    if vertical:
        up = torch.clamp(torch.arange(H) + 1, max=H - 1)
        dn = torch.clamp(torch.arange(H) - 1, min=0)
        return (img[:, up, :] - img[:, dn, :]) * 0.5
    rt = torch.clamp(torch.arange(W) + 1, max=W - 1)
    lf = torch.clamp(torch.arange(W) - 1, min=0)
    return (img[:, :, rt] - img[:, :, lf]) * 0.5


def sample_border(img, u, v):
    """Bilinear sample of img [F, H, W] at u, v [F, N] with border clipping
    (grid_sample(align_corners=True, padding_mode="border")); differentiable
    in u, v (and img)."""
    F, H, W = img.shape
    cu = torch.clamp(u, 0.0, W - 1.0)
    cv = torch.clamp(v, 0.0, H - 1.0)
    x0 = torch.floor(cu).detach()
    y0 = torch.floor(cv).detach()
    wx1, wy1 = cu - x0, cv - y0
    wx0, wy0 = (x0 + 1.0) - cu, (y0 + 1.0) - cv
    ix0, iy0 = x0.long(), y0.long()
    ix1, iy1 = torch.clamp(ix0 + 1, max=W - 1), torch.clamp(iy0 + 1, max=H - 1)
    flat = img.reshape(F, H * W)

    def tap(iy, ix):
        return torch.gather(flat, 1, iy * W + ix)

    return tap(iy0, ix0) * wx0 * wy0 + tap(iy0, ix1) * wx1 * wy0 + tap(iy1, ix0) * wx0 * wy1 + tap(iy1, ix1) * wx1 * wy1


def hat(xi):
    """xi [F, 6] (v, w) -> [F, 4, 4] twist matrices."""
    Fn = xi.shape[0]
    m = torch.zeros(Fn, 4, 4)
    v, w = xi[:, :3], xi[:, 3:]
    m = m.clone()
    m[:, 0, 1], m[:, 0, 2], m[:, 1, 2] = -w[:, 2], w[:, 1], -w[:, 0]
    m[:, 1, 0], m[:, 2, 0], m[:, 2, 1] = w[:, 2], -w[:, 1], w[:, 0]
    m[:, :3, 3] = v
    return m


def left_update(xi, pose):
    """expm(xi^) [R | t] for xi [F, 6], pose [F, 12]."""
    Fn = pose.shape[0]
    T = torch.cat([pose.reshape(Fn, 3, 4), torch.tensor([0.0, 0.0, 0.0, 1.0]).expand(Fn, 1, 4)], dim=1)
    E = torch.linalg.matrix_exp(hat(xi))
    return (E @ T)[:, :3, :].reshape(Fn, 12)


class Layer:
    def __init__(self, cfg, cam, image_k, frames):
        self.cfg, self.cam = cfg, cam
        F, H, W = cfg["frames"], cfg["height"], cfg["width"]
        self.F, self.H, self.W, self.HW = F, H, W, H * W
        fx, fy, cx, cy = cam
        pu = torch.arange(H * W) % W
        pv = torch.arange(H * W) // W
        self.rays = torch.stack([(pu - cx) / fx, (pv - cy) / fy, torch.ones(H * W), torch.zeros(H * W)])
        self.e4 = torch.zeros(4, H * W)
        self.e4[3] = 1.0
        self.image_k = image_k.reshape(H * W)
        self.frames = frames.reshape(F, H, W)
        self.gx = central_difference(self.frames, False)
        self.gy = central_difference(self.frames, True)
        lam = cfg["lambda"]
        six = 6 * F
        i = torch.arange(six)
        self.block = ((i[:, None] % F) == (i[None, :] % F)).double() + lam * torch.eye(six)
        self.floor = cfg["epsilon"] * torch.eye(six)
        self.safety = []  # (min distance to an integer, to a mask edge, of Z to min_depth) per iteration

    def linearise(self, pose, rho, gamma, image=None):
        """Residuals, Jacobians and everything the step needs at (pose, rho)."""
        F, H, W, HW = self.F, self.H, self.W, self.HW
        fx, fy, cx, cy = self.cam
        frames = self.frames if image is None else image
        gxi = self.gx if image is None else central_difference(image, False)
        gyi = self.gy if image is None else central_difference(image, True)
        m_rho = (torch.isfinite(rho) & (rho > 0)).detach()
        inv = 1.0 / torch.where(m_rho, rho, torch.ones_like(rho))
        q = self.rays * inv + self.e4
        p34 = pose.reshape(3 * F, 4)
        xyz = (p34 @ q).reshape(F, 3, HW)
        rf = (p34 @ self.rays).reshape(F, 3, HW)
        X, Y, Z = xyz[:, 0], xyz[:, 1], xyz[:, 2]
        m_z = (m_rho[None, :] & (Z > self.cfg["min_depth"])).detach()
        iz = 1.0 / torch.where(m_z, Z, torch.ones_like(Z))
        x, y = X * iz, Y * iz
        u, v = fx * x + cx, fy * y + cy
        Is = sample_border(frames, u, v)
        gxs = sample_border(gxi, u, v)
        gys = sample_border(gyi, u, v)
        inside = (u >= -EDGE_SLACK) & (u <= W - 1 + EDGE_SLACK) & (v >= -EDGE_SLACK) & (v <= H - 1 + EDGE_SLACK)
        m = (m_z & inside & (gamma > 0)).detach()
        gam = torch.where(m, gamma, torch.ones_like(gamma))
        r = torch.where(m, (Is - self.image_k[None, :]) / gam, torch.zeros_like(gam))
        gu = torch.where(m, gxs, torch.zeros_like(gxs)) * fx / gam
        gv = torch.where(m, gys, torch.zeros_like(gys)) * fy / gam
        s = gu * x + gv * y
        J = [gu * iz, gv * iz, -(s * iz), -(s * y + gv), s * x + gu, gv * x - gu * y]
        j6 = (J[0] * rf[:, 0] + J[1] * rf[:, 1] + J[2] * rf[:, 2]) * (-(inv * inv))
        # f32-safety of this linearisation point.
        with torch.no_grad():
            mv = m & torch.isfinite(u)
            fr = torch.cat([u[mv], v[mv]])
            d_int = torch.min(torch.abs(fr - torch.round(fr))).item() if fr.numel() else 1.0
            if (~m_z).any() and m_rho.all():
                pass
            ok_z = m_rho[None, :].expand_as(Z)
            d_z = torch.min(torch.abs(Z[ok_z] - self.cfg["min_depth"])).item()
            uu, vv = u[m_z], v[m_z]
            edges = torch.cat([uu + EDGE_SLACK, uu - (W - 1 + EDGE_SLACK), vv + EDGE_SLACK, vv - (H - 1 + EDGE_SLACK)])
            d_edge = torch.min(torch.abs(edges)).item()
            self.safety.append((d_int, d_edge, d_z))
        self.last_uv = (u.detach(), v.detach())
        return r, J, j6, m_rho, m

    def step(self, pose, rho, gamma, rho0=None, prior=None, dense_check=False):
        F, HW = self.F, self.HW
        lam, eps = self.cfg["lambda"], self.cfg["epsilon"]
        r, J, j6, m_rho, m = self.linearise(pose, rho, gamma)
        hdd_raw = (j6 * j6).sum(0)
        gd = (j6 * r).sum(0)
        if prior is not None:
            w = torch.where(m_rho, prior, torch.zeros_like(prior))
            hdd_raw = hdd_raw + w
            gd = gd + w * torch.where(m_rho, rho - rho0, torch.zeros_like(rho))
        hdd = hdd_raw * (1.0 + lam) + eps
        jp = torch.stack(J).reshape(6 * F, HW)  # row k * F + f
        hpd = jp * j6.repeat(6, 1)
        gp = (jp * r.repeat(6, 1)).sum(1)
        hpp = (jp @ jp.T) * self.block + self.floor
        wgt = hpd / hdd
        schur = hpp - wgt @ hpd.T
        g_red = gp - wgt @ gd
        dx = torch.linalg.solve(schur, -g_red)
        drho = -(dx @ hpd + gd) / hdd
        if dense_check:
            self.check_dense(jp, j6, r, hdd_raw, gd, dx, drho)
        xi = dx.reshape(6, F).T
        return left_update(xi, pose), rho + drho, r

    def check_dense(self, jp, j6, r, hdd_raw, gd, dx, drho):
        """The full damped normal equations, solved without the Schur trick."""
        F, HW = self.F, self.HW
        with torch.no_grad():
            n = 6 * F + HW
            Jfull = torch.zeros(F * HW, n)
            for f in range(F):
                rows = slice(f * HW, (f + 1) * HW)
                for k in range(6):
                    Jfull[rows, k * F + f] = jp[k * F + f]
                Jfull[rows, 6 * F:] = torch.diag(j6[f])
            Hm = Jfull.T @ Jfull
            g = Jfull.T @ r.reshape(-1)
            # Prior terms on the depth block (hdd_raw holds sum j6^2 + w, gd the full gradient).
            Hm[6 * F:, 6 * F:] = torch.diag(hdd_raw)
            g[6 * F:] = gd
            lam, eps = self.cfg["lambda"], self.cfg["epsilon"]
            d = torch.diagonal(Hm).clone()
            Hm = Hm + torch.diag(lam * d + eps)
            sol = torch.linalg.solve(Hm, -g)
            err = max((sol[: 6 * F] - dx).abs().max().item() / (dx.abs().max().item() + 1e-300), (sol[6 * F:] - drho).abs().max().item() / (drho.abs().max().item() + 1e-300))
            if err > 1e-8:
                fail(f"Schur step differs from the dense solve: relative {err:.3e}")

    def run(self, pose0, rho0, gamma, prior=None, dense_check=False):
        states = [(pose0, rho0)]
        pose, rho = pose0, rho0
        for _ in range(self.cfg["iterations"]):
            pose, rho, _ = self.step(pose, rho, gamma, rho0, prior, dense_check)
            states.append((pose, rho))
        return states


def fail(msg):
    print("gauss_newton.py: self-check failed: " + msg, file=sys.stderr)
    sys.exit(1)


# ---------------------------------------------------------------------------
# The scene: a textured slanted plane.
# ---------------------------------------------------------------------------

N_PLANE = np.array([0.08, -0.12, 1.0])
D_PLANE = 2.0


def texture(x, y):
    return 0.5 + 0.18 * np.sin(9.0 * x + 0.7) * np.cos(7.0 * y - 0.3) + 0.12 * np.sin(5.0 * x - 8.0 * y) + 0.08 * np.cos(13.0 * y + 2.0 * x)


def expm_np(xi):
    return torch.linalg.matrix_exp(hat(torch.tensor([xi]))).numpy()[0]


def render(H, W, cam, poses):
    fx, fy, cx, cy = cam
    pu, pv = np.meshgrid(np.arange(W), np.arange(H))
    rays = np.stack([(pu - cx) / fx, (pv - cy) / fy, np.ones_like(pu, dtype=float)], -1).reshape(-1, 3)
    lam = D_PLANE / (rays @ N_PLANE)
    pk = rays * lam[:, None]
    image_k = texture(pk[:, 0], pk[:, 1])
    rho = 1.0 / lam
    frames = []
    for T in poses:
        R, t = T[:3, :3], T[:3, 3]
        rn = R @ N_PLANE
        lam_t = (D_PLANE + rn @ t) / (rays @ rn)
        xk = (rays * lam_t[:, None] - t) @ R  # R^T (lambda f - t), row vectors
        frames.append(texture(xk[:, 0], xk[:, 1]))
    return image_k, np.stack(frames), rho


def make_case(seed):
    rng = np.random.default_rng(seed)
    F, H, W = 2, 12, 16
    cam = [float(np.float32(v)) for v in (12.8, 12.8, 7.5, 5.5)]
    true = [expm_np([-0.06 * s, 0.025 * s, -0.04 * s, 0.006 * s, 0.012 * s, -0.004 * s]) for s in (1.0, 2.0)]
    image_k, frames, rho = render(H, W, cam, true)
    pose0 = []
    for i, T in enumerate(true):
        tn = np.linalg.norm(T[:3, 3])
        xi = np.concatenate([0.1 * tn * rng.uniform(-1, 1, 3), rng.uniform(-0.03, 0.03, 3)])
        pose0.append((expm_np(list(xi)) @ T)[:3, :].reshape(-1))
    cfg = {"frames": F, "height": H, "width": W, "iterations": 3, "lambda": 0.0, "epsilon": 1e-4, "min_depth": 1e-3}
    inputs = {
        "image_k": f32(image_k).reshape(1, 1, H, W),
        "frames": f32(frames).reshape(F, 1, H, W),
        "gamma": f32(rng.uniform(0.05, 0.2, (1, F, H, W))),
        "inv_depth": f32(rho * (1.0 + rng.uniform(-0.05, 0.05, H * W))).reshape(1, 1, H, W),
        "pose": f32(np.stack(pose0)),
        "prior_weight": f32(rng.uniform(10.0, 40.0, (1, 1, H, W))),
    }
    weights = {"pose": f32(rng.uniform(-1, 1, (F, 12))), "inv_depth": f32(rng.uniform(-1, 1, H * W))}
    return cfg, cam, inputs, weights


def forward(cfg, cam, inp, weights, dense_check=False):
    layer = Layer(cfg, cam, inp["image_k"], inp["frames"])
    HW = cfg["height"] * cfg["width"]
    states = layer.run(inp["pose"], inp["inv_depth"].reshape(HW), inp["gamma"].reshape(cfg["frames"], HW), inp["prior_weight"].reshape(HW), dense_check)
    pose, rho = states[-1]
    loss = (weights["pose"] * pose).sum() + (weights["inv_depth"] * rho).sum()
    return loss, states, layer


def check_jacobians(cfg, cam):
    """Linear image: the Jacobian formulas equal autograd's derivatives."""
    F, H, W = cfg["frames"], cfg["height"], cfg["width"]
    pu, pv = np.meshgrid(np.arange(W), np.arange(H))
    lin = torch.tensor(np.stack([0.03 * pu - 0.02 * pv + 0.4, -0.01 * pu + 0.05 * pv + 0.2]))
    image_k = torch.rand(H * W, generator=torch.Generator().manual_seed(3))
    layer = Layer(cfg, cam, image_k, lin)
    pose = torch.tensor(np.stack([expm_np([0.05, -0.02, 0.03, 0.01, 0.02, -0.01])[:3].reshape(-1), expm_np([-0.04, 0.03, 0.02, -0.02, 0.01, 0.015])[:3].reshape(-1)]))
    rho = torch.tensor(np.random.default_rng(4).uniform(0.3, 0.6, H * W))
    gamma = torch.tensor(np.random.default_rng(5).uniform(0.1, 0.3, (F, H * W)))
    r, J, j6, _, m = layer.linearise(pose, rho, gamma)
    u, v = layer.last_uv
    # Taps away from the border rows and columns, where central differences are one-sided.
    interior = m & (u > 1.0) & (u < W - 2.0) & (v > 1.0) & (v < H - 2.0)
    if interior.sum() < F * H * W // 4:
        fail("too few interior pixels in the linear-image Jacobian check")
    xi = torch.zeros(F, 6, requires_grad=True)
    jac = torch.autograd.functional.jacobian(lambda z: layer.linearise(left_update(z, pose), rho, gamma)[0], xi)  # [F, HW, F, 6]
    worst = 0.0
    sel = interior.double()
    for f in range(F):
        for k in range(6):
            want = jac[f, :, f, k]
            worst = max(worst, ((J[k][f] - want).abs() * sel[f]).max().item())
    jr = torch.autograd.functional.jacobian(lambda z: layer.linearise(pose, z, gamma)[0], rho)  # [F, HW, HW]
    for f in range(F):
        worst = max(worst, ((j6[f] - torch.diagonal(jr[f])).abs() * sel[f]).max().item())
    if worst > 1e-9:
        fail(f"Jacobian formulas differ from autograd on a linear image by {worst:.3e}")
    return worst


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default="fixtures/golden/gauss_newton")
    args = ap.parse_args()
    # The first seed (from 11 up) whose every iteration is f32-safe.
    for seed in range(11, 111):
        cfg, cam, inp, weights = make_case(seed)
        leaves = {k: v.clone().requires_grad_(k != "image_k" and k != "frames") for k, v in inp.items()}
        loss, states, layer = forward(cfg, cam, leaves, weights, dense_check=True)
        d_int, d_edge, d_z = (min(s[i] for s in layer.safety) for i in range(3))
        if d_int >= 1e-5 and d_edge >= 1e-4 and d_z >= 1e-3:
            break
    else:
        fail("no f32-safe draw in 100 seeds")
    jac_err = check_jacobians(cfg, cam)
    loss.backward()
    grads = {k: leaves[k].grad for k in ("gamma", "inv_depth", "pose", "prior_weight")}
    # Central differences on a few elements of every input.
    worst_fd = 0.0
    g = torch.Generator().manual_seed(9)
    for name, gr in grads.items():
        flat = inp[name].reshape(-1)
        for idx in torch.randperm(flat.numel(), generator=g)[:4].tolist():
            h = 1e-6
            vals = []
            for sgn in (1.0, -1.0):
                mod = {k: v.clone() for k, v in inp.items()}
                mod[name].reshape(-1)[idx] += sgn * h
                with torch.no_grad():
                    vals.append(forward(cfg, cam, mod, weights)[0].item())
            fd = (vals[0] - vals[1]) / (2 * h)
            ad = gr.reshape(-1)[idx].item()
            # FD rounding noise is ~1e-15 |L| / h ~ 1e-8: a 1e-7 absolute floor.
            rel = abs(fd - ad) / (1e-5 * max(abs(ad), abs(fd)) + 1e-7)
            worst_fd = max(worst_fd, rel)
            if rel > 1.0:
                fail(f"d loss / d {name}[{idx}]: autograd {ad} vs central difference {fd}")

    def tj(t):
        t = t.detach().contiguous()
        return {"shape": list(t.shape), "data": [float(v) for v in t.reshape(-1).tolist()]}

    doc = {
        "generator": GENERATOR,
        "config": cfg,
        "camera": cam,
        "inputs": {k: tj(v) for k, v in inp.items()},
        "loss_weights": {k: tj(v) for k, v in weights.items()},
        "states": [{"pose": tj(p), "inv_depth": tj(r)} for p, r in states],
        "loss": float(loss.item()),
        "grads": {k: tj(v) for k, v in grads.items()},
        "seed": seed,
        "self_check": {"jacobian_linear_image_max_err": jac_err, "fd_worst_rel": worst_fd, "min_dist_to_integer": d_int, "min_dist_to_mask_edge": d_edge},
    }
    os.makedirs(args.out, exist_ok=True)
    path = os.path.join(args.out, "cases.json")
    with open(path, "w") as fh:
        json.dump(doc, fh, indent=None, separators=(",", ":"))
        fh.write("\n")
    print(f"wrote {path}: loss {loss.item():.6f}, FD worst {worst_fd:.2f} x bound (1e-5 rel + 1e-7), linear-image Jacobian err {jac_err:.2e}, kink distance {d_int:.2e}, edge distance {d_edge:.2e}")


if __name__ == "__main__":
    main()
