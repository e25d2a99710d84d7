#!/usr/bin/env python3
"""PyTorch float32 GEMM throughput on the FlowNet-S conv shapes at 128x416.

Run (from the repository root):

    venv/bin/python tools/reference/bench_gemm.py          # text
    venv/bin/python tools/reference/bench_gemm.py --json   # one JSON object

The comparison point for `ovo bench gemm`: C[M,N] = A[M,K] @ B[K,N], the
im2col GEMM of a conv layer (M = output channels, K = Cin*kh*kw, N = output
pixels). Threads: torch.set_num_threads(1), then 2. Each shape is warmed up,
then timed `--reps` times; GFLOP/s = 2*M*N*K / time, reported for the best
(fastest) repetition and for the median one. Timings on a shared machine are
noisy: the best repetition is the more stable figure.
"""

import argparse
import json
import os
import platform
import statistics
import time

import torch

SHAPES = [
    # (label, M, K, N)
    ("96 out, 242*3x3 in, 16x52 px (1/8 res)", 96, 2178, 832),
    ("64 out, 64*3x3 in, 64x208 px (1/2 res)", 64, 576, 13312),
    ("128 out, 96*3x3 in, 16x52 px (1/8 res)", 128, 864, 832),
]


def time_one(a, b, out, reps, warmup):
    for _ in range(warmup):
        torch.matmul(a, b, out=out)
    times = []
    for _ in range(reps):
        t0 = time.perf_counter()
        torch.matmul(a, b, out=out)
        times.append(time.perf_counter() - t0)
    return times


def main():
    ap = argparse.ArgumentParser(description="PyTorch float32 GEMM GFLOP/s on FlowNet-S conv shapes")
    ap.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    ap.add_argument("--reps", type=int, default=15, help="timed repetitions per shape and thread count")
    ap.add_argument("--warmup", type=int, default=3)
    ap.add_argument("--threads", type=int, nargs="*", default=[1, 2])
    args = ap.parse_args()

    load_at_start = os.getloadavg()[0]
    g = torch.Generator().manual_seed(0)
    results = []
    for threads in args.threads:
        torch.set_num_threads(threads)
        for label, m, k, n in SHAPES:
            a = torch.rand((m, k), generator=g, dtype=torch.float32)
            b = torch.rand((k, n), generator=g, dtype=torch.float32)
            out = torch.empty((m, n), dtype=torch.float32)
            times = time_one(a, b, out, args.reps, args.warmup)
            flop = 2.0 * m * n * k
            best, med = min(times), statistics.median(times)
            results.append(
                {
                    "shape": label,
                    "m": m,
                    "k": k,
                    "n": n,
                    "threads": threads,
                    "reps": args.reps,
                    "best_ms": best * 1e3,
                    "median_ms": med * 1e3,
                    "gflops_best": flop / best / 1e9,
                    "gflops_median": flop / med / 1e9,
                }
            )

    info = {
        "tool": "tools/reference/bench_gemm.py",
        "torch": torch.__version__,
        "machine": platform.machine(),
        "processor": platform.processor(),
        "cpu_count": os.cpu_count(),
        "loadavg_1min_at_start": load_at_start,
        "gflops_definition": "2*M*N*K / time; best = fastest repetition, median = median repetition",
        "results": results,
    }
    if args.json:
        print(json.dumps(info))
        return
    print(
        f"torch {info['torch']} on {info['machine']} ({info['cpu_count']} cpus, load {load_at_start:.1f} at start), "
        f"float32, {args.reps} reps after {args.warmup} warm-up"
    )
    print(f"{'M':>5} {'K':>5} {'N':>6} {'thr':>3} {'best GFLOP/s':>13} {'median GFLOP/s':>15} {'best ms':>8}")
    for r in results:
        print(
            f"{r['m']:5d} {r['k']:5d} {r['n']:6d} {r['threads']:3d} "
            f"{r['gflops_best']:13.1f} {r['gflops_median']:15.1f} {r['best_ms']:8.2f}"
        )


if __name__ == "__main__":
    main()
