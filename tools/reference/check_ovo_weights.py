#!/usr/bin/env python3
"""The PyTorch side of the weights round trip: weights SAVED BY OVO load
into models.py's networks with `safetensors.torch.load_file`, and PyTorch
(float64) computes what ovo computed.

    OVO_EXPORT_DIR=/tmp/ovo-export cargo test --release -p ovo-tests --test nets_weights
    venv/bin/python tools/reference/check_ovo_weights.py /tmp/ovo-export

ovo writes, per network, `<net>_ovo_weights.safetensors` (ovo's own seeded
init, its own writer) and `<net>_ovo_io.safetensors` (inputs and ovo's
float32 outputs). This script loads the weights strictly (models.load_weights:
every parameter and running statistic, nothing else), runs the same inputs
and prints max |ovo - torch| / max |torch| per output; it exits 1 above 1e-4.
"""

import json
import sys

import torch
from safetensors import safe_open
from safetensors.torch import load_file

import models

TOL = 1e-4


def compare(name, outs, io):
    worst = 0.0
    for k, v in outs.items():
        ref = v.detach()
        got = io[f"output.{k}"].double()
        if tuple(got.shape) != tuple(ref.shape):
            print(f"  {name} {k}: shape {tuple(got.shape)} vs {tuple(ref.shape)}")
            return False
        err = ((got - ref).abs().max() / ref.abs().max().clamp_min(1e-30)).item()
        worst = max(worst, err)
        print(f"  {name} output {k}: rel err {err:.2e}")
    print(f"{name}: worst rel err {worst:.2e} (tolerance {TOL:g})")
    return worst < TOL


def main():
    d = sys.argv[1] if len(sys.argv) > 1 else "/tmp/ovo-export"
    torch.set_num_threads(1)
    ok = True

    w = load_file(f"{d}/flownet_ovo_weights.safetensors")
    io = load_file(f"{d}/flownet_ovo_io.safetensors")
    with safe_open(f"{d}/flownet_ovo_io.safetensors", "pt") as f:
        iters = int(f.metadata()["iters"])
    net = models.load_weights(models.FlowNet(**models.FLOWNET_DEFAULT).double(), w)
    inp = {k[len("input."):]: v.double() for k, v in io.items() if k.startswith("input.")}
    with torch.no_grad():
        outs = models.run_flownet(net, inp, iters)
    print(f"FlowNet: {len(w)} tensors loaded from ovo's file, {sum(p.numel() for p in net.parameters()):,} parameters")
    ok &= compare("FlowNet", outs, io)

    w = load_file(f"{d}/depthnet_ovo_weights.safetensors")
    io = load_file(f"{d}/depthnet_ovo_io.safetensors")
    with safe_open(f"{d}/depthnet_ovo_io.safetensors", "pt") as f:
        width = float(f.metadata()["width"])
    net = models.load_weights(models.DepthNet(width).double(), w)
    with torch.no_grad():
        outs = models.run_depthnet(net, {"image": io["input.image"].double()})
    n_bn = sum(1 for k in w if k.endswith("running_var"))
    print(f"DepthNet (width {width}): {len(w)} tensors loaded ({n_bn} BN running_var), {sum(p.numel() for p in net.parameters()):,} parameters")
    ok &= compare("DepthNet", outs, io)
    print("round trip ok" if ok else "ROUND TRIP FAILED")
    sys.exit(0 if ok else 1)


if __name__ == "__main__":
    main()
