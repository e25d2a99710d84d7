#!/usr/bin/env python3
"""Side-by-side timing of ovo and OpenCV on 2000 correspondences with 20 %
outliers (KITTI-like camera, 0.5 px noise): findEssentialMat (RANSAC, 0.999,
1 px) + recoverPose against `ovo pose2`, and solvePnPRansac (100
iterations, 2 px, 0.99) against `ovo pnp`. Both run single-threaded
(cv2.setNumThreads(1)); each time is the median over --repeat runs of the
estimator call only (ovo reports its own `ms`, parsing excluded). Also
prints each method's rotation / direction error against the truth.

Usage: venv/bin/python tools/reference/bench_geometry.py [path/to/ovo] [--repeat N]
"""
import json
import os
import subprocess
import sys
import tempfile
import time

import cv2
import numpy as np

sys.path.insert(0, os.path.dirname(__file__))
import opencv_geometry as g  # noqa: E402


def rot_err(R, Rt):
    return float(np.degrees(np.arccos(np.clip((np.trace(R.T @ Rt) - 1) / 2, -1, 1))))


def dir_err(t, tt):
    t = np.asarray(t).reshape(3)
    return float(np.degrees(np.arctan2(np.linalg.norm(np.cross(t, tt)), t @ tt)))


def median_time(fn, repeat):
    times, out = [], None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        times.append((time.perf_counter() - t0) * 1e3)
    return float(np.median(times)), out


def main():
    ovo = sys.argv[1] if len(sys.argv) > 1 and not sys.argv[1].startswith("--") else "target/release/ovo"
    repeat = int(sys.argv[sys.argv.index("--repeat") + 1]) if "--repeat" in sys.argv else 20
    cv2.setNumThreads(1)
    rng = np.random.default_rng(7)
    cam = g.CAMERAS["kitti"]
    K = cam["K"]
    n = 2000
    X, R, t = g.make_scene(rng, cam, "general", n)
    x0 = np.round(g.project(K, X) + rng.normal(0, 0.5, (n, 2)), 5)
    x1, _ = g.corrupt(rng, cam, g.project(K, (R @ X.T).T + t), 0.5, 0.2)
    tu = t / np.linalg.norm(t)
    kstr = f"{K[0, 0]},{K[1, 1]},{K[0, 2]},{K[1, 2]}"
    rows = []
    with tempfile.TemporaryDirectory() as d:
        mfile = os.path.join(d, "matches.txt")
        np.savetxt(mfile, np.hstack([x0, x1]), fmt="%.5f")

        def cv_pose():
            E, mask = cv2.findEssentialMat(x0, x1, K, method=cv2.RANSAC, prob=0.999, threshold=1.0)
            return cv2.recoverPose(E[:3], x0, x1, K, mask=mask)

        ms_cv, (_, Rc, tc, _) = median_time(cv_pose, repeat)
        out = subprocess.run([ovo, "pose2", "--matches", mfile, "--intrinsics", kstr, "--json", "--repeat", str(repeat)],
                             check=True, capture_output=True, text=True).stdout
        o = json.loads(out)
        Ro = np.array(o["R"]).reshape(3, 3)
        rows.append(("essential+recoverPose", ms_cv, o["ms"], rot_err(Rc, R), rot_err(Ro, R), dir_err(tc, tu), dir_err(o["t"], tu)))

        # PnP: points of frame 0 (with 20 % outlier pixels) seen in frame 1.
        pfile = os.path.join(d, "points.txt")
        Xr = np.round(X, 6)
        np.savetxt(pfile, np.hstack([Xr, x1]), fmt="%.6f")

        def cv_pnp():
            return cv2.solvePnPRansac(Xr, x1, K, None, iterationsCount=100, reprojectionError=2.0, confidence=0.99)

        ms_cvp, (_, rvec, tvec, _) = median_time(cv_pnp, repeat)
        out = subprocess.run([ovo, "pnp", "--points", pfile, "--intrinsics", kstr, "--threshold", "2", "--json", "--repeat", str(repeat)],
                             check=True, capture_output=True, text=True).stdout
        o = json.loads(out)
        Rcp = cv2.Rodrigues(rvec)[0]
        Rop = np.array(o["R"]).reshape(3, 3)
        rows.append(("solvePnPRansac", ms_cvp, o["ms"], rot_err(Rcp, R), rot_err(Rop, R),
                     float(np.linalg.norm(tvec.reshape(3) - t)), float(np.linalg.norm(np.array(o["t"]) - t))))
    print(f"2000 correspondences, 20% outliers, median of {repeat} runs, one thread")
    print(f"{'':24} {'OpenCV ms':>10} {'ovo ms':>8} {'ovo/cv':>7} {'rot cv':>8} {'rot ovo':>8} {'t cv':>8} {'t ovo':>8}")
    for name, a, b, rc, ro, tcv, tov in rows:
        print(f"{name:24} {a:>10.2f} {b:>8.2f} {b / a:>7.2f} {rc:>8.4f} {ro:>8.4f} {tcv:>8.4f} {tov:>8.4f}")
    print("(t columns: direction error in degrees for the essential matrix, |t - t_true| for PnP)")


if __name__ == "__main__":
    main()
