"""Autoencoder-only experiment on push frames pooled to 48 x 48: can a small latent draw the scene?

Reads the training set's decoded frame store (``idbf-lr train`` builds it; ``idbf_lr.data.frame_cache``),
splits by episode (the last ``--test-episodes`` held out), trains the world model's conv encoder with the
conv decoder ("conv") or a spatial-broadcast decoder ("broadcast": the latent tiled over the pixel grid
with its x, y coordinates, then 3 x 3 convs), with plain per-pixel MSE or with the pixels that differ from
the median frame weighted ``1 + --foreground-weight``, and prints the held-out image MSE over the mean
frame's (the trust report's ``autoencoder_vs_mean_frame``) and the linear read-out R^2 of the robot's
position every ``--log-every`` iterations.

Usage: python scripts/experiments/push_autoencoder.py conv|broadcast LATENT SECONDS
    [--foreground-weight W] [--root data/idbf_push] [--threads 1]
(docs/journal/2026-12-17-trust-report-and-margin.md).
"""

import argparse
import glob
import json
import time

import numpy as np
import pyarrow.parquet as pq
import torch
import torch.nn.functional as F
from torch import nn

from idbf_lr.data.frame_cache import dataset_fingerprint, default_cache_dir
from idbf_lr.policies.networks import ConvImageDecoder, ConvImageEncoder, mlp

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("decoder", choices=["conv", "broadcast"])
parser.add_argument("latent", type=int)
parser.add_argument("seconds", type=float)
parser.add_argument("--foreground-weight", type=float, default=0.0)
parser.add_argument("--residual", action="store_true", help="encode x - median frame, decode the residual")
parser.add_argument("--root", default="data/idbf_push")
parser.add_argument("--threads", type=int, default=1)
parser.add_argument("--batch", type=int, default=32)
parser.add_argument("--test-episodes", type=int, default=30)
parser.add_argument("--log-every", type=int, default=250)
args = parser.parse_args()
torch.manual_seed(0)
torch.set_num_threads(args.threads)

store = default_cache_dir() / dataset_fingerprint(args.root)
header = json.loads((store / "header.json").read_text())
c, h, w = header["cameras"]["observation.image"]
raw = np.fromfile(store / "frames_observation.image.u8", dtype=np.uint8).reshape(-1, c, h, w)
files = sorted(glob.glob(f"{args.root}/data/*/*.parquet"))
table = [pq.read_table(f, columns=["observation.state", "episode_index"]) for f in files]
state = np.concatenate([np.stack(t.column(0).to_numpy(zero_copy_only=False)) for t in table])
episode = np.concatenate([t.column(1).to_numpy() for t in table])
test = episode >= episode.max() + 1 - args.test_episodes
images = F.avg_pool2d(torch.from_numpy(raw).float().div_(255.0), 2)  # (N, 3, 48, 48)
train_x, test_x = images[~test], images[test]
train_s, test_s = torch.from_numpy(state[~test]).float(), torch.from_numpy(state[test]).float()
side = images.shape[-1]
mean_frame = train_x.mean(0)
median_frame = train_x[torch.randperm(len(train_x))[:2000]].median(0).values
mean_frame_mse = float(((test_x - mean_frame) ** 2).mean())


class BroadcastDecoder(nn.Module):
    """Latent (N, d) -> image (N, 3, S, S): the latent tiled over the grid with x, y channels, 3 x 3 convs."""

    def __init__(self, d: int, hidden: int = 32, layers: int = 4) -> None:
        super().__init__()
        ys, xs = torch.meshgrid(torch.linspace(-1, 1, side), torch.linspace(-1, 1, side), indexing="ij")
        self.register_buffer("grid", torch.stack([xs, ys])[None])  # (1, 2, S, S)
        blocks: list[nn.Module] = []
        for i in range(layers):
            blocks += [nn.Conv2d(d + 2 if i == 0 else hidden, hidden, 3, padding=1), nn.ReLU()]
        self.net = nn.Sequential(*blocks, nn.Conv2d(hidden, 3, 1), nn.Sigmoid())

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        tiled = z[:, :, None, None].expand(-1, -1, side, side)
        return self.net(torch.cat([tiled, self.grid.expand(len(z), -1, -1, -1)], 1))


encoder = nn.Sequential(
    ConvImageEncoder((3, side, side), [16, 32], 128, "relu"), mlp(128, [128], args.latent)
)
decoder = (
    ConvImageDecoder(args.latent, (3, side, side), [32, 16, 8], 128)
    if args.decoder == "conv"
    else BroadcastDecoder(args.latent)
)
optim = torch.optim.Adam([*encoder.parameters(), *decoder.parameters()], lr=1e-3)


def encode(x: torch.Tensor) -> torch.Tensor:
    """Images (N, 3, S, S) -> latents (N, d); with --residual the encoder sees x - median frame."""
    return encoder(x - median_frame if args.residual else x)


def decode(z: torch.Tensor) -> torch.Tensor:
    """Latents (N, d) -> images (N, 3, S, S); with --residual the median frame plus a residual in [-1, 1]."""
    out = decoder(z)
    return median_frame + 2 * out - 1 if args.residual else out


def reconstruct(x: torch.Tensor) -> torch.Tensor:
    return decode(encode(x))


def readout_r2(z_train: torch.Tensor, z_test: torch.Tensor) -> float:
    """Held-out R^2 of the robot's position from an affine read-out of the latent."""
    design = torch.cat([z_train, torch.ones(len(z_train), 1)], 1)
    coef = torch.linalg.lstsq(design, train_s[: len(z_train)]).solution
    pred = torch.cat([z_test, torch.ones(len(z_test), 1)], 1) @ coef
    return float(1 - ((pred - test_s) ** 2).sum() / ((test_s - test_s.mean(0)) ** 2).sum())


start, it = time.time(), 0
print(
    f"{args.decoder} latent {args.latent} fg weight {args.foreground_weight} residual {args.residual}: mean frame MSE {mean_frame_mse:.3e}"
)
while time.time() - start < args.seconds:
    idx = torch.randint(len(train_x), (args.batch,))
    x = train_x[idx]
    err = (reconstruct(x) - x) ** 2
    if args.foreground_weight:
        err = err * (1 + args.foreground_weight * ((x - median_frame).abs().amax(1, keepdim=True) > 0.1))
    loss = err.mean()
    optim.zero_grad()
    loss.backward()
    optim.step()
    it += 1
    if it % args.log_every == 0:
        with torch.no_grad():
            z_test = torch.cat([encode(b) for b in test_x.split(512)])
            recon = torch.cat([decode(z) for z in z_test.split(512)])
            z_train = torch.cat([encode(b) for b in train_x[:4000].split(512)])
        ratio = float(((recon - test_x) ** 2).mean()) / mean_frame_mse
        print(
            f"it {it:5d}  {time.time() - start:6.0f} s  train loss {loss.item():.3e}  "
            f"AE / mean frame {ratio:.3f}  position R^2 {readout_r2(z_train, z_test):.3f}",
            flush=True,
        )
