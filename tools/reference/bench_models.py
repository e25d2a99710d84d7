#!/usr/bin/env python3
"""PyTorch CPU timings of ovo's networks: the comparison point for
`ovo bench nets`.

Run (from the repository root):

    venv/bin/python tools/reference/bench_models.py          # table
    venv/bin/python tools/reference/bench_models.py --json   # JSON on stdout, table on stderr

What is timed (float32, batch 1, torch.set_num_threads(1), then 2):
  * FlowNet-S (tools/reference/models.py FlowNet: RAFT-small + Gamma) with 8
    and 12 GRU iterations, RAFT's grid_sample correlation lookup (the sizes
    below keep every pyramid level >= 2 px);
  * DepthNet at width 0.5 (Monodepth2 ResNet-18 + decoder + Sigma, BN in
    eval mode);
  at 128x416 and 192x256 (H x W), each
  * forward: under torch.no_grad(), the whole network (FlowNet: both
    encoders, correlation pyramid, all iterations, upsampling, Gamma);
  * forward+backward: forward with autograd, then backward of a scalar loss
    touching every output (FlowNet: RAFT's sequence loss shape,
    sum_i 0.8^(n-1-i) mean|flow_i| + mean(gamma); DepthNet: sum_s mean(disp_s)
    + mean(sigma)), parameter .grad cleared with set_to_none between reps.
Each case is warmed up, then timed --reps times; best and median are
reported (the best is the steadier figure on a shared machine). GFLOP is the
forward count of conv MACs x2 plus the all-pairs correlation matmul
(counted by hooks, not timed), and GFLOP/s = forward GFLOP / best forward
time. Inputs are seeded random images; timings do not depend on values.
"""

import argparse
import json
import os
import platform
import statistics
import sys
import time

import torch
import torch.nn as nn

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import models  # noqa: E402

SIZES = [(128, 416), (192, 256)]
CASES = [("FlowNet-S", 8), ("FlowNet-S", 12), ("DepthNet-0.5", None)]


def build(name):
    torch.manual_seed(0)
    if name.startswith("FlowNet"):
        m = models.FlowNet(**models.FLOWNET_DEFAULT)
        m.corr_sampler = "grid_sample"
    else:
        m = models.DepthNet(0.5)
    return m.float()


def make_inputs(name, h, w):
    g = torch.Generator().manual_seed(3)
    if name.startswith("FlowNet"):
        return (torch.rand((1, 3, h, w), generator=g) * 255.0, torch.rand((1, 3, h, w), generator=g) * 255.0)
    return (torch.rand((1, 3, h, w), generator=g),)


def run(model, name, iters, inputs):
    if name.startswith("FlowNet"):
        return model(*inputs, iters=iters)
    return model(*inputs)


def loss_of(name, out):
    if name.startswith("FlowNet"):
        n = len(out["flows"])
        loss = sum(0.8 ** (n - 1 - i) * f.abs().mean() for i, f in enumerate(out["flows"]))
        return loss + out["gamma"].mean()
    return sum(d.mean() for d in out["disp"]) + out["sigma"].mean()


def forward_gflop(model, name, iters, inputs):
    """Conv MACs x2 (hooks) + the correlation matmul 2*D*(h*w)^2."""
    total = [0]

    def hook(mod, inp, out):
        cin = mod.in_channels // mod.groups
        kh, kw = mod.kernel_size
        total[0] += 2 * out.numel() * cin * kh * kw

    handles = [m.register_forward_hook(hook) for m in model.modules() if isinstance(m, nn.Conv2d)]
    with torch.no_grad():
        run(model, name, iters, inputs)
    for hd in handles:
        hd.remove()
    if name.startswith("FlowNet"):
        h8, w8 = inputs[0].shape[2] // 8, inputs[0].shape[3] // 8
        total[0] += 2 * 128 * (h8 * w8) ** 2
    return total[0] / 1e9


def time_case(model, name, iters, inputs, backward, reps, warmup):
    def once():
        if backward:
            out = run(model, name, iters, inputs)
            loss_of(name, out).backward()
            model.zero_grad(set_to_none=True)
        else:
            with torch.no_grad():
                run(model, name, iters, inputs)

    for _ in range(warmup):
        once()
    times = []
    for _ in range(reps):
        t0 = time.perf_counter()
        once()
        times.append(time.perf_counter() - t0)
    return times


def main():
    ap = argparse.ArgumentParser(description="PyTorch CPU timings of FlowNet-S and DepthNet")
    ap.add_argument("--json", action="store_true", help="print one JSON object on stdout (the table goes to stderr)")
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--warmup", type=int, default=1)
    ap.add_argument("--threads", type=int, nargs="*", default=[1, 2])
    ap.add_argument("--only", default=None, help="run only the cases whose label (e.g. 'FlowNet-S 12 128x416') contains this, like OVO_BENCH_NETS")
    args = ap.parse_args()

    load_at_start = os.getloadavg()[0]
    results = []
    nets = {name: build(name) for name in {c[0] for c in CASES}}
    for threads in args.threads:
        torch.set_num_threads(threads)
        for h, w in SIZES:
            for name, iters in CASES:
                label = f"{name} {iters} {h}x{w}" if iters else f"{name} {h}x{w}"
                if args.only and args.only not in label:
                    continue
                model = nets[name]
                inputs = make_inputs(name, h, w)
                gflop = forward_gflop(model, name, iters, inputs)
                row = {"net": name, "iters": iters, "height": h, "width": w, "threads": threads,
                       "parameters": sum(p.numel() for p in model.parameters()), "forward_gflop": round(gflop, 3)}
                for mode, backward in (("forward", False), ("forward_backward", True)):
                    t = time_case(model, name, iters, inputs, backward, args.reps, args.warmup)
                    row[f"{mode}_ms_best"] = round(1e3 * min(t), 2)
                    row[f"{mode}_ms_median"] = round(1e3 * statistics.median(t), 2)
                row["forward_gflops_per_s"] = round(gflop / (row["forward_ms_best"] / 1e3), 1)
                results.append(row)
                print(
                    f"{name:13s} iters {str(iters or '-'):>2s}  {h}x{w}  {threads} thr  "
                    f"fwd {row['forward_ms_best']:8.1f} ms (med {row['forward_ms_median']:8.1f})  "
                    f"fwd+bwd {row['forward_backward_ms_best']:8.1f} ms (med {row['forward_backward_ms_median']:8.1f})  "
                    f"{gflop:6.2f} GFLOP  {row['forward_gflops_per_s']:6.1f} GFLOP/s",
                    file=sys.stderr if args.json else sys.stdout,
                    flush=True,
                )
    doc = {
        "generator": "tools/reference/bench_models.py",
        "torch": torch.__version__,
        "machine": platform.machine(),
        "cpu_count": os.cpu_count(),
        "dtype": "float32",
        "batch": 1,
        "reps": args.reps,
        "warmup": args.warmup,
        "loadavg_1min_at_start": round(load_at_start, 2),
        "loadavg_1min_at_end": round(os.getloadavg()[0], 2),
        "results": results,
    }
    if args.json:
        print(json.dumps(doc, sort_keys=True))
    else:
        print(f"load average (1 min) at start {doc['loadavg_1min_at_start']}, at end {doc['loadavg_1min_at_end']}")


if __name__ == "__main__":
    main()
