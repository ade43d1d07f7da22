"""Autoencoder-only experiment on nav frames pooled to 32 x 32: does a 3-D latent learn the robot position?

Renders 12k frames at positions taken from a nav dataset, trains the spatial-softmax encoder with either
the conv decoder ("conv") or a Gaussian-keypoint decoder ("kp"), and prints held-out image MSE, the
average-frame MSE and the linear / quadratic read-out R^2 of the position every 250 iterations.

Usage: python scripts/experiments/autoencoder_resolution.py conv|kp BATCH SECONDS [THREADS] [--root DATA]
(docs/journal/2026-research-log.md: `conv 64 300 1 --root data/idbf_nav`).
"""

import argparse
import glob
import time

import numpy as np
import pyarrow.parquet as pq
import torch
import torch.nn.functional as F
from torch import nn

from idbf_lr.envs.spec import images_to_tensor, make_sim_env
from idbf_lr.policies.networks import ConvImageDecoder, SpatialSoftmaxImageEncoder, mlp

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("decoder", choices=["conv", "kp"])
parser.add_argument("batch", type=int)
parser.add_argument("seconds", type=float)
parser.add_argument("threads", type=int, nargs="?", default=2)
parser.add_argument("--root", default="data/idbf_nav", help="nav LeRobotDataset (positions only)")
args = parser.parse_args()
torch.manual_seed(0)
torch.set_num_threads(args.threads)
files = sorted(glob.glob(f"{args.root}/data/*/*.parquet"))
pos = np.concatenate(
    [
        np.stack(pq.read_table(f, columns=["observation.state"]).column(0).to_numpy(zero_copy_only=False))
        for f in files[:3]
    ]
)
rng = np.random.default_rng(0)
pos = pos[rng.choice(len(pos), 12000, replace=False)]
env = make_sim_env("nav")
imgs = F.avg_pool2d(images_to_tensor(np.stack([env.render_state(p) for p in pos])).contiguous(), 2)
P = torch.from_numpy(pos).float()
tr, te = slice(0, 10000), slice(10000, 12000)
R = 32


class KP(nn.Module):
    def __init__(self, d, k=4, hidden=16):
        super().__init__()
        self.k = k
        self.fc = mlp(d, [64], 2 * k)
        ys, xs = torch.meshgrid(torch.linspace(-1, 1, R), torch.linspace(-1, 1, R), indexing="ij")
        self.register_buffer("grid", torch.stack([xs, ys], -1))  # R R 2
        self.log_sigma = nn.Parameter(torch.full((k,), -1.5))
        self.conv = nn.Sequential(
            nn.Conv2d(k + 2, hidden, 3, padding=1),
            nn.ReLU(),
            nn.Conv2d(hidden, hidden, 3, padding=1),
            nn.ReLU(),
            nn.Conv2d(hidden, 3, 3, padding=1),
        )
        self.bias = nn.Parameter(torch.zeros(1, 3, R, R))

    def forward(self, z):
        kp = torch.tanh(self.fc(z)).view(-1, self.k, 1, 1, 2)
        d2 = ((self.grid - kp) ** 2).sum(-1)  # N k R R
        h = torch.exp(-d2 / (2 * self.log_sigma.exp()[None, :, None, None] ** 2))
        n = z.shape[0]
        x = torch.cat([h, self.grid.permute(2, 0, 1)[None].expand(n, -1, -1, -1)], 1)
        return torch.sigmoid(self.conv(x) + self.bias)


dec_type = args.decoder
enc = SpatialSoftmaxImageEncoder((3, R, R), [16, 32], 128, 16)
head = mlp(128, [128], 3)
dec = KP(3) if dec_type == "kp" else ConvImageDecoder(3, (3, R, R), (32, 16, 8), 128)
params = [*enc.parameters(), *head.parameters(), *dec.parameters()]
opt = torch.optim.Adam(params, 1e-3)


def r2(z, p):
    x1 = torch.cat([z, torch.ones(len(z), 1)], 1)
    x2 = torch.cat([x1, z**2, z[:, :1] * z[:, 1:], z[:, 1:2] * z[:, 2:], z[:, :1] * z[:, 2:]], 1)
    out = []
    for feats in (x1, x2):
        w = torch.linalg.lstsq(feats, p).solution
        res = ((feats @ w - p) ** 2).sum(0)
        tot = ((p - p.mean(0)) ** 2).sum(0)
        out.append(round((1 - res / tot).mean().item(), 4))
    return out


t0 = time.time()
bs = args.batch
for it in range(1, 100001):
    idx = torch.randint(0, 10000, (bs,))
    x = imgs[idx]
    z = head(enc(x))
    y = dec(z)
    loss = ((y - x) ** 2).mean()
    opt.zero_grad()
    loss.backward()
    opt.step()
    if it % 250 == 0:
        with torch.no_grad():
            xt = imgs[te]
            zt = head(enc(xt))
            mse = ((dec(zt) - xt) ** 2).mean().item()
            print(
                f"{dec_type} it {it} t {time.time() - t0:.0f}s train {loss.item():.5f} test {mse:.5f} meanframe {((xt - xt.mean(0)) ** 2).mean().item():.5f} R2 lin/quad {r2(zt, P[te])}",
                flush=True,
            )
    if time.time() - t0 > args.seconds:
        break
