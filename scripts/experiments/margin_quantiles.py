"""The data-calibrated margin at several risk levels: B where the world model's trajectories leave the data
and at the points it cannot bring back, quantile by quantile, and the b0 each level would give.

Used to choose ``idbf_lr.eval.margin.QUANTILE`` on validation rollouts (docs/journal/2026-12-17-margin-
from-the-barriers-horizon.md). Needs no simulator.

    python scripts/experiments/margin_quantiles.py --policy policies/nav/idbf --root data/idbf_nav_test
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from idbf_lr.eval.barrier import load_episodes
from idbf_lr.eval.margin import CALIBRATION_STARTS, MIN_EXITS
from idbf_lr.eval.trust import barrier_figures
from idbf_lr.policies.loading import load_policy

LEVELS = (0.95, 0.97, 0.98, 0.99, 0.995)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--policy", required=True, help="idbf checkpoint folder")
    parser.add_argument("--root", required=True, help="held-out LeRobotDataset root (all of it is used)")
    parser.add_argument("--repo-id", default=None)
    parser.add_argument("--starts", type=int, default=CALIBRATION_STARTS)
    parser.add_argument("--max-episodes", type=int, default=40)
    args = parser.parse_args()

    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    repo_id = args.repo_id or f"local/{args.root.rstrip('/').split('/')[-1]}"
    policy = load_policy(args.policy, "idbf", processors=False).policy.eval()
    meta = LeRobotDatasetMetadata(repo_id, root=args.root)
    held = list(range(meta.total_episodes))[-args.max_episodes :]
    episodes = load_episodes(repo_id, args.root, held, policy.config.image_key, policy.config.state_key)
    figures = barrier_figures(policy, episodes, max_starts=args.starts)

    exits = figures["b_exit_values"]
    doomed = figures["b_doomed_values"]
    share = figures["doomed_trajectories"] / max(1, len(exits))
    median = float(np.median(figures["b_data_values"]))
    rows = []
    for level in LEVELS:
        exit_b = float(np.quantile(exits, level))
        doomed_b = float(np.quantile(doomed, level)) if len(doomed) and share >= 1 - level else None
        b0 = max(0.0, min(median, exit_b if doomed_b is None else max(exit_b, doomed_b)))
        rows.append({"quantile": level, "exit_b": exit_b, "doomed_b": doomed_b, "b0": b0})
    print(
        json.dumps(
            {
                "policy": args.policy,
                "exits_within_horizon": len(exits),
                "enough_exits": len(exits) >= MIN_EXITS,
                "doomed_points": len(doomed),
                "doomed_share": share,
                "data_median_b": median,
                "separation_auc": figures["separation_auc"],
                "levels": rows,
            },
            indent=1,
        )
    )


if __name__ == "__main__":
    main()
