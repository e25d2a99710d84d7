#!/usr/bin/env python3
"""Writes fixtures/bad/: one file per way an input can be wrong, each named
after what is wrong with it, derived from the bundled fixtures (and one
7-Scenes JPEG from ../shared/data for the JPEG case).

Run from the repository root:  python3 tools/make_bad_corpus.py
Python standard library only. The folder name says which reader takes the
file (see fixtures/bad/README.md); tests/tests/bad_inputs.rs checks what
each one gets.
"""
import json
import os
import shutil
import struct
import sys
import zlib

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SEQ = os.path.join(ROOT, "fixtures", "sequences")
OUT = os.path.join(ROOT, "fixtures", "bad")
DATA = os.environ.get("OVO_DATA", os.path.join(os.path.dirname(ROOT), "shared", "data"))


def read(*p):
    with open(os.path.join(*p), "rb") as f:
        return f.read()


def write(rel, data):
    path = os.path.join(OUT, rel)
    os.makedirs(os.path.dirname(path), exist_ok=True)
    if isinstance(data, str):
        data = data.encode()
    with open(path, "wb") as f:
        f.write(data)


def png_chunk(kind, payload):
    return struct.pack(">I", len(payload)) + kind + payload + struct.pack(">I", zlib.crc32(kind + payload) & 0xFFFFFFFF)


def png(width, height, bit_depth, colour, raw_rows):
    ihdr = struct.pack(">IIBBBBB", width, height, bit_depth, colour, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + png_chunk(b"IHDR", ihdr) + png_chunk(b"IDAT", zlib.compress(raw_rows)) + png_chunk(b"IEND", b"")


def chunks(data):
    """(offset, kind, length) of every PNG chunk."""
    out, i = [], 8
    while i + 8 <= len(data):
        n = struct.unpack(">I", data[i:i + 4])[0]
        out.append((i, data[i + 4:i + 8], n))
        i += 12 + n
    return out


def images():
    good = read(SEQ, "street-kitti", "image_2", "000005.png")
    write("image/empty.png", b"")
    write("image/not-an-image.png", "this is a text file, not a PNG\n")
    write("image/truncated.png", good[:300])
    off, kind, n = next(c for c in chunks(good) if c[1] == b"IDAT")
    bad = bytearray(good)
    bad[off + 8 + n // 2] ^= 0xFF  # one data byte: the CRC no longer matches
    write("image/corrupt-idat-crc.png", bytes(bad))
    # A 200000 x 200000 RGB header (120 GB decoded) over one tiny row.
    write("image/huge-dimensions.png", png(200000, 200000, 8, 2, b"\x00" * 7))
    write("image/zero-width.png", png(0, 4, 8, 2, b"\x00" * 4))
    jpg = os.path.join(DATA, "7scenes", "redkitchen", "seq-000-199", "frame-000000.color.jpg")
    write("image/truncated.jpg", read(jpg)[:2000])
    write("image/jpeg-header-only.jpg", b"\xff\xd8\xff\xe0\x00\x10JFIF\x00\x01\x01\x00\x00\x01\x00\x01\x00\x00")


def depth_and_flow():
    rgb = read(SEQ, "street-kitti", "image_2", "000005.png")
    write("depth/rgb8-not-16-bit.png", rgb)
    write("depth/truncated.png", read(SEQ, "street-kitti", "depth_2", "000005.png")[:200])
    write("flow/rgb8-not-16-bit.png", rgb)
    write("flow/truncated.png", read(SEQ, "street-kitti", "flow_2", "000005.png")[:200])
    write("flow/gray16-not-three-channels.png", read(SEQ, "street-kitti", "depth_2", "000005.png"))


def npy(header, body):
    h = header.encode()
    pad = 64 - (10 + len(h) + 1) % 64
    h = h + b" " * pad + b"\n"
    return b"\x93NUMPY\x01\x00" + struct.pack("<H", len(h)) + h + body


def npys():
    write("npy/not-npy.npy", "hello")
    write("npy/truncated-header.npy", npy("{'descr': '<f4', 'fortran_order': False, 'shape': (4, 4), }", b"")[:20])
    write("npy/float64.npy", npy("{'descr': '<f8', 'fortran_order': False, 'shape': (2, 2), }", struct.pack("<4d", 1, 2, 3, 4)))
    write("npy/fortran-order.npy", npy("{'descr': '<f4', 'fortran_order': True, 'shape': (2, 2), }", struct.pack("<4f", 1, 2, 3, 4)))
    write("npy/data-shorter-than-shape.npy", npy("{'descr': '<f4', 'fortran_order': False, 'shape': (4, 4), }", struct.pack("<4f", 1, 2, 3, 4)))
    write("npy/three-dimensions.npy", npy("{'descr': '<f4', 'fortran_order': False, 'shape': (2, 2, 2), }", struct.pack("<8f", *range(8))))
    write("npy/shape-overflows.npy", npy("{'descr': '<f4', 'fortran_order': False, 'shape': (18446744073709551615, 2), }", b""))


def kitti():
    calib = read(SEQ, "street-kitti", "calib.txt").decode().splitlines()
    write("kitti-calib/empty.txt", "")
    write("kitti-calib/missing-P2.txt", "\n".join(l for l in calib if not l.startswith("P2")) + "\n")
    write("kitti-calib/non-numeric.txt", "\n".join(l.replace("1.219592561175e+02", "abc", 1) if l.startswith("P2") else l for l in calib) + "\n")
    write("kitti-calib/eleven-numbers.txt", "\n".join(l.rsplit(" ", 1)[0] if l.startswith("P2") else l for l in calib) + "\n")
    write("kitti-calib/nan-focal.txt", "\n".join(l.replace("1.219592561175e+02", "nan", 1) if l.startswith("P2") else l for l in calib) + "\n")
    write("kitti-calib/zero-focal.txt", "\n".join(l.replace("1.219592561175e+02", "0.0") if l.startswith("P2") else l for l in calib) + "\n")
    write("kitti-calib/no-colon.txt", "\n".join(l.replace(":", "", 1) for l in calib) + "\n")
    times = read(SEQ, "street-kitti", "times.txt").decode().splitlines()
    write("kitti-times/non-numeric.txt", "\n".join(["zero"] + times[1:]) + "\n")
    write("kitti-times/two-numbers-per-line.txt", "\n".join(t + " 1" for t in times) + "\n")
    write("kitti-times/fewer-lines-than-images.txt", "\n".join(times[:10]) + "\n")
    write("kitti-times/decreasing.txt", "\n".join(times[:6] + [times[4]] + times[7:]) + "\n")
    write("kitti-times/nan.txt", "\n".join(times[:6] + ["nan"] + times[7:]) + "\n")
    poses = read(SEQ, "street-kitti", "poses.txt").decode().splitlines()
    write("kitti-poses/eleven-numbers.txt", "\n".join(poses[:3] + [poses[3].rsplit(" ", 1)[0]] + poses[4:]) + "\n")
    write("kitti-poses/nan.txt", "\n".join(poses[:3] + ["nan " + poses[3].split(" ", 1)[1]] + poses[4:]) + "\n")
    write("kitti-poses/fewer-lines-than-images.txt", "\n".join(poses[:10]) + "\n")
    write("kitti-poses/text.txt", "not a pose file\n")


def tum():
    rgb = read(SEQ, "indoor-tum", "rgb.txt").decode().splitlines()
    head = [l for l in rgb if l.startswith("#")]
    rows = [l for l in rgb if not l.startswith("#")]
    write("tum-rgb/missing-filename.txt", "\n".join(head + rows[:3] + [rows[3].split(" ")[0]] + rows[4:]) + "\n")
    write("tum-rgb/timestamps-decreasing.txt", "\n".join(head + rows[:3] + [rows[4], rows[3]] + rows[5:]) + "\n")
    write("tum-rgb/missing-image-file.txt", "\n".join(head + rows[:3] + [rows[3].split(" ")[0] + " rgb/no-such-image.png"] + rows[4:]) + "\n")
    write("tum-rgb/nan-timestamp.txt", "\n".join(head + rows[:3] + ["nan " + rows[3].split(" ")[1]] + rows[4:]) + "\n")
    write("tum-rgb/empty.txt", "")
    gt = read(SEQ, "indoor-tum", "groundtruth.txt").decode().splitlines()
    head = [l for l in gt if l.startswith("#")]
    rows = [l for l in gt if not l.startswith("#")]
    f = rows[3].split(" ")
    write("tum-groundtruth/zero-quaternion.txt", "\n".join(head + rows[:3] + [" ".join(f[:4] + ["0", "0", "0", "0"])] + rows[4:]) + "\n")
    write("tum-groundtruth/nan-position.txt", "\n".join(head + rows[:3] + [" ".join(f[:1] + ["nan"] + f[2:])] + rows[4:]) + "\n")
    write("tum-groundtruth/seven-numbers.txt", "\n".join(head + rows[:3] + [" ".join(f[:7])] + rows[4:]) + "\n")
    write("tum-intrinsics/three-numbers.txt", "103.46 103.3 63.32\n")
    write("tum-intrinsics/negative-focal.txt", "-103.46 103.3 63.32 50.66\n")
    write("tum-intrinsics/nan.txt", "nan 103.3 63.32 50.66\n")


def sevenscenes():
    p = read(DATA, "7scenes", "redkitchen", "seq-000-199", "frame-000000.pose.txt").decode().splitlines()
    write("7scenes-pose/three-rows.txt", "\n".join(p[:3]) + "\n")
    write("7scenes-pose/nan.txt", "\n".join(["nan " + p[0].split(" ", 1)[1]] + p[1:]) + "\n")
    write("7scenes-pose/zero-rotation.txt", "\n".join(["0 0 0 " + r.split(" ")[3] for r in p[:3]] + p[3:]) + "\n")
    write("7scenes-pose/five-columns.txt", "\n".join(r + " 1" for r in p) + "\n")


def geometry_files():
    m = read(ROOT, "fixtures", "examples", "kitti06_000000-000001.matches").decode().splitlines()
    head = [l for l in m if l.startswith("#")]
    rows = [l for l in m if not l.startswith("#")][:20]
    write("matches/non-numeric.matches", "\n".join(head + rows[:5] + ["312.4 x 305.86 93.52"] + rows[5:]) + "\n")
    write("matches/three-columns.matches", "\n".join(head + rows[:5] + ["312.4 94.51 305.86"] + rows[5:]) + "\n")
    write("matches/nan.matches", "\n".join(head + rows[:5] + ["nan 94.51 305.86 93.52"] + rows[5:]) + "\n")
    write("matches/empty.matches", "\n".join(head) + "\n")
    write("points/four-columns.points", "1.0 2.0 10.0 320.5\n" * 8)
    write("points/inf.points", "1.0 2.0 inf 320.5 100.0\n" + "1.0 2.0 10.0 320.5 100.0\n" * 8)
    write("points/empty.points", "# no points\n")


def safetensors(header, body=b""):
    h = json.dumps(header).encode()
    h += b" " * (-len(h) % 8)
    return struct.pack("<Q", len(h)) + h + body


def weights():
    good = read(ROOT, "fixtures", "weights", "flownet-street.safetensors")
    write("weights/empty.safetensors", b"")
    write("weights/truncated-header.safetensors", good[:100])
    write("weights/header-length-beyond-file.safetensors", struct.pack("<Q", 1 << 40) + b"{}")
    write("weights/header-not-json.safetensors", struct.pack("<Q", 16) + b"this is not json")
    write("weights/offsets-beyond-data.safetensors", safetensors({"a": {"dtype": "F32", "shape": [4], "data_offsets": [0, 16]}}, b"\x00" * 8))
    write("weights/f16-dtype.safetensors", safetensors({"a": {"dtype": "F16", "shape": [4], "data_offsets": [0, 8]}}, b"\x00" * 8))
    write("weights/nan-in-tensor.safetensors", safetensors({"a": {"dtype": "F32", "shape": [2], "data_offsets": [0, 8]}}, struct.pack("<2f", 1.0, float("nan"))))
    write("weights/shape-disagrees-with-offsets.safetensors", safetensors({"a": {"dtype": "F32", "shape": [3], "data_offsets": [0, 8]}}, b"\x00" * 8))
    # Loaded as FlowNet: one tensor of the network's ~90 present.
    write("weights/flownet-missing-tensors.safetensors", safetensors({"fnet.conv1.weight": {"dtype": "F32", "shape": [2], "data_offsets": [0, 8]}}, b"\x00" * 8))


def trajectories():
    k = read(ROOT, "fixtures", "golden", "eval", "kitti06_gt.txt").decode().splitlines()[:10]
    write("trajectory-kitti/eleven-numbers.txt", "\n".join(k[:4] + [k[4].rsplit(" ", 1)[0]] + k[5:]) + "\n")
    write("trajectory-kitti/nan.txt", "\n".join(k[:4] + ["nan " + k[4].split(" ", 1)[1]] + k[5:]) + "\n")
    write("trajectory-kitti/empty.txt", "")
    write("trajectory-kitti/thirteen-numbers-with-frame-index.txt", "\n".join(f"{i} {l}" for i, l in enumerate(k)) + "\n")
    t = read(SEQ, "indoor-tum", "groundtruth.txt").decode().splitlines()
    rows = [l for l in t if not l.startswith("#")][:10]
    f = rows[4].split(" ")
    write("trajectory-tum/seven-numbers.txt", "\n".join(rows[:4] + [" ".join(f[:7])] + rows[5:]) + "\n")
    write("trajectory-tum/zero-quaternion.txt", "\n".join(rows[:4] + [" ".join(f[:4] + ["0", "0", "0", "0"])] + rows[5:]) + "\n")
    write("trajectory-tum/decreasing-timestamps.txt", "\n".join(rows[:4] + [rows[5], rows[4]] + rows[6:]) + "\n")


def sidecars():
    """The per-frame file `ovo run --out` writes and `--resume` reads."""
    cols = "frame\tstamp\tstatus\tsolver\tfront_end\tkeyframe\treference_keyframe\tcorrespondences\tinliers\tr00\tr01\tr02\tt0\tr10\tr11\tr12\tt1\tr20\tr21\tr22\tt2\tnote"
    meta = "# ovo run: sequence=kitti:fixtures/sequences/street-kitti flow=Gt depth=GtNoisy size=native seed=0 format=Kitti"
    pose = "\t".join(["1", "0", "0", "0", "0", "1", "0", "0", "0", "0", "1", "0"])

    def row(i, kf=0, status="tracked", p=pose):
        return f"{i}\t{i / 10:.9f}\t{status}\tessential\toracle\t{kf}\t0\t10\t10\t{p}\t"

    good = [row(0, 1), row(1), row(2)]
    write("sidecar/truncated-last-line.frames.tsv", "\n".join([meta, cols] + good) + "\n" + row(3)[:30])
    write("sidecar/missing-metadata-line.frames.tsv", "\n".join([cols] + good) + "\n")
    write("sidecar/missing-column-line.frames.tsv", "\n".join([meta] + good) + "\n")
    write("sidecar/frames-out-of-order.frames.tsv", "\n".join([meta, cols, good[0], good[2], good[1]]) + "\n")
    write("sidecar/nan-pose.frames.tsv", "\n".join([meta, cols] + good[:2] + [row(2, p=pose.replace("1", "nan", 1))]) + "\n")
    write("sidecar/unknown-status.frames.tsv", "\n".join([meta, cols] + good[:2] + [row(2, status="lost")]) + "\n")
    write("sidecar/no-keyframe-to-resume-from.frames.tsv", "\n".join([meta, cols, row(0, 0, "skipped"), row(1, 0, "skipped")]) + "\n")


def main():
    if os.path.isdir(OUT):
        for name in os.listdir(OUT):
            p = os.path.join(OUT, name)
            if os.path.isdir(p) and name != "fuzz":  # fuzz/: minimised fuzzer crashes, kept
                shutil.rmtree(p)
    images()
    depth_and_flow()
    npys()
    kitti()
    tum()
    sevenscenes()
    geometry_files()
    weights()
    trajectories()
    sidecars()
    n = sum(len(f) for d, _, f in os.walk(OUT) if os.path.basename(d) != "fuzz") - (1 if os.path.exists(os.path.join(OUT, "README.md")) else 0)
    print(f"{n} bad inputs in {os.path.relpath(OUT, ROOT)}", file=sys.stderr)


if __name__ == "__main__":
    main()
