"""The ``idbf-lr`` command: a thin layer over library functions that the tests call directly.

Subcommands: ``collect``, ``push``, ``pull``, ``info``, ``bench``. Every failure a user can fix ends
in one line on stderr (``idbf-lr: error: ...``) and exit status 2.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
from pathlib import Path

from idbf_lr.envs.configs import ENV_SPECS


def _sigterm_as_interrupt(signum, frame):
    raise KeyboardInterrupt


def _cmd_collect(args: argparse.Namespace) -> None:
    from idbf_lr.data.collect import CollectionConfig, collect_dataset
    from idbf_lr.envs.configs import get_env_spec

    spec = get_env_spec(args.env)
    config = CollectionConfig(
        env=args.env,
        episodes=args.episodes if args.episodes is not None else spec.demo_episodes,
        episode_length=args.episode_length if args.episode_length is not None else spec.demo_episode_steps,
        seed=args.seed,
        videos=args.videos,
        shard_size=args.shard_size,
    )
    repo_id = args.repo_id or f"local/idbf_{args.env}"
    root = Path(args.root) if args.root else Path("data") / repo_id.replace("/", "__")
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


def dataset_summary(root: str | Path) -> dict:
    """Episodes, frames, fps, features and collection settings of the LeRobotDataset at ``root``."""
    root = Path(root)
    info_path = root / "meta" / "info.json"
    if not info_path.exists():
        raise ValueError(f"{root} is not a LeRobotDataset (no meta/info.json)")
    info = json.loads(info_path.read_text())
    collection = root / "meta" / "idbf_collection.json"
    return {
        "root": str(root),
        "codebase_version": info.get("codebase_version"),
        "episodes": info["total_episodes"],
        "frames": info["total_frames"],
        "fps": info["fps"],
        "features": {k: {"dtype": v["dtype"], "shape": v["shape"]} for k, v in info["features"].items()},
        "collection": json.loads(collection.read_text()) if collection.exists() else None,
    }


def _cmd_info(args: argparse.Namespace) -> None:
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

    root = pull_dataset(args.repo_id, args.root, revision=args.revision, force=args.force)
    print(json.dumps(dataset_summary(root), indent=2))


def _cmd_bench(args: argparse.Namespace) -> None:
    if args.what == "collect":
        from idbf_lr.bench.collect import benchmark_collection

        results = [
            benchmark_collection(env, args.episodes, args.episode_length, args.workers) for env in args.envs
        ]
        print(json.dumps(results, indent=2))


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="idbf-lr", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    envs = sorted(ENV_SPECS)

    collect = sub.add_parser("collect", help="collect safe demonstrations into a LeRobotDataset")
    collect.add_argument("--env", required=True, help=f"one of {envs}")
    collect.add_argument("--episodes", type=int, help="episodes to keep (paper: nav 5000, driving 450)")
    collect.add_argument("--episode-length", type=int, help="steps per episode (paper: 100)")
    collect.add_argument("--repo-id", help="dataset repo id, e.g. me/idbf_nav (default local/idbf_<env>)")
    collect.add_argument("--root", help="dataset folder (default data/<repo id>)")
    collect.add_argument("--seed", type=int, default=0)
    collect.add_argument(
        "--resume", action="store_true", help="continue an interrupted or smaller collection"
    )
    collect.add_argument(
        "--videos",
        action=argparse.BooleanOptionalAction,
        default=False,
        help="store frames as AV1 video (smaller) instead of PNG images",
    )
    collect.add_argument("--workers", type=int, default=1, help="processes collecting shards in parallel")
    collect.add_argument("--shard-size", type=int, default=100, help="episodes per resumable shard")
    collect.set_defaults(func=_cmd_collect)

    info = sub.add_parser("info", help="print episodes, frames, features and fps of a dataset")
    info.add_argument("--root", required=True)
    info.set_defaults(func=_cmd_info)

    push = sub.add_parser("push", help="upload a dataset to the Hugging Face hub")
    push.add_argument("--repo-id", required=True)
    push.add_argument("--root", required=True)
    push.add_argument("--private", action="store_true")
    push.add_argument("--branch")
    push.add_argument("--no-videos", action="store_true", help="skip the videos/ folder")
    push.set_defaults(func=_cmd_push)

    pull = sub.add_parser("pull", help="download a dataset from the Hugging Face hub")
    pull.add_argument("--repo-id", required=True)
    pull.add_argument("--root", required=True, help="new folder to download into")
    pull.add_argument("--revision")
    pull.add_argument("--force", action="store_true", help="replace an existing --root")
    pull.set_defaults(func=_cmd_pull)

    bench = sub.add_parser("bench", help="measure throughput against a baseline in the same run")
    bench.add_argument("what", choices=["collect"])
    bench.add_argument("--envs", nargs="+", default=envs, choices=envs)
    bench.add_argument("--episodes", type=int, default=20)
    bench.add_argument("--episode-length", type=int, default=100)
    bench.add_argument(
        "--workers", type=int, default=2, help="also measure collection with this many workers"
    )
    bench.set_defaults(func=_cmd_bench)
    return parser


def main(argv: list[str] | None = None) -> None:
    parser = build_parser()
    args = parser.parse_args(argv)
    from idbf_lr.data.collect import CollectionError
    from idbf_lr.data.hub import HubError

    try:
        args.func(args)
    except (CollectionError, HubError, ValueError, FileNotFoundError) as error:
        parser.exit(2, f"idbf-lr: error: {str(error).splitlines()[0]}\n")


if __name__ == "__main__":
    main()
