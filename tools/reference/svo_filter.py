#!/usr/bin/env python3
"""Reference for ovo's Bayesian inverse-depth filter (core/src/refine/filter.rs).

A port, in float64 (plain CPython floats: IEEE double, no fused multiply-add),
of SVO's `DepthFilter::updateSeed` and `DepthFilter::computeTau`
(uzh-rpg/rpg_svo, svo/src/depth_filter.cpp), with the seed initialised from a
DepthNet prior as in METHOD.md step 10, and SVO's `Seed` storage in float32
(every field is rounded to float32 after each update, as SVO's `float` fields
are). ovo's conventions on top of SVO, mirrored here:

- depths are z-depths: the range along the unit bearing is `depth / f_z`, and
  SVO's tau (a range error) is scaled back by `f_z`;
- an update that would leave a non-finite or degenerate seed is refused;
- converged or diverged seeds take no further updates.

It generates seeded sequences of measurements (inliers: inverse depth with
Gaussian noise of the one-pixel standard deviation around the truth; outliers:
uniform over the seed's inverse-depth range) and writes, for every step, the
measurement and the expected seed state to fixtures/golden/filter/sequences.json.

    venv/bin/python tools/reference/svo_filter.py            # write the fixture
    venv/bin/python tools/reference/svo_filter.py --f32-study  # why the core updates in f64
"""

import argparse
import json
import math
import os
import random
import struct
import sys

import numpy as np

SQRT_2PI = 2.5066282746310002
Z_MIN_FLOOR = 1e-6
TAU_DEPTH_FLOOR = 1e-7
F32_MIN_POSITIVE = 2.0 ** -126

PARAMS = {"prior_a": 10.0, "prior_b": 10.0, "convergence_ratio": 200.0, "eta_outlier": 0.1}
FOCAL = 200.0  # px; a 192x256 TUM-like camera
CX, CY = 128.0, 96.0


def f32(x):
    """Round a float64 to the nearest float32 (inf on overflow), as a Python float."""
    with np.errstate(over="ignore", invalid="ignore"):
        return float(np.float32(x))


def f32_hex(x):
    return "%08x" % struct.unpack(">I", struct.pack(">f", x))[0]


def f64_hex(x):
    return "%016x" % struct.unpack(">Q", struct.pack(">d", x))[0]


def dot(u, v):
    return u[0] * v[0] + u[1] * v[1] + u[2] * v[2]


def acos(x):
    return math.acos(x) if -1.0 <= x <= 1.0 else math.nan


def px_error_angle(focal_px):
    return 2.0 * math.atan(1.0 / (2.0 * focal_px))


def compute_tau(t, f, rng, angle):
    """SVO computeTau: range error for a one-pixel angular error (NaN if degenerate)."""
    a = [f[0] * rng - t[0], f[1] * rng - t[1], f[2] * rng - t[2]]
    t_norm = math.sqrt(dot(t, t))
    a_norm = math.sqrt(dot(a, a))
    alpha = acos(dot(f, t) / t_norm)
    beta = acos(dot(a, [-t[0], -t[1], -t[2]]) / (t_norm * a_norm))
    beta_plus = beta + angle
    gamma_plus = math.pi - alpha - beta_plus
    if not gamma_plus > 0.0:
        return math.nan
    z_plus = t_norm * math.sin(beta_plus) / math.sin(gamma_plus)
    return z_plus - rng


def measurement_new(inv_depth, tau2):
    ok = math.isfinite(inv_depth) and inv_depth > 0.0 and math.isfinite(tau2) and tau2 >= F32_MIN_POSITIVE
    return (inv_depth, tau2) if ok else None


def measurement_from_triangulation(ray, depth, t, angle):
    """(inv_depth, tau2, tau_range) or an error name, as ovo's Measurement::from_triangulation."""
    if not all(math.isfinite(v) for v in list(ray) + list(t) + [depth]) or not math.isfinite(angle):
        return "non_finite"
    if not depth > 0.0 or not ray[2] > 0.0:
        return "behind_camera"
    if dot(t, t) == 0.0:
        return "no_baseline"
    n = math.sqrt(dot(ray, ray))
    f = [ray[0] / n, ray[1] / n, ray[2] / n]
    d = depth
    rng = d / f[2]
    tau_range = compute_tau(t, f, rng, angle)
    if not (math.isfinite(tau_range) and tau_range > 0.0):
        return "degenerate"
    tau = tau_range * f[2]
    near = d - tau if d - tau > TAU_DEPTH_FLOOR else TAU_DEPTH_FLOOR
    tau_inv = 0.5 * (1.0 / near - 1.0 / (d + tau))
    tau2 = f32(tau_inv * tau_inv)
    inv_depth = f32(1.0 / d)
    m = measurement_new(inv_depth, tau2)
    if m is None:
        return "degenerate"
    return (m[0], m[1], tau_range)


def seed_valid(s):
    return all(math.isfinite(v) and v > 0.0 for v in s.values()) and s["sigma2"] >= F32_MIN_POSITIVE


def seed_from_prior(depth, sigma):
    mu = f32(1.0 / depth)
    z_max = mu + sigma
    z_min = mu - sigma if mu - sigma > Z_MIN_FLOOR else Z_MIN_FLOOR
    s = {"a": f32(PARAMS["prior_a"]), "b": f32(PARAMS["prior_b"]), "mu": mu,
         "sigma2": f32(sigma * sigma), "z_range": f32(z_max - z_min)}
    assert seed_valid(s)
    return s


def seed_status(s):
    a, b = s["a"], s["b"]
    if a / (a + b) < f32(PARAMS["eta_outlier"]):
        return "diverged"
    if math.sqrt(s["sigma2"]) < s["z_range"] / f32(PARAMS["convergence_ratio"]):
        return "converged"
    return "updating"


def update_seed(s, x, tau2):
    """SVO updateSeed in float64, result stored as float32; None if degenerate."""
    a, b, mu, sigma2, z_range = s["a"], s["b"], s["mu"], s["sigma2"], s["z_range"]
    norm_var = sigma2 + tau2
    norm_scale = math.sqrt(norm_var)
    dx = x - mu
    pdf = math.exp(-0.5 * (dx * dx) / norm_var) / (norm_scale * SQRT_2PI)
    s2 = 1.0 / (1.0 / sigma2 + 1.0 / tau2)
    m = s2 * (mu / sigma2 + x / tau2)
    c1 = a / (a + b) * pdf
    c2 = b / (a + b) * (1.0 / z_range)
    norm = c1 + c2
    c1 /= norm
    c2 /= norm
    f = c1 * (a + 1.0) / (a + b + 1.0) + c2 * a / (a + b + 1.0)
    e = (c1 * (a + 1.0) * (a + 2.0) / ((a + b + 1.0) * (a + b + 2.0))
         + c2 * a * (a + 1.0) / ((a + b + 1.0) * (a + b + 2.0)))
    mu_new = c1 * m + c2 * mu
    sigma2_new = c1 * (s2 + m * m) + c2 * (sigma2 + mu * mu) - mu_new * mu_new
    a_new = (e - f) / (f - e / f)
    b_new = a_new * (1.0 - f) / f
    nxt = {"a": f32(a_new), "b": f32(b_new), "mu": f32(mu_new), "sigma2": f32(sigma2_new), "z_range": z_range}
    return nxt if seed_valid(nxt) else None


def update_seed_f32(s, x, tau2):
    """The same update with every operation in float32 (for --f32-study only)."""
    F = np.float32
    a, b, mu, sigma2, z_range = (F(s[k]) for k in ("a", "b", "mu", "sigma2", "z_range"))
    x, tau2 = F(x), F(tau2)
    one, two = F(1), F(2)
    norm_var = sigma2 + tau2
    norm_scale = np.sqrt(norm_var)
    dx = x - mu
    pdf = np.exp(F(-0.5) * (dx * dx) / norm_var) / (norm_scale * F(SQRT_2PI))
    s2 = one / (one / sigma2 + one / tau2)
    m = s2 * (mu / sigma2 + x / tau2)
    c1 = a / (a + b) * pdf
    c2 = b / (a + b) * (one / z_range)
    norm = c1 + c2
    c1 /= norm
    c2 /= norm
    f = c1 * (a + one) / (a + b + one) + c2 * a / (a + b + one)
    e = c1 * (a + one) * (a + two) / ((a + b + one) * (a + b + two)) + c2 * a * (a + one) / ((a + b + one) * (a + b + two))
    mu_new = c1 * m + c2 * mu
    sigma2_new = c1 * (s2 + m * m) + c2 * (sigma2 + mu * mu) - mu_new * mu_new
    a_new = (e - f) / (f - e / f)
    b_new = a_new * (one - f) / f
    return {"a": float(a_new), "b": float(b_new), "mu": float(mu_new), "sigma2": float(sigma2_new), "z_range": s["z_range"]}


# name, seed, true depth, prior depth, prior Sigma, pixel, steps, outlier probability, baseline range (m)
SEQUENCES = [
    ("near_30pct_outliers", 1, 2.0, 2.6, 0.3, (40.0, 150.0), 70, 0.3, (0.3, 0.6)),
    ("far_50pct_outliers", 2, 15.0, 10.0, 0.08, (200.0, 60.0), 60, 0.5, (0.3, 0.6)),
    ("only_outliers", 3, 3.0, 3.0, 0.2, (128.0, 96.0), 120, 1.0, (0.05, 0.2)),
    ("clamped_range_10pct_outliers", 4, 1.25, 1.0, 1.5, (10.0, 10.0), 60, 0.1, (0.05, 0.15)),
    ("distant_point_degenerate", 5, 40.0, 35.0, 0.02, (250.0, 180.0), 30, 0.2, (0.05, 0.5)),
]


def generate(spec):
    name, seed, d_true, d0, sigma0, (u, v), steps, p_out, (bmin, bmax) = spec
    rnd = random.Random(seed)
    angle = px_error_angle(f32(FOCAL))
    ray = [f32((u - CX) / FOCAL), f32((v - CY) / FOCAL), 1.0]
    d0, sigma0 = f32(d0), f32(sigma0)
    seed_state = seed_from_prior(d0, sigma0)
    z_max = seed_state["mu"] + sigma0
    z_min = max(seed_state["mu"] - sigma0, Z_MIN_FLOOR)
    out_steps = []
    for _ in range(steps):
        # A random baseline direction, mostly sideways, of random length.
        direction = [rnd.gauss(0, 1), rnd.gauss(0, 0.5), rnd.gauss(0, 0.3)]
        length = rnd.uniform(bmin, bmax) / math.sqrt(dot(direction, direction))
        t = [f32(c * length) for c in direction]
        inlier = rnd.random() >= p_out
        if inlier:
            truth = measurement_from_triangulation(ray, f32(d_true), t, angle)
            sd = math.sqrt(truth[1]) if isinstance(truth, tuple) else 0.0
            x = 1.0 / d_true + rnd.gauss(0.0, sd)
        else:
            x = rnd.uniform(z_min, z_max)
        depth = f32(1.0 / x) if x != 0.0 else math.inf
        meas = measurement_from_triangulation(ray, depth, t, angle)
        step = {"kind": "inlier" if inlier else "outlier", "t": [f32_hex(c) for c in t], "depth": f32_hex(depth)}
        if isinstance(meas, str):
            step["measurement_error"] = meas
            step["outcome"] = "no_measurement"
        else:
            xi, tau2, tau_range = meas
            step.update({"inv_depth": f32_hex(xi), "tau2": f32_hex(tau2), "tau_range": f64_hex(tau_range)})
            if seed_status(seed_state) != "updating":
                step["outcome"] = "settled"
            else:
                nxt = update_seed(seed_state, xi, tau2)
                if nxt is None:
                    step["outcome"] = "numerical"
                else:
                    step["outcome"] = "updated"
                    seed_state = nxt
        step["state"] = {k: f32_hex(seed_state[k]) for k in ("a", "b", "mu", "sigma2", "z_range")}
        step["state_decimal"] = [seed_state[k] for k in ("a", "b", "mu", "sigma2", "z_range")]
        step["status"] = seed_status(seed_state)
        out_steps.append(step)
    prior = seed_from_prior(d0, sigma0)
    return {
        "name": name,
        "true_inv_depth": 1.0 / d_true,
        "ray": [f32_hex(c) for c in ray],
        "prior_depth": f32_hex(d0),
        "prior_sigma": f32_hex(sigma0),
        "initial_state": {k: f32_hex(prior[k]) for k in ("a", "b", "mu", "sigma2", "z_range")},
        "steps": out_steps,
    }


def f32_study(sequences):
    """Replays each sequence's updates with float32 arithmetic and reports the drift."""
    from_hex = lambda h: struct.unpack(">f", bytes.fromhex(h))[0]
    for seq in sequences:
        ref = {k: from_hex(v) for k, v in seq["initial_state"].items()}
        s32 = dict(ref)
        worst = {k: 0.0 for k in ("a", "b", "mu", "sigma2")}
        for step in seq["steps"]:
            if step["outcome"] != "updated":
                continue
            x, tau2 = from_hex(step["inv_depth"]), from_hex(step["tau2"])
            ref = {k: from_hex(v) for k, v in step["state"].items()}
            s32 = update_seed_f32(s32, x, tau2)
            for k in worst:
                worst[k] = max(worst[k], abs(s32[k] - ref[k]) / abs(ref[k]))
        print("%-30s f32-arithmetic drift (max relative over the sequence): %s" % (
            seq["name"], ", ".join("%s %.2e" % (k, v) for k, v in worst.items())))


def one_step_f32_study(sequences):
    """f32 arithmetic for one update from the exact stored state (no accumulation)."""
    from_hex = lambda h: struct.unpack(">f", bytes.fromhex(h))[0]
    for seq in sequences:
        prev = {k: from_hex(v) for k, v in seq["initial_state"].items()}
        worst = {k: 0.0 for k in ("a", "b", "mu", "sigma2")}
        for step in seq["steps"]:
            ref = {k: from_hex(v) for k, v in step["state"].items()}
            if step["outcome"] == "updated":
                x, tau2 = from_hex(step["inv_depth"]), from_hex(step["tau2"])
                one = update_seed_f32(prev, x, tau2)
                for k in worst:
                    worst[k] = max(worst[k], abs(one[k] - ref[k]) / abs(ref[k]))
            prev = ref
        print("%-30s f32 one-step error (max relative): %s" % (
            seq["name"], ", ".join("%s %.2e" % (k, v) for k, v in worst.items())))


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "..", "..", "fixtures", "golden",
                                                  "filter", "sequences.json"))
    ap.add_argument("--f32-study", action="store_true", help="print how far float32 arithmetic drifts; write nothing")
    args = ap.parse_args()
    sequences = [generate(spec) for spec in SEQUENCES]
    if args.f32_study:
        f32_study(sequences)
        one_step_f32_study(sequences)
        return 0
    doc = {
        "generator": "tools/reference/svo_filter.py (SVO updateSeed/computeTau port, float64, float32 storage)",
        "regenerate": "venv/bin/python tools/reference/svo_filter.py",
        "float_encoding": "f32 and f64 as big-endian IEEE bit patterns in hex",
        "params": PARAMS,
        "focal_px": FOCAL,
        "px_error_angle": f64_hex(px_error_angle(f32(FOCAL))),
        "sequences": sequences,
    }
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    with open(args.out, "w") as fh:
        json.dump(doc, fh, indent=None, separators=(",", ":"))
        fh.write("\n")
    for seq in sequences:
        outcomes = {}
        for st in seq["steps"]:
            outcomes[st["outcome"]] = outcomes.get(st["outcome"], 0) + 1
        last = seq["steps"][-1]
        print("%-30s final %s mu %.6g (truth %.6g) sigma %.3g  %s" % (
            seq["name"], last["status"], last["state_decimal"][2], seq["true_inv_depth"],
            math.sqrt(last["state_decimal"][3]), outcomes))
    print("wrote", os.path.abspath(args.out), os.path.getsize(args.out), "bytes")
    return 0


if __name__ == "__main__":
    sys.exit(main())
