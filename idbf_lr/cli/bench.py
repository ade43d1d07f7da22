"""``idbf-lr bench``: throughput against a baseline in the same run (collection, filter, training, CLI).

The handler calls ``idbf_lr.bench`` once the command runs and prints its JSON.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
from pathlib import Path

from idbf_lr.cli.options import ModeRule, deprecated_alias, mode_rules


def _cmd_bench(args: argparse.Namespace) -> None:
    all_envs = args.all_envs
    if args.what == "collect":
        from idbf_lr.bench.collect import benchmark_collection

        results = [
            benchmark_collection(env, args.episodes, args.episode_length, args.workers)
            for env in args.envs or all_envs
        ]
        print(json.dumps(results, indent=2))
    elif args.what == "train":
        from idbf_lr.bench.train import benchmark_recipes
        from idbf_lr.data.collect import dataset_repo_id

        env = args.envs[0] if args.envs and len(args.envs) == 1 else "nav"
        if not args.root or not (Path(args.root) / "meta" / "info.json").is_file():
            raise FileNotFoundError(f"bench train needs --root with a LeRobot dataset (got {args.root})")
        repo_id = args.repo_id or dataset_repo_id(args.root)
        with contextlib.redirect_stdout(sys.stderr):  # LeRobot's loaders print; stdout stays pure JSON
            results = benchmark_recipes(env, repo_id, args.root, args.steps)
        print(json.dumps(results, indent=2))
    elif args.what == "cli":
        from idbf_lr.bench.cli import benchmark_cli

        print(json.dumps(benchmark_cli(), indent=2))
    elif args.what == "filter":
        from idbf_lr.bench.filter import benchmark_filter
        from idbf_lr.policies.shipped import SHIPPED_POLICIES, shipped_checkpoint

        if args.envs is not None:
            envs = args.envs
        elif args.idbf:
            envs = ["nav"]
        else:  # every env with a shipped idbf checkpoint
            envs = [
                env for env in args.all_envs if (SHIPPED_POLICIES / env / "idbf" / "config.json").exists()
            ]
        if args.idbf and len(envs) != 1:
            raise ValueError(f"bench filter --idbf times one checkpoint: give one --envs (got {envs})")
        results = []
        for env in envs:
            path = args.idbf or shipped_checkpoint(env, "idbf")
            with contextlib.redirect_stdout(sys.stderr):  # LeRobot's loaders print; stdout stays pure JSON
                results.append(benchmark_filter(str(path), env, steps=args.steps))
        print(json.dumps(results, indent=2))


def add_bench(sub, envs: list[str]) -> None:
    """The ``bench`` command, added to ``sub`` (the subparsers of ``build_parser``)."""
    bench = sub.add_parser("bench", help="measure throughput against a baseline in the same run")
    bench.add_argument("what", choices=["cli", "collect", "filter", "train"], help="what to time")
    bench.add_argument("--root", help="train bench: dataset folder")
    bench.add_argument(
        "--repo-id", help="train bench: dataset repo id (default: the one the dataset records)"
    )
    bench.add_argument("--idbf", help="filter bench: idbf checkpoint (default: the shipped one)")
    deprecated_alias(bench, "--policy", "--idbf", "idbf")
    bench.add_argument(
        "--steps", type=int, default=300, help="filter bench: single-env steps to time (each variant)"
    )
    bench.add_argument(
        "--envs",
        nargs="+",
        choices=envs,
        help="envs to time (default: all; filter: every env with a shipped idbf, nav with --idbf)",
    )
    bench.add_argument("--episodes", type=int, default=20, help="collect bench: episodes per run")
    bench.add_argument("--episode-length", type=int, default=100, help="collect bench: steps per episode")
    bench.add_argument(
        "--workers", type=int, default=2, help="also measure collection with this many workers"
    )
    mode_rules(
        bench,
        ModeRule(lambda a: a.what != "filter", "bench cli / collect / train", ("--idbf",)),
        ModeRule(lambda a: a.what != "train", "bench cli / collect / filter", ("--root", "--repo-id")),
        ModeRule(
            lambda a: a.what != "collect",
            "bench cli / filter / train",
            ("--episodes", "--episode-length", "--workers"),
        ),
    )
    bench.set_defaults(func=_cmd_bench, all_envs=list(envs))


__all__ = ["add_bench"]
