"""``idbf-lr train``: LeRobot's trainer with one stage of an env's recipes (``idbf_lr/recipes.py``).

The handler calls ``idbf_lr.train`` (``lerobot_train_argv``, ``run_lerobot_train``) once the command runs,
then the trust report of the checkpoint it wrote (``idbf-lr check``): printed, saved beside it, and a
failed report exits with status 1 unless ``--allow-failed-check``.

Under ``torchrun`` / ``accelerate launch`` every process runs the handler; only the main process (global
rank 0, the one LeRobot's trainer saves checkpoints from) prints the recipe's notes and writes the trust
report; the others return once training ends (docs/training.md).
"""

from __future__ import annotations

import argparse
from pathlib import Path


def _cmd_train(args: argparse.Namespace) -> None:
    from idbf_lr.train import (
        default_repo_id,
        is_main_process,
        lerobot_train_argv,
        run_lerobot_train,
        train_recipe,
    )

    name = args.env or Path(args.root).name  # a dataset of your own: named by its folder
    repo_id = args.repo_id or default_repo_id(args.env, args.policy, args.stage, args.root)
    output_dir = args.output_dir or f"outputs/train/{name}_{args.stage or args.policy}"
    extra = [a for a in args.lerobot_args if a != "--"]
    stage = train_recipe(args.env, args.policy, repo_id, args.root, args.image_key, args.stage)
    if is_main_process():  # what a recipe built from the dataset saw and chose, printed once
        for line in stage.notes:
            print(f"# recipe: {line}")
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
        stage_recipe=stage,
    )
    if args.print_only:
        print(
            "lerobot-train "
            + " ".join(a if "episodes=" not in a else "--dataset.episodes=[...]" for a in argv)
        )
        return
    run_lerobot_train(argv, frame_cache=args.frame_cache, frame_cache_dir=args.frame_cache_dir)
    # Several processes: the checkpoint is the main process's, and so is its one trust report.
    if args.check and is_main_process():
        _check_stage(args, repo_id, output_dir)


def _check_stage(args: argparse.Namespace, repo_id: str, output_dir: str) -> None:
    """The trust report of the stage's last checkpoint: on ``--check-root`` (all of it), else on the last
    10 % of the training dataset's episodes (held out with ``--hold-out``, else seen in training)."""
    from idbf_lr.cli.check import run_check

    checkpoint = Path(output_dir) / "checkpoints" / "last" / "pretrained_model"
    if not (checkpoint / "config.json").is_file():
        raise FileNotFoundError(f"training wrote no checkpoint at {checkpoint}: nothing to check")
    # A BC density's baseline is a Gaussian fit to training actions: it is checked on the training dataset.
    if args.check_root and args.policy != "bc_density":
        root, check_repo, fraction = args.check_root, args.check_repo_id, 1.0
        where = f"the test set {root}"
    else:
        root, check_repo, fraction = args.root, repo_id, 0.1
        where = "the last 10 % of the episodes, " + ("held out" if args.hold_out else "which training saw")
    print(f"checking {checkpoint} on {where} (idbf-lr check)")
    run_check(str(checkpoint), root, check_repo, fraction, save=True, allow_failed=args.allow_failed_check)


def add_train(sub, envs: list[str]) -> None:
    """The ``train`` command, added to ``sub`` (the subparsers of ``build_parser``)."""
    train = sub.add_parser(
        "train",
        help="train one stage of a recipe with LeRobot's trainer (extra lerobot flags after --)",
    )
    train.add_argument(
        "--env",
        help=f"one of {envs} (the shipped recipes); leave out for a dataset of your own: camera, image size, "
        "action box, latent size and steps then come from its metadata and stats, pooling and encoder from "
        "a survey of its frames",
    )
    train.add_argument("--policy", required=True, help="bc_density, latent_world_model or idbf")
    train.add_argument(
        "--stage",
        help="the recipe stage to train (idbf_lr/recipes.py; default the policy type's first); without --env: "
        "bc, wm_1, wm_2 (fine-tunes wm_1: --init-from its checkpoint) or idbf",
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
    train.add_argument(
        "--check",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="after training, the trust report of the checkpoint (idbf-lr check), saved beside it; a failed "
        "report exits with status 1 (--no-check: skip it)",
    )
    train.add_argument(
        "--check-root", help="a held-out test set to check on (default: the training dataset's last 10 %%)"
    )
    train.add_argument("--check-repo-id", help="its repo id (default: local/<check root folder name>)")
    train.add_argument(
        "--allow-failed-check",
        action="store_true",
        help="exit 0 when the trust report fails (it still prints FAILED and is saved)",
    )
    train.add_argument("--print-only", action="store_true", help="print the lerobot-train command and stop")
    train.add_argument("lerobot_args", nargs=argparse.REMAINDER, help="flags passed on to lerobot-train")
    train.set_defaults(func=_cmd_train)


__all__ = ["add_train"]
