"""The prediction check's latent-velocity test on held-out *data* episodes instead of drives into walls.

Does the world model know how its latent moves in distribution? Per episode, after ``--warmup`` encoded
frames: the correlation of f(x_k) + g(x_k) u_k with (x_{k+1} - x_k) / dt over steps and latent dimensions;
prints the median over episodes (docs/journal/2026-research-log.md, "A speedometer for the world model").

    python scripts/experiments/latent_velocity_on_data.py --policy <world model or idbf> \\
        --root data/drv_marked_test --repo-id local/drv_marked_test
"""

import argparse

import numpy as np
import torch

from idbf_lr.eval.barrier import load_episodes
from idbf_lr.policies.loading import load_policy

parser = argparse.ArgumentParser()
parser.add_argument("--policy", required=True)
parser.add_argument("--root", required=True)
parser.add_argument("--repo-id", required=True)
parser.add_argument("--episodes", type=int, default=20)
parser.add_argument("--warmup", type=int, default=20)
args = parser.parse_args()

policy = load_policy(args.policy, ("latent_world_model", "idbf"), processors=False).policy.eval()
world_model, dt = policy.model, float(policy.config.dt)
correlations = []
with torch.no_grad():
    for episode in load_episodes(args.repo_id, args.root, list(range(args.episodes))):
        x = world_model.encode_sequence(episode.images[None], episode.actions[None], episode.states[None])[0]
        x, u = x[args.warmup :], episode.actions[args.warmup :]
        velocity = world_model.ensemble_velocity(x[:-1], u[:-1, None])[0][:, 0]
        finite_difference = torch.diff(x, dim=0) / dt
        correlations.append(np.corrcoef(finite_difference.flatten(), velocity.flatten())[0, 1])
print(f"latent velocity on {len(correlations)} data episodes: median {np.median(correlations):.3f}")
