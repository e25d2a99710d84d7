#!/usr/bin/env python3
"""How much of the real-pair comparison (ovo pose2 vs OpenCV) is chance.

OpenCV's findEssentialMat(RANSAC) draws its samples from a fixed internal
generator (cv2.setRNGSeed does not change its answer), so one run per pair
is one draw of a random estimator, compared with one draw of ovo's. This
script repeats every pair D times with the correspondences in a different
order (draw 0: the stored order; draw d: numpy default_rng(d) permutation),
which changes OpenCV's samples, and runs `ovo pose2 --seed d` on the same
order. It reports, per pair, the median errors over draws and how often
the rotation is within 10 degrees, and over all pairs the distribution of
the per-draw median error (10th / 50th / 90th percentile) and the share of
draws in which ovo's median is no worse than OpenCV's.

Match sets:
  fixture  the SIFT matches of fixtures/golden/geometry/real_pairs.json
           (ScanNet and KITTI 06), the ones tests/tests/geometry_real_pairs.rs uses;
  asift    ScanNet only: OpenCV AffineFeature(SIFT, contrastThreshold 0.02)
           at 640x480 (SuperGlue's evaluation size, intrinsics scaled),
           ratio test 0.8, mutual best, one match per pixel in each image.

For each pair it also counts the matches the ground-truth pose explains
(Sampson distance under 1 and 2 px) next to the count of the best model
found, which shows whether the matches determine the pose at all.

Usage: venv/bin/python tools/reference/real_pairs_draws.py DATA_DIR OVO_BIN
         [--draws 20] [--sets fixture,asift] [--out docs/real-pairs.md]
"""
import argparse
import json
import os
import subprocess
import tempfile

import cv2
import numpy as np


def rot_err(r, r_true):
    return float(np.degrees(np.arccos(np.clip((np.trace(r.T @ r_true) - 1) / 2, -1, 1))))


def dir_err(t, t_true):
    n = np.linalg.norm(t)
    if not n > 0:  # rotation-only answer (t = 0): no direction, counted as the test does
        return 180.0
    return float(np.degrees(np.arccos(np.clip(np.dot(t, t_true) / n / np.linalg.norm(t_true), -1, 1))))


def skew(t):
    return np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])


def sampson_px(K, R, t, a, b):
    Ki = np.linalg.inv(K)
    F = Ki.T @ skew(t) @ R @ Ki
    h0 = np.c_[a, np.ones(len(a))]
    h1 = np.c_[b, np.ones(len(b))]
    fx0 = h0 @ F.T
    ftx1 = h1 @ F
    num = np.sum(h1 * fx0, 1) ** 2
    return np.sqrt(num / (fx0[:, 0] ** 2 + fx0[:, 1] ** 2 + ftx1[:, 0] ** 2 + ftx1[:, 1] ** 2))


def opencv_pose(a, b, K):
    try:
        E, mask = cv2.findEssentialMat(a, b, K, method=cv2.RANSAC, prob=0.999, threshold=1.0)
        if E is None or E.shape[0] < 3:
            return None
        _, R, t, _ = cv2.recoverPose(E[:3], a, b, K, mask=mask.copy())
        return R, t.ravel()
    except cv2.error:  # solvePoly's assertion on a degenerate sample
        return None


def ovo_pose(binary, matches, K, seed):
    with tempfile.NamedTemporaryFile("w", suffix=".txt", delete=False) as f:
        np.savetxt(f, matches, fmt="%.2f")
        path = f.name
    try:
        p = subprocess.run(
            [binary, "pose2", "--matches", path, "--intrinsics", f"{K[0, 0]},{K[1, 1]},{K[0, 2]},{K[1, 2]}",
             "--json", "--seed", str(seed)], capture_output=True, text=True)
    finally:
        os.unlink(path)
    if p.returncode != 0:
        return None
    j = json.loads(p.stdout)
    return np.array(j["R"]).reshape(3, 3), np.array(j["t"])


def asift_pairs(data):
    root = os.path.join(data, "scannet-pairs")
    out = []
    det = cv2.AffineFeature_create(cv2.SIFT_create(contrastThreshold=0.02))
    for line in open(os.path.join(root, "scannet_sample_pairs_with_gt.txt")):
        f = line.split()
        if len(f) < 38:
            continue
        K = np.array(f[4:13], dtype=float).reshape(3, 3)
        T = np.array(f[22:38], dtype=float).reshape(4, 4)
        imgs = []
        for name in f[:2]:
            img = cv2.imread(os.path.join(root, name), cv2.IMREAD_GRAYSCALE)
            sx, sy = 640 / img.shape[1], 480 / img.shape[0]
            imgs.append(cv2.resize(img, (640, 480), interpolation=cv2.INTER_AREA))
        K = K.copy()
        K[0] *= sx
        K[1] *= sy
        k0, d0 = det.detectAndCompute(imgs[0], None)
        k1, d1 = det.detectAndCompute(imgs[1], None)
        bf = cv2.BFMatcher(cv2.NORM_L2)
        back = {m.queryIdx: m.trainIdx for m in bf.match(d1, d0)}
        good = sorted(((m.distance / n.distance, m) for m, n in bf.knnMatch(d0, d1, k=2)
                       if m.distance < 0.8 * n.distance and back.get(m.trainIdx) == m.queryIdx),
                      key=lambda x: x[0])
        used0, used1, rows = set(), set(), []
        for _, m in good:
            p, q = k0[m.queryIdx].pt, k1[m.trainIdx].pt
            c0, c1 = (round(p[0]), round(p[1])), (round(q[0]), round(q[1]))
            if c0 in used0 or c1 in used1:  # the same point from another simulated view
                continue
            used0.add(c0)
            used1.add(c1)
            rows.append([p[0], p[1], q[0], q[1]])
        t = T[:3, 3]
        out.append(dict(name=f"scannet/{f[0][:12]}", K=K, R=T[:3, :3], t=t / np.linalg.norm(t),
                        matches=np.round(np.array(rows), 2)))
    return out


def fixture_pairs(path):
    doc = json.load(open(path))
    out = []
    for p in doc["pairs"]:
        fx, fy, cx, cy = p["intrinsics"]
        out.append(dict(name=p["name"].split("_frame")[0], K=np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]]),
                        R=np.array(p["true_R"]).reshape(3, 3), t=np.array(p["true_t"]), matches=np.array(p["matches"])))
    return out


def run_set(label, pairs, binary, draws, lines):
    groups = {}
    lines.append(f"\n### {label}\n")
    lines.append("| pair | matches | GT explains (1 / 2 px) | best found (1 px) | rot OpenCV | rot ovo | dir OpenCV | dir ovo | rot < 10 deg OpenCV | ovo |")
    lines.append("|---|---|---|---|---|---|---|---|---|---|")
    for p in pairs:
        m, K = p["matches"], p["K"]
        s = sampson_px(K, p["R"], p["t"], m[:, :2], m[:, 2:])
        errs = {"cv": [], "ovo": []}
        best = 0
        for d in range(draws):
            mp = m if d == 0 else m[np.random.default_rng(d).permutation(len(m))]
            a, b = np.ascontiguousarray(mp[:, :2]), np.ascontiguousarray(mp[:, 2:])
            for key, est in (("cv", opencv_pose(a, b, K)), ("ovo", ovo_pose(binary, mp, K, d))):
                if est is None:
                    errs[key].append((180.0, 180.0))
                    continue
                R, t = est
                errs[key].append((rot_err(R, p["R"]), dir_err(t, p["t"])))
                if np.linalg.norm(t) > 0:
                    best = max(best, int((sampson_px(K, R, t / np.linalg.norm(t), a, b) < 1).sum()))
        cv, ov = np.array(errs["cv"]), np.array(errs["ovo"])
        g = groups.setdefault(p["name"].split("/")[0], {"cv": [], "ovo": []})
        g["cv"].append(cv)
        g["ovo"].append(ov)
        lines.append(f"| {p['name']} | {len(m)} | {int((s < 1).sum())} / {int((s < 2).sum())} | {best} "
                     f"| {np.median(cv[:, 0]):.2f} | {np.median(ov[:, 0]):.2f} | {np.median(cv[:, 1]):.2f} | {np.median(ov[:, 1]):.2f} "
                     f"| {(cv[:, 0] < 10).mean():.2f} | {(ov[:, 0] < 10).mean():.2f} |")
        print(lines[-1], flush=True)
    lines.append("")
    lines.append("| set | error | OpenCV per-draw median p10 / p50 / p90 | ovo p10 / p50 / p90 | draws with ovo <= OpenCV |")
    lines.append("|---|---|---|---|---|")
    for name, g in groups.items():
        cv, ov = np.array(g["cv"]), np.array(g["ovo"])  # pairs x draws x 2
        for k, what in ((0, "rotation"), (1, "direction")):
            mc, mo = np.median(cv[:, :, k], 0), np.median(ov[:, :, k], 0)
            q = lambda v: " / ".join(f"{x:.3f}" for x in np.percentile(v, [10, 50, 90]))
            lines.append(f"| {name} | {what} | {q(mc)} | {q(mo)} | {(mo <= mc).mean():.2f} |")
            print(lines[-1], flush=True)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("data")
    ap.add_argument("ovo")
    ap.add_argument("--draws", type=int, default=20)
    ap.add_argument("--sets", default="fixture,asift")
    ap.add_argument("--fixture", default="fixtures/golden/geometry/real_pairs.json")
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    lines = [f"Generated by tools/reference/real_pairs_draws.py (OpenCV {cv2.__version__}, {args.draws} draws per pair).", ""]
    sets = args.sets.split(",")
    if "fixture" in sets:
        run_set("fixture matches (SIFT, as the test)", fixture_pairs(args.fixture), args.ovo, args.draws, lines)
    if "asift" in sets:
        run_set("ScanNet, ASIFT matches at 640x480", asift_pairs(args.data), args.ovo, args.draws, lines)
    if args.out:
        with open(args.out, "w") as f:
            f.write("\n".join(lines) + "\n")
        print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
