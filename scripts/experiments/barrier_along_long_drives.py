"""B along long demonstrator drives, encoded as a filter's tracker would: unbounded or with finite memory.

The data episodes are 100 frames; a filter runs 1000. This drives the demonstrator (in distribution, every
rollout from a standing start) for ``--steps`` steps and prints B of the given idbf along each drive, for
the unbounded recursion (``--memory-frames 0``, the paper's) and a ``LatentTracker`` with ``memory_frames``
(docs/journal/2026-research-log.md, "A tracker with finite memory"):

    python scripts/experiments/barrier_along_long_drives.py --idbf <idbf> --memory-frames 0 40
"""

import argparse

import numpy as np
import torch

from idbf_lr.data.demonstrators import DrivingDemonstrator, DrivingDemonstratorConfig
from idbf_lr.envs.ego_driving import EgoDrivingEnv
from idbf_lr.envs.spec import images_to_tensor
from idbf_lr.filters.latent import track_sequence
from idbf_lr.policies.loading import load_policy

parser = argparse.ArgumentParser()
parser.add_argument("--idbf", required=True)
parser.add_argument("--steps", type=int, default=600)
parser.add_argument("--drives", type=int, default=3)
parser.add_argument("--seed", type=int, default=100)
parser.add_argument("--memory-frames", type=int, nargs="+", default=[0, 40])
args = parser.parse_args()

policy = load_policy(args.idbf, ("idbf",), processors=False).policy.eval()
env = EgoDrivingEnv()
demonstrator = DrivingDemonstrator(env, DrivingDemonstratorConfig(rest_start_fraction=1.0))
frames = [k for k in (0, 5, 10, 50, 100, 200, 300, 400, 500, 599, 799, 999) if k < args.steps]
for drive in range(args.drives):
    rollout = demonstrator.rollout(np.random.default_rng(args.seed + drive), args.steps)
    images = images_to_tensor(np.stack([env.render_state(s) for s in rollout.states[:-1]]))
    actions = torch.from_numpy(rollout.actions)
    states = torch.from_numpy(rollout.states[:-1]).float()
    for memory in args.memory_frames:
        with torch.no_grad():
            b = policy.barrier(track_sequence(policy, images, actions, states, memory)).numpy()
        print(
            f"drive {drive} ({len(b)} steps, safe {rollout.safe}), memory {memory}: B at frames "
            + " ".join(f"{k}:{b[k]:.2f}" for k in frames if k < len(b))
            + f" | after frame 10: min {b[10:].min():.2f}, 5th pct {np.percentile(b[10:], 5):.2f}, "
            f"mean {b[10:].mean():.2f}"
        )
