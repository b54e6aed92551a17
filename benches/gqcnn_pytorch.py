#!/usr/bin/env python3
"""The reference for `condex bench model`: the same GQ-CNN layers in PyTorch (DexNet 2.0's
cfg/train_dex-net_2.0.yaml: conv 7x7 / 5x5+LRN+pool / 3x3 / 3x3+LRN+pool, fc3, pose fc 16,
fc4 over both, fc5 -> 2), timed the same way: inference grasps/s at a batch of 400 and
training samples/s at a batch of 64 (forward, backward, Adam step), medians of --reps runs.

    python3 benches/gqcnn_pytorch.py --threads 2 [--filters 64 --fc3 1024 --fc4 1024]

PyTorch is optional (pip install torch); run this in the same session as `condex bench
model` and compare the lines side by side. Prints one figure a line, like the Rust bench.
"""
import argparse
import statistics
import time

import torch
import torch.nn as nn
import torch.nn.functional as F


class GQCNN(nn.Module):
    def __init__(self, filters=64, fc3=1024, pose_fc=16, fc4=1024):
        super().__init__()
        self.c11 = nn.Conv2d(1, filters, 7, padding=3)
        self.c12 = nn.Conv2d(filters, filters, 5, padding=2)
        self.c21 = nn.Conv2d(filters, filters, 3, padding=1)
        self.c22 = nn.Conv2d(filters, filters, 3, padding=1)
        self.fc3 = nn.Linear(filters * 8 * 8, fc3)
        self.pc1 = nn.Linear(1, pose_fc)
        self.fc4 = nn.Linear(fc3 + pose_fc, fc4)
        self.fc5 = nn.Linear(fc4, 2)
        # TensorFlow's LRN (radius 2, alpha 2e-5, beta 0.75, bias 1) in PyTorch's terms.
        self.lrn = nn.LocalResponseNorm(size=5, alpha=2e-5 * 5, beta=0.75, k=1.0)

    def forward(self, x, z):
        x = F.relu(self.c11(x))
        x = F.max_pool2d(self.lrn(F.relu(self.c12(x))), 2)
        x = F.relu(self.c21(x))
        x = F.max_pool2d(self.lrn(F.relu(self.c22(x))), 2)
        f = F.relu(self.fc3(x.flatten(1)))
        p = F.relu(self.pc1(z))
        h = F.relu(self.fc4(torch.cat([f, p], 1)))
        return self.fc5(h)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--reps", type=int, default=10)
    ap.add_argument("--filters", type=int, default=64)
    ap.add_argument("--fc3", type=int, default=1024)
    ap.add_argument("--fc4", type=int, default=1024)
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    torch.manual_seed(0)
    net = GQCNN(a.filters, a.fc3, 16, a.fc4)
    params = sum(p.numel() for p in net.parameters())
    x, z = torch.randn(400, 1, 32, 32) * 0.01 + 0.6, torch.randn(400, 1) * 0.01 + 0.58
    times = []
    with torch.no_grad():
        for _ in range(a.reps + 1):
            t = time.perf_counter()
            torch.softmax(net(x, z), 1)[:, 1].tolist()
            times.append(time.perf_counter() - t)
    inference = 400 / statistics.median(times[1:])
    opt = torch.optim.Adam(net.parameters(), lr=1e-4)
    x, z, y = x[:64], z[:64], torch.arange(64) % 2
    times = []
    for _ in range(a.reps + 1):
        t = time.perf_counter()
        opt.zero_grad()
        loss = F.cross_entropy(net(x, z), y)
        loss.backward()
        opt.step()
        loss.item()
        times.append(time.perf_counter() - t)
    training = 64 / statistics.median(times[1:])
    print(f"pytorch {torch.__version__} ({params} parameters, {a.threads} threads): inference {inference:.0f} grasps/s (batch 400)")
    print(f"pytorch: training {training:.0f} samples/s (batch 64)")


if __name__ == "__main__":
    main()
