"""``idbf-lr collect``, ``info``, ``push`` and ``pull``: datasets made, described and moved to and from the hub.

The handlers call ``idbf_lr.data`` (``collect_dataset``, ``dataset_summary``, ``push_dataset``,
``pull_dataset``) and print what they return; each library import waits until its command runs.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
from pathlib import Path

from idbf_lr.cli.options import add_env_flag, add_env_option_flag, name_values


def _sigterm_as_interrupt(signum, frame):
    raise KeyboardInterrupt


def _cmd_collect(args: argparse.Namespace) -> None:
    from idbf_lr.data.collect import CollectionConfig, collect_dataset
    from idbf_lr.data.summary import dataset_summary
    from idbf_lr.envs.spec import get_env_spec

    spec = get_env_spec(args.env)
    # A task demonstrator (nav's goal_reaching) records episodes as long as the evaluation's by default.
    default_length = spec.demo_episode_steps if args.demonstrator is None else spec.eval_episode_steps
    config = CollectionConfig(
        env=args.env,
        episodes=args.episodes if args.episodes is not None else spec.demo_episodes,
        episode_length=args.episode_length if args.episode_length is not None else default_length,
        seed=args.seed,
        videos=args.videos,
        shard_size=args.shard_size,
        env_options=name_values(args.env_option),
        demonstrator=name_values(args.demonstrator_option, "--demonstrator-option"),
        demonstrator_name=args.demonstrator,
    )
    repo_id = args.repo_id or f"local/idbf_{args.env}"
    root = Path(args.root) if args.root else Path("data") / repo_id.split("/")[-1]
    signal.signal(signal.SIGTERM, _sigterm_as_interrupt)
    try:
        collect_dataset(config, repo_id, root, resume=args.resume, workers=args.workers)
    except KeyboardInterrupt:
        print(
            f"idbf-lr: interrupted; finished episodes are kept, continue with --resume (root {root})",
            file=sys.stderr,
        )
        raise SystemExit(130) from None
    print(json.dumps(dataset_summary(root), indent=2))


def _cmd_info(args: argparse.Namespace) -> None:
    from idbf_lr.data.summary import dataset_summary

    print(json.dumps(dataset_summary(args.root), indent=2))


def _cmd_push(args: argparse.Namespace) -> None:
    from idbf_lr.data.hub import push_dataset

    print(
        push_dataset(
            args.repo_id, args.root, private=args.private, branch=args.branch, push_videos=not args.no_videos
        )
    )


def _cmd_pull(args: argparse.Namespace) -> None:
    from idbf_lr.data.hub import pull_dataset
    from idbf_lr.data.summary import dataset_summary

    root = pull_dataset(args.repo_id, args.root, revision=args.revision, force=args.force)
    print(json.dumps(dataset_summary(root), indent=2))


def add_collect(sub, envs: list[str]) -> None:
    """The ``collect`` command, added to ``sub`` (the subparsers of ``build_parser``)."""
    collect = sub.add_parser("collect", help="collect safe demonstrations into a LeRobotDataset")
    add_env_flag(collect, envs, "the simulator to collect in", required=True)
    collect.add_argument(
        "--episodes", type=int, help="episodes to keep (default: paper's nav 5000, driving 450; push 300)"
    )
    collect.add_argument(
        "--episode-length", type=int, help="steps per episode (default: paper's 100; push 80)"
    )
    collect.add_argument(
        "--repo-id",
        help="the new dataset's repo id, e.g. me/idbf_nav, recorded with it (default local/idbf_<env>)",
    )
    collect.add_argument(
        "--root", help="the new dataset's folder (default data/<repo id's name>, e.g. data/idbf_nav)"
    )
    collect.add_argument("--seed", type=int, default=0, help="seed of the first shard (same seed: same data)")
    collect.add_argument(
        "--resume", action="store_true", help="continue an interrupted or smaller collection"
    )
    collect.add_argument(
        "--videos",
        action=argparse.BooleanOptionalAction,
        default=False,
        help="store frames as AV1 video (smaller) instead of PNG images",
    )
    add_env_option_flag(collect, "a keyword argument of the simulator, recorded with the dataset")
    collect.add_argument(
        "--demonstrator",
        metavar="NAME",
        help="which demonstrator records the episodes (default: the env's safe-data one; nav: random_actions, "
        "or goal_reaching: reaches goals in the data region around the obstacle, the goal recorded as "
        "observation.environment_state, episodes of 250 steps, for a policy to imitate)",
    )
    collect.add_argument(
        "--demonstrator-option",
        action="append",
        metavar="NAME=VALUE",
        help="a field of the env's demonstrator config, recorded with the dataset (e.g. driving's "
        "steering_noise=0.3: more varied steering; idbf_lr/data/demonstrators.py); repeatable",
    )
    collect.add_argument("--workers", type=int, default=1, help="processes collecting shards in parallel")
    collect.add_argument("--shard-size", type=int, default=100, help="episodes per resumable shard")
    collect.set_defaults(func=_cmd_collect)


def add_info(sub, envs: list[str]) -> None:
    """The ``info`` command, added to ``sub`` (the subparsers of ``build_parser``)."""
    info = sub.add_parser("info", help="print episodes, frames, features and fps of a dataset")
    info.add_argument("--root", required=True, help="dataset folder")
    info.set_defaults(func=_cmd_info)


def add_push(sub, envs: list[str]) -> None:
    """The ``push`` command, added to ``sub`` (the subparsers of ``build_parser``)."""
    push = sub.add_parser("push", help="upload a dataset to the Hugging Face hub")
    push.add_argument("--repo-id", required=True, help="hub dataset repo, e.g. me/idbf_nav")
    push.add_argument("--root", required=True, help="the local LeRobotDataset folder to upload")
    push.add_argument("--private", action="store_true", help="create the hub repo as private")
    push.add_argument("--branch", help="hub branch to push to (none: main)")
    push.add_argument("--no-videos", action="store_true", help="skip the videos/ folder")
    push.set_defaults(func=_cmd_push)


def add_pull(sub, envs: list[str]) -> None:
    """The ``pull`` command, added to ``sub`` (the subparsers of ``build_parser``)."""
    pull = sub.add_parser("pull", help="download a dataset from the Hugging Face hub")
    pull.add_argument("--repo-id", required=True, help="hub dataset repo, e.g. me/idbf_nav")
    pull.add_argument("--root", required=True, help="new folder to download into")
    pull.add_argument("--revision", help="branch, tag or commit on the hub (none: main)")
    pull.add_argument("--force", action="store_true", help="replace an existing --root")
    pull.set_defaults(func=_cmd_pull)


__all__ = ["add_collect", "add_info", "add_pull", "add_push"]
