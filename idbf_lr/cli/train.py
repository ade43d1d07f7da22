"""``idbf-lr train``: LeRobot's trainer with one stage of an env's recipes (``idbf_lr/recipes.py``).

The handler calls ``idbf_lr.train`` (``lerobot_train_argv``, ``run_lerobot_train``) once the command runs.
"""

from __future__ import annotations

import argparse
from pathlib import Path


def _cmd_train(args: argparse.Namespace) -> None:
    from idbf_lr.train import default_repo_id, lerobot_train_argv, run_lerobot_train

    name = args.env or Path(args.root).name  # a dataset of your own: named by its folder
    repo_id = args.repo_id or default_repo_id(args.env, args.policy, args.stage, args.root)
    output_dir = args.output_dir or f"outputs/train/{name}_{args.stage or args.policy}"
    extra = [a for a in args.lerobot_args if a != "--"]
    argv = lerobot_train_argv(
        args.env,
        args.policy,
        repo_id,
        args.root,
        output_dir,
        extra,
        hold_out=args.hold_out,
        init_from=args.init_from,
        frame_cache=args.frame_cache,
        image_key=args.image_key,
        stage=args.stage,
        bc_density=args.bc_density,
    )
    if args.print_only:
        print(
            "lerobot-train "
            + " ".join(a if "episodes=" not in a else "--dataset.episodes=[...]" for a in argv)
        )
        return
    run_lerobot_train(argv, frame_cache=args.frame_cache, frame_cache_dir=args.frame_cache_dir)


def add_train(sub, envs: list[str]) -> None:
    """The ``train`` command, added to ``sub`` (the subparsers of ``build_parser``)."""
    train = sub.add_parser(
        "train",
        help="train one stage of a recipe with LeRobot's trainer (extra lerobot flags after --)",
    )
    train.add_argument(
        "--env",
        help=f"one of {envs} (the shipped recipes); leave out for a dataset of your own: camera, image size "
        "and action box then come from its metadata and stats",
    )
    train.add_argument("--policy", required=True, help="bc_density, latent_world_model or idbf")
    train.add_argument(
        "--stage",
        help="with --env: the recipe stage to train (idbf_lr/recipes.py; default the policy type's first)",
    )
    train.add_argument("--root", required=True, help="dataset folder")
    train.add_argument(
        "--image-key", help="without --env: the camera to learn from (default: the dataset's only one)"
    )
    train.add_argument(
        "--repo-id", help="dataset repo id (default the recipe's collection, or local/<root folder name>)"
    )
    train.add_argument(
        "--output-dir",
        help="lerobot output dir (default outputs/train/<env or root folder name>_<stage or policy>)",
    )
    train.add_argument(
        "--hold-out",
        action="store_true",
        help="leave the last 10 %% of episodes out (slow in LeRobot 0.4.4; prefer a test set "
        "collected with another --seed)",
    )
    train.add_argument(
        "--init-from",
        help="the checkpoint the stage starts from: one of the same policy type is continued (keeps its "
        "architecture; a fine-tuning stage's changes are applied), a latent_world_model is the world model "
        "an idbf trains B on",
    )
    train.add_argument("--bc-density", help="idbf: the bc_density checkpoint the contrastive sampler reads")
    train.add_argument(
        "--frame-cache",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="serve training from the dataset's decoded frame store, built once (--no-frame-cache: "
        "plain lerobot-train, decoding PNG/video frames for every sample)",
    )
    train.add_argument(
        "--frame-cache-dir",
        help="where frame stores live (default $IDBF_LR_CACHE/frames or ~/.cache/idbf_lr/frames)",
    )
    train.add_argument("--print-only", action="store_true", help="print the lerobot-train command and stop")
    train.add_argument("lerobot_args", nargs=argparse.REMAINDER, help="flags passed on to lerobot-train")
    train.set_defaults(func=_cmd_train)


__all__ = ["add_train"]
