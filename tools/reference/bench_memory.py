#!/usr/bin/env python3
"""PyTorch's peak memory for the runs `ovo bench nets` sizes: the comparison
point for ovo's planned arenas (docs/bench.md).

    venv/bin/python tools/reference/bench_memory.py [--json]

Each case runs in a fresh process (one thread, float32, batch 1): the model
and its inputs are built, then one step runs, and the step's peak is the
growth of the process's peak resident set (`ru_maxrss`) over the step, as
the issue suggests (`torch.cuda.max_memory_allocated` has no CPU
counterpart). The same step also runs under `torch.profiler` with
`profile_memory=True`, whose running sum of each op's own (self) allocations and frees gives
the allocator's own peak of live tensor bytes (what ovo's arena plan is
compared with; RSS adds the allocator's caching and the heap's growth).
Cases: FlowNet-S with 8 iterations and DepthNet at width 0.5, 128x416 and
192x256, inference (`torch.no_grad()`) and a training step (forward,
backward of the loss of `bench_models.py`). Weights are excluded from both
figures (they exist before the step).
"""
import argparse
import json
import os
import resource
import subprocess
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
CASES = [(net, h, w, mode) for net in ("FlowNet-S", "DepthNet-0.5") for (h, w) in ((128, 416), (192, 256)) for mode in ("inference", "training")]


def child(net, h, w, mode):
    import torch

    sys.path.insert(0, HERE)
    import bench_models as bm

    torch.set_num_threads(1)
    model = bm.build(net)
    inputs = bm.make_inputs(net, h, w)
    iters = 8 if net.startswith("FlowNet") else None
    if mode == "training":
        for p in model.parameters():
            p.requires_grad_(True)

    def step():
        if mode == "inference":
            with torch.no_grad():
                return bm.run(model, net, iters, inputs)
        out = bm.run(model, net, iters, inputs)
        bm.loss_of(net, out).backward()
        return out

    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    out = step()
    after = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    del out
    model.zero_grad(set_to_none=True)
    from torch.profiler import ProfilerActivity, profile

    with profile(activities=[ProfilerActivity.CPU], profile_memory=True) as prof:
        step()
    # Allocation events in time order: running sum of bytes, its maximum.
    events = sorted((e for e in prof.events() if e.self_cpu_memory_usage != 0), key=lambda e: e.time_range.start)
    live, peak = 0, 0
    for e in events:
        live += e.self_cpu_memory_usage
        peak = max(peak, live)
    params = sum(p.numel() * 4 for p in model.parameters()) + sum(b.numel() * 4 for b in model.buffers())
    return {"net": net, "size": [h, w], "mode": mode, "rss_peak_growth_mb": (after - before) / 1024.0, "profiler_peak_live_mb": peak / 1e6, "weights_mb": params / 1e6}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--child", nargs=4)
    a = ap.parse_args()
    if a.child:
        net, h, w, mode = a.child
        print(json.dumps(child(net, int(h), int(w), mode)))
        return
    rows = []
    for net, h, w, mode in CASES:
        r = subprocess.run([sys.executable, __file__, "--child", net, str(h), str(w), mode], capture_output=True, text=True, check=True)
        rows.append(json.loads(r.stdout.strip().splitlines()[-1]))
        print(f"{net:13} {h}x{w} {mode:9}  RSS peak growth {rows[-1]['rss_peak_growth_mb']:7.1f} MB   profiler peak live {rows[-1]['profiler_peak_live_mb']:7.1f} MB   weights {rows[-1]['weights_mb']:.1f} MB", file=sys.stderr)
    if a.json:
        print(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
