#!/usr/bin/env python3
"""The AE training step of benches/train_step.rs in PyTorch (#16 item 6):
the same network (configs/small-metric.toml: PointNet 32-64-128-256 with
BatchNorm and one feature T-net after the first layer, 128-wide T-net FC,
FC 256 -> X 64 and a quaternion head; decoder FC 256-512 -> 512 points,
rotated by the predicted quaternion), the same max-average Chamfer +
Hausdorff loss (r_C 20, r_H 0.1, alpha_C 0.75, alpha_H 0.5), Adam at 1e-3,
the same batch (B 32, N_S 256) and thread count, CPU. Prints the median step
time and shapes/s, and the Chamfer/Hausdorff term alone (forward + backward),
like the burn bench's two rows.

Installs nothing. The reference needs PyTorch (CPU is enough):

    python3 -m venv /tmp/torch && /tmp/torch/bin/pip install torch numpy
    /tmp/torch/bin/python benches/compare_pytorch.py [THREADS]     # default: all cores
    /tmp/torch/bin/python benches/compare_pytorch.py 2 views-warm  # the pipelines' default network

`views-warm`: configs/small-views-warm.toml's network, no T-net and
X 256 (its spectral head and completion target are not part of the step,
as in the burn bench with TRAIN_CONFIG=configs/small-views-warm.toml).
"""
import os
import statistics
import sys
import time

import torch
from torch import nn

threads = int(sys.argv[1]) if len(sys.argv) > 1 else os.cpu_count()
torch.set_num_threads(threads)
torch.manual_seed(1)
ARCH = sys.argv[2] if len(sys.argv) > 2 else "small-metric"
assert ARCH in ("small-metric", "views-warm"), ARCH
TNET = ARCH == "small-metric"
B, N, OUT, LATENT = 32, 256, 512, 64 if TNET else 256


def dense(i, o):
    return nn.Sequential(nn.Linear(i, o), nn.BatchNorm1d(o), nn.ReLU())


class TNet(nn.Module):
    def __init__(self, k):
        super().__init__()
        self.k = k
        self.conv = nn.Sequential(dense(k, 32), dense(32, 64), dense(64, 128))
        self.fc = dense(128, 128)
        self.out = nn.Linear(128, k * k)
        nn.init.zeros_(self.out.weight)
        nn.init.zeros_(self.out.bias)

    def forward(self, h, b, n):  # h [B*N, k]
        f = self.conv(h).reshape(b, n, -1).amax(1)
        return self.out(self.fc(f)).reshape(b, self.k, self.k) + torch.eye(self.k)


class AE(nn.Module):
    def __init__(self):
        super().__init__()
        self.c1, self.tnet = dense(3, 32), TNet(32) if TNET else None
        self.rest = nn.Sequential(dense(32, 64), dense(64, 128), dense(128, 256))
        self.fc = dense(256, 256)
        self.x_head, self.r_head = nn.Linear(256, LATENT), nn.Linear(256, 4)
        self.dec = nn.Sequential(nn.Linear(LATENT, 256), nn.ReLU(), nn.Linear(256, 512), nn.ReLU(),
                                 nn.Linear(512, OUT * 3))

    def forward(self, p):  # p [B, N, 3]
        b, n, _ = p.shape
        h = self.c1(p.reshape(b * n, 3))
        if self.tnet is not None:
            h = (h.reshape(b, n, 32) @ self.tnet(h, b, n)).reshape(b * n, 32)
        f = self.fc(self.rest(h).reshape(b, n, -1).amax(1))
        x, q = self.x_head(f), self.r_head(f)
        q = q / torch.sqrt((q * q).sum(1, keepdim=True) + 1e-8)
        w, i, j, k = q.unbind(1)
        rot = torch.stack([
            1 - 2 * (j * j + k * k), 2 * (i * j - k * w), 2 * (i * k + j * w),
            2 * (i * j + k * w), 1 - 2 * (i * i + k * k), 2 * (j * k - i * w),
            2 * (i * k - j * w), 2 * (j * k + i * w), 1 - 2 * (i * i + j * j)], 1).reshape(b, 3, 3)
        return self.dec(x).reshape(b, OUT, 3) @ rot.transpose(1, 2)


def max_average(l1, l2, a):
    return a * torch.maximum(l1, l2) + (1 - a) * (l1 + l2) / 2


def chamfer_hausdorff(p, q):
    d = ((p * p).sum(2, keepdim=True) + (q * q).sum(2).unsqueeze(1) - 2 * p @ q.transpose(1, 2)).clamp_min(0)
    to_q, to_p = d.amin(2), d.amin(1)
    lc = max_average(to_q.mean(1), to_p.mean(1), 0.75)
    lh = max_average(to_q.amax(1), to_p.amax(1), 0.5)
    return lc, lh


def median_ms(step, runs):
    for _ in range(5):
        step()
    t = []
    for _ in range(runs):
        t0 = time.perf_counter()
        step()
        t.append(time.perf_counter() - t0)
    return statistics.median(t) * 1e3


model = AE()
opt = torch.optim.Adam(model.parameters(), lr=1e-3)
x = torch.rand(B, N, 3) - 0.5


def train_step():
    opt.zero_grad(set_to_none=True)
    lc, lh = chamfer_hausdorff(x, model(x))
    (20.0 * lc.mean() + 0.1 * lh.mean()).backward()
    opt.step()


y0 = torch.rand(B, OUT, 3) - 0.5


def loss_only():
    y = y0.clone().requires_grad_(True)
    lc, lh = chamfer_hausdorff(x, y)
    (20.0 * lc.mean() + 0.1 * lh.mean()).backward()


print(f"pytorch {torch.__version__}, {threads} thread(s), network {ARCH}")
ms = median_ms(train_step, 60)
print(f"pytorch train_ae_step b{B}_n{N}_out{OUT}: median {ms:.2f} ms ({B / ms * 1e3:.1f} shapes/s)")
ms = median_ms(loss_only, 200)
print(f"pytorch chamfer_hausdorff b{B}_n{N}_out{OUT}: median {ms:.3f} ms")
