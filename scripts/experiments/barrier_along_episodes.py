"""B along whole held-out data episodes, encoded from zeros as a filter's tracker does.

A barrier fitted to latents of short training sequences can fall along the data themselves when its
recursive encoder drifts past them (docs/journal/2026-research-log.md, "Predict, then correct"). Prints B at chosen frames
of the first episodes and the gate's ``latent_drift`` of the world model:

    python scripts/experiments/barrier_along_episodes.py --policy <idbf> --root data/idbf_driving_test \\
        --repo-id local/idbf_driving_test

``--standing-starts`` prints only episodes that start at rest (the rest-start collection), from frame 0:

    python scripts/experiments/barrier_along_episodes.py --policy policies/driving/idbf \\
        --root data/idbf_driving_rest --repo-id local/idbf_driving_rest --standing-starts --episodes 6
"""

import argparse

import numpy as np
import torch
from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

from idbf_lr.eval.barrier import load_episodes
from idbf_lr.eval.prediction_check.metrics import latent_drift
from idbf_lr.policies.loading import load_policy
from idbf_lr.splits import split_episodes

parser = argparse.ArgumentParser()
parser.add_argument("--policy", required=True, help="idbf checkpoint")
parser.add_argument("--root", required=True)
parser.add_argument("--repo-id", required=True)
parser.add_argument("--episodes", type=int, default=3)
parser.add_argument("--standing-starts", action="store_true", help="only episodes whose car starts at rest")
args = parser.parse_args()

policy = load_policy(args.policy, ("idbf",), processors=False).policy.eval()
frames = [0, 1, 2, 5, 10, 20, 50, 99] if args.standing_starts else [0, 5, 10, 15, 17, 20, 25, 30, 50, 99]
total = LeRobotDatasetMetadata(args.repo_id, root=args.root).total_episodes
held_out = split_episodes(total, 1.0).held_out[-40:]  # the prediction check's episodes
latents, printed = [], 0
with torch.no_grad():
    for episode in load_episodes(args.repo_id, args.root, held_out[: max(args.episodes, 20)]):
        x = policy.model.encode_sequence(episode.images[None], episode.actions[None], episode.states[None])[0]
        latents.append(x.numpy())
        at_rest = float(episode.states[0, 3]) < 0.05  # driving: speed (m/s)
        if printed < args.episodes and (at_rest or not args.standing_starts):
            printed += 1
            b = policy.barrier(x).numpy()
            print("B at frames", frames, ":", " ".join(f"{b[k]:.2f}" for k in frames if k < len(b)))
shortest = min(len(x) for x in latents)
print(
    f"latent drift (as the prediction check): {latent_drift(np.stack([x[:shortest] for x in latents])):.2f}"
)
