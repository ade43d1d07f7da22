"""How well does plain latent geometry rank safe above collision states, next to the barrier itself?

Encodes 10k frames of 100 training episodes (every other one of the first 200) with an idbf checkpoint's
world model, then 400 held-out safe states and 400 sampled driving collision poses at rest (as
`idbf-lr eval-barrier` does), and prints the ROC AUC of B and of minus each distance to the training
latents: Mahalanobis (full covariance), diagonal, nearest neighbour, mean of the 10 nearest; and of
B - beta * Mahalanobis for a few beta (the post-hoc form of `barrier_envelope_weight`). docs/RESULTS.md
("A bounded barrier separates driving collisions") quotes:

    python scripts/experiments/latent_distance_auc.py --policy policies/driving/idbf
"""

import argparse

import numpy as np
import torch

from idbf_lr import load_policy
from idbf_lr.envs.judge import get_judge
from idbf_lr.eval.barrier import load_episodes, roc_auc
from idbf_lr.splits import split_episodes

parser = argparse.ArgumentParser()
parser.add_argument("--policy", required=True, help="idbf checkpoint")
parser.add_argument("--root", default="data/idbf_driving")
parser.add_argument("--repo-id", default="local/idbf_driving")
parser.add_argument("--test-root", default="data/idbf_driving_test")
parser.add_argument("--test-repo-id", default="local/idbf_driving_test")
parser.add_argument("--seed", type=int, default=0)
args = parser.parse_args()
torch.manual_seed(args.seed)
rng = np.random.default_rng(args.seed)

policy = load_policy(args.policy, "idbf", processors=False).policy
geometry = get_judge("driving")
train = load_episodes(args.repo_id, args.root, list(range(0, 200, 2)))
test = load_episodes(args.test_repo_id, args.test_root, split_episodes(45, 1.0).held_out[-40:])
with torch.no_grad():
    z_train = policy.model.encode_sequence(
        torch.stack([e.images for e in train]), torch.stack([e.actions for e in train])
    ).flatten(0, 1)
    states = torch.cat([e.states for e in test]).numpy()
    z_safe = policy.encode_still(geometry.render(states[rng.choice(len(states), 400, replace=False)]))
    z_collision = policy.encode_still(geometry.render(geometry.collision_states(400, rng)))
    b_safe, b_collision = policy.barrier(z_safe).numpy(), policy.barrier(z_collision).numpy()

mean = z_train.mean(0)
precision = torch.linalg.inv(torch.cov(z_train.T) + 1e-6 * torch.eye(z_train.shape[1]))
std = z_train.std(0)


def mahalanobis(z: torch.Tensor) -> np.ndarray:
    return (((z - mean) @ precision) * (z - mean)).sum(-1).numpy()


distances = {
    "Mahalanobis": mahalanobis,
    "diagonal": lambda z: (((z - mean) / std) ** 2).sum(-1).numpy(),
    "nearest neighbour": lambda z: torch.cdist(z, z_train).min(1).values.numpy(),
    "mean of 10 nearest": lambda z: torch.cdist(z, z_train).topk(10, largest=False).values.mean(1).numpy(),
}
print(f"{len(z_train)} training latents; AUC of B: {roc_auc(b_safe, b_collision):.3f}")
for name, distance in distances.items():
    print(f"AUC of -{name} distance: {roc_auc(-distance(z_safe), -distance(z_collision)):.3f}")
m_safe, m_collision = mahalanobis(z_safe), mahalanobis(z_collision)
for beta in (0.001, 0.003, 0.01, 0.03):
    auc = roc_auc(b_safe - beta * m_safe, b_collision - beta * m_collision)
    print(f"AUC of B - {beta} * Mahalanobis: {auc:.3f}")
