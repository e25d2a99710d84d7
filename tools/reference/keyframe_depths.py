#!/usr/bin/env python3
"""How good DepthNet's keyframe depths were during an `ovo run`, and whether
the depth filter moved away from them: the numbers behind "Why online
adaptation does not lower the indoor ATE" in docs/odometry.md.

    venv/bin/python tools/reference/keyframe_depths.py SEQ_DIR DUMP_DIR [DUMP_DIR ...]

SEQ_DIR is a TUM-layout sequence (`depth.txt`, 16-bit depth PNGs at 5000
units per metre, as `ovo-synth --format tum` writes) rendered at the
network size; each DUMP_DIR is what `ovo run --keyframe-depths` wrote for
a run on it (`odometry_table.py --keyframe-depths` keeps one per run).

Per keyframe: abs_rel after median scaling (Monodepth2's per-image rule),
the median ratio DepthNet / truth (its scale), and abs_rel unscaled. Per
run: the mean median-scaled abs_rel over the keyframes, the spread of the
scale (largest / smallest ratio), and the share of the first keyframe's
pixels where the filter's MAP depth, when that keyframe was replaced,
differs from DepthNet's prior by more than 0.1%.
"""
import argparse
import json
import os
import sys

import cv2
import numpy as np

TUM_UNITS = 5000.0
MAX_DEPTH = 10.0


def depth_names(seq):
    with open(os.path.join(seq, "depth.txt")) as f:
        return [line.split()[1] for line in f if line.strip() and not line.startswith("#")]


def score(pred, gt):
    valid = (gt > 1e-3) & (gt < MAX_DEPTH) & np.isfinite(pred) & (pred > 0)
    if valid.sum() < 100:
        return None
    p, g = pred[valid], gt[valid]
    ratio = np.median(p) / np.median(g)
    return {
        "abs_rel_median_scaled": float(np.mean(np.abs(p / ratio - g) / g)),
        "scale": float(ratio),
        "abs_rel": float(np.mean(np.abs(p - g) / g)),
    }


def filter_moved(dump, index):
    f = index.get("first_keyframe")
    prior, map_ = (os.path.join(dump, f"kf-{f:06d}.{w}.npy") for w in ("depth", "map"))
    if f is None or not (os.path.exists(prior) and os.path.exists(map_)):
        return None
    p, m = np.load(prior), np.load(map_)
    ok = np.isfinite(p) & np.isfinite(m) & (p > 0) & (m > 0)
    change = np.abs(m[ok] / p[ok] - 1.0)
    moved = change > 1e-3
    return {"share": float(moved.mean()), "median_change": float(np.median(change[moved])) if moved.any() else 0.0}


def run(seq, dump):
    with open(os.path.join(dump, "index.json")) as f:
        index = json.load(f)
    names = depth_names(seq)
    rows = []
    for k in index["keyframes"]:
        pred = np.load(os.path.join(dump, f"kf-{k:06d}.depth.npy")).astype(np.float64)
        img = cv2.imread(os.path.join(seq, names[k]), cv2.IMREAD_UNCHANGED)
        if img is None:
            sys.exit(f"{seq}: cannot read the depth of frame {k} ({names[k]})")
        gt = img.astype(np.float64) / TUM_UNITS
        if gt.shape != pred.shape:
            sys.exit(f"{dump}: keyframe {k} is {pred.shape[1]}x{pred.shape[0]}, the ground truth {gt.shape[1]}x{gt.shape[0]} (render the sequence at the network size)")
        s = score(pred, gt)
        if s is not None:
            rows.append(dict(keyframe=k, **s))
    scales = [r["scale"] for r in rows]
    return {
        "keyframes": rows,
        "mean_abs_rel_median_scaled": float(np.mean([r["abs_rel_median_scaled"] for r in rows])) if rows else None,
        "scale_spread": max(scales) / min(scales) if scales else None,
        "filter_moved": filter_moved(dump, index),
    }


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("sequence")
    ap.add_argument("dumps", nargs="+")
    ap.add_argument("--json", action="store_true", help="print JSON instead of text")
    a = ap.parse_args()
    out = {d: run(a.sequence, d) for d in a.dumps}
    if a.json:
        print(json.dumps(out, indent=1))
        return
    for d, r in out.items():
        print(d)
        for k in r["keyframes"]:
            print(f"  keyframe {k['keyframe']:4d}  abs_rel (median-scaled) {k['abs_rel_median_scaled']:.3f}  scale {k['scale']:.3f}  abs_rel {k['abs_rel']:.3f}")
        fm = r["filter_moved"]
        moved = "-" if fm is None else f"{100 * fm['share']:.1f}% of the first keyframe's pixels (median change {100 * fm['median_change']:.2f}%)"
        print(f"  mean abs_rel (median-scaled) {r['mean_abs_rel_median_scaled']:.3f}; scale spread {r['scale_spread']:.2f}; filter moved on {moved}")


if __name__ == "__main__":
    main()
