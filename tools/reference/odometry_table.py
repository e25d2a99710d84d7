#!/usr/bin/env python3
"""ovo against the classic OpenCV peer on the same frames: the table of
docs/odometry.md.

For every sequence: `ovo export` writes its frames at the network size, the
peer (`classic_vo.py`) runs on them, `ovo run` runs with its defaults (full
ovo: FlowNet + sparse tracker hand-over, DepthNet, online adaptation) and
with `--adapt off`, and every trajectory is evaluated by the same code
(`ovo run --eval`, `ovo eval` for the peer; sim3 alignment).

    venv/bin/python tools/reference/odometry_table.py target/release/ovo --work /tmp/odo \\
        SEQ_DIR[:FRAMES] ... [--jobs 2] [--json out.json] [--keyframe-depths]

Prints a Markdown table (one row per sequence and configuration) and, with
--json, writes every number. Each run's text and JSON stay under --work.
"""
import argparse
import concurrent.futures as cf
import json
import os
import subprocess
import sys

HERE = os.path.dirname(os.path.abspath(__file__))


def sh(cmd, log):
    with open(log, "w") as f:
        r = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=f, text=True)
    if r.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed (see {log})")
    return r.stdout


def tracked(solvers, frames):
    return (solvers.get("essential", 0) + solvers.get("pnp", 0)) / max(1, frames - 1)


def median(xs):
    xs = sorted(xs)
    if not xs:
        return None
    m = len(xs) // 2
    return xs[m] if len(xs) % 2 else 0.5 * (xs[m - 1] + xs[m])


def ovo_run(ovo, seq, frames, work, name, extra, keyframe_depths):
    out = os.path.join(work, f"{name}.tum")
    args = [ovo, "run", "--sequence", seq, "--eval", "--json", "--format", "tum", "--out", out] + (["--frames", str(frames)] if frames else []) + extra
    if keyframe_depths:
        args += ["--keyframe-depths", os.path.join(work, f"{name}.depth")]
    j = json.loads(sh(args, os.path.join(work, f"{name}.log")))
    with open(os.path.join(work, f"{name}.json"), "w") as f:
        json.dump(j, f, indent=1)
    e = j.get("eval") or {}
    return {
        "config": name,
        "frames": j["frames"],
        "tracked": tracked(j["solvers"], j["frames"]),
        "solvers": j["solvers"],
        "front_ends": j.get("front_ends", {}),
        "ate": (e.get("ate") or {}).get("rmse"),
        "rpe_s_trans": ((e.get("rpe_second") or {}).get("trans") or {}).get("rmse"),
        "rpe_s_rot": ((e.get("rpe_second") or {}).get("rot_deg") or {}).get("rmse"),
        "kitti_t": (e.get("kitti") or {}).get("t_err_percent"),
        "kitti_r": (e.get("kitti") or {}).get("r_err_deg_per_100m"),
        "eval_note": j.get("eval_note"),
        "ms": j.get("ms_mean", {}),
        "adapted_frames": j.get("adapted_frames"),
        "chained": sum(1 for f in j.get("per_frame", []) if f.get("scale_chained")),
        "flownet_vs_tracker_px": median([f["flownet_vs_tracker_px"] for f in j.get("per_frame", []) if f.get("flownet_vs_tracker_px") is not None]),
    }


def peer_run(ovo, exp, work, python):
    out = os.path.join(work, "peer.tum")
    j = json.loads(sh([python, os.path.join(HERE, "classic_vo.py"), exp, "--out", out], os.path.join(work, "peer.log")).strip().splitlines()[-1])
    try:
        e = json.loads(sh([ovo, "eval", "--gt", os.path.join(exp, "groundtruth.tum"), "--est", out, "--format", "tum", "--json"], os.path.join(work, "peer-eval.log")))
        note = None
    except RuntimeError as err:
        e, note = {}, str(err)
    return {
        "config": "peer",
        "frames": j["frames"],
        "tracked": tracked(j["solvers"], j["frames"]),
        "solvers": j["solvers"],
        "front_ends": {"opencv-klt": j["frames"] - 1},
        "ate": (e.get("ate") or {}).get("rmse"),
        "rpe_s_trans": ((e.get("rpe_second") or {}).get("trans") or {}).get("rmse"),
        "rpe_s_rot": ((e.get("rpe_second") or {}).get("rot_deg") or {}).get("rmse"),
        "kitti_t": (e.get("kitti") or {}).get("t_err_percent"),
        "kitti_r": (e.get("kitti") or {}).get("r_err_deg_per_100m"),
        "eval_note": note,
        "ms": {"total": j["ms_per_frame"]},
    }


def one(ovo, python, spec, work_root, keyframe_depths):
    seq, _, frames = spec.partition(":")
    frames = int(frames) if frames else None
    name = os.path.basename(os.path.normpath(seq))
    work = os.path.join(work_root, name)
    os.makedirs(work, exist_ok=True)
    exp = os.path.join(work, "export")
    if not os.path.exists(os.path.join(exp, "frames", "000000.png")):
        sh([ovo, "export", "--sequence", seq, "--out", exp] + (["--frames", str(frames)] if frames else []), os.path.join(work, "export.log"))
    rows = [peer_run(ovo, exp, work, python)]
    rows.append(ovo_run(ovo, seq, frames, work, "ovo-adapt-off", ["--adapt", "off"], keyframe_depths))
    rows.append(ovo_run(ovo, seq, frames, work, "ovo-full", [], keyframe_depths))
    for r in rows:
        r["sequence"] = name
    return rows


def fmt(v, p=3):
    return "-" if v is None else f"{v:.{p}f}"


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("ovo")
    ap.add_argument("sequences", nargs="+")
    ap.add_argument("--work", required=True)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--json")
    ap.add_argument("--keyframe-depths", action="store_true", help="also write each run's DepthNet keyframe depths (ovo run --keyframe-depths) under --work")
    a = ap.parse_args()
    # Each ovo run splits its kernels over OVO_THREADS threads (default: all
    # cores); --jobs runs side by side would oversubscribe the cores, so
    # each gets its share (the thread count changes no bit, only the time).
    os.environ.setdefault("OVO_THREADS", str(max(1, (os.cpu_count() or 1) // max(1, a.jobs))))
    rows = []
    with cf.ThreadPoolExecutor(a.jobs) as ex:
        futs = {ex.submit(one, a.ovo, sys.executable, s, a.work, a.keyframe_depths): s for s in a.sequences}
        for f in cf.as_completed(futs):
            try:
                rows += f.result()
            except Exception as err:  # one sequence failing does not lose the others
                print(f"{futs[f]}: {err}", file=sys.stderr)
    rows.sort(key=lambda r: (r["sequence"], ["peer", "ovo-adapt-off", "ovo-full"].index(r["config"])))
    print("| sequence | config | tracked | ATE m | RPE/s m | RPE/s deg | KITTI t% / r deg/100m | solvers | front ends | chained | FlowNet vs tracker px | ms/frame |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for r in rows:
        sol = ", ".join(f"{k} {v}" for k, v in r["solvers"].items() if v)
        fe = ", ".join(f"{k} {v}" for k, v in r["front_ends"].items())
        ms = r["ms"]
        total = ms.get("total") if "total" in ms else sum(v for v in ms.values() if isinstance(v, (int, float)))
        kitti = "-" if r["kitti_t"] is None else f"{r['kitti_t']:.2f} / {r['kitti_r']:.2f}"
        ate = fmt(r["ate"]) if r["ate"] is not None else (r["eval_note"] or "-")[:60]
        print(f"| {r['sequence']} | {r['config']} | {100 * r['tracked']:.0f}% | {ate} | {fmt(r['rpe_s_trans'])} | {fmt(r['rpe_s_rot'], 2)} | {kitti} | {sol} | {fe} | {r.get('chained', '')} | {fmt(r.get('flownet_vs_tracker_px'), 2)} | {fmt(total, 0)} |")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(rows, f, indent=1)


if __name__ == "__main__":
    main()
