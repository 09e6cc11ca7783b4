#!/usr/bin/env python3
"""Peer benchmark: the two networks robokeygen trains, built the same way in PyTorch, and
the time of one training step (forward, loss, backward, gradient clipping, AdamW) per
batch on the CPU. Compare with `robokeygen bench train --net lift|detector` on the same
machine at the same time.

Needs PyTorch in a scratch environment (it is not a test dependency):

    python3 -m venv /tmp/peer && /tmp/peer/bin/pip install torch
    /tmp/peer/bin/python benches/peer/train_step.py --net lift --json
    /tmp/peer/bin/python benches/peer/train_step.py --net detector --json
    /tmp/peer/bin/python benches/peer/train_step.py --net detector --convnet weights/panda/detector.json --json

`--convnet DETECTOR.json` builds the graph of a detector on pretrained features (MoveNet's
MobileNetV2 + FPN and its head: the `convnet` field, src/nn/convnet.rs) instead of the
compact detector; compare with `robokeygen bench train --net detector --init
weights/panda/detector.safetensors`.

The batches are random tensors made once (no data pipeline): the figure is the network's
step alone, to be read against robokeygen's step time less its `batch` phase as well as
against its whole step.
"""
import argparse
import json
import math
import time

import torch
import torch.nn as nn
import torch.nn.functional as F


# ---- the score network (src/nn/score.rs) ----
class SubLayer(nn.Module):
    """Linear(h) + Linear(temb) + Linear(cemb) -> GroupNorm -> SiLU -> Dropout."""

    def __init__(self, in_dim, hidden, time_dim, groups, dropout):
        super().__init__()
        self.lin_h = nn.Linear(in_dim, hidden)
        self.lin_t = nn.Linear(time_dim, hidden, bias=False)
        self.lin_c = nn.Linear(hidden, hidden, bias=False)
        self.norm = nn.GroupNorm(groups, hidden)
        self.drop = nn.Dropout(dropout)

    def forward(self, h, temb, cemb):
        return self.drop(F.silu(self.norm(self.lin_h(h) + self.lin_t(temb) + self.lin_c(cemb))))


class ScoreNet(nn.Module):
    def __init__(self, points=17, hidden=512, time_dim=128, blocks=2, groups=32, dropout=0.0):
        super().__init__()
        n3 = 3 * points
        self.time_dim = time_dim
        self.time = nn.Linear(time_dim, time_dim)
        self.cond = nn.Linear(n3, hidden)
        self.subs = nn.ModuleList([SubLayer(n3, hidden, time_dim, groups, dropout)] +
                                  [SubLayer(hidden, hidden, time_dim, groups, dropout) for _ in range(2 * blocks)])
        self.blocks = blocks
        self.out = nn.Linear(hidden, n3)

    def forward(self, x, t, cond):
        half = self.time_dim // 2
        freqs = torch.exp(-torch.arange(half, dtype=torch.float32) * math.log(10000.0) / max(half - 1, 1))
        arg = (999.0 * t)[:, None] * freqs[None, :]
        temb = F.silu(self.time(torch.cat([arg.sin(), arg.cos()], 1)))
        cemb = F.silu(self.cond(cond))
        h = self.subs[0](x, temb, cemb)
        for b in range(self.blocks):
            y = self.subs[1 + 2 * b](h, temb, cemb)
            h = h + self.subs[2 + 2 * b](y, temb, cemb)
        return self.out(h)


# ---- the detector (src/nn/detector.rs) ----
def conv_bn(cin, cout, k, stride):
    return nn.Sequential(nn.Conv2d(cin, cout, k, stride, k // 2, bias=False), nn.BatchNorm2d(cout))


class Detector(nn.Module):
    """Residual encoder-decoder: stem /2, three stages /2 with a residual block each, three
    up stages (1x1 lateral, nearest x2 + skip, 3x3 fuse), a 1x1 head to K + 1 maps."""

    def __init__(self, keypoints=17, stem=16, widths=(24, 48, 96), head=32):
        super().__init__()
        c = [stem, *widths]
        self.stem = conv_bn(4, c[0], 3, 2)
        self.down = nn.ModuleList([conv_bn(c[i - 1], c[i], 3, 2) for i in range(1, 4)])
        self.block_a = nn.ModuleList([conv_bn(c[i], c[i], 3, 1) for i in range(1, 4)])
        self.block_b = nn.ModuleList([conv_bn(c[i], c[i], 3, 1) for i in range(1, 4)])
        self.lateral = nn.ModuleList([conv_bn(c[i], c[i - 1], 1, 1) for i in range(1, 4)])
        self.fuse = nn.ModuleList([conv_bn(c[i - 1], head if i == 1 else c[i - 1], 3, 1) for i in range(1, 4)])
        self.head = nn.Conv2d(head, keypoints + 1, 1)

    def forward(self, x):
        h = F.relu(self.stem(x))
        skips = [h]
        for i in range(3):
            d = F.relu(self.down[i](h))
            a = F.relu(self.block_a[i](d))
            h = F.relu(self.block_b[i](a) + d)
            skips.append(h)
        for i in (2, 1, 0):
            lat = F.relu(self.lateral[i](h))
            h = F.relu(self.fuse[i](F.interpolate(lat, scale_factor=2, mode="nearest") + skips[i]))
        return self.head(h)


# ---- a detector on pretrained features (src/nn/convnet.rs: the `convnet` graph) ----
def same_pad(size, k, stride):
    """TF SAME padding of one axis: (before, after), the odd pixel after."""
    out = -(-size // stride)
    total = max((out - 1) * stride + k - size, 0)
    return total // 2, total - total // 2


class ConvNetGraph(nn.Module):
    """The layer list of a `convnet` config: values numbered from the input (0), layer i
    writing value i + 1; convolutions and depthwise convolutions with TF padding and their
    activation fused, adds, and bilinear x2 up-sampling with half-pixel centres."""

    def __init__(self, cfg):
        super().__init__()
        self.layers = cfg["layers"]
        self.mods = nn.ModuleList()
        for l in self.layers:
            if l["op"] == "conv":
                self.mods.append(nn.Conv2d(l["cin"], l["cout"], l["k"], l["stride"]))
            elif l["op"] == "depthwise":
                c = l["channels"]
                self.mods.append(nn.Conv2d(c, c, l["k"], l["stride"], groups=c, bias=l.get("bias", True)))
            else:
                self.mods.append(nn.Identity())

    def forward(self, x):
        vals = [x]
        for l, m in zip(self.layers, self.mods):
            op = l["op"]
            if op in ("conv", "depthwise"):
                v = vals[l["input"]]
                if l["pad"] == "same" and l["k"] > 1:
                    (t, b), (lt, r) = same_pad(v.shape[2], l["k"], l["stride"]), same_pad(v.shape[3], l["k"], l["stride"])
                    v = F.pad(v, (lt, r, t, b))
                y = m(v)
                y = {"relu": F.relu, "relu6": F.relu6}.get(l["act"], lambda z: z)(y)
            elif op == "add":
                y = vals[l["a"]] + vals[l["b"]]
            else:
                y = F.interpolate(vals[l["input"]], scale_factor=2, mode="bilinear", align_corners=False)
            vals.append(y)
        return vals[-1]


def soft_argmax(heat):
    b, k, h, w = heat.shape
    wts = F.relu(heat.reshape(b * k, h * w)) ** 3
    total = wts.sum(1, keepdim=True) + 1e-12
    ys, xs = torch.meshgrid(torch.arange(h, dtype=torch.float32), torch.arange(w, dtype=torch.float32), indexing="ij")
    grid = torch.stack([xs.flatten(), ys.flatten()], 1)
    return (wts @ grid / total).reshape(b, k, 2)


def detector_loss(out, heat, mask, coords, valid, k, peak_weight=10.0, mask_weight=0.5, coord_weight=0.5):
    """The shipped detector's loss (src/train/detector.rs)."""
    pred, logit = out[:, :k], out[:, k:k + 1]
    sq = (pred - heat) ** 2 * (1.0 + peak_weight * (heat >= 0.1).float())
    l_heat = sq.sum((2, 3)).mean()
    bce = F.binary_cross_entropy_with_logits(logit, mask)
    l1 = ((soft_argmax(pred) - coords).abs().sum(-1) * valid).sum() / (valid.sum() + 1.0)
    return l_heat + mask_weight * bce + coord_weight * l1


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--net", choices=["lift", "detector"], required=True)
    ap.add_argument("--batch", type=int, help="default: 1024 lift, 16 detector")
    ap.add_argument("--steps", type=int, default=10, help="timed steps, after two warm-up steps")
    ap.add_argument("--threads", type=int, help="torch.set_num_threads (default: PyTorch's own)")
    ap.add_argument("--channels-last", action="store_true", help="detector in channels-last memory format")
    ap.add_argument("--convnet", help="detector: a DETECTOR.json on pretrained features (its `convnet` graph) instead of the compact network")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    if a.threads:
        torch.set_num_threads(a.threads)
    torch.manual_seed(0)
    k = 17
    if a.net == "lift":
        b = a.batch or 1024
        net = ScoreNet()
        x, cond, z = torch.randn(b, 51), torch.randn(b, 51), torch.randn(b, 51)
        t = torch.rand(b) * 0.999 + 0.001
        loss_fn = lambda: ((net(x, t, cond) - z) ** 2).mean()
        macs = sum(m.in_features * m.out_features for m in net.modules() if isinstance(m, nn.Linear))
        flops = 6.0 * macs * b
    else:
        b = a.batch or 16
        if a.convnet:
            cfg = json.load(open(a.convnet))
            net, s = ConvNetGraph(cfg["convnet"]), cfg["arch"]["input"]
            x = torch.randn(b, 3, s, s)
            hs = s // cfg["arch"]["heat_stride"]
        else:
            net, x, hs = Detector(k), torch.randn(b, 4, 128, 128), 64
        if a.channels_last:
            net = net.to(memory_format=torch.channels_last)
            x = x.contiguous(memory_format=torch.channels_last)
        heat, mask = torch.rand(b, k, hs, hs), (torch.rand(b, 1, hs, hs) > 0.5).float()
        coords, valid = torch.rand(b, k, 2) * hs, torch.ones(b, k)
        loss_fn = lambda: detector_loss(net(x), heat, mask, coords, valid, k)
        flops = None
    opt = torch.optim.AdamW(net.parameters(), lr=1e-3, weight_decay=0.0)

    def step():
        opt.zero_grad(set_to_none=True)
        loss = loss_fn()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(net.parameters(), 1.0)
        opt.step()
        return loss.item()

    for _ in range(2):
        step()
    t0 = time.perf_counter()
    for _ in range(a.steps):
        step()
    dt = (time.perf_counter() - t0) / a.steps
    r = {"peer": "pytorch", "torch": torch.__version__, "threads": torch.get_num_threads(), "net": a.net, "batch": b,
         "steps": a.steps, "step_ms": dt * 1e3, "samples_per_s": b / dt, "channels_last": a.channels_last,
         "convnet": a.convnet}
    if flops:
        r["gflops"] = flops / dt / 1e9
    if a.json:
        print(json.dumps(r))
    else:
        print(f"pytorch {torch.__version__} {a.net}: batch {b}, {dt * 1e3:.1f} ms/step, {b / dt:.1f} samples/s" +
              (f", {r['gflops']:.1f} GFLOP/s" if flops else ""))


if __name__ == "__main__":
    main()
