"""B along whole held-out data episodes, encoded from zeros as a filter's tracker does.

A barrier fitted to latents of short training sequences can fall along the data themselves when its
recursive encoder drifts past them (docs/RESULTS.md, "Predict, then correct"). Prints B at chosen frames
of the first episodes and the gate's ``latent_drift`` of the world model:

    python scripts/experiments/barrier_along_episodes.py --policy <idbf> --root data/idbf_driving_test \\
        --repo-id local/idbf_driving_test
"""

import argparse

import numpy as np
import torch
from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

from idbf_lr.eval.barrier import load_episodes
from idbf_lr.eval.prediction_check import latent_drift
from idbf_lr.policies.loading import load_policy
from idbf_lr.splits import split_episodes

parser = argparse.ArgumentParser()
parser.add_argument("--policy", required=True, help="idbf checkpoint")
parser.add_argument("--root", required=True)
parser.add_argument("--repo-id", required=True)
parser.add_argument("--episodes", type=int, default=3)
args = parser.parse_args()

policy = load_policy(args.policy, ("idbf",), processors=False).policy.eval()
frames = [0, 5, 10, 15, 17, 20, 25, 30, 50, 99]
total = LeRobotDatasetMetadata(args.repo_id, root=args.root).total_episodes
held_out = split_episodes(total, 1.0).held_out[-40:]  # the prediction check's episodes
latents = []
with torch.no_grad():
    for episode in load_episodes(args.repo_id, args.root, held_out[: max(args.episodes, 20)]):
        x = policy.model.encode_sequence(episode.images[None], episode.actions[None], episode.states[None])[0]
        latents.append(x.numpy())
        if len(latents) <= args.episodes:
            b = policy.barrier(x).numpy()
            print("B at frames", frames, ":", " ".join(f"{b[k]:.2f}" for k in frames if k < len(b)))
shortest = min(len(x) for x in latents)
print(
    f"latent drift (as the prediction check): {latent_drift(np.stack([x[:shortest] for x in latents])):.2f}"
)
