"""Which driving collision states does a barrier miss? AUC of B split by how the car touches the wall.

Renders 400 held-out safe states and 400 uniform-heading collision states (`DrivingJudge.collision_states`, the
set `idbf-lr eval-barrier` calls "collision"), encodes them at rest, and splits the collisions by
`DrivingJudge.contact_side`: the change of wall distance when the car moves 0.1 m forward, front (< -0.02 m:
facing the wall), side (within +-0.02 m: parallel to it) and rear (> 0.02 m: facing away). docs/journal/2026-research-log.md quotes:

    python scripts/experiments/driving_collision_breakdown.py --policy policies/driving/idbf \
        --root data/idbf_driving_test --repo-id local/idbf_driving_test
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
parser.add_argument("--root", required=True)
parser.add_argument("--repo-id", required=True)
parser.add_argument("--episodes", type=int, default=45, help="episodes in the dataset at --root")
parser.add_argument("--seed", type=int, default=0)
parser.add_argument(
    "--save-grid", help="PNG: the 8 highest-B rear contacts, the 8 lowest-B ones, then 8 safe images (rows)"
)
args = parser.parse_args()
torch.manual_seed(args.seed)
rng = np.random.default_rng(args.seed)

policy = load_policy(args.policy, "idbf", processors=False).policy
geometry = get_judge("driving")
episodes = load_episodes(args.repo_id, args.root, split_episodes(args.episodes, 1.0).held_out[-40:])
states = torch.cat([e.states for e in episodes]).numpy()
collisions = geometry.collision_states(400, rng)
with torch.no_grad():
    safe_states = states[rng.choice(len(states), 400, replace=False)]
    safe_images, collision_images = geometry.render(safe_states), geometry.render(collisions)
    b_safe = policy.barrier(policy.encode_still(safe_images)).numpy()
    b_collision = policy.barrier(policy.encode_still(collision_images)).numpy()


side = geometry.contact_side(collisions)
groups = {
    "all": np.ones(len(side), dtype=bool),
    "front (facing the wall)": side == "front",
    "side (parallel to it)": side == "side",
    "rear (facing away)": side == "rear",
}
for name, mask in groups.items():
    if not mask.any():
        continue
    print(
        f"{name}: n={mask.sum()} AUC {roc_auc(b_safe, b_collision[mask]):.3f} B<0 {(b_collision[mask] < 0).mean():.2f}"
    )

if args.save_grid:
    from PIL import Image

    rear = np.flatnonzero(groups["rear (facing away)"])
    order = rear[np.argsort(-b_collision[rear])]
    k = min(8, len(order))
    rows = [collision_images[order[:k]], collision_images[order[-k:]], safe_images[:k]]
    grid = np.concatenate(
        [np.concatenate(list(row.permute(0, 2, 3, 1).mul(255).byte().numpy()), axis=1) for row in rows]
    )
    Image.fromarray(grid).resize((2 * grid.shape[1], 2 * grid.shape[0]), Image.NEAREST).save(args.save_grid)
    print(f"highest-B rear contacts {np.round(b_collision[order[:8]], 3).tolist()} -> {args.save_grid}")
