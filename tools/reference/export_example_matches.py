#!/usr/bin/env python3
"""Write the README's example input: one KITTI 06 pair's SIFT correspondences.

The correspondences are the ones `opencv_real_pairs.py` found and stored in
fixtures/golden/geometry/real_pairs.json; this script only re-formats one pair
as the `ovo pose2 --matches` text format (x0 y0 x1 y1 per line) and prints the
intrinsics and ground truth to compare against.

    python3 tools/reference/export_example_matches.py   (from the repo root)
"""
import json
import pathlib

PAIR = "kitti06/000000-000001"
root = pathlib.Path(__file__).resolve().parents[2]
pairs = json.loads((root / "fixtures/golden/geometry/real_pairs.json").read_text())["pairs"]
pair = next(p for p in pairs if p["name"] == PAIR)
fx, fy, cx, cy = pair["intrinsics"]
out = root / "fixtures/examples/kitti06_000000-000001.matches"
with out.open("w") as f:
    f.write(f"# KITTI odometry 06, frames 000000 -> 000001 (image_0), OpenCV SIFT + ratio test\n")
    f.write(f"# intrinsics fx,fy,cx,cy = {fx},{fy},{cx},{cy}\n")
    f.write("# ground truth (X1 = R X0 + t, |t| = 1): R = " + " ".join(f"{v:.6f}" for v in pair["true_R"])
            + " ; t = " + " ".join(f"{v:.6f}" for v in pair["true_t"]) + "\n")
    f.write("# x0 y0 x1 y1 (pixels)\n")
    for m in pair["matches"]:
        f.write(" ".join(repr(float(v)) for v in m) + "\n")
print(f"wrote {out.relative_to(root)} ({len(pair['matches'])} matches); intrinsics {fx},{fy},{cx},{cy}")
