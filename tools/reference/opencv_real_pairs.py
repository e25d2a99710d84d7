#!/usr/bin/env python3
"""Real-image correspondences with ground-truth relative pose, and OpenCV's
answers on them, for ovo's two-view geometry.

ScanNet: the 15 pairs of ../shared/data/scannet-pairs (SuperGlue's sample
list: name0 name1 rot0 rot1 K0(9) K1(9) T_0to1(16), with X1 = R X0 + t).
KITTI 06: 15 pairs of consecutive left greyscale frames (0-1, 3-4, ...),
ground truth T_0to1 = inv(T_w1) T_w0 from poses/06.txt, intrinsics from P0.

Matches: OpenCV SIFT (up to 4000 features), Lowe ratio test 0.8, mutual
best, at most 1500 per pair (strongest ratio first), pixels rounded to
0.01 px before anything else uses them. OpenCV's answers:
findEssentialMat(RANSAC, 0.999, 1 px) + recoverPose, and USAC_MAGSAC
(for information). Writes fixtures/golden/geometry/real_pairs.json.

Usage: venv/bin/python tools/reference/opencv_real_pairs.py DATA_DIR [OUT]
"""
import json
import os
import sys

import cv2
import numpy as np


def sift_matches(img0, img1, max_matches=1500):
    sift = cv2.SIFT_create(nfeatures=4000)
    k0, d0 = sift.detectAndCompute(img0, None)
    k1, d1 = sift.detectAndCompute(img1, None)
    if d0 is None or d1 is None:
        return np.zeros((0, 2)), np.zeros((0, 2))
    bf = cv2.BFMatcher(cv2.NORM_L2)
    fwd = bf.knnMatch(d0, d1, k=2)
    bwd = {m.queryIdx: m.trainIdx for m in bf.match(d1, d0)}
    good = []
    for pair in fwd:
        if len(pair) < 2:
            continue
        m, n = pair
        if m.distance < 0.8 * n.distance and bwd.get(m.trainIdx) == m.queryIdx:
            good.append((m.distance / max(n.distance, 1e-9), m.queryIdx, m.trainIdx))
    good.sort()
    good = good[:max_matches]
    x0 = np.array([k0[q].pt for _, q, _ in good], dtype=np.float64).reshape(-1, 2)
    x1 = np.array([k1[t].pt for _, _, t in good], dtype=np.float64).reshape(-1, 2)
    return np.round(x0, 2), np.round(x1, 2)


def opencv_pose(x0, x1, K, method):
    cv2.setRNGSeed(0)
    if len(x0) < 5:
        return dict(ok=False, R=None, t=None, inliers=0)
    try:
        E, mask = cv2.findEssentialMat(x0, x1, K, method=method, prob=0.999, threshold=1.0)
    except cv2.error:  # e.g. solvePoly's assertion on a degenerate sample
        return dict(ok=False, R=None, t=None, inliers=0)
    if E is None or E.shape[0] < 3:
        return dict(ok=False, R=None, t=None, inliers=0)
    n, R, t, _ = cv2.recoverPose(E[:3], x0, x1, K, mask=mask.copy())
    return dict(ok=True, R=R.reshape(-1).tolist(), t=t.reshape(-1).tolist(), inliers=int(n))


def record(name, x0, x1, K, T):
    t = T[:3, 3]
    return dict(
        name=name, intrinsics=[K[0, 0], K[1, 1], K[0, 2], K[1, 2]],
        matches=np.hstack([x0, x1]).tolist(),
        true_R=T[:3, :3].reshape(-1).tolist(), true_t=(t / np.linalg.norm(t)).tolist(),
        true_t_norm=float(np.linalg.norm(t)),
        opencv=opencv_pose(x0, x1, K, cv2.RANSAC),
        opencv_magsac=opencv_pose(x0, x1, K, cv2.USAC_MAGSAC),
    )


def scannet(data):
    root = os.path.join(data, "scannet-pairs")
    out = []
    for line in open(os.path.join(root, "scannet_sample_pairs_with_gt.txt")):
        f = line.split()
        if len(f) < 38:
            continue
        K0 = np.array(f[4:13], dtype=float).reshape(3, 3)
        K1 = np.array(f[13:22], dtype=float).reshape(3, 3)
        assert np.allclose(K0, K1), "ovo pose2 takes one camera"
        T = np.array(f[22:38], dtype=float).reshape(4, 4)
        img0 = cv2.imread(os.path.join(root, f[0]), cv2.IMREAD_GRAYSCALE)
        img1 = cv2.imread(os.path.join(root, f[1]), cv2.IMREAD_GRAYSCALE)
        x0, x1 = sift_matches(img0, img1)
        out.append(record(f"scannet/{f[0][:-4]}--{f[1][:-4]}", x0, x1, K0, T))
    return out


def kitti(data):
    root = os.path.join(data, "kitti-odometry")
    seq = os.path.join(root, "sequences", "06")
    P0 = None
    for line in open(os.path.join(seq, "calib.txt")):
        if line.startswith("P0:"):
            P0 = np.array(line.split()[1:], dtype=float).reshape(3, 4)
    K = np.ascontiguousarray(P0[:, :3])
    poses = [np.vstack([np.array(l.split(), dtype=float).reshape(3, 4), [0, 0, 0, 1]])
             for l in open(os.path.join(root, "poses", "06.txt"))]
    out = []
    for i in range(0, 45, 3):
        img0 = cv2.imread(os.path.join(seq, "image_0", f"{i:06d}.png"), cv2.IMREAD_GRAYSCALE)
        img1 = cv2.imread(os.path.join(seq, "image_0", f"{i + 1:06d}.png"), cv2.IMREAD_GRAYSCALE)
        T = np.linalg.inv(poses[i + 1]) @ poses[i]
        x0, x1 = sift_matches(img0, img1)
        out.append(record(f"kitti06/{i:06d}-{i + 1:06d}", x0, x1, K, T))
    return out


def main():
    data = sys.argv[1] if len(sys.argv) > 1 else "../shared/data"
    out = sys.argv[2] if len(sys.argv) > 2 else "fixtures/golden/geometry/real_pairs.json"
    pairs = scannet(data) + kitti(data)
    doc = dict(generator="tools/reference/opencv_real_pairs.py", opencv=cv2.__version__, pairs=pairs)
    with open(out, "w") as f:
        json.dump(doc, f, separators=(",", ":"))
    for p in pairs:
        print(p["name"], len(p["matches"]), "matches")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
