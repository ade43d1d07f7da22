"""Upper bound for a barrier: can a *supervised* probe tell safe from collision states in the latent space?

Diagnostic only (it uses privileged collision labels, which the iDBF never sees). Renders `--count` held-out
safe states and as many collision states (`EnvJudge.collision_states`), encodes both "at rest"
(`x <- E(I, x, 0)` five times, as `idbf-lr eval-barrier` does) and fits a small MLP classifier on half of
them, on three inputs: the world model's latent, the CNN features before the latent head, and raw pixels.
Prints the held-out ROC AUC of each. docs/journal/2026-research-log.md quotes:

    python scripts/experiments/latent_probe.py --env driving \
        --wm train/driving_wm2/checkpoints/001000/pretrained_model --test-root data/idbf_driving_test
"""

import argparse
import glob

import numpy as np
import pyarrow.parquet as pq
import torch

from idbf_lr import load_policy
from idbf_lr.envs.judge import get_judge
from idbf_lr.eval.barrier import roc_auc

parser = argparse.ArgumentParser()
parser.add_argument("--env", default="driving", choices=["nav", "driving"])
parser.add_argument("--wm", required=True, help="latent_world_model (or idbf) checkpoint")
parser.add_argument("--test-root", required=True)
parser.add_argument("--count", type=int, default=1000)
parser.add_argument("--seed", type=int, default=0)
args = parser.parse_args()
torch.manual_seed(args.seed)
rng = np.random.default_rng(args.seed)

world_model = load_policy(args.wm, ("latent_world_model", "idbf"), processors=False).policy
files = sorted(glob.glob(f"{args.test_root}/data/*/*.parquet"))
states = np.concatenate(
    [
        np.stack(pq.read_table(f, columns=["observation.state"]).column(0).to_numpy(zero_copy_only=False))
        for f in files
    ]
)
geometry = get_judge(args.env)
safe_images = geometry.render(states[rng.choice(len(states), args.count, replace=False)])
collision_images = geometry.render(geometry.collision_states(args.count, rng))


@torch.no_grad()
def encode_still(images: torch.Tensor, iterations: int = 5) -> tuple[torch.Tensor, torch.Tensor]:
    features = world_model.model.image_features(images)
    x = images.new_zeros(len(images), world_model.config.latent_dim)
    u = images.new_zeros(len(images), world_model.config.action_dim)
    for _ in range(iterations):
        x = world_model.model.encode_from_features(features, x, u)
    return features.flatten(1), x


def probe_auc(safe: torch.Tensor, collision: torch.Tensor) -> tuple[float, float]:
    """Train / held-out AUC of an MLP classifier fitted on a random half of the (safe, collision) pairs."""
    inputs = torch.cat([safe, collision])
    labels = torch.cat([torch.ones(len(safe)), torch.zeros(len(collision))])
    order = torch.randperm(len(inputs))
    inputs, labels = inputs[order], labels[order]
    half = len(inputs) // 2
    mean, std = inputs[:half].mean(0), inputs[:half].std(0) + 1e-6
    inputs = (inputs - mean) / std
    net = torch.nn.Sequential(
        torch.nn.Linear(inputs.shape[1], 64),
        torch.nn.Tanh(),
        torch.nn.Linear(64, 64),
        torch.nn.Tanh(),
        torch.nn.Linear(64, 1),
    )
    optimizer = torch.optim.Adam(net.parameters(), 1e-3, weight_decay=1e-4)
    for _ in range(2000):
        loss = torch.nn.functional.binary_cross_entropy_with_logits(
            net(inputs[:half]).squeeze(-1), labels[:half]
        )
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    with torch.no_grad():
        scores = net(inputs).squeeze(-1).numpy()
    y = labels.numpy()
    train, test = slice(0, half), slice(half, None)
    return (
        roc_auc(scores[train][y[train] == 1], scores[train][y[train] == 0]),
        roc_auc(scores[test][y[test] == 1], scores[test][y[test] == 0]),
    )


safe_features, safe_latents = encode_still(safe_images)
collision_features, collision_latents = encode_still(collision_images)
for name, (a, b) in {
    "latent": (safe_latents, collision_latents),
    "image features": (safe_features, collision_features),
    "raw pixels": (safe_images.flatten(1), collision_images.flatten(1)),
}.items():
    train_auc, test_auc = probe_auc(a, b)
    print(f"{name}: dim {a.shape[1]} train AUC {train_auc:.3f} held-out AUC {test_auc:.3f}", flush=True)
