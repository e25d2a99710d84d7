#!/usr/bin/env python3
"""PyTorch reference of ovo's two networks, and the fixtures that pin them.

Run (from the repository root):

    venv/bin/python tools/reference/models.py            # check + write fixtures
    venv/bin/python tools/reference/models.py --check    # sanity checks only
    # --out DIR (default fixtures/golden/nets)

FlowNet  = RAFT-small (princeton-vl/RAFT, `--small`) + photometric-uncertainty
           head Gamma. 992,563 parameters.
DepthNet = Monodepth2 (nianticlabs/monodepth2) ResNet-18 encoder + depth
           decoder, width multiplier (0.5 default), + depth-uncertainty head
           Sigma. 3,588,053 parameters at width 0.5 (14,329,637 at 1.0).

Parameter names are the state_dict names of the published models, so their
weights load (RAFT-small: strip `module.`; Monodepth2: encoder.pth minus its
`fc.*`/height/width/use_stereo entries, depth.pth as is):

  FlowNet: fnet.* / cnet.* (SmallEncoder), update_block.encoder.* (motion
  encoder), update_block.gru.conv{z,r,q}.*, update_block.flow_head.conv{1,2}.*,
  and the new head gamma_head.{weight,bias}.
  DepthNet: encoder.conv1/bn1/layer1..4.* (torchvision resnet18 names, no fc),
  decoder.<i>.conv.conv.* for i = 0..9 = upconv (4,0),(4,1),(3,0),...,(0,1),
  decoder.<10+s>.conv.* = dispconv at scale s = 0..3 (Monodepth2's ModuleList
  order), and the new head sigma_head.{weight,bias}.

Design decisions (binding for the Rust port; the fixtures pin them):

* Gamma head: Conv2d(96 -> 1, 5x5, zero padding 2) on the FINAL GRU hidden
  state at 1/8 resolution; its logit is upsampled x8 exactly like the flow
  (bilinear, align_corners=True, to (8h, 8w)), then sigmoid -> [1,1,H,W].
  Why the hidden state: it is the only tensor that has seen the correlation
  evidence (how well the match fits) over all iterations, which is what a
  photometric-residual uncertainty must predict; features of one image alone
  cannot know where the matching failed. Why convolve before upsampling: it
  costs 64x less than a 5x5 conv on a 96-channel full-resolution map, needs
  no such map in memory (forward or backward), and gives the head the same
  1/8-resolution receptive field as the flow head; the sigmoid is applied
  after upsampling, so Gamma is a full-resolution map in (0, 1).
  96*25 + 1 = 2,401 parameters: RAFT-small (990,162) + 2,401 = 992,563.
* Sigma head: Conv2d(16w -> 1, 5x5) on the decoder's final (scale-0,
  full-resolution) features, reflection padding 2 like the decoder's convs,
  then softplus (beta 1, threshold 20, as torch) -> Sigma > 0, [1,1,H,W].
  At width 0.5: 8*25 + 1 = 201 parameters.
* Correlation lookup: bilinear sampling in PIXEL coordinates with zero
  padding, which equals RAFT's bilinear_sampler (grid_sample, align_corners,
  coords normalised by size-1) whenever a level is at least 2 px in both
  directions, and is also defined for a 1-px level (where RAFT divides by 0
  and gives NaN): a sample reads the neighbours that exist with their
  bilinear weights, zero outside. So FlowNet only needs H, W multiples of 8
  and >= 8; the fixtures use 64x96, whose coarsest level is 1x1 px, on
  purpose (checked against grid_sample on levels >= 2 px).
* RAFT's gradient path is kept: coords1 is detached at the start of each
  iteration (so the correlation lookup and the motion encoder's flow input
  carry no gradient); gradients flow through the hidden state and through
  each iteration's delta_flow into that iteration's upsampled flow.
* Warm start: `flow_init` is a [1,2,H/8,W/8] flow in 1/8-resolution pixels
  added to coords1 before the first iteration (RAFT's flow_init).
* BatchNorm (DepthNet encoder): always EVAL mode (running statistics), also
  while adapting online. At batch 1 train-mode BN would normalise each
  channel by the statistics of one image (an instance norm over the batch),
  making the depth of a pixel depend on the rest of the frame and the
  statistics jump between frames; Monodepth2 trains with batch 12. So BN is
  y = (x - running_mean) / sqrt(running_var + 1e-5) * weight + bias, weight
  and bias are trained, the running statistics are frozen buffers (saved in
  the weights file as `*.running_mean` / `*.running_var`; the unused int64
  `num_batches_tracked` is not saved).
* Width multiplier w: encoder channels round(64w, 128w, 256w, 512w) (stem and
  layer1 64w), decoder channels round([16, 32, 64, 128, 256] * w).
* Inputs: FlowNet images in [0, 255], scaled 2*(I/255)-1; DepthNet image in
  [0, 1], normalised (x - 0.45)/0.225. DepthNet needs H, W multiples of 32.

Fixtures (fixtures/golden/nets/), all computed in float64 from float32
weights (the weights are exactly representable in float32, so a float32
engine loads the very same numbers):

  flownet_params.json / depthnet_params.json: (name, shape, numel, init) in
      canonical (registration) order, the buffers, and the total parameter
      count at the default configs.
  flownet_weights.safetensors, depthnet_weights.safetensors: seeded weights
      (float32; PyTorch/RAFT/torchvision init, except that the DepthNet BN
      weight, bias, running mean and running var are randomised so that a
      port that ignores or swaps them fails). The DepthNet fixture has width
      0.125, not 0.5: the budget is 12 MB and FlowNet's weights + gradients
      take 8 MB; every code path is the same at any width, and the shapes at
      0.5 and 1.0 are pinned by depthnet_params.json.
  flownet_io.safetensors, depthnet_io.safetensors: `input.<name>` (float32,
      exact), `output.<name>` (float64), the loss weights `lossw.<output>`
      (float32, exact), `loss` (float64, shape [1]), and `grad.<param>` =
      dL/dparam (computed in float64, stored as float32).
      Loss L = sum over outputs o of sum(output.o * lossw.o) (every output,
      so every parameter gets a gradient). Exception, listed in the io
      metadata `zero_gradient_params`: FlowNet's fnet conv biases that feed
      an instance norm have an exact gradient of 0; the stored values are
      float64 rounding noise (<= 2e-13), to be compared with an absolute
      tolerance. Every other gradient tensor has max |g| > 1e-6 of the
      largest (checked).
      FlowNet inputs (drawn under the kink-margin rule below): image1,
      image2 [1,3,64,96] (integers 0..255),
      flow_init [1,2,8,12]; outputs flows.0..flows.3 [1,2,64,96] (4
      iterations), flow_low [1,2,8,12], gamma [1,1,64,96].
      DepthNet (width 0.125) input: image [1,3,64,96] in [0,1]; outputs
      disp.0..disp.3 [1,1,64/2^s,96/2^s], depth [1,1,64,96], sigma [1,1,64,96].
  Each io file's safetensors metadata holds its config, size and iteration
  count (values are JSON strings).

Ops a port needs beyond RAFT's: max_pool2d 3x3 stride 2 padding 1 (pad =
-inf; the ResNet stem), eval-mode BN (a per-channel affine map), reflection
padding 1 (decoder) and 2 (Sigma head), nearest x2 upsampling, ELU, softplus.

Kink margins (why the fixture inputs are drawn with seeds 2611 and 1512).
A float32 port computes every activation with an error of about 1e-6 of
its tensor's scale; an element of a non-smooth op lying closer than that
to its kink can land on the other side, and one such flip moved ovo's
DepthNet encoder gradients by 2e-2 (a layer4.0 ReLU input at 2.55e-7 with
the former input seed 12). So `choose_inputs` re-draws the inputs (never
the weights: seed base + 100 n, n = 0, 1, ...; first tries FlowNet 11,
DepthNet 12) until a check pass (`kink_report`, hooks on F.relu /
torch.relu, F.max_pool2d, F.softplus and the correlation sampler) finds:
  * per ReLU input and per max-pool window (top two values), with margin
    m = max(distance * max|tensor|, noise_factor * noise) where noise = max
    |float32 - float64| over that tensor in a float32 PyTorch run of the
    same case: every element nearer its kink than m ("near") is flipped
    alone in a float64 forward+backward, and the |changes| of each parameter
    gradient, summed over all near elements, stay below 1e-5 of that
    parameter's max |gradient| (1% of the tests' 1e-3); at most 100 near.
    DepthNet: distance 1e-5, noise_factor 10 (>= 10x what float32 resolves
    there, and 1e-5 of the scale); the chosen draw has NO near element:
    every ReLU input >= 1.5e-5 of its tensor's max (26x the float32 noise),
    every max-pool top-two gap >= 3.6e-5 (116x). FlowNet: distance 0,
    noise_factor 1, the strongest rule re-drawing reaches: it has 1.23M ReLU
    inputs (DepthNet 35k), so every draw has ~50 elements within 1e-5 of
    their scale and ~5 within the float32 noise, of which single flips move
    a gradient by up to 1e-1 (measured); no draw out of dozens keeps a
    multiple of the noise. Seed 2611: one element within the noise (0.36x),
    whose flip changes no gradient (0); all others beyond the noise.
  * a float32 PyTorch forward+backward of the case matches every float64
    parameter gradient within 1e-4 (FlowNet 3.8e-6, DepthNet 2.4e-6).
  * the bilinear correlation lookup samples >= 1e-5 px from a cell boundary
    (FlowNet: 1.6e-3 px; float32 coordinates err by ~1e-6 px). Its value and
    its gradient w.r.t. the volume are continuous there, and coords1 is
    detached, so this is belt and braces.
  * softplus (Sigma) inputs < 19, away from torch's threshold 20.
Not kinks (first derivative continuous): ELU with alpha 1 at 0, instance
norm, tanh, sigmoid, reflection padding, nearest/bilinear upsampling. Not
checked as kinks: ReLUs whose input is >= 0 by construction (relu(a + b)
of two ReLU outputs in RAFT's identity-shortcut bottlenecks; their zeros
are their summands' kinks, and a flip that chains through them is counted
by the flip test above), max-pool windows holding only ReLU zeros (no
gradient passes either candidate). The io metadata `input_seed` and
`kink_margins` record the rule and the measured margins.

Deterministic: single thread, fixed seeds, safetensors headers with sorted
metadata; running it twice gives byte-identical files.
"""

import argparse
import copy
import json
import math
import os
import sys

import torch
import torch.nn as nn
import torch.nn.functional as F

GENERATOR_NAME = "tools/reference/models.py"

# ---------------------------------------------------------------------------
# Shared pieces
# ---------------------------------------------------------------------------


def pixel_bilinear(img, x, y):
    """Bilinear sample of img [N, C, H, W] at pixel coords x, y [N, Ho, Wo],
    zero outside the image. Equals F.grid_sample(..., align_corners=True,
    padding_mode="zeros") with x normalised by W-1 and y by H-1 whenever
    H, W >= 2, and stays defined when H or W is 1. Differentiable in img
    (and in x, y, which FlowNet never needs)."""
    n, c, h, w = img.shape
    x0 = torch.floor(x)
    y0 = torch.floor(y)
    fx = x - x0
    fy = y - y0
    x0 = x0.long()
    y0 = y0.long()
    flat = img.reshape(n, c, h * w)
    out = 0.0
    for dy, wy in ((0, 1.0 - fy), (1, fy)):
        for dx, wx in ((0, 1.0 - fx), (1, fx)):
            xi = x0 + dx
            yi = y0 + dy
            inside = (xi >= 0) & (xi < w) & (yi >= 0) & (yi < h)
            idx = (yi.clamp(0, h - 1) * w + xi.clamp(0, w - 1)).reshape(n, 1, -1).expand(n, c, -1)
            vals = torch.gather(flat, 2, idx).reshape(n, c, *x.shape[1:])
            weight = (wx * wy * inside.to(img.dtype)).unsqueeze(1)
            out = out + vals * weight
    return out


def upsample8(x):
    """RAFT's upflow8 without the factor 8: bilinear, align_corners=True."""
    return F.interpolate(x, size=(8 * x.shape[2], 8 * x.shape[3]), mode="bilinear", align_corners=True)


# ---------------------------------------------------------------------------
# FlowNet: RAFT-small + Gamma
# ---------------------------------------------------------------------------


class Bottleneck(nn.Module):
    """RAFT extractor.py BottleneckBlock: 1x1 (planes/4), 3x3 (stride),
    1x1 (planes), norm + relu after each, 1x1-conv shortcut when strided."""

    def __init__(self, cin, planes, norm, stride):
        super().__init__()
        q = planes // 4
        self.conv1 = nn.Conv2d(cin, q, 1)
        self.conv2 = nn.Conv2d(q, q, 3, padding=1, stride=stride)
        self.conv3 = nn.Conv2d(q, planes, 1)
        self.norm = norm
        self.downsample = None
        if stride != 1:
            # RAFT: nn.Sequential(conv, norm4); InstanceNorm / identity have
            # no parameters, so only `downsample.0.*` appears in the state_dict.
            self.downsample = nn.Sequential(nn.Conv2d(cin, planes, 1, stride=stride))

    def n(self, x):
        return F.instance_norm(x, eps=1e-5) if self.norm else x

    def forward(self, x):
        y = F.relu(self.n(self.conv1(x)))
        y = F.relu(self.n(self.conv2(y)))
        y = F.relu(self.n(self.conv3(y)))
        if self.downsample is not None:
            x = self.n(self.downsample(x))
        return F.relu(x + y)


class SmallEncoder(nn.Module):
    """RAFT SmallEncoder: 7x7 s2 conv 3->32 (+norm, relu), bottleneck stages
    32 (s1), 64 (s2), 96 (s2), two blocks each, 1x1 conv 96 -> out (no norm
    or relu after it). norm=True: instance norm (no affine), else none."""

    def __init__(self, out_dim, norm):
        super().__init__()
        self.norm = norm
        self.conv1 = nn.Conv2d(3, 32, 7, stride=2, padding=3)
        cin = 32
        for i, (planes, stride) in enumerate(((32, 1), (64, 2), (96, 2))):
            layer = nn.Sequential(Bottleneck(cin, planes, norm, stride), Bottleneck(planes, planes, norm, 1))
            setattr(self, f"layer{i + 1}", layer)
            cin = planes
        self.conv2 = nn.Conv2d(96, out_dim, 1)
        # RAFT's init: kaiming_normal_(fan_out, relu) on every conv weight,
        # conv biases keep PyTorch's default uniform init.
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")

    def forward(self, x):
        x = self.conv1(x)
        if self.norm:
            x = F.instance_norm(x, eps=1e-5)
        x = F.relu(x)
        x = self.layer3(self.layer2(self.layer1(x)))
        return self.conv2(x)


class SmallMotionEncoder(nn.Module):
    def __init__(self, corr_planes):
        super().__init__()
        self.convc1 = nn.Conv2d(corr_planes, 96, 1)
        self.convf1 = nn.Conv2d(2, 64, 7, padding=3)
        self.convf2 = nn.Conv2d(64, 32, 3, padding=1)
        self.conv = nn.Conv2d(128, 80, 3, padding=1)

    def forward(self, flow, corr):
        c = F.relu(self.convc1(corr))
        f = F.relu(self.convf2(F.relu(self.convf1(flow))))
        out = F.relu(self.conv(torch.cat([c, f], dim=1)))
        return torch.cat([out, flow], dim=1)  # 80 + 2 = 82 channels


class ConvGRU(nn.Module):
    """h' = (1-z) h + z q, z = sig(convz[h,x]), r = sig(convr[h,x]),
    q = tanh(convq[r*h, x]); 3x3 convs, hidden first in every concat."""

    def __init__(self, hidden, inp):
        super().__init__()
        self.convz = nn.Conv2d(hidden + inp, hidden, 3, padding=1)
        self.convr = nn.Conv2d(hidden + inp, hidden, 3, padding=1)
        self.convq = nn.Conv2d(hidden + inp, hidden, 3, padding=1)

    def forward(self, h, x):
        hx = torch.cat([h, x], dim=1)
        z = torch.sigmoid(self.convz(hx))
        r = torch.sigmoid(self.convr(hx))
        q = torch.tanh(self.convq(torch.cat([r * h, x], dim=1)))
        return (1 - z) * h + z * q


class FlowHead(nn.Module):
    def __init__(self, cin, hidden):
        super().__init__()
        self.conv1 = nn.Conv2d(cin, hidden, 3, padding=1)
        self.conv2 = nn.Conv2d(hidden, 2, 3, padding=1)

    def forward(self, x):
        return self.conv2(F.relu(self.conv1(x)))


class SmallUpdateBlock(nn.Module):
    def __init__(self, corr_planes, hidden, context):
        super().__init__()
        self.encoder = SmallMotionEncoder(corr_planes)
        self.gru = ConvGRU(hidden, 82 + context)
        self.flow_head = FlowHead(hidden, 128)

    def forward(self, net, inp, corr, flow):
        x = torch.cat([inp, self.encoder(flow, corr)], dim=1)  # context first
        net = self.gru(net, x)
        return net, self.flow_head(net)


class CorrPyramid:
    """RAFT CorrBlock: all-pairs volume fmap1^T fmap2 / sqrt(D) viewed as
    [h*w, 1, h, w], levels = avg_pool2d(2, stride 2, floor) of the previous.
    Lookup at coords [1,2,h,w] (x, y in level-0 pixels): level l samples at
    coords/2^l + (dx, dy), dx, dy in -r..r, channel l*(2r+1)^2 + a*(2r+1) + b
    with dx = a - r, dy = b - r (x-offset major, as RAFT's meshgrid(dy, dx)
    stacked onto (x, y))."""

    def __init__(self, f1, f2, levels, radius, sampler="pixel"):
        b, d, h, w = f1.shape
        assert b == 1, "batch 1"
        vol = torch.matmul(f1.reshape(d, h * w).t(), f2.reshape(d, h * w)) / math.sqrt(d)
        self.pyramid = [vol.reshape(h * w, 1, h, w)]
        for _ in range(levels - 1):
            self.pyramid.append(F.avg_pool2d(self.pyramid[-1], 2, stride=2))
        self.radius = radius
        self.h, self.w = h, w
        # "grid_sample" = RAFT's own sampler (faster in PyTorch; every level
        # must be >= 2 px, checked); "pixel" = pixel_bilinear (any size).
        if sampler == "grid_sample" and min(min(v.shape[-2:]) for v in self.pyramid) < 2:
            raise ValueError("grid_sample lookup needs every pyramid level >= 2 px (H, W >= 128)")
        self.sample = raft_grid_sample if sampler == "grid_sample" else pixel_bilinear

    def lookup(self, coords):
        r = self.radius
        k = 2 * r + 1
        h, w = self.h, self.w
        cx = coords[0, 0].reshape(h * w, 1, 1)
        cy = coords[0, 1].reshape(h * w, 1, 1)
        offs = torch.arange(-r, r + 1, dtype=coords.dtype, device=coords.device)
        ox = offs.view(1, k, 1)  # first window index a -> x offset
        oy = offs.view(1, 1, k)  # second window index b -> y offset
        out = []
        for lvl, vol in enumerate(self.pyramid):
            s = 2.0**lvl
            x, y = torch.broadcast_tensors(cx / s + ox, cy / s + oy)  # [h*w, k, k]
            sampled = self.sample(vol, x, y)  # [h*w, 1, k, k]
            out.append(sampled.reshape(h, w, k * k))
        return torch.cat(out, dim=-1).permute(2, 0, 1).unsqueeze(0)


class FlowNet(nn.Module):
    """RAFT-small with the photometric-uncertainty head (see module doc)."""

    def __init__(self, corr_levels=4, corr_radius=3, hidden=96, context=64):
        super().__init__()
        self.corr_levels, self.corr_radius = corr_levels, corr_radius
        self.hidden, self.context = hidden, context
        self.fnet = SmallEncoder(128, norm=True)
        self.cnet = SmallEncoder(hidden + context, norm=False)
        self.update_block = SmallUpdateBlock(corr_levels * (2 * corr_radius + 1) ** 2, hidden, context)
        self.gamma_head = nn.Conv2d(hidden, 1, 5, padding=2)
        self.corr_sampler = "pixel"  # or "grid_sample" (benchmarks, H, W >= 128)

    def forward(self, image1, image2, iters=12, flow_init=None):
        """image1, image2: [1,3,H,W] in [0,255], H, W multiples of 8.
        Returns dict: flows = list of `iters` [1,2,H,W] (8x-upsampled 8*flow,
        full-resolution pixels), flow_low = final [1,2,H/8,W/8] flow
        (warm start for the next pair), gamma = [1,1,H,W] in (0, 1)."""
        _, _, H, W = image1.shape
        if H % 8 or W % 8 or H < 8 or W < 8:
            raise ValueError(f"FlowNet needs H, W multiples of 8, got {H}x{W}")
        i1 = 2 * (image1 / 255.0) - 1.0
        i2 = 2 * (image2 / 255.0) - 1.0
        fmaps = self.fnet(torch.cat([i1, i2], dim=0))  # instance norm is per sample
        corr = CorrPyramid(fmaps[0:1], fmaps[1:2], self.corr_levels, self.corr_radius, self.corr_sampler)
        c = self.cnet(i1)
        net = torch.tanh(c[:, : self.hidden])
        inp = torch.relu(c[:, self.hidden :])
        h8, w8 = H // 8, W // 8
        ys, xs = torch.meshgrid(
            torch.arange(h8, dtype=i1.dtype, device=i1.device), torch.arange(w8, dtype=i1.dtype, device=i1.device), indexing="ij"
        )
        coords0 = torch.stack([xs, ys], dim=0).unsqueeze(0)
        coords1 = coords0.clone()
        if flow_init is not None:
            coords1 = coords1 + flow_init
        flows = []
        for _ in range(iters):
            coords1 = coords1.detach()
            cv = corr.lookup(coords1)
            net, delta = self.update_block(net, inp, cv, coords1 - coords0)
            coords1 = coords1 + delta
            flows.append(8.0 * upsample8(coords1 - coords0))
        gamma = torch.sigmoid(upsample8(self.gamma_head(net)))
        return {"flows": flows, "flow_low": coords1 - coords0, "gamma": gamma}


# ---------------------------------------------------------------------------
# DepthNet: Monodepth2 ResNet-18 encoder + decoder + Sigma
# ---------------------------------------------------------------------------


def scaled(c, width):
    return max(1, int(round(c * width)))


class FrozenBN(nn.BatchNorm2d):
    """BatchNorm2d that always uses its running statistics (see module doc)."""

    def forward(self, x):
        return F.batch_norm(x, self.running_mean, self.running_var, self.weight, self.bias, False, 0.0, self.eps)


class BasicBlock(nn.Module):
    """torchvision resnet BasicBlock: conv3x3(s)-bn-relu-conv3x3-bn (+
    shortcut: 1x1 s conv + bn when the shape changes), relu. No conv bias."""

    def __init__(self, cin, planes, stride):
        super().__init__()
        self.conv1 = nn.Conv2d(cin, planes, 3, stride=stride, padding=1, bias=False)
        self.bn1 = FrozenBN(planes)
        self.conv2 = nn.Conv2d(planes, planes, 3, padding=1, bias=False)
        self.bn2 = FrozenBN(planes)
        self.downsample = None
        if stride != 1 or cin != planes:
            self.downsample = nn.Sequential(nn.Conv2d(cin, planes, 1, stride=stride, bias=False), FrozenBN(planes))

    def forward(self, x):
        y = F.relu(self.bn1(self.conv1(x)))
        y = self.bn2(self.conv2(y))
        if self.downsample is not None:
            x = self.downsample(x)
        return F.relu(x + y)


class ResNet18Encoder(nn.Module):
    """torchvision resnet18 minus avgpool/fc: conv1 7x7 s2 p3 (no bias), bn1,
    relu, maxpool 3x3 s2 p1, layer1..4 (2 BasicBlocks each, strides 1,2,2,2).
    Returns Monodepth2's 5 features at 1/2, 1/4, 1/8, 1/16, 1/32."""

    def __init__(self, width):
        super().__init__()
        ch = [scaled(c, width) for c in (64, 128, 256, 512)]
        self.num_ch_enc = [ch[0]] + ch
        self.conv1 = nn.Conv2d(3, ch[0], 7, stride=2, padding=3, bias=False)
        self.bn1 = FrozenBN(ch[0])
        cin = ch[0]
        for i, (planes, stride) in enumerate(zip(ch, (1, 2, 2, 2))):
            setattr(self, f"layer{i + 1}", nn.Sequential(BasicBlock(cin, planes, stride), BasicBlock(planes, planes, 1)))
            cin = planes
        # torchvision's init: kaiming_normal_(fan_out, relu) on conv weights,
        # BN weight 1, bias 0 (running mean 0, var 1).
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")

    def forward(self, x):
        f0 = F.relu(self.bn1(self.conv1(x)))
        f1 = self.layer1(F.max_pool2d(f0, 3, stride=2, padding=1))
        f2 = self.layer2(f1)
        f3 = self.layer3(f2)
        f4 = self.layer4(f3)
        return [f0, f1, f2, f3, f4]


class Conv3x3(nn.Module):
    """Monodepth2 Conv3x3: ReflectionPad2d(1) then an unpadded 3x3 conv."""

    def __init__(self, cin, cout):
        super().__init__()
        self.conv = nn.Conv2d(cin, cout, 3)

    def forward(self, x):
        return self.conv(F.pad(x, (1, 1, 1, 1), mode="reflect"))


class ConvBlock(nn.Module):
    """Monodepth2 ConvBlock: Conv3x3 + ELU(alpha 1)."""

    def __init__(self, cin, cout):
        super().__init__()
        self.conv = Conv3x3(cin, cout)

    def forward(self, x):
        return F.elu(self.conv(x))


def disp_to_depth(disp, min_depth=0.1, max_depth=100.0):
    """Monodepth2: scaled = 1/max + (1/min - 1/max) * disp, depth = 1/scaled."""
    min_disp, max_disp = 1.0 / max_depth, 1.0 / min_depth
    s = min_disp + (max_disp - min_disp) * disp
    return s, 1.0 / s


class DepthNet(nn.Module):
    """Monodepth2 depth network with width multiplier and the Sigma head."""

    def __init__(self, width=0.5, min_depth=0.1, max_depth=100.0):
        super().__init__()
        self.width, self.min_depth, self.max_depth = width, min_depth, max_depth
        self.encoder = ResNet18Encoder(width)
        enc = self.encoder.num_ch_enc
        dec = [scaled(c, width) for c in (16, 32, 64, 128, 256)]
        self.num_ch_dec = dec
        blocks = []
        for i in range(4, -1, -1):
            blocks.append(ConvBlock(enc[-1] if i == 4 else dec[i + 1], dec[i]))  # upconv (i, 0)
            blocks.append(ConvBlock(dec[i] + (enc[i - 1] if i > 0 else 0), dec[i]))  # upconv (i, 1)
        blocks += [Conv3x3(dec[s], 1) for s in range(4)]  # dispconv s
        self.decoder = nn.ModuleList(blocks)
        self.sigma_head = nn.Conv2d(dec[0], 1, 5)

    def forward(self, image):
        """image [1,3,H,W] in [0,1], H, W multiples of 32. Returns dict:
        disp = list of 4 sigmoid disparities, disp[s] at 1/2^s resolution;
        depth = disp_to_depth(disp[0])[1] [1,1,H,W]; sigma = [1,1,H,W] > 0."""
        _, _, H, W = image.shape
        if H % 32 or W % 32 or H < 32 or W < 32:
            raise ValueError(f"DepthNet needs H, W multiples of 32, got {H}x{W}")
        feats = self.encoder((image - 0.45) / 0.225)
        x = feats[-1]
        disp = [None] * 4
        for j, i in enumerate(range(4, -1, -1)):
            x = self.decoder[2 * j](x)
            x = F.interpolate(x, scale_factor=2, mode="nearest")
            if i > 0:
                x = torch.cat([x, feats[i - 1]], dim=1)
            x = self.decoder[2 * j + 1](x)
            if i < 4:
                disp[i] = torch.sigmoid(self.decoder[10 + i](x))
        sigma = F.softplus(self.sigma_head(F.pad(x, (2, 2, 2, 2), mode="reflect")))
        _, depth = disp_to_depth(disp[0], self.min_depth, self.max_depth)
        return {"disp": disp, "depth": depth, "sigma": sigma}


# ---------------------------------------------------------------------------
# Parameter tables
# ---------------------------------------------------------------------------

FLOWNET_DEFAULT = {"corr_levels": 4, "corr_radius": 3, "hidden": 96, "context": 64}
DEPTHNET_DEFAULT_WIDTH = 0.5
FIXTURE_SIZE = (64, 96)  # H, W: FlowNet's coarsest correlation level is 1x1 px
FLOWNET_FIXTURE_ITERS = 4
DEPTHNET_FIXTURE_WIDTH = 0.125  # 12 MB budget: FlowNet weights + grads take 8 MB


def init_of(model, name):
    """How the Rust registry must draw this tensor for a fresh model."""
    mod_name, _, leaf = name.rpartition(".")
    mod = model.get_submodule(mod_name)
    if isinstance(mod, nn.BatchNorm2d):
        return {"weight": "ones", "bias": "zeros", "running_mean": "zeros", "running_var": "ones"}[leaf]
    kaiming = name.startswith(("fnet.", "cnet.", "encoder."))
    if leaf == "weight":
        return "kaiming_normal_fan_out_relu" if kaiming else "torch_default_uniform_a_sqrt5"
    return "torch_default_bias_uniform_1_over_sqrt_fan_in"


def param_table(model):
    params = [
        {"name": n, "shape": list(p.shape), "numel": p.numel(), "init": init_of(model, n)}
        for n, p in model.named_parameters()
    ]
    buffers = [
        {"name": n, "shape": list(b.shape), "numel": b.numel(), "init": init_of(model, n)}
        for n, b in model.named_buffers()
        if not n.endswith("num_batches_tracked")
    ]
    return params, buffers


def weights_dict(model):
    """Everything the weights file holds: parameters + BN running stats, f32."""
    out = {n: p.detach().to(torch.float32).contiguous() for n, p in model.named_parameters()}
    for n, b in model.named_buffers():
        if not n.endswith("num_batches_tracked"):
            out[n] = b.detach().to(torch.float32).contiguous()
    return out


def load_weights(model, tensors):
    """Load a weights dict (e.g. safetensors.torch.load_file) into model,
    strictly: every parameter and running statistic must be present with
    its shape; only the unused `num_batches_tracked` may be missing."""
    missing, unexpected = model.load_state_dict(
        {k: v.to(next(model.parameters()).dtype) for k, v in tensors.items()}, strict=False
    )
    missing = [m for m in missing if not m.endswith("num_batches_tracked")]
    if missing or unexpected:
        raise ValueError(f"weights do not match: missing {missing}, unexpected {unexpected}")
    return model


# ---------------------------------------------------------------------------
# Seeded models and inputs
# ---------------------------------------------------------------------------


def seeded_flownet(seed=1):
    torch.manual_seed(seed)
    m = FlowNet(**FLOWNET_DEFAULT)
    return m


def seeded_depthnet(width, seed=2):
    torch.manual_seed(seed)
    m = DepthNet(width)
    # Randomise BN affine and running statistics (init would make them the
    # identity, so a port that swapped mean/var or ignored them would pass).
    g = torch.Generator().manual_seed(seed + 100)
    with torch.no_grad():
        for mod in m.modules():
            if isinstance(mod, nn.BatchNorm2d):
                c = mod.num_features
                mod.weight.copy_(0.5 + torch.rand(c, generator=g))
                mod.bias.copy_(0.2 * (torch.rand(c, generator=g) - 0.5))
                mod.running_mean.copy_(0.2 * (torch.rand(c, generator=g) - 0.5))
                mod.running_var.copy_(0.5 + torch.rand(c, generator=g))
    return m


def smooth_image(g, h, w, lo, hi):
    """Smooth random RGB [1,3,h,w] (upsampled noise), values in [lo, hi]."""
    base = torch.rand((1, 3, h // 4 + 1, w // 4 + 1), generator=g, dtype=torch.float64)
    img = F.interpolate(base, size=(h, w), mode="bilinear", align_corners=True)
    return lo + (hi - lo) * img


def flownet_inputs(h, w, seed=11):
    g = torch.Generator().manual_seed(seed)
    img1 = torch.round(smooth_image(g, h, w, 0.0, 255.0))
    # second frame: the first shifted by (2, 1) px plus a little noise
    img2 = torch.roll(img1, shifts=(1, 2), dims=(2, 3))
    img2 = torch.clamp(torch.round(img2 + 8.0 * (torch.rand(img2.shape, generator=g, dtype=torch.float64) - 0.5)), 0, 255)
    flow_init = (torch.rand((1, 2, h // 8, w // 8), generator=g, dtype=torch.float32) * 2.0 - 1.0).double()
    return {"image1": img1, "image2": img2, "flow_init": flow_init}


def depthnet_inputs(h, w, seed=12):
    g = torch.Generator().manual_seed(seed)
    return {"image": smooth_image(g, h, w, 0.0, 1.0).float().double()}


def flat_outputs(out):
    """dict of named output tensors in a fixed order."""
    res = {}
    if "flows" in out:
        for i, f in enumerate(out["flows"]):
            res[f"flows.{i}"] = f
        res["flow_low"] = out["flow_low"]
        res["gamma"] = out["gamma"]
    else:
        for s, d in enumerate(out["disp"]):
            res[f"disp.{s}"] = d
        res["depth"] = out["depth"]
        res["sigma"] = out["sigma"]
    return res


def loss_weights(outs, seed):
    g = torch.Generator().manual_seed(seed)
    return {k: (torch.rand(v.shape, generator=g, dtype=torch.float32) * 2.0 - 1.0).double() for k, v in outs.items()}


def weighted_loss(outs, lw):
    total = 0.0
    for k in outs:
        total = total + torch.sum(outs[k] * lw[k])
    return total


# ---------------------------------------------------------------------------
# Self-checks
# ---------------------------------------------------------------------------


class CheckFailure(Exception):
    pass


def check(cond, msg):
    if not cond:
        raise CheckFailure(msg)


def raft_grid_sample(img, x, y):
    """RAFT's bilinear_sampler, for comparison (needs H, W >= 2)."""
    h, w = img.shape[-2:]
    grid = torch.stack([2 * x / (w - 1) - 1, 2 * y / (h - 1) - 1], dim=-1)
    return F.grid_sample(img, grid, mode="bilinear", padding_mode="zeros", align_corners=True)


def check_sampler():
    g = torch.Generator().manual_seed(5)
    for h, w in ((2, 3), (5, 7), (16, 20)):
        img = torch.rand((4, 3, h, w), generator=g, dtype=torch.float64)
        x = torch.rand((4, 6, 5), generator=g, dtype=torch.float64) * (w + 4) - 2
        y = torch.rand((4, 6, 5), generator=g, dtype=torch.float64) * (h + 4) - 2
        d = (pixel_bilinear(img, x, y) - raft_grid_sample(img, x, y)).abs().max().item()
        check(d < 1e-12, f"pixel_bilinear vs grid_sample at {h}x{w}: {d}")
    # 1-px image: value at pixel 0 times the bilinear weight of that pixel
    img = torch.tensor([[[[3.0]]]], dtype=torch.float64)
    x = torch.tensor([[[0.0, 0.25, -0.5, 1.5]]], dtype=torch.float64)
    y = torch.tensor([[[0.0, -0.5, 0.25, 0.0]]], dtype=torch.float64)
    got = pixel_bilinear(img, x, y).reshape(-1).tolist()
    want = [3.0, 3.0 * 0.75 * 0.5, 3.0 * 0.5 * 0.75, 0.0]
    check(all(abs(a - b) < 1e-15 for a, b in zip(got, want)), f"1-px sampling {got} vs {want}")


def check_corr_lookup():
    """CorrPyramid.lookup against RAFT's CorrBlock written the RAFT way
    (meshgrid(dy, dx) stacked onto (x, y), grid_sample) on levels >= 2 px."""
    g = torch.Generator().manual_seed(6)
    h, w, d, r, levels = 16, 24, 8, 3, 4
    f1 = torch.randn((1, d, h, w), generator=g, dtype=torch.float64)
    f2 = torch.randn((1, d, h, w), generator=g, dtype=torch.float64)
    coords = torch.rand((1, 2, h, w), generator=g, dtype=torch.float64) * torch.tensor([w, h]).view(1, 2, 1, 1).double()
    got = CorrPyramid(f1, f2, levels, r).lookup(coords)
    via_grid = CorrPyramid(f1, f2, levels, r, sampler="grid_sample").lookup(coords)
    check((got - via_grid).abs().max().item() < 1e-12, "pixel and grid_sample lookups differ")
    vol = (torch.matmul(f1.view(1, d, h * w).transpose(1, 2), f2.view(1, d, h * w)) / math.sqrt(d)).reshape(h * w, 1, h, w)
    pyr = [vol]
    for _ in range(levels - 1):
        pyr.append(F.avg_pool2d(pyr[-1], 2, stride=2))
    lin = torch.linspace(-r, r, 2 * r + 1, dtype=torch.float64)
    delta = torch.stack(torch.meshgrid(lin, lin, indexing="ij"), dim=-1).view(1, 2 * r + 1, 2 * r + 1, 2)
    c = coords.permute(0, 2, 3, 1).reshape(h * w, 1, 1, 2)
    outs = []
    for i, v in enumerate(pyr):
        cl = c / 2**i + delta
        outs.append(raft_grid_sample(v, cl[..., 0], cl[..., 1]).view(1, h, w, -1))
    want = torch.cat(outs, dim=-1).permute(0, 3, 1, 2)
    dmax = (got - want).abs().max().item()
    check(got.shape == (1, levels * (2 * r + 1) ** 2, h, w), f"corr lookup shape {tuple(got.shape)}")
    check(dmax < 1e-12, f"corr lookup vs RAFT-style: {dmax}")
    # channel order: channel a*(2r+1)+b at level 0 offsets x by a-r, y by b-r
    k = 2 * r + 1
    a, b, py, px = 5, 1, 7, 9
    ref = pixel_bilinear(vol[py * w + px : py * w + px + 1], coords[:, 0, py, px].view(1, 1, 1) + (a - r),
                         coords[:, 1, py, px].view(1, 1, 1) + (b - r)).item()
    check(abs(got[0, a * k + b, py, px].item() - ref) < 1e-12, "corr window is not x-offset major")


def check_frozen_bn():
    g = torch.Generator().manual_seed(7)
    bn = FrozenBN(3).double()
    with torch.no_grad():
        bn.weight.copy_(torch.rand(3, generator=g, dtype=torch.float64))
        bn.bias.copy_(torch.rand(3, generator=g, dtype=torch.float64))
        bn.running_mean.copy_(torch.rand(3, generator=g, dtype=torch.float64))
        bn.running_var.copy_(torch.rand(3, generator=g, dtype=torch.float64) + 0.5)
    bn.train()  # must not matter
    x = torch.rand((1, 3, 4, 5), generator=g, dtype=torch.float64)
    v = lambda t: t.view(1, 3, 1, 1)
    want = (x - v(bn.running_mean)) / torch.sqrt(v(bn.running_var) + 1e-5) * v(bn.weight) + v(bn.bias)
    check((bn(x) - want).abs().max().item() < 1e-12, "FrozenBN is not the eval-mode affine map")


def finite_difference(model, run, names, seed, count=3, steps=(1e-6, 1e-7, 1e-8)):
    """Central differences of run() (a scalar) on a few entries of a few
    parameters, against autograd. ReLU / max-pool kinks make a central
    difference wrong when one lies within the step, so each entry is tried
    with a few step sizes and passes if one of them agrees (a kink cannot
    sit inside all of them unless it is at the point itself). Returns the
    worst relative error."""
    params = dict(model.named_parameters())
    model.zero_grad()
    loss = run()
    loss.backward()
    g = torch.Generator().manual_seed(seed)
    worst = 0.0
    for name in names:
        p = params[name]
        for idx in torch.randperm(p.numel(), generator=g)[:count].tolist():
            an = p.grad.reshape(-1)[idx].item()
            best, best_fd = math.inf, None
            for h in steps:
                with torch.no_grad():
                    old = p.view(-1)[idx].item()
                    p.view(-1)[idx] = old + h
                    lp = run().item()
                    p.view(-1)[idx] = old - h
                    lm = run().item()
                    p.view(-1)[idx] = old
                fd = (lp - lm) / (2 * h)
                err = abs(fd - an) / (1e-3 + abs(an))
                if err < best:
                    best, best_fd = err, fd
                if best < 1e-5:
                    break
            worst = max(worst, best)
            check(best < 1e-4, f"d L/d {name}[{idx}]: autograd {an!r} vs central difference {best_fd!r}")
    return worst


# ---------------------------------------------------------------------------
# Kinks: choosing fixture inputs that a float32 port cannot round across
# ---------------------------------------------------------------------------

# The margin rule (module doc, "Kink margins"). Per kink tensor t (a ReLU
# input, a max-pool input, a softplus input) the margin is
#     m_t = max(distance * max|t|, noise_factor * noise_t),
# noise_t = max |t_float32 - t_float64| over t, measured by running the same
# net in float32 PyTorch (what a float32 port resolves there). An element
# nearer its kink than m_t is "near"; a draw is kept when the summed flip
# influence of its near elements (each flipped alone, first order; the
# triangle inequality bounds whatever subset a port may flip) is below
# FLIP_BUDGET of every parameter's max |gradient| (1% of the tests' 1e-3).
# Per net, because what re-drawing can reach depends on how many kinked
# elements there are (module doc): DepthNet (~90k ReLU inputs) takes the
# strict rule; FlowNet (~1.5M) the strongest one a few dozen draws reach.
KINK_RULES = {
    "depthnet": {"distance": 1e-5, "noise_factor": 10.0},
    "flownet": {"distance": 0.0, "noise_factor": 1.0},
}
FLIP_BUDGET = 1e-5
F32_GRAD_TOLERANCE = 1e-4  # float32 PyTorch vs float64, every parameter gradient
MAX_NEAR = 100  # more near elements than this: re-draw without evaluating them
BILINEAR_DISTANCE = 1e-5  # px from a sampling-cell boundary (float32 noise there ~1e-6 px)
SOFTPLUS_THRESHOLD = 20.0  # torch's softplus switches to the identity above it
INPUT_SEED_STEP = 100  # the n-th re-draw uses input seed base + n * step
INPUT_SEED_TRIES = 100
FLOWNET_INPUT_SEED, DEPTHNET_INPUT_SEED = 11, 12  # first tries
FLOWNET_LOSS_SEED, DEPTHNET_LOSS_SEED = 41, 42


def kink_meta(name, s):
    """The kink summary for the io metadata (finite numbers only: JSON)."""
    rule = dict(KINK_RULES[name], flip_budget=FLIP_BUDGET, bilinear_px=BILINEAR_DISTANCE,
                f32_grad_tolerance=F32_GRAD_TOLERANCE)
    return dict(rule, **{k: v for k, v in s.items() if not (isinstance(v, float) and not math.isfinite(v))})


class _Probe:
    """Records the inputs (with their graph) and outputs of every kinked op
    of a forward pass: F.relu / torch.relu, F.max_pool2d, F.softplus and the
    correlation lookup's bilinear coordinates, in call order (the same order
    in a float64 and a float32 run of the same net)."""

    def __init__(self, flip=None):
        self.records = []
        # flip = (record index, element): that one ReLU element's on/off state
        # inverted, or that one max-pool window (c, l, a, b) reading its
        # runner-up b instead of its maximum a.
        self.flip = flip

    def __enter__(self):
        self.orig = (F.relu, torch.relu, F.max_pool2d, F.softplus, sys.modules[__name__].pixel_bilinear)
        relu_f, relu_t, pool, softplus, bilinear = self.orig
        inside = [False]  # F.relu calls torch.relu: record once

        def relu_of(fn):
            def relu(x, *a, **k):
                if inside[0]:
                    return fn(x, *a, **k)
                inside[0] = True
                try:
                    y = fn(x, *a, **k)
                finally:
                    inside[0] = False
                if self.flip is not None and self.flip[0] == len(self.records):
                    on = (x > 0).to(x.dtype).reshape(-1).clone()
                    on[self.flip[1]] = 1.0 - on[self.flip[1]]
                    y = x * on.view_as(x)
                self.records.append(("relu", x, y, None))
                return y
            return relu

        def max_pool(x, kernel_size, stride=None, padding=0, **kw):
            y = pool(x, kernel_size, stride=stride, padding=padding, **kw)
            if self.flip is not None and self.flip[0] == len(self.records):
                c, l, a, b = self.flip[1]
                hot = torch.zeros_like(y)
                hot[0, c].view(-1)[l] = 1.0
                flat = x.reshape(-1)
                y = y + hot * (flat[b] - flat[a])
            self.records.append(("maxpool", x, y, (kernel_size, stride, padding)))
            return y

        def soft(x, *a, **k):
            y = softplus(x, *a, **k)
            self.records.append(("softplus", x, y, None))
            return y

        def sample(img, x, y):
            self.records.append(("bilinear", x.detach(), y.detach(), None))
            return bilinear(img, x, y)

        F.relu, torch.relu, F.max_pool2d, F.softplus = relu_of(relu_f), relu_of(relu_t), max_pool, soft
        sys.modules[__name__].pixel_bilinear = sample
        return self

    def __exit__(self, *exc):
        F.relu, torch.relu, F.max_pool2d, F.softplus, sys.modules[__name__].pixel_bilinear = self.orig
        return False


def _pool_top2(x, args):
    """Per max-pool window of x [1,C,H,W]: the two largest values and their
    flat indices into x (padding is -inf and never among them: every 3x3
    window with padding 1 holds >= 4 real values)."""
    k, s, p = args
    c = x.shape[1]
    xp = F.pad(x.detach(), (p, p, p, p), value=-math.inf)
    ip = F.pad(torch.arange(x.numel(), dtype=torch.float64).view_as(x), (p, p, p, p), value=-1.0)
    u = F.unfold(xp, k, stride=s).view(c, k * k, -1)
    ui = F.unfold(ip, k, stride=s).view(c, k * k, -1)
    top = u.topk(2, dim=1)
    idx = torch.gather(ui, 1, top.indices).long()
    return top.values, idx  # [C, 2, L] each; window l of channel c = output (c, l)


def kink_report(name, model, run, inputs, loss_seed):
    """Distances of every kink of one float64 forward pass from its
    non-smooth point, the flip influence of the elements nearer than the
    margin (KINK_RULES[name]), and a float32 PyTorch run of the same case
    against float64. Returns (ok, summary dict)."""
    rule = KINK_RULES[name]
    model = model.double()
    params = [p for _, p in model.named_parameters()]
    names = [n for n, _ in model.named_parameters()]
    zero = set(zero_gradient_params(model))
    # float32: the same weights (exact) and inputs, on a copy (the float64
    # graph below must keep its own parameter storage).
    m32 = copy.deepcopy(model).float()
    with _Probe() as probe32:
        o32 = run(m32, {k: v.float() for k, v in inputs.items()})
    l32 = weighted_loss(o32, {k: v.float() for k, v in loss_weights(o32, loss_seed).items()})
    g32 = torch.autograd.grad(l32, list(m32.parameters()))
    with _Probe() as probe:
        outs = run(model, inputs)
    loss = weighted_loss(outs, loss_weights(outs, loss_seed))
    pgrad = torch.autograd.grad(loss, params, allow_unused=True)

    s = {"relu_tensors": 0, "relu_elements": 0, "identity_relus": 0, "maxpool_windows": 0,
         "min_relu_distance_rel": math.inf, "min_relu_distance_over_f32_noise": math.inf,
         "min_pool_gap_rel": math.inf, "min_pool_gap_over_f32_noise": math.inf,
         "min_bilinear_px": math.inf, "max_softplus_input": -math.inf, "near": 0, "flip_influence": 0.0,
         "f32_grad_rel_err": max(((a.double() - b).abs().max() / b.abs().max()).item()
                                 for n, a, b in zip(names, g32, pgrad) if n not in zero)}
    near = []  # (record index, ReLU element or max-pool window (c, l, a, b)) to flip
    for ri, ((kind, x, y, arg), (_, x32, _, _)) in enumerate(zip(probe.records, probe32.records)):
        if kind == "bilinear":
            d = torch.minimum((x - x.round()).abs(), (y - y.round()).abs()).min().item()
            s["min_bilinear_px"] = min(s["min_bilinear_px"], d)
            continue
        xd = x.detach()
        if kind == "softplus":
            s["max_softplus_input"] = max(s["max_softplus_input"], xd.max().item())
            continue
        scale = xd.abs().max().item()
        noise = max((xd - x32.double()).abs().max().item(), 1e-300)
        margin = max(rule["distance"] * scale, rule["noise_factor"] * noise)
        if kind == "relu":
            if xd.min().item() >= 0:
                # relu(a + b) of two ReLU outputs (RAFT's identity-shortcut
                # bottlenecks): non-negative by construction in any
                # precision, an identity; its zeros are the summands' kinks.
                s["identity_relus"] += 1
                continue
            s["relu_tensors"] += 1
            d = xd.abs().view(-1)
            s["relu_elements"] += d.numel()
            s["min_relu_distance_rel"] = min(s["min_relu_distance_rel"], d.min().item() / scale)
            s["min_relu_distance_over_f32_noise"] = min(s["min_relu_distance_over_f32_noise"], d.min().item() / noise)
            near += [(ri, e) for e in torch.nonzero(d < margin).view(-1).tolist()]
        else:
            vals, idx = _pool_top2(xd, arg)
            gap = vals[:, 0] - vals[:, 1]
            # Windows whose largest value is 0 hold only ReLU zeros (the pool
            # reads a ReLU output): no gradient passes either candidate.
            live = vals[:, 0] > 0
            s["maxpool_windows"] += gap.numel()
            s["min_pool_gap_rel"] = min(s["min_pool_gap_rel"], gap[live].min().item() / scale)
            s["min_pool_gap_over_f32_noise"] = min(s["min_pool_gap_over_f32_noise"], gap[live].min().item() / noise)
            for c, l in torch.nonzero(live & (gap < margin)).tolist():
                near.append((ri, (c, l, idx[c, 0, l].item(), idx[c, 1, l].item())))
    s["near"] = len(near)
    if len(near) > MAX_NEAR:
        return False, s
    if near:
        # Each near element flipped alone in a float64 forward + backward
        # (so a chained flip, e.g. an identity ReLU whose 0 input becomes
        # positive with it, is counted too); |changes| summed.
        infl = [torch.zeros_like(p) for p in params]
        for flip in near:
            with _Probe(flip=flip):
                fo = run(model, inputs)
            fg = torch.autograd.grad(weighted_loss(fo, loss_weights(fo, loss_seed)), params, allow_unused=True)
            for acc, d, g0 in zip(infl, fg, pgrad):
                if d is not None:
                    acc += (d - g0).abs()
        s["flip_influence"] = max(a.max().item() / p.abs().max().item()
                                  for n, a, p in zip(names, infl, pgrad) if n not in zero)
    ok = (s["flip_influence"] < FLIP_BUDGET and s["f32_grad_rel_err"] < F32_GRAD_TOLERANCE
          and s["min_bilinear_px"] > BILINEAR_DISTANCE and s["max_softplus_input"] < SOFTPLUS_THRESHOLD - 1.0)
    return ok, s


def choose_inputs(name, model, make_inputs, run, loss_seed, base_seed):
    """The first input seed base + n * INPUT_SEED_STEP (n = 0, 1, ...) whose
    kinks keep the margin rule (the weights are never re-drawn)."""
    for n in range(INPUT_SEED_TRIES):
        seed = base_seed + n * INPUT_SEED_STEP
        inputs = make_inputs(seed)
        ok, s = kink_report(name, model, run, inputs, loss_seed)
        shown = " ".join(f"{k}={v:.2e}" if isinstance(v, float) else f"{k}={v}" for k, v in s.items())
        print(f"{name} input seed {seed}: {'ok' if ok else 're-draw'}: {shown}", flush=True)
        if ok:
            return seed, inputs, s
    raise CheckFailure(f"{name}: no input seed within {INPUT_SEED_TRIES} tries keeps the kink margins")


# ---------------------------------------------------------------------------
# Fixture writing
# ---------------------------------------------------------------------------


def table_text(doc):
    """JSON with one parameter entry per line (readable, diff-friendly)."""
    lines = ["{"]
    items = list(doc.items())
    for i, (k, v) in enumerate(items):
        comma = "," if i + 1 < len(items) else ""
        if isinstance(v, list):
            lines.append(f" {json.dumps(k)}: [")
            lines += [f"  {json.dumps(e)}" + ("," if j + 1 < len(v) else "") for j, e in enumerate(v)]
            lines.append(" ]" + comma)
        else:
            lines.append(f" {json.dumps(k)}: {json.dumps(v)}{comma}")
    lines.append("}")
    text = "\n".join(lines) + "\n"
    check(json.loads(text) == doc, "parameter table does not round-trip through JSON")
    return text


def shapes_json(model_name, model, config, default_total=None, extra=None):
    params, buffers = param_table(model)
    doc = {
        "generator": GENERATOR_NAME,
        "model": model_name,
        "config": config,
        "total_parameters": sum(p["numel"] for p in params),
        "parameters": params,
        "buffers": buffers,
    }
    if extra:
        doc.update(extra)
    return doc


def run_flownet(model, inp, iters):
    return flat_outputs(model(inp["image1"], inp["image2"], iters=iters, flow_init=inp["flow_init"]))


def run_depthnet(model, inp):
    return flat_outputs(model(inp["image"]))


def zero_gradient_params(model):
    """Parameters whose exact gradient is 0 for every loss: the conv biases
    that feed an instance norm (the norm subtracts the per-channel mean, so a
    per-channel constant has no effect): FlowNet's fnet biases except the
    final 1x1 conv2. Their stored gradients are float64 rounding noise
    (< 1e-12 of the largest gradient); a port must compare them with an
    absolute tolerance."""
    if not isinstance(model, FlowNet):
        return []
    return [n for n, _ in model.named_parameters()
            if n.startswith("fnet.") and n.endswith(".bias") and n != "fnet.conv2.bias"]


def exact_f32(v):
    f = v.detach().to(torch.float32).contiguous()
    check(torch.equal(f.double(), v.double()), "value not exactly representable in float32")
    return f


def export_case(name, model, inputs, run, loss_seed, meta, fd_names):
    """Float64 outputs, loss and parameter gradients of one seeded model."""
    model = model.double()
    model.zero_grad()
    outs = run(model, inputs)
    lw = loss_weights(outs, loss_seed)
    loss = weighted_loss(outs, lw)
    loss.backward()
    # Inputs and loss weights are float32 values by construction: stored as
    # float32 (lossless); outputs and the loss stay float64.
    io = {f"input.{k}": exact_f32(v) for k, v in inputs.items()}
    io.update({f"output.{k}": v.detach().contiguous() for k, v in outs.items()})
    io.update({f"lossw.{k}": exact_f32(v) for k, v in lw.items()})
    io["loss"] = loss.detach().reshape(1)
    zero = zero_gradient_params(model)
    gmax = max(p.grad.abs().max().item() for p in model.parameters())
    for n, p in model.named_parameters():
        check(p.grad is not None and torch.isfinite(p.grad).all().item(), f"{name}: no/NaN grad for {n}")
        big = p.grad.abs().max().item()
        if n in zero:
            check(big < 1e-12 * gmax, f"{name}: {n} should have a zero gradient, max {big}")
        else:
            check(big > 1e-6 * gmax, f"{name}: {n} has a (near) zero gradient {big}: the fixture would not test it")
        io[f"grad.{n}"] = p.grad.detach().to(torch.float32).contiguous()
    meta = dict(meta, zero_gradient_params=zero)
    for k, v in io.items():
        check(torch.isfinite(v).all().item(), f"{name}: non-finite {k}")
    meta = dict(meta, generator=GENERATOR_NAME, loss="L = sum over outputs o of sum(output.o * lossw.o)",
                dtypes="output/loss float64 (computed in float64); input/lossw float32 (exact: drawn as float32); "
                "grad float32 (rounded from the float64 gradient)")
    return io, {k: (v if isinstance(v, str) else json.dumps(v, sort_keys=True)) for k, v in meta.items()}


def save_safetensors(tensors, path, metadata):
    """safetensors.torch.save_file with a byte-stable header: the library
    writes __metadata__ in hash-map order (it changes from run to run), so
    the header is re-serialised with sorted metadata keys. Everything else
    (tensor entries sorted by the library, offsets, data) is left as is."""
    from safetensors.torch import save

    blob = save(tensors, metadata=metadata)
    n = int.from_bytes(blob[:8], "little")
    header = json.loads(blob[8 : 8 + n])
    header["__metadata__"] = dict(sorted(header["__metadata__"].items()))
    text = json.dumps(header, separators=(",", ":")).encode()
    check(len(text) <= n, "re-serialised safetensors header grew")
    text += b" " * (n - len(text))  # same length: offsets stay valid
    with open(path, "wb") as fh:
        fh.write(blob[:8] + text + blob[8 + n :])


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default="fixtures/golden/nets")
    ap.add_argument("--check", action="store_true", help="sanity checks only, write nothing")
    args = ap.parse_args()
    torch.set_num_threads(1)
    from safetensors.torch import load_file

    h, w = FIXTURE_SIZE
    try:
        check_sampler()
        check_corr_lookup()
        check_frozen_bn()
        print("self-check: sampler, corr lookup (vs RAFT-style grid_sample, x-offset major), frozen BN ok")

        # Parameter counts at the default configs (REFERENCES.md).
        flownet = seeded_flownet()
        n_flow = sum(p.numel() for p in flownet.parameters())
        check(n_flow == 992_563, f"FlowNet has {n_flow} parameters, expected 992,563")
        depth_default = DepthNet(DEPTHNET_DEFAULT_WIDTH)
        n_depth = sum(p.numel() for p in depth_default.parameters())
        check(n_depth == 3_588_053, f"DepthNet(0.5) has {n_depth} parameters, expected 3,588,053")
        n_depth_full = sum(p.numel() for p in DepthNet(1.0).parameters())
        print(f"parameters: FlowNet {n_flow:,}; DepthNet width 0.5 {n_depth:,}, width 1.0 {n_depth_full:,}")

        # Output shapes at a benchmark size (float32 forward, no grad).
        with torch.no_grad():
            o = flownet(torch.zeros(1, 3, 128, 416), torch.zeros(1, 3, 128, 416), iters=2)
            check([tuple(f.shape) for f in o["flows"]] == [(1, 2, 128, 416)] * 2, "flow shapes")
            check(tuple(o["flow_low"].shape) == (1, 2, 16, 52) and tuple(o["gamma"].shape) == (1, 1, 128, 416), "flow_low/gamma shapes")
            o = depth_default(torch.zeros(1, 3, 128, 416))
            check([tuple(d.shape) for d in o["disp"]] == [(1, 1, 128 >> s, 416 >> s) for s in range(4)], "disp shapes")
            check(tuple(o["sigma"].shape) == (1, 1, 128, 416) and (o["sigma"] > 0).all().item(), "sigma shape/positivity")
        print("shapes ok: flows/gamma [1,2|1,128,416], flow_low [1,2,16,52], disp at 1/2^s, sigma > 0", flush=True)

        # Fixture inputs: the first input seeds whose kinks keep the margin
        # rule (module doc, "Kink margins"), for the weights and loss of the
        # fixture cases below.
        run_fl = lambda m, i: run_flownet(m, i, FLOWNET_FIXTURE_ITERS)
        fl_seed, fl_inputs, fl_kinks = choose_inputs(
            "flownet", seeded_flownet(), lambda sd: flownet_inputs(h, w, sd), run_fl, FLOWNET_LOSS_SEED, FLOWNET_INPUT_SEED)
        dp_seed, dp_inputs, dp_kinks = choose_inputs(
            "depthnet", seeded_depthnet(DEPTHNET_FIXTURE_WIDTH), lambda sd: depthnet_inputs(h, w, sd), run_depthnet,
            DEPTHNET_LOSS_SEED, DEPTHNET_INPUT_SEED)

        # Finite differences (float64). FlowNet with 1 iteration: there
        # RAFT's detach of coords1 cuts no path, so autograd = true derivative.
        f64 = seeded_flownet().double()
        fin = fl_inputs
        flw = None

        def flow_loss():
            nonlocal flw
            outs = run_flownet(f64, fin, 1)
            if flw is None:
                flw = loss_weights(outs, 21)
            return weighted_loss(outs, flw)

        e1 = finite_difference(f64, flow_loss, ["fnet.conv1.weight", "cnet.layer2.0.downsample.0.weight",
                                                "update_block.encoder.convc1.weight", "update_block.gru.convq.bias",
                                                "update_block.flow_head.conv2.weight", "gamma_head.weight"], 31)
        d64 = seeded_depthnet(DEPTHNET_FIXTURE_WIDTH).double()
        din = dp_inputs
        dlw = None

        def depth_loss():
            nonlocal dlw
            outs = run_depthnet(d64, din)
            if dlw is None:
                dlw = loss_weights(outs, 22)
            return weighted_loss(outs, dlw)

        e2 = finite_difference(d64, depth_loss, ["encoder.conv1.weight", "encoder.bn1.weight", "encoder.layer3.0.downsample.1.bias",
                                                 "decoder.0.conv.conv.weight", "decoder.12.conv.bias", "sigma_head.weight"], 32)
        print(f"finite differences ok (worst rel err FlowNet {e1:.1e}, DepthNet {e2:.1e})")

        # The fixture cases.
        cases = []
        fl_model = seeded_flownet()
        io, meta = export_case("flownet", fl_model, fl_inputs, run_fl, FLOWNET_LOSS_SEED,
                               {"config": FLOWNET_DEFAULT, "iters": FLOWNET_FIXTURE_ITERS, "image_height": h, "image_width": w,
                                "note": "coarsest correlation level is 1x1 px (64/64, 96/64)",
                                "input_seed": fl_seed, "kink_margins": kink_meta("flownet", fl_kinks)}, None)
        cases.append(("flownet", fl_model, io, meta))
        dp_model = seeded_depthnet(DEPTHNET_FIXTURE_WIDTH)
        io, meta = export_case("depthnet", dp_model, dp_inputs, run_depthnet, DEPTHNET_LOSS_SEED,
                               {"config": {"width": DEPTHNET_FIXTURE_WIDTH, "min_depth": 0.1, "max_depth": 100.0},
                                "image_height": h, "image_width": w, "batch_norm": "eval mode (running statistics)",
                                "input_seed": dp_seed, "kink_margins": kink_meta("depthnet", dp_kinks)}, None)
        cases.append(("depthnet", dp_model, io, meta))
    except CheckFailure as e:
        print(f"SELF-CHECK FAILED, nothing written: {e}", file=sys.stderr)
        sys.exit(1)

    if args.check:
        return
    os.makedirs(args.out, exist_ok=True)
    written = []
    for name, model, io, meta in cases:
        wpath = os.path.join(args.out, f"{name}_weights.safetensors")
        save_safetensors(weights_dict(model), wpath, {"generator": GENERATOR_NAME, "dtype": "float32"})
        iopath = os.path.join(args.out, f"{name}_io.safetensors")
        save_safetensors(io, iopath, meta)
        written += [wpath, iopath]
        # Round trip: the files load back and reproduce the stored outputs.
        fresh = (FlowNet(**FLOWNET_DEFAULT) if name == "flownet" else DepthNet(DEPTHNET_FIXTURE_WIDTH)).double()
        load_weights(fresh, load_file(wpath))
        back = load_file(iopath)
        inputs = {k[len("input."):]: v.double() for k, v in back.items() if k.startswith("input.")}
        with torch.no_grad():
            outs = run_flownet(fresh, inputs, FLOWNET_FIXTURE_ITERS) if name == "flownet" else run_depthnet(fresh, inputs)
        for k, v in outs.items():
            if not torch.equal(v, back[f"output.{k}"]):
                print(f"ROUND TRIP FAILED: {name} output {k}", file=sys.stderr)
                sys.exit(1)
    print("round trip ok: weights reloaded with load_file reproduce the stored outputs bit for bit")

    tables = [
        ("flownet_params.json", shapes_json("FlowNet", seeded_flownet(), FLOWNET_DEFAULT)),
        ("depthnet_params.json", shapes_json(
            "DepthNet", DepthNet(DEPTHNET_DEFAULT_WIDTH), {"width": DEPTHNET_DEFAULT_WIDTH},
            extra={"total_parameters_by_width": {str(wd): sum(p.numel() for p in DepthNet(wd).parameters())
                                                 for wd in (0.125, 0.25, 0.5, 1.0)},
                   "fixture_width": DEPTHNET_FIXTURE_WIDTH,
                   "fixture_parameters": param_table(DepthNet(DEPTHNET_FIXTURE_WIDTH))[0]})),
    ]
    for fname, doc in tables:
        path = os.path.join(args.out, fname)
        with open(path, "w") as fh:
            fh.write(table_text(doc))
        written.append(path)
    total = sum(os.path.getsize(p) for p in written)
    for p in written:
        print(f"  {p}  {os.path.getsize(p):,} bytes")
    print(f"wrote {len(written)} files, {total:,} bytes ({total / 1e6:.2f} MB)")
    check(total < 12e6, "fixtures exceed the 12 MB budget")


if __name__ == "__main__":
    main()
