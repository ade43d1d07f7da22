"""The imagined closed loop of shipped checkpoints at several margins, for the validation table.

    python scripts/experiments/imagined_loop_validation.py --env nav --root data/idbf_nav_test \
        --repo-id local/idbf_nav_test --b0 0.0 0.05 0.1
"""

from __future__ import annotations

import argparse
import json
import time

from idbf_lr.eval.barrier import load_episodes
from idbf_lr.eval.evaluate import env_filter_config
from idbf_lr.eval.imagined_loop import ImaginedLoopConfig
from idbf_lr.eval.trust import barrier_figures
from idbf_lr.filters.barrier_filter import make_idbf_filter
from idbf_lr.policies.loading import load_policy


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", required=True)
    parser.add_argument("--idbf", default=None)
    parser.add_argument("--root", required=True)
    parser.add_argument("--repo-id", required=True)
    parser.add_argument("--b0", type=float, nargs="+", required=True)
    parser.add_argument("--starts", type=int, default=64)
    parser.add_argument("--lookaheads", type=int, default=4)
    parser.add_argument("--episodes", type=int, default=40)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    path = args.idbf or f"policies/{args.env}/idbf"
    policy = load_policy(path, ("idbf",), processors=False).policy.eval()
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    total = LeRobotDatasetMetadata(args.repo_id, root=args.root).total_episodes
    held = list(range(total))[-args.episodes :]
    episodes = load_episodes(args.repo_id, args.root, held, policy.config.image_key, policy.config.state_key)
    loop = ImaginedLoopConfig(starts=args.starts, lookaheads=args.lookaheads, seed=args.seed)
    for b0 in args.b0:
        tic = time.time()

        def make_filter(b0=b0):
            return make_idbf_filter(policy, env_filter_config(args.env, b0=b0))

        figures = barrier_figures(
            policy, episodes, seed=args.seed, max_starts=500, make_filter=make_filter, loop_config=loop
        )
        imagined = figures["imagined_loop"]
        line = {
            "env": args.env,
            "b0": b0,
            "seconds": round(time.time() - tic, 1),
            "trusted": imagined["trusted_imagination"],
        }
        for name in ("latent", "decoded"):
            part = imagined[name]
            line[name] = {
                k: round(part[k], 3)
                for k in (
                    "replay_exit_rate",
                    "exit_rate_unfiltered",
                    "exit_rate_filtered",
                    "worst_exit_rate_filtered",
                )
            }
            line[name]["worst"] = part["worst_reference"]
        print(json.dumps(line), flush=True)


if __name__ == "__main__":
    main()
