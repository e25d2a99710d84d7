#!/usr/bin/env python3
"""The classic monocular VO a user would pick instead of ovo, in OpenCV:
KLT tracking (goodFeaturesToTrack + calcOpticalFlowPyrLK with a
forward-backward check), the essential matrix with RANSAC and recoverPose
between keyframes, metric-free scale chained by triangulation (the depths of
the points both keyframe pairs see), PnP RANSAC for the frames between
keyframes, constant velocity when everything fails.

Input: a folder written by `ovo export` (frames/%06d.png at the size ovo's
networks use, intrinsics.txt, times.txt), so both run on the same pixels.
Output: a TUM trajectory (T_w_c, first frame at the identity) and one JSON
line per run on stdout with the solver counts and the time per frame.

    venv/bin/python tools/reference/classic_vo.py EXPORT_DIR --out peer.tum [--seed 0]

Parameters are OpenCV's usual ones for VO at this image size and are
written once, below; nothing is tuned per sequence.
"""
import argparse
import json
import os
import sys
import time

import cv2
import numpy as np

MAX_CORNERS = 2000
QUALITY = 0.001
MIN_DISTANCE = 7
LK = dict(winSize=(21, 21), maxLevel=3, criteria=(cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01))
FB_MAX_PX = 1.0
RANSAC_PX = 1.0
KEYFRAME_PARALLAX = 0.02  # median track length, times the image width: 8 px at 416
KEYFRAME_KEEP = 0.6  # ... or when fewer than this fraction of the keyframe's tracks survive
MIN_PARALLAX_PX = 1.0
MIN_TRACKS = 100
MIN_INLIERS = 30


def load(folder):
    fx, fy, cx, cy = np.loadtxt(os.path.join(folder, "intrinsics.txt"))
    k = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])
    times = np.atleast_1d(np.loadtxt(os.path.join(folder, "times.txt")))
    frames = sorted(f for f in os.listdir(os.path.join(folder, "frames")) if f.endswith(".png"))
    if len(frames) != len(times):
        sys.exit(f"{folder}: {len(frames)} frames, {len(times)} times")
    return k, times, [os.path.join(folder, "frames", f) for f in frames]


def gray(path):
    img = cv2.imread(path, cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise ValueError(f"cannot read {path}")
    return img


def track(img0, img1, pts0, guess):
    """KLT from img0 to img1 (initial guess `guess`), checked back to img0."""
    if len(pts0) == 0:
        return np.zeros((0, 2), np.float32), np.zeros(0, bool)
    p0 = pts0.reshape(-1, 1, 2).astype(np.float32)
    g = guess.reshape(-1, 1, 2).astype(np.float32)
    p1, st1, _ = cv2.calcOpticalFlowPyrLK(img0, img1, p0, g.copy(), flags=cv2.OPTFLOW_USE_INITIAL_FLOW, **LK)
    back, st2, _ = cv2.calcOpticalFlowPyrLK(img1, img0, p1, p0.copy(), flags=cv2.OPTFLOW_USE_INITIAL_FLOW, **LK)
    fb = np.linalg.norm((back - p0).reshape(-1, 2), axis=1)
    h, w = img1.shape
    p1 = p1.reshape(-1, 2)
    inside = (p1[:, 0] >= 0) & (p1[:, 1] >= 0) & (p1[:, 0] <= w - 1) & (p1[:, 1] <= h - 1)
    ok = (st1.ravel() == 1) & (st2.ravel() == 1) & (fb < FB_MAX_PX) & inside
    return p1, ok


def pose_matrix(r, t):
    m = np.eye(4)
    m[:3, :3] = r
    m[:3, 3] = np.ravel(t)
    return m


def triangulate(k, t_1_0, x0, x1):
    """Points in camera-0 coordinates from pixels x0 (cam 0), x1 (cam 1)."""
    p0 = k @ np.hstack([np.eye(3), np.zeros((3, 1))])
    p1 = k @ t_1_0[:3]
    x = cv2.triangulatePoints(p0, p1, x0.T.astype(np.float64), x1.T.astype(np.float64))
    return (x[:3] / x[3]).T


def run(folder, seed):
    cv2.setRNGSeed(seed)
    k, times, paths = load(folder)
    n = len(paths)
    poses = [np.eye(4)]
    solvers = ["initial"]
    kf_img = gray(paths[0])
    kf_pose = np.eye(4)  # T_w_k
    kf_pts = cv2.goodFeaturesToTrack(kf_img, MAX_CORNERS, QUALITY, MIN_DISTANCE)
    kf_pts = np.zeros((0, 2), np.float32) if kf_pts is None else kf_pts.reshape(-1, 2)
    guess = kf_pts.copy()
    # 3-D points of the keyframe's tracks, in keyframe coordinates, at the
    # chain's scale (None until the first keyframe pair sets the unit).
    kf_points = None
    kf_point_ok = None
    scale_set = False
    t_start = time.perf_counter()
    w = kf_img.shape[1]
    for i in range(1, n):
        img = gray(paths[i])
        p1, ok = track(kf_img, img, kf_pts, guess)
        guess = np.where(ok[:, None], p1, guess)
        solver = "fallback"
        pose = None
        x0, x1 = kf_pts[ok], p1[ok]
        parallax = np.median(np.linalg.norm(x1 - x0, axis=1)) if len(x0) else 0.0
        # PnP against the keyframe's triangulated points.
        if kf_points is not None and scale_set:
            sel = ok & kf_point_ok
            if sel.sum() >= MIN_INLIERS:
                good, rvec, tvec, inl = cv2.solvePnPRansac(kf_points[sel], p1[sel], k, None, reprojectionError=2.0, iterationsCount=200, flags=cv2.SOLVEPNP_ITERATIVE)
                if good and inl is not None and len(inl) >= MIN_INLIERS:
                    r, _ = cv2.Rodrigues(rvec)
                    pose = kf_pose @ np.linalg.inv(pose_matrix(r, tvec))
                    solver = "pnp"
        new_keyframe = False
        survived = ok.sum() / max(1, len(kf_pts))
        if len(x0) >= MIN_TRACKS and parallax > MIN_PARALLAX_PX and (parallax > KEYFRAME_PARALLAX * w or survived < KEYFRAME_KEEP):
            e, mask = cv2.findEssentialMat(x0, x1, k, method=cv2.RANSAC, prob=0.999, threshold=RANSAC_PX)
            if e is not None and e.shape == (3, 3):
                cnt, r, t, mask = cv2.recoverPose(e, x0, x1, k, mask=mask)
                inl = mask.ravel() > 0
                if cnt >= MIN_INLIERS:
                    t_1_0 = pose_matrix(r, t)
                    pts = triangulate(k, t_1_0, x0, x1)
                    scale = 1.0
                    if scale_set:
                        # Depths of the same tracks in keyframe coordinates:
                        # known (chain scale) against new (unit baseline).
                        both = inl & kf_point_ok[ok]
                        known = kf_points[ok][both][:, 2]
                        new = pts[both][:, 2]
                        good = (known > 0) & (new > 0)
                        if good.sum() >= 10:
                            scale = float(np.median(known[good] / new[good]))
                        elif solver == "pnp":
                            scale = None  # keep PnP's pose, no new keyframe
                        else:
                            scale = float(np.linalg.norm((np.linalg.inv(poses[-1]) @ poses[-2])[:3, 3])) if len(poses) > 1 else 1.0
                    if scale is not None and np.isfinite(scale) and scale > 0:
                        t_1_0[:3, 3] *= scale
                        pose = kf_pose @ np.linalg.inv(t_1_0)
                        solver = "essential"
                        new_keyframe = True
                        # Points of the new keyframe: the tracks' 3-D points
                        # moved into its frame (at the chain's scale).
                        pts_new_kf = (t_1_0[:3, :3] @ (pts * scale).T).T + t_1_0[:3, 3]
                        front = (pts[:, 2] > 0) & (pts_new_kf[:, 2] > 0) & inl
                        scale_set = True
        if pose is None:
            if len(poses) >= 2:
                v = np.linalg.inv(poses[-2]) @ poses[-1]
                pose = poses[-1] @ v
            else:
                pose = poses[-1].copy()
        poses.append(pose)
        solvers.append(solver)
        if new_keyframe:
            # The new keyframe: the current image, its tracked points with
            # their 3-D positions, topped up with fresh corners (no 3-D).
            kf_img = img
            kf_pose = pose
            pts_keep = x1[front]
            kp3 = pts_new_kf[front]
            fresh = cv2.goodFeaturesToTrack(img, MAX_CORNERS, QUALITY, MIN_DISTANCE)
            fresh = np.zeros((0, 2), np.float32) if fresh is None else fresh.reshape(-1, 2)
            if len(pts_keep):
                d = np.min(np.linalg.norm(fresh[:, None, :] - pts_keep[None, :, :], axis=2), axis=1) if len(fresh) else np.zeros(0)
                fresh = fresh[d > MIN_DISTANCE]
            kf_pts = np.vstack([pts_keep, fresh]).astype(np.float32)
            kf_points = np.vstack([kp3, np.zeros((len(fresh), 3))])
            kf_point_ok = np.concatenate([np.ones(len(pts_keep), bool), np.zeros(len(fresh), bool)])
            guess = kf_pts.copy()
        elif solver == "fallback" and (ok.sum() < MIN_TRACKS):
            # Lost: start again from this frame (scale continues from the
            # last motion, points re-triangulated at the next keyframe).
            kf_img = img
            kf_pose = pose
            fresh = cv2.goodFeaturesToTrack(img, MAX_CORNERS, QUALITY, MIN_DISTANCE)
            kf_pts = np.zeros((0, 2), np.float32) if fresh is None else fresh.reshape(-1, 2)
            kf_points = np.zeros((len(kf_pts), 3))
            kf_point_ok = np.zeros(len(kf_pts), bool)
            guess = kf_pts.copy()
    elapsed = time.perf_counter() - t_start
    return times, poses, solvers, elapsed


def quaternion(r):
    # Shepperd's method; (qx, qy, qz, qw).
    m = r
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0:
        s = np.sqrt(tr + 1.0) * 2
        return [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s]
    i = int(np.argmax([m[0, 0], m[1, 1], m[2, 2]]))
    j, kk = (i + 1) % 3, (i + 2) % 3
    s = np.sqrt(1.0 + m[i, i] - m[j, j] - m[kk, kk]) * 2
    q = [0.0, 0.0, 0.0, 0.0]
    q[i] = 0.25 * s
    q[j] = (m[j, i] + m[i, j]) / s
    q[kk] = (m[kk, i] + m[i, kk]) / s
    q[3] = (m[kk, j] - m[j, kk]) / s
    return q


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("export_dir")
    ap.add_argument("--out", required=True)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    times, poses, solvers, elapsed = run(a.export_dir, a.seed)
    with open(a.out, "w") as f:
        for t, p in zip(times, poses):
            q = quaternion(p[:3, :3])
            f.write(f"{t:.6f} {p[0, 3]:.17e} {p[1, 3]:.17e} {p[2, 3]:.17e} {q[0]:.17e} {q[1]:.17e} {q[2]:.17e} {q[3]:.17e}\n")
    counts = {s: solvers.count(s) for s in ["initial", "essential", "pnp", "fallback"]}
    print(json.dumps({"frames": len(poses), "solvers": counts, "ms_per_frame": 1e3 * elapsed / max(1, len(poses) - 1)}))


if __name__ == "__main__":
    main()
