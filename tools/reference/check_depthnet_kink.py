#!/usr/bin/env python3
"""Why the DepthNet fixture's encoder gradients differ from ovo's by up to
2e-2 (tests/tests/nets_depthnet.rs): a ReLU kink, checked, not assumed.

    OVO_EXPORT_DIR=/tmp/ovo-export cargo test --release -p ovo-tests --test nets_depthnet
    /work/venv/bin/python tools/reference/check_depthnet_kink.py /tmp/ovo-export

It recomputes the fixture's float64 gradients (same weights, input, loss)
twice: as models.py does, and with the on/off state of the one ReLU input
closest to 0 (of all BasicBlock ReLUs) flipped, everything else float64 as
before. It prints the pre-activations closest to 0 and, per parameter, the
worst max |ovo - ref| / max |ref| against both. If flipping that single
element brings every gradient within 1e-4, the difference is that kink and
nothing else (exit 0), otherwise exit 1. (A float32 PyTorch forward rounds
that element to the same side as float64; ovo's float32 arithmetic, in
another order, rounds it to the other.)
"""

import sys

import torch
import torch.nn.functional as F
from safetensors.torch import load_file

import models

FIX = "fixtures/golden/nets"


def run(model, image, lossw, masks=None, record=None):
    orig = models.BasicBlock.forward

    def fwd(self, x):
        a = self.bn1(self.conv1(x))
        y = a * masks[(self.name, 1)] if masks else F.relu(a)
        y = self.bn2(self.conv2(y))
        s = self.downsample(x) if self.downsample is not None else x
        t = s + y
        if record is not None:
            record[(self.name, 1)] = a.detach()
            record[(self.name, 2)] = t.detach()
        return t * masks[(self.name, 2)] if masks else F.relu(t)

    models.BasicBlock.forward = fwd
    try:
        outs = models.run_depthnet(model, {"image": image})
    finally:
        models.BasicBlock.forward = orig
    return models.weighted_loss(outs, lossw)


def main():
    d = sys.argv[1] if len(sys.argv) > 1 else "/tmp/ovo-export"
    torch.set_num_threads(1)
    io = load_file(f"{FIX}/depthnet_io.safetensors")
    ovo = load_file(f"{d}/depthnet_fixture_ovo_grads.safetensors")
    w = load_file(f"{FIX}/depthnet_weights.safetensors")
    lossw = {k[len("lossw."):]: v.double() for k, v in io.items() if k.startswith("lossw.")}

    m = models.load_weights(models.DepthNet(models.DEPTHNET_FIXTURE_WIDTH).double(), w)
    for n, mod in m.named_modules():
        if isinstance(mod, models.BasicBlock):
            mod.name = n
    pre = {}
    with torch.no_grad():
        run(m, io["input.image"].double(), lossw, record=pre)
    closest = sorted(((v.abs().min().item(), k) for k, v in pre.items()))
    print("smallest |pre-activation| (float64):", ", ".join(f"{k[0]} ReLU {k[1]}: {v:.3g}" for v, k in closest[:3]))
    key = closest[0][1]
    masks = {k: (v > 0).double() for k, v in pre.items()}
    flat = masks[key].view(-1)
    i = pre[key].abs().view(-1).argmin()
    flat[i] = 1.0 - flat[i]

    results = {}
    for label, use in (("models.py (float64 ReLUs)", None), ("the same with that one ReLU flipped", masks)):
        m = models.load_weights(models.DepthNet(models.DEPTHNET_FIXTURE_WIDTH).double(), w)
        for n, mod in m.named_modules():
            if isinstance(mod, models.BasicBlock):
                mod.name = n
        loss = run(m, io["input.image"].double(), lossw, masks=use)
        loss.backward()
        worst = (0.0, "")
        for n, p in m.named_parameters():
            err = ((ovo[f"grad.{n}"].double() - p.grad).abs().max() / p.grad.abs().max()).item()
            worst = max(worst, (err, n))
        results[label] = worst
        print(f"ovo vs {label}: worst gradient rel err {worst[0]:.2e} ({worst[1]})")
    ok = results["the same with that one ReLU flipped"][0] < 1e-4
    print("the difference is the ReLU kink" if ok else "NOT EXPLAINED by the kink")
    sys.exit(0 if ok else 1)


if __name__ == "__main__":
    main()
