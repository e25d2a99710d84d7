#!/usr/bin/env python3
"""Reference trajectory metrics for ovo's evaluation (fixtures/golden/eval/).

Builds trajectory pairs from real ground truth in the shared data folder
(KITTI 06, 7-Scenes redkitchen, TUM fr1/xyz) with seeded perturbed
estimates (noise, drift, scale, a rigid offset), and computes with evo:
  - ATE RMSE/mean/median/max after Umeyama alignment (sim3, se3, scale),
  - RPE per frame (delta 1 frame, translation part and rotation angle),
and, with this script's own ports of the definitions:
  - RPE per second as TUM's evaluate_rpe.py --fixed_delta --delta_unit s,
  - the KITTI devkit t_err/r_err as ported in DF-VO's kitti_odometry.py
    (first-pose alignment, whole-trajectory least-squares scale, segments
    every 10 frames; proportionally shorter segments, k * length / 10 for
    k = 1..8, when the ground truth is shorter than 100 m).

It also writes depth-metric references (fixtures/golden/eval/depth/): real
ground-truth depth (TUM fr1, 7-Scenes; subsampled 4x to keep fixtures small)
with seeded perturbed predictions, scored with a port of Monodepth2's
evaluation (valid range, Garg/Eigen crop, per-image median scaling, clamp,
compute_errors), averaged over images.

Usage: OVO_DATA=../shared/data python tools/reference/evo_check.py [--data DIR] [--out fixtures/golden/eval]
Writes the trajectory files and expected.json; ovo's tests compare to 1e-6
relative.
"""

import argparse
import glob
import json
import os

import numpy as np
from evo.core import lie_algebra as lie
from evo.core import metrics, sync
from evo.core.trajectory import PosePath3D, PoseTrajectory3D
from evo.tools import file_interface
from scipy.spatial.transform import Rotation

RPE_SECONDS_MAX_DIFF_NOTE = "TUM evaluate_rpe: pairs dropped when j is the last estimate"
ASSOC_MAX_DIFF = 0.01  # evo's default association window


# ---------------------------------------------------------------- inputs

def project_so3(m):
    u, _, vt = np.linalg.svd(m)
    d = np.sign(np.linalg.det(u @ vt))
    return u @ np.diag([1.0, 1.0, d]) @ vt


def load_kitti_gt(data):
    return file_interface.read_kitti_poses_file(os.path.join(data, "kitti-odometry/poses/06.txt")).poses_se3


def load_7scenes_gt(data):
    d = os.path.join(data, "7scenes/redkitchen/seq-000-199")
    files = sorted(glob.glob(os.path.join(d, "frame-*.pose.txt")))
    poses = []
    for f in files:
        m = np.loadtxt(f)
        p = np.eye(4)
        p[:3, :3] = project_so3(m[:3, :3])
        p[:3, 3] = m[:3, 3]
        poses.append(p)
    return poses


def load_tum_gt(data):
    return file_interface.read_tum_trajectory_file(
        os.path.join(data, "tum/rgbd_dataset_freiburg1_xyz_pair/groundtruth.txt"))


def small_rotation(rng, sigma):
    return Rotation.from_rotvec(rng.normal(0.0, sigma, 3)).as_matrix()


def perturb(gt, rng, kind, scale):
    """Estimate from ground truth: 'noise' (independent pose noise), 'drift'
    (noisy relative motions, composed), then a global scale and a rigid
    offset (so every alignment has work to do)."""
    n = len(gt)
    step = np.mean([np.linalg.norm(gt[i + 1][:3, 3] - gt[i][:3, 3]) for i in range(n - 1)])
    est = []
    if kind == "noise":
        for p in gt:
            q = p.copy()
            q[:3, :3] = p[:3, :3] @ small_rotation(rng, 0.01)
            q[:3, 3] = p[:3, 3] + rng.normal(0.0, 0.3 * step, 3)
            est.append(q)
    elif kind == "drift":
        cur = gt[0].copy()
        est.append(cur.copy())
        for i in range(n - 1):
            rel = np.linalg.inv(gt[i]) @ gt[i + 1]
            r = rel.copy()
            r[:3, :3] = rel[:3, :3] @ small_rotation(rng, 0.003)
            r[:3, 3] = rel[:3, 3] * (1.0 + rng.normal(0.0, 0.05)) + rng.normal(0.0, 0.05 * step, 3)
            cur = cur @ r
            est.append(cur.copy())
    else:
        raise ValueError(kind)
    offset = np.eye(4)
    offset[:3, :3] = Rotation.from_rotvec(rng.normal(0.0, 0.5, 3)).as_matrix()
    offset[:3, 3] = rng.normal(0.0, 2.0, 3)
    out = []
    for p in est:
        q = p.copy()
        q[:3, 3] *= scale
        out.append(offset @ q)
    return out


# ------------------------------------------------------------ writers

def write_kitti(path, poses):
    with open(path, "w") as f:
        for p in poses:
            f.write(" ".join("%.17g" % v for v in p[:3, :4].reshape(-1)) + "\n")


def write_tum(path, stamps, poses):
    with open(path, "w") as f:
        for t, p in zip(stamps, poses):
            q = Rotation.from_matrix(p[:3, :3]).as_quat()  # x y z w
            vals = [p[0, 3], p[1, 3], p[2, 3], q[0], q[1], q[2], q[3]]
            f.write("%.6f " % t + " ".join("%.17g" % v for v in vals) + "\n")


# ------------------------------------------------ definitions (ported)

def tum_find_closest_index(lst, t):
    beginning, difference, best, end = 0, abs(lst[0] - t), 0, len(lst)
    while beginning < end:
        middle = int((end + beginning) / 2)
        if abs(lst[middle] - t) < difference:
            difference = abs(lst[middle] - t)
            best = middle
        if t == lst[middle]:
            return middle
        elif lst[middle] > t:
            end = middle
        else:
            beginning = middle + 1
    return best


def acos_angle(r):
    return np.arccos(min(1.0, max(-1.0, (np.trace(r[:3, :3]) - 1.0) / 2.0)))


def rpe_seconds(stamps_gt, poses_gt, stamps_est, poses_est, delta):
    """TUM evaluate_rpe.py --fixed_delta --delta_unit s (every pair)."""
    gt_interval = np.median([s - t for s, t in zip(stamps_gt[1:], stamps_gt[:-1])])
    max_dt = 2 * gt_interval
    trans, rot = [], []
    for i in range(len(stamps_est)):
        j = tum_find_closest_index(stamps_est, stamps_est[i] + delta)
        if j == len(stamps_est) - 1:
            continue
        g0 = tum_find_closest_index(stamps_gt, stamps_est[i])
        g1 = tum_find_closest_index(stamps_gt, stamps_est[j])
        if abs(stamps_gt[g0] - stamps_est[i]) > max_dt or abs(stamps_gt[g1] - stamps_est[j]) > max_dt:
            continue
        ominus = lambda a, b: np.linalg.inv(a) @ b
        e = ominus(ominus(poses_est[j], poses_est[i]), ominus(poses_gt[g1], poses_gt[g0]))
        trans.append(np.linalg.norm(e[:3, 3]))
        rot.append(acos_angle(e))
    trans, rot = np.array(trans), np.degrees(np.array(rot))
    return {"trans_rmse": float(np.sqrt(np.mean(trans ** 2))), "rot_rmse_deg": float(np.sqrt(np.mean(rot ** 2))),
            "pairs": len(trans)}


def kitti_devkit(gt, est):
    """DF-VO's KittiEvalOdom with alignment='scale', proportional lengths
    below 100 m."""
    gt = [np.linalg.inv(gt[0]) @ p for p in gt]
    est = [np.linalg.inv(est[0]) @ p for p in est]
    x = np.array([p[:3, 3] for p in est])
    y = np.array([p[:3, 3] for p in gt])
    scale = np.sum(x * y) / np.sum(x ** 2)
    for p in est:
        p[:3, 3] *= scale
    dist = [0.0]
    for i in range(len(gt) - 1):
        dist.append(dist[i] + np.linalg.norm(gt[i][:3, 3] - gt[i + 1][:3, 3]))
    total = dist[-1]
    if total >= 100.0:
        lengths, shortened = [100.0 * k for k in range(1, 9)], False
    else:
        lengths, shortened = [k * total / 10.0 for k in range(1, 9)], True
    errs = []
    for first in range(0, len(gt), 10):
        for length in lengths:
            last = next((i for i in range(first, len(dist)) if dist[i] > dist[first] + length), -1)
            if last == -1:
                continue
            dg = np.linalg.inv(gt[first]) @ gt[last]
            de = np.linalg.inv(est[first]) @ est[last]
            e = np.linalg.inv(de) @ dg
            errs.append((acos_angle(e) / length, np.linalg.norm(e[:3, 3]) / length))
    r = np.mean([e[0] for e in errs])
    t = np.mean([e[1] for e in errs])
    return {"t_err_percent": float(t * 100), "r_err_deg_per_100m": float(r / np.pi * 180 * 100),
            "segments": len(errs), "shortened": shortened, "path_length_m": float(total), "scale": float(scale)}


# ------------------------------------------------------------ evo parts

def evo_metrics(gt_traj, est_traj, align):
    est = PosePath3D(poses_se3=[p.copy() for p in est_traj.poses_se3]) if not isinstance(est_traj, PoseTrajectory3D) \
        else PoseTrajectory3D(poses_se3=[p.copy() for p in est_traj.poses_se3], timestamps=est_traj.timestamps.copy())
    r, t, s = est.align(gt_traj, correct_scale=(align == "sim3"), correct_only_scale=(align == "scale"))
    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((gt_traj, est))
    st = ape.get_all_statistics()
    rpe_t = metrics.RPE(metrics.PoseRelation.translation_part, delta=1, delta_unit=metrics.Unit.frames)
    rpe_t.process_data((gt_traj, est))
    rpe_r = metrics.RPE(metrics.PoseRelation.rotation_angle_deg, delta=1, delta_unit=metrics.Unit.frames)
    rpe_r.process_data((gt_traj, est))
    out = {
        "ate_rmse": float(st["rmse"]), "ate_mean": float(st["mean"]), "ate_median": float(st["median"]),
        "ate_max": float(st["max"]),
        "rpe_frame_trans_rmse": float(rpe_t.get_statistic(metrics.StatisticsType.rmse)),
        "rpe_frame_rot_rmse_deg": float(rpe_r.get_statistic(metrics.StatisticsType.rmse)),
    }
    if align == "se3":
        s = 1.0
    return out, (r, t, s)


def apply_alignment(poses, align, rts):
    r, t, s = rts
    out = []
    for p in poses:
        q = p.copy()
        q[:3, 3] *= s
        if align != "scale":
            q = lie.se3(r, t) @ q
        out.append(q)
    return out


# ------------------------------------------------------------ depth

def crop_window(crop, h, w):
    if crop == "garg":
        return int(0.40810811 * h), int(0.99189189 * h), int(0.03594771 * w), int(0.96405229 * w)
    if crop == "eigen":
        return int(45.0 / 480.0 * h), int(471.0 / 480.0 * h), int(41.0 / 640.0 * w), int(601.0 / 640.0 * w)
    return 0, h, 0, w


def depth_metrics(gt, pred, min_d, max_d, crop, median_scaling):
    """Monodepth2 evaluate_depth + compute_errors, per image, float64."""
    h, w = gt.shape
    mask = (gt > min_d) & (gt < max_d)
    r0, r1, c0, c1 = crop_window(crop, h, w)
    cm = np.zeros_like(mask)
    cm[r0:r1, c0:c1] = True
    mask &= cm
    g = gt[mask].astype(np.float64)
    p = pred[mask].astype(np.float64)
    scale = np.median(g) / np.median(p) if median_scaling else 1.0
    p = np.clip(p * scale, min_d, max_d)
    thresh = np.maximum(g / p, p / g)
    return {
        "abs_rel": np.mean(np.abs(g - p) / g), "sq_rel": np.mean((g - p) ** 2 / g),
        "rmse": np.sqrt(np.mean((g - p) ** 2)), "rmse_log": np.sqrt(np.mean((np.log(g) - np.log(p)) ** 2)),
        "log10": np.mean(np.abs(np.log10(g) - np.log10(p))),
        "a1": np.mean(thresh < 1.25), "a2": np.mean(thresh < 1.25 ** 2), "a3": np.mean(thresh < 1.25 ** 3),
    }


def read_png16(path):
    import cv2
    img = cv2.imread(path, cv2.IMREAD_UNCHANGED)
    assert img is not None and img.dtype == np.uint16, path
    return img


def write_png16(path, img):
    import cv2
    assert cv2.imwrite(path, img.astype(np.uint16)), path


def depth_cases(data, out, rng):
    tum = os.path.join(data, "tum/rgbd_dataset_freiburg1_xyz_pair/depth")
    seven = os.path.join(data, "7scenes/redkitchen/seq-000-199")
    sources = {
        # name: (list of (name, depth in metres), per-metre of the written gt, format, crop, max, pred kind)
        "tum": ([(os.path.basename(f)[:-4], read_png16(f)[::4, ::4] / 5000.0)
                 for f in sorted(glob.glob(os.path.join(tum, "*.png")))], 5000.0, "tum", "none", 10.0, "npy"),
        "kitti": ([("%06d" % i, read_png16(os.path.join(seven, "frame-%06d.depth.png" % i))[::4, ::4])
                   for i in (0, 60, 120)], 256.0, "kitti", "garg", 80.0, "png"),
        "nyu": ([("%06d" % i, read_png16(os.path.join(seven, "frame-%06d.depth.png" % i))[::4, ::4])
                 for i in (30, 90)], 1000.0, "nyu", "eigen", 10.0, "npy"),
    }
    results = []
    for name, (frames, per_metre, fmt, crop, max_d, kind) in sources.items():
        gt_dir = os.path.join(out, "depth", name, "gt")
        pred_dir = os.path.join(out, "depth", name, "pred")
        os.makedirs(gt_dir, exist_ok=True)
        os.makedirs(pred_dir, exist_ok=True)
        per_image = {True: [], False: []}
        for stem, d in frames:
            if name != "tum":
                # 7-Scenes millimetres, 65535 invalid -> metres.
                d = np.where(d == 65535, 0, d).astype(np.float64) / 1000.0
            raw = np.round(d * per_metre).astype(np.uint16)
            write_png16(os.path.join(gt_dir, stem + ".png"), raw)
            gt = (raw.astype(np.float32) / np.float32(per_metre))
            base = np.where(gt > 0, gt, np.float32(np.median(gt[gt > 0])))
            pred = (base * 0.37 * np.exp(rng.normal(0.0, 0.15, gt.shape))).astype(np.float32)
            if kind == "npy":
                np.save(os.path.join(pred_dir, stem + ".npy"), pred)
            else:
                praw = np.clip(np.round(pred * per_metre), 1, 65535).astype(np.uint16)
                write_png16(os.path.join(pred_dir, stem + ".png"), praw)
                pred = praw.astype(np.float32) / np.float32(per_metre)
            for ms in (True, False):
                per_image[ms].append(depth_metrics(gt, pred, 1e-3, max_d, crop, ms))
        case = {"name": name, "format": fmt, "crop": crop, "min_depth": 1e-3, "max_depth": max_d,
                "images": len(frames)}
        for ms, key in ((True, "median_scaling"), (False, "no_scaling")):
            case[key] = {k: float(np.mean([m[k] for m in per_image[ms]])) for k in per_image[ms][0]}
        results.append(case)
        print("depth", name, {k: round(v, 5) for k, v in case["median_scaling"].items()})
    with open(os.path.join(out, "depth", "expected.json"), "w") as f:
        json.dump({"generator": "tools/reference/evo_check.py", "cases": results}, f, indent=1)


def main():
    here = os.path.dirname(os.path.abspath(__file__))
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", default=os.environ.get("OVO_DATA", os.path.join(here, "../../../shared/data")))
    ap.add_argument("--out", default=os.path.join(here, "../../fixtures/golden/eval"))
    args = ap.parse_args()
    os.makedirs(args.out, exist_ok=True)
    rng = np.random.default_rng(20210601)

    cases = []
    kitti_gt = load_kitti_gt(args.data)
    write_kitti(os.path.join(args.out, "kitti06_gt.txt"), kitti_gt)
    stretched = []
    for p in kitti_gt:
        q = p.copy()
        q[:3, 3] *= 3.0
        stretched.append(q)
    write_kitti(os.path.join(args.out, "kitti06x3_gt.txt"), stretched)
    for name, gt_file, gt, kind, scale in [
        ("kitti06_drift", "kitti06_gt.txt", kitti_gt, "drift", 0.35),
        ("kitti06_noise", "kitti06_gt.txt", kitti_gt, "noise", 1.7),
        ("kitti06x3_drift", "kitti06x3_gt.txt", stretched, "drift", 0.02),
    ]:
        est = perturb(gt, rng, kind, scale)
        est_file = name + "_est.txt"
        write_kitti(os.path.join(args.out, est_file), est)
        # Read back what was written so that evo sees exactly the file.
        gt_t = file_interface.read_kitti_poses_file(os.path.join(args.out, gt_file))
        est_t = file_interface.read_kitti_poses_file(os.path.join(args.out, est_file))
        case = {"name": name, "format": "kitti", "gt": gt_file, "est": est_file, "align": {}}
        for align in ["sim3", "se3", "scale"]:
            case["align"][align], _ = evo_metrics(gt_t, est_t, align)
        case["kitti"] = kitti_devkit(gt_t.poses_se3, est_t.poses_se3)
        cases.append(case)

    seven = load_7scenes_gt(args.data)
    seven_stamps = [1000.0 + i / 30.0 for i in range(len(seven))]
    write_tum(os.path.join(args.out, "7scenes_gt.txt"), seven_stamps, seven)
    tum_gt = load_tum_gt(args.data)
    for name, gt_file, stamps, gt, kind, scale, jitter, sub, delta in [
        ("7scenes_drift", "7scenes_gt.txt", seven_stamps, seven, "drift", 0.6, 0.004, 1, 1.0),
        ("7scenes_noise", "7scenes_gt.txt", seven_stamps, seven, "noise", 1.3, 0.004, 2, 1.0),
        ("tum_fr1xyz_drift", None, list(tum_gt.timestamps), tum_gt.poses_se3, "drift", 0.8, 0.003, 3, 0.2),
    ]:
        idx = list(range(0, len(gt), sub))
        est = perturb([gt[i] for i in idx], rng, kind, scale)
        est_stamps = [stamps[i] + rng.uniform(-jitter, jitter) for i in idx]
        est_file = name + "_est.txt"
        write_tum(os.path.join(args.out, est_file), est_stamps, est)
        if gt_file is None:
            gt_file = "tum_fr1xyz_gt.txt"
            write_tum(os.path.join(args.out, gt_file), stamps, gt)
        gt_full = file_interface.read_tum_trajectory_file(os.path.join(args.out, gt_file))
        est_full = file_interface.read_tum_trajectory_file(os.path.join(args.out, est_file))
        gt_a, est_a = sync.associate_trajectories(gt_full, est_full, max_diff=ASSOC_MAX_DIFF)
        case = {"name": name, "format": "tum", "gt": gt_file, "est": est_file, "associated": gt_a.num_poses,
                "rpe_seconds_delta": delta, "align": {}}
        for align in ["sim3", "se3", "scale"]:
            m, rts = evo_metrics(gt_a, est_a, align)
            est_all = apply_alignment(est_full.poses_se3, align, rts)
            m["rpe_second"] = rpe_seconds(list(gt_full.timestamps), gt_full.poses_se3,
                                          list(est_full.timestamps), est_all, delta)
            case["align"][align] = m
        case["kitti"] = kitti_devkit(gt_a.poses_se3, est_a.poses_se3)
        cases.append(case)

    with open(os.path.join(args.out, "expected.json"), "w") as f:
        json.dump({"generator": "tools/reference/evo_check.py", "evo_association_max_diff_s": ASSOC_MAX_DIFF,
                   "cases": cases}, f, indent=1)
    depth_cases(args.data, args.out, np.random.default_rng(1234))
    for c in cases:
        print(c["name"], {a: round(v["ate_rmse"], 6) for a, v in c["align"].items()},
              "t_err %.4f%% r_err %.4f deg/100m (%d segments%s)" % (
                  c["kitti"]["t_err_percent"], c["kitti"]["r_err_deg_per_100m"], c["kitti"]["segments"],
                  ", shortened" if c["kitti"]["shortened"] else ""))


if __name__ == "__main__":
    main()
