#!/usr/bin/env python3
"""`ovo bench nets` and tools/reference/bench_models.py in one go, and the
ratios ovo / PyTorch (1 and 2 threads) per case.

    venv/bin/python tools/reference/compare_bench_nets.py [--reps N]

Runs `cargo run --release -p ovo -- bench nets --json` first, then the
PyTorch script (float32, 1 and 2 threads), back to back, and prints one
table: best forward and forward+backward times, the ratios, GFLOP/s, the
peak arena, and the 1-minute load average around the runs (the machine is
shared: a high load inflates either side).
"""

import argparse
import json
import os
import subprocess
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(os.path.dirname(HERE))


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--reps", type=int, default=5)
    args = ap.parse_args()
    load0 = os.getloadavg()[0]
    ovo = json.loads(subprocess.run(["cargo", "run", "--release", "-q", "-p", "ovo", "--", "bench", "nets", "--json", "--reps", str(args.reps)],
                                    cwd=ROOT, check=True, capture_output=True, text=True).stdout)
    load1 = os.getloadavg()[0]
    torch = json.loads(subprocess.run([sys.executable, os.path.join(HERE, "bench_models.py"), "--json", "--reps", str(args.reps), "--threads", "1", "2"],
                                      cwd=ROOT, check=True, capture_output=True, text=True).stdout)
    load2 = os.getloadavg()[0]
    key = lambda r: (r["net"], r["iters"], r["height"], r["width"])
    ref = {(key(r), r["threads"]): r for r in torch["results"]}
    print(f"ovo gemm path {ovo['gemm_path']}; torch {torch['torch']}; load average {load0:.2f} -> {load1:.2f} -> {load2:.2f}")
    print(f"{'net':13s} {'it':>3s} {'size':>8s} | {'ovo fwd':>8s} {'pt1':>7s} {'x1':>5s} {'x2':>5s} | {'ovo f+b':>8s} {'pt1':>7s} {'x1':>5s} {'x2':>5s} | {'GF/s':>5s} {'pt1':>5s} | arena fwd/train MB")
    for r in ovo["results"]:
        a, b = ref[(key(r), 1)], ref[(key(r), 2)]
        f, t = r["forward_ms_best"], r["forward_backward_ms_best"]
        print(f"{r['net']:13s} {str(r['iters'] or '-'):>3s} {r['height']}x{r['width']:<4d} | {f:8.1f} {a['forward_ms_best']:7.1f} {f / a['forward_ms_best']:5.2f} {f / b['forward_ms_best']:5.2f} | "
              f"{t:8.1f} {a['forward_backward_ms_best']:7.1f} {t / a['forward_backward_ms_best']:5.2f} {t / b['forward_backward_ms_best']:5.2f} | "
              f"{r['forward_gflops_per_s']:5.1f} {a['forward_gflops_per_s']:5.1f} | {r['peak_arena_mb_forward']:.0f} / {r['peak_arena_mb_train']:.0f}")


if __name__ == "__main__":
    main()
