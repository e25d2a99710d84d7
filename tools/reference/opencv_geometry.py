#!/usr/bin/env python3
"""OpenCV reference answers for ovo's two-view geometry and PnP.

Writes fixtures/golden/geometry/opencv_synthetic.json: seeded synthetic
problems (KITTI-like and TUM-like intrinsics; general scenes with 0-2 px
noise and 0-50 % outliers, near-planar scenes, pure rotation, small
baseline), each with the ground truth and OpenCV 5's answer:
findEssentialMat(RANSAC, 0.999, 1 px) + recoverPose for two-view problems,
solvePnPRansac (100 iterations, 2 px, 0.99) for PnP problems, and
triangulatePoints for a triangulation set. Pixels are rounded to 1e-5 before
OpenCV sees them, so ovo reads exactly OpenCV's input.

Convention: X1 = R X0 + t (recoverPose, t unit); PnP: X_cam = R X + t.

Usage: venv/bin/python tools/reference/opencv_geometry.py [OUT]
"""
import json
import sys

import cv2
import numpy as np

CAMERAS = {
    "kitti": dict(K=np.array([[718.856, 0, 607.1928], [0, 718.856, 185.2157], [0, 0, 1.0]]), size=(1241, 376), depth=(4.0, 40.0), step=1.0),
    "tum": dict(K=np.array([[517.3, 0, 318.6], [0, 516.5, 255.3], [0, 0, 1.0]]), size=(640, 480), depth=(0.8, 5.0), step=0.1),
}


def rodrigues(w):
    return cv2.Rodrigues(np.asarray(w, dtype=np.float64).reshape(3, 1))[0]


def project(K, X):
    x = (K @ X.T).T
    return x[:, :2] / x[:, 2:3]


def make_scene(rng, cam, kind, n):
    """Points in frame 0 (visible in both images) and the motion X1 = R X0 + t."""
    K, (w, h), (dmin, dmax), step = cam["K"], cam["size"], cam["depth"], cam["step"]
    if kind == "kitti":
        pass
    rot_mag = {"general": 0.08, "planar": 0.08, "rotation": 0.08, "small_baseline": 0.05}[kind]
    R = rodrigues(rng.normal(0, rot_mag / np.sqrt(3), 3))
    if kind == "rotation":
        t = np.zeros(3)
    else:
        d = rng.normal(0, 1, 3)
        d[2] += 1.5  # mostly forward motion, like driving and hand-held
        d /= np.linalg.norm(d)
        t = d * step * (0.02 if kind == "small_baseline" else 1.0)
    if kind == "planar":
        normal = rng.normal(0, 0.3, 3)
        normal[2] = 1.0
        normal /= np.linalg.norm(normal)
        dist = 0.5 * (dmin + dmax)
    X = []
    Kinv = np.linalg.inv(K)
    while len(X) < n:
        u, v = rng.uniform(0, w - 1), rng.uniform(0, h - 1)
        ray = Kinv @ np.array([u, v, 1.0])
        if kind == "planar":
            z = dist / (normal @ ray) * (1.0 + rng.normal(0, 0.01))
        else:
            z = rng.uniform(dmin, dmax)
        P = ray * z
        Q = R @ P + t
        if Q[2] <= 0.1:
            continue
        q = K @ Q
        q = q[:2] / q[2]
        if 0 <= q[0] < w and 0 <= q[1] < h:
            X.append(P)
    return np.array(X), R, t


def corrupt(rng, cam, x, noise, outlier_ratio):
    w, h = cam["size"]
    x = x + rng.normal(0, noise, x.shape) if noise > 0 else x.copy()
    n_out = int(round(outlier_ratio * len(x)))
    idx = rng.choice(len(x), n_out, replace=False)
    x[idx, 0] = rng.uniform(0, w - 1, n_out)
    x[idx, 1] = rng.uniform(0, h - 1, n_out)
    return np.round(x, 5), sorted(int(i) for i in idx)


def two_view_problems(rng):
    problems = []
    specs = []
    for cam_name in CAMERAS:
        for noise in (0.0, 0.5, 1.0, 2.0):
            for outliers in (0.0, 0.2, 0.5):
                specs += [(cam_name, "general", noise, outliers)] * 7
        for kind in ("planar", "rotation", "small_baseline"):
            for noise in (0.5, 1.0):
                specs += [(cam_name, kind, noise, 0.2)] * 5
    for k, (cam_name, kind, noise, outliers) in enumerate(specs):
        cam = CAMERAS[cam_name]
        K = cam["K"]
        n = 150
        X, R, t = make_scene(rng, cam, kind, n)
        x0 = np.round(project(K, X) + (rng.normal(0, noise, (n, 2)) if noise > 0 else 0), 5)
        X1 = (R @ X.T).T + t
        x1, _ = corrupt(rng, cam, project(K, X1), noise, outliers)
        cv2.setRNGSeed(k)
        E, mask = cv2.findEssentialMat(x0, x1, K, method=cv2.RANSAC, prob=0.999, threshold=1.0)
        cv_R, cv_t, cv_inliers, ok = None, None, 0, False
        if E is not None and E.shape[0] >= 3:
            E = E[:3, :]
            cv_inliers, cv_R, cv_t, _ = cv2.recoverPose(E, x0, x1, K, mask=mask.copy())
            ok = bool(np.all(np.isfinite(cv_R)))
        t_unit = t / np.linalg.norm(t) if np.linalg.norm(t) > 0 else np.zeros(3)
        problems.append(dict(
            id=k, camera=cam_name, kind=kind, noise_px=noise, outlier_ratio=outliers,
            intrinsics=[K[0, 0], K[1, 1], K[0, 2], K[1, 2]],
            x0=x0.tolist(), x1=x1.tolist(),
            true_R=R.reshape(-1).tolist(), true_t=t_unit.tolist(),
            opencv=dict(ok=ok, R=(cv_R.reshape(-1).tolist() if ok else None),
                        t=(cv_t.reshape(-1).tolist() if ok else None), inliers=int(cv_inliers)),
        ))
    return problems


def pnp_problems(rng):
    problems = []
    specs = []
    for cam_name in CAMERAS:
        for noise in (0.0, 0.5, 1.0, 2.0):
            for outliers in (0.0, 0.2, 0.5):
                specs += [(cam_name, noise, outliers)] * 4
    for k, (cam_name, noise, outliers) in enumerate(specs):
        cam = CAMERAS[cam_name]
        K = cam["K"]
        n = 100
        X, R, t = make_scene(rng, cam, "general", n)
        X1 = (R @ X.T).T + t
        x, _ = corrupt(rng, cam, project(K, X1), noise, outliers)
        X = np.round(X, 6)
        cv2.setRNGSeed(1000 + k)
        ok, rvec, tvec, inl = cv2.solvePnPRansac(X, x, K, None, iterationsCount=100, reprojectionError=2.0, confidence=0.99)
        cv_R = cv2.Rodrigues(rvec)[0] if ok else None
        problems.append(dict(
            id=k, camera=cam_name, noise_px=noise, outlier_ratio=outliers,
            intrinsics=[K[0, 0], K[1, 1], K[0, 2], K[1, 2]],
            X=X.tolist(), x=x.tolist(), true_R=R.reshape(-1).tolist(), true_t=t.tolist(),
            opencv=dict(ok=bool(ok), R=(cv_R.reshape(-1).tolist() if ok else None),
                        t=(tvec.reshape(-1).tolist() if ok else None), inliers=(0 if inl is None else int(len(inl)))),
        ))
    return problems


def triangulation_set(rng):
    cam = CAMERAS["tum"]
    K = cam["K"]
    out = []
    for noise in (0.0, 0.5):
        X, R, t = make_scene(rng, cam, "general", 50)
        x0 = np.round(project(K, X) + (rng.normal(0, noise, (50, 2)) if noise else 0), 5)
        x1 = np.round(project(K, (R @ X.T).T + t) + (rng.normal(0, noise, (50, 2)) if noise else 0), 5)
        P0 = K @ np.hstack([np.eye(3), np.zeros((3, 1))])
        P1 = K @ np.hstack([R, t.reshape(3, 1)])
        Xh = cv2.triangulatePoints(P0, P1, x0.T, x1.T)
        Xcv = (Xh[:3] / Xh[3]).T
        out.append(dict(noise_px=noise, intrinsics=[K[0, 0], K[1, 1], K[0, 2], K[1, 2]],
                        R=R.reshape(-1).tolist(), t=t.tolist(), x0=x0.tolist(), x1=x1.tolist(),
                        true_X=X.tolist(), opencv_X=Xcv.tolist()))
    return out


def main():
    out = sys.argv[1] if len(sys.argv) > 1 else "fixtures/golden/geometry/opencv_synthetic.json"
    rng = np.random.default_rng(20240601)
    doc = dict(
        generator="tools/reference/opencv_geometry.py",
        opencv=cv2.__version__,
        two_view=two_view_problems(rng),
        pnp=pnp_problems(rng),
        triangulation=triangulation_set(rng),
    )
    with open(out, "w") as f:
        json.dump(doc, f, separators=(",", ":"))
    print(f"wrote {out}: {len(doc['two_view'])} two-view, {len(doc['pnp'])} PnP problems")


if __name__ == "__main__":
    main()
