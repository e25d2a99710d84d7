#!/usr/bin/env python3
"""`ovo bench nets` and tools/reference/bench_models.py in one go, at 1 and
2 threads each, and the ratios ovo / PyTorch at the same thread count.

    venv/bin/python tools/reference/compare_bench_nets.py [--reps N] [--only SUBSTRING]

Runs `ovo bench nets --json --threads 1`, then `--threads 2`, then the
PyTorch script (float32, 1 and 2 threads), back to back, and prints one
table per thread count: best forward and forward+backward times, the
ratios ovo / PyTorch, GFLOP/s, the peak arena, and the 1-minute load
average around the runs (the machine is shared: a high load inflates
either side). `--only` is passed to ovo as OVO_BENCH_NETS (a case label
substring such as "FlowNet-S 12 128x416"); the PyTorch script runs every
case and the table keeps the ones ovo ran.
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
    ap.add_argument("--only", default=None, help="run only the ovo cases whose label contains this")
    args = ap.parse_args()
    env = dict(os.environ)
    if args.only:
        env["OVO_BENCH_NETS"] = args.only
    load0 = os.getloadavg()[0]
    ovo = {t: json.loads(subprocess.run(["cargo", "run", "--release", "-q", "-p", "ovo", "--", "bench", "nets", "--json", "--reps", str(args.reps), "--threads", str(t)],
                                        cwd=ROOT, env=env, check=True, capture_output=True, text=True).stdout) for t in (1, 2)}
    load1 = os.getloadavg()[0]
    torch = json.loads(subprocess.run([sys.executable, os.path.join(HERE, "bench_models.py"), "--json", "--reps", str(args.reps), "--threads", "1", "2"],
                                      cwd=ROOT, check=True, capture_output=True, text=True).stdout)
    load2 = os.getloadavg()[0]
    key = lambda r: (r["net"], r["iters"], r["height"], r["width"])
    ref = {(key(r), r["threads"]): r for r in torch["results"]}
    print(f"ovo gemm path {ovo[1]['gemm_path']}; torch {torch['torch']}; load average {load0:.2f} -> {load1:.2f} -> {load2:.2f}")
    print("ratio = ovo / PyTorch at the same thread count (< 1: ovo faster); speedup = 1 thread / 2 threads of the same library")
    print(f"{'net':13s} {'it':>3s} {'size':>8s} {'thr':>3s} | {'ovo fwd':>8s} {'pt':>7s} {'ratio':>5s} | {'ovo f+b':>8s} {'pt':>7s} {'ratio':>5s} | {'ovo speedup f+b':>15s} {'pt speedup f+b':>14s}")
    one = {key(r): r for r in ovo[1]["results"]}
    for t in (1, 2):
        for r in ovo[t]["results"]:
            a = ref[(key(r), t)]
            f, fb = r["forward_ms_best"], r["forward_backward_ms_best"]
            o1, p1 = one[key(r)]["forward_backward_ms_best"], ref[(key(r), 1)]["forward_backward_ms_best"]
            print(f"{r['net']:13s} {str(r['iters'] or '-'):>3s} {r['height']}x{r['width']:<4d} {t:>3d} | {f:8.1f} {a['forward_ms_best']:7.1f} {f / a['forward_ms_best']:5.2f} | "
                  f"{fb:8.1f} {a['forward_backward_ms_best']:7.1f} {fb / a['forward_backward_ms_best']:5.2f} | {o1 / fb:15.2f} {p1 / a['forward_backward_ms_best']:14.2f}")


if __name__ == "__main__":
    main()
