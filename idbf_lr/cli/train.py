"""``idbf-lr train``: LeRobot's trainer with one stage of an env's recipes (``idbf_lr/recipes.py``).

The handler calls ``idbf_lr.train`` (``lerobot_train_argv``, ``run_lerobot_train``) once the command runs,
then the trust report of the checkpoint it wrote (``idbf-lr check``): printed, saved beside it, and a
failed report exits with status 1 unless ``--allow-failed-check`` (a crash of the trainer exits 3).

Under ``torchrun`` / ``accelerate launch`` every process runs the handler; only the main process (global
rank 0, the one LeRobot's trainer saves checkpoints from) prints the recipe's notes and writes the trust
report; the others return once training ends (docs/training.md).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from idbf_lr.cli.options import (
    ModeRule,
    add_env_flag,
    add_repo_id_flag,
    deprecated_alias,
    mode_rules,
    require,
)

POLICY_TYPES = ["bc_density", "latent_world_model", "idbf"]


def _cmd_train(args: argparse.Namespace) -> None:
    from idbf_lr.data.collect import dataset_repo_id
    from idbf_lr.train import is_main_process, lerobot_train_argv, run_lerobot_train, train_recipe

    name = args.env or Path(args.root).name  # a dataset of your own: named by its folder
    repo_id = args.repo_id or dataset_repo_id(args.root)
    output_dir = args.output_dir or f"outputs/train/{name}_{args.stage or args.policy_type}"
    extra = [a for a in args.lerobot_args if a != "--"]
    stage = train_recipe(args.env, args.policy_type, repo_id, args.root, args.image_key, args.stage)
    if is_main_process():  # what a recipe built from the dataset saw and chose, printed once
        for line in stage.notes:
            print(f"# recipe: {line}")
    argv = lerobot_train_argv(
        args.env,
        args.policy_type,
        repo_id,
        args.root,
        output_dir,
        extra,
        holdout_fraction=args.holdout_fraction,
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
    """The trust report of the stage's last checkpoint: on ``--test-root`` (all of it), else on the training
    dataset's last ``--holdout-fraction`` of episodes (held out), or its last 10 % (seen in training)."""
    from idbf_lr.cli.check import run_check

    checkpoint = Path(output_dir) / "checkpoints" / "last" / "pretrained_model"
    if not (checkpoint / "config.json").is_file():
        raise FileNotFoundError(f"training wrote no checkpoint at {checkpoint}: nothing to check")
    # A BC density's baseline is a Gaussian fit to training actions: it is checked on the training dataset.
    if args.test_root and args.policy_type != "bc_density":
        root, check_repo, fraction = args.test_root, args.test_repo_id, 1.0
        where = f"the test set {root}"
    else:
        held = args.holdout_fraction
        root, check_repo, fraction = args.root, repo_id, held or 0.1
        where = f"the last {100 * fraction:g} % of the episodes, " + (
            "held out" if held else "which training saw"
        )
    print(f"checking {checkpoint} on {where} (idbf-lr check)")
    run_check(str(checkpoint), root, check_repo, fraction, save=True, allow_failed=args.allow_failed_check)


def add_train(sub, envs: list[str]) -> None:
    """The ``train`` command, added to ``sub`` (the subparsers of ``build_parser``)."""
    train = sub.add_parser(
        "train",
        help="train one stage of a recipe with LeRobot's trainer (extra lerobot flags after --)",
    )
    add_env_flag(
        train,
        envs,
        "the env whose shipped recipes to run; leave out for a dataset of your own: camera, image size, "
        "action box, latent size and steps then come from its metadata and stats, pooling and encoder from "
        "a survey of its frames",
    )
    train.add_argument(
        "--policy.type", dest="policy_type", choices=POLICY_TYPES, help="the policy type to train (required)"
    )
    deprecated_alias(train, "--policy", "--policy.type", "policy_type", choices=POLICY_TYPES)
    train.add_argument(
        "--stage",
        help="the recipe stage to train (idbf_lr/recipes.py; default the policy type's first); without --env: "
        "bc, wm_1, wm_2 (fine-tunes wm_1: --init-from its checkpoint) or idbf",
    )
    train.add_argument("--root", required=True, help="dataset folder")
    train.add_argument(
        "--image-key", help="without --env: the camera to learn from (default: the dataset's only one)"
    )
    add_repo_id_flag(train)
    train.add_argument(
        "--output-dir",
        help="lerobot output dir (default outputs/train/<env or root folder name>_<stage or policy>)",
    )
    train.add_argument(
        "--holdout-fraction",
        type=float,
        help="leave this last fraction of the episodes out of training and check the stage on them (slow in "
        "LeRobot 0.4.4; prefer --test-root, a test set collected with another --seed)",
    )
    deprecated_alias(train, "--hold-out", "--holdout-fraction", "holdout_fraction", value=0.1,
                     instead="--holdout-fraction 0.1")  # fmt: skip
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
        "--test-root",
        help="a test set collected apart, to check the stage on (default: the training dataset's last 10 %%)",
    )
    deprecated_alias(train, "--check-root", "--test-root", "test_root")
    deprecated_alias(train, "--check-repo-id", "--test-root", "test_repo_id",
                     instead="--test-root alone (its repo id is read from the dataset)")  # fmt: skip
    train.add_argument(
        "--allow-failed-check",
        action="store_true",
        help="exit 0 when the trust report fails (it still prints FAILED and is saved)",
    )
    train.add_argument("--print-only", action="store_true", help="print the lerobot-train command and stop")
    train.add_argument("lerobot_args", nargs=argparse.REMAINDER, help="flags passed on to lerobot-train")
    require(train, ("--policy.type", "policy_type"))
    mode_rules(
        train,
        ModeRule(
            lambda a: a.env is not None, "--env (a shipped recipe; its camera is known)", ("--image-key",)
        ),
        ModeRule(lambda a: a.policy_type != "idbf", "a policy type other than idbf", ("--bc-density",)),
        ModeRule(lambda a: not a.check, "--no-check", ("--test-root", "--allow-failed-check")),
        ModeRule(lambda a: not a.frame_cache, "--no-frame-cache", ("--frame-cache-dir",)),
        ModeRule(
            lambda a: a.print_only,
            "--print-only (nothing is trained or checked)",
            ("--test-root", "--allow-failed-check", "--frame-cache-dir"),
        ),  # fmt: skip
    )
    train.set_defaults(func=_cmd_train, test_repo_id=None)


__all__ = ["add_train"]
