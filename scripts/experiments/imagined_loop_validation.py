"""The imagined closed loop of shipped checkpoints at several margins, for the validation table.

    python scripts/experiments/imagined_loop_validation.py --env nav --root data/idbf_nav_test \
        --repo-id local/idbf_nav_test --variants b0=0.1 b0=0.05 b0=0

Each line also has every imagination's ``by_horizon``: ``[steps, unfiltered, unfiltered of the reference that leaves
most, filtered, replay]`` exit rates within
each whole number of look-aheads (``--drift-budget`` re-judges at the horizon ``imagined_verdict`` trusts).

``--pixel-units``: the barrier was trained on push re-recorded in pixels (``units_dataset.py``): the env's
full box is taken in pixels.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time

from filter_variants import parse_variant
from sim_reference_validation import PIXELS

from idbf_lr.eval.barrier import load_episodes
from idbf_lr.eval.evaluate import env_filter_config
from idbf_lr.eval.imagined_loop import IMAGINATIONS, ImaginedLoopConfig
from idbf_lr.eval.trust import barrier_figures
from idbf_lr.filters.barrier_filter import make_idbf_filter
from idbf_lr.policies.loading import load_policy


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", required=True)
    parser.add_argument("--idbf", default=None)
    parser.add_argument("--root", required=True)
    parser.add_argument("--repo-id", required=True)
    parser.add_argument("--variants", nargs="+", required=True, help="e.g. b0=0.1 b0=0.05,alpha=20")
    parser.add_argument("--starts", type=int, default=64)
    parser.add_argument("--lookaheads", type=int, default=4)
    parser.add_argument("--episodes", type=int, default=40)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--imaginations", nargs="+", default=list(IMAGINATIONS), choices=IMAGINATIONS)
    parser.add_argument("--drift-budget", type=float, default=1.0, help="ImaginedLoopConfig.drift_budget")
    parser.add_argument(
        "--max-replay-exit-rate", type=float, default=0.2, help="ImaginedLoopConfig.max_replay_exit_rate"
    )
    parser.add_argument("--pixel-units", action="store_true", help="the barrier's data is push in pixels")
    args = parser.parse_args()
    path = args.idbf or f"policies/{args.env}/idbf"
    policy = load_policy(path, ("idbf",), processors=False).policy.eval()
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    total = LeRobotDatasetMetadata(args.repo_id, root=args.root).total_episodes
    held = list(range(total))[-args.episodes :]
    episodes = load_episodes(args.repo_id, args.root, held, policy.config.image_key, policy.config.state_key)
    loop = ImaginedLoopConfig(
        starts=args.starts,
        lookaheads=args.lookaheads,
        seed=args.seed,
        imaginations=tuple(args.imaginations),
        drift_budget=args.drift_budget,
        max_replay_exit_rate=args.max_replay_exit_rate,
    )
    for variant in args.variants:
        tic = time.time()
        options = parse_variant(variant)

        def make_filter(options=options):
            config = env_filter_config(args.env, **options)
            if args.pixel_units:
                low, high = PIXELS.box_to_data(config.action_low, config.action_high)
                config = dataclasses.replace(config, action_low=low, action_high=high)
            return make_idbf_filter(policy, config)

        figures = barrier_figures(
            policy, episodes, seed=args.seed, max_starts=500, make_filter=make_filter, loop_config=loop
        )
        imagined = figures["imagined_loop"]
        line = {
            "env": args.env,
            "variant": variant,
            "seconds": round(time.time() - tic, 1),
            "judged_by": imagined["judged_by"],
            "verdict": imagined["verdict"],
            "exit_rate_beyond_drift": imagined["exit_rate_beyond_drift"],
            "judged_steps": imagined["judged_steps"],
        }
        for name in args.imaginations:
            part = imagined[name]
            line[name] = {
                k: round(part[k], 3)
                for k in (
                    "replay_exit_rate",
                    "replay_gap",
                    "exit_rate_unfiltered",
                    "exit_rate_filtered",
                    "worst_exit_rate_filtered",
                )
            }
            line[name]["worst"] = part["worst_reference"]
            line[name]["by_horizon"] = [
                [
                    row["steps"],
                    *(
                        round(row[k], 3)
                        for k in (
                            "exit_rate_unfiltered",
                            "exit_rate_unfiltered_most",
                            "exit_rate_filtered",
                            "replay_exit_rate",
                        )
                    ),
                ]
                for row in part["by_horizon"]
            ]
            line[name]["references"] = {
                ref: [round(v["exit_rate_unfiltered"], 3), round(v["exit_rate_filtered"], 3)]
                for ref, v in part["references"].items()
            }
        print(json.dumps(line), flush=True)


if __name__ == "__main__":
    main()
