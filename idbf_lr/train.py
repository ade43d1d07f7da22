"""``idbf-lr train``: a thin front over LeRobot's own trainer with per-env defaults and the held-out split.

Data flow: LeRobotDataset -> **lerobot-train** -> checkpoint. This module only assembles draccus flags
for ``lerobot.scripts.lerobot_train``; every hyperparameter it sets can be overridden by passing the
same ``--policy.*`` / ``--*`` flag after ``--``.

Held-out data: the recommended split is a second dataset collected with another seed
(``idbf-lr collect --seed 1 ...``), which costs nothing at training time. ``hold_out=True`` instead
leaves the last 10 % of episodes out through ``--dataset.episodes``; LeRobot 0.4.4 then decodes every
frame once to index the subset (minutes for 300k frames) and samples more slowly, so it is opt-in.

The per-env defaults are ``idbf_lr.recipes`` (the stages and the variants the shipped policies used).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import idbf_lr.policies  # noqa: F401  (registers the policy types with LeRobot)
from idbf_lr.policies.common import check_checkpoint_type
from idbf_lr.recipes import recipe
from idbf_lr.splits import split_episodes


def training_episodes(root: str | Path) -> list[int]:
    """Episode indices ``--hold-out`` trains on: all but ``split_episodes``'s held-out last 10 %."""
    info = json.loads((Path(root) / "meta" / "info.json").read_text())
    return split_episodes(info["total_episodes"]).train


def _last_flag(argv: list[str], name: str) -> str | None:
    """The value of the last ``name=value`` flag in ``argv`` (the one draccus applies), or None."""
    values = [a.split("=", 1)[1] for a in argv if a.startswith(name + "=")]
    return values[-1] if values else None


def lerobot_train_argv(
    env: str,
    policy_type: str,
    repo_id: str,
    root: str | Path,
    output_dir: str | Path,
    extra: list[str] | None = None,
    hold_out: bool = False,
    init_from: str | Path | None = None,
) -> list[str]:
    """The ``lerobot-train`` flags this front would run (later flags override earlier ones).

    ``init_from``: a checkpoint of the same policy type to fine-tune from (LeRobot's ``--policy.path``):
    its config (architecture included) is kept, the per-env ``--policy.*`` defaults are not applied,
    and flags in ``extra`` still override it (for example a longer ``--policy.T_pred``).
    """
    shipped = recipe(policy_type, env)
    if not (Path(root) / "meta" / "info.json").exists():
        raise ValueError(f"{root} is not a LeRobotDataset (no meta/info.json)")
    user = list(extra or [])
    defaults = shipped.flags()
    frozen = (_last_flag([*defaults, *user], "--policy.freeze_world_model") or "false").lower() == "true"
    if (
        policy_type == "idbf"
        and init_from is None
        and frozen
        and _last_flag(user, "--policy.world_model_path") is None
    ):
        raise ValueError(
            "idbf trains B on a frozen world model by default: pass --policy.world_model_path=<trained "
            "world model> (or --policy.freeze_world_model=false to train both jointly from scratch)"
        )
    if init_from is not None:
        if not (Path(init_from) / "config.json").is_file():
            raise ValueError(f"--init-from {init_from} is not a checkpoint folder (no config.json)")
        check_checkpoint_type(init_from, policy_type)
        # The plugins are imported in this process, so LeRobot resolves the checkpoint's type itself;
        # LeRobot 0.4.4 would pass --policy.discover_packages_path on to the loaded config and fail.
        head = [f"--policy.path={init_from}"]
        defaults = shipped.flags(include_policy=False)
    else:
        head = ["--policy.discover_packages_path=idbf_lr.policies", f"--policy.type={policy_type}"]
    argv = [
        *head,
        f"--dataset.repo_id={repo_id}",
        f"--dataset.root={root}",
        "--dataset.video_backend=pyav",
        "--policy.push_to_hub=false",
        "--wandb.enable=false",
        f"--output_dir={output_dir}",
        "--save_freq=500",
        "--log_freq=50",
        "--num_workers=1",
        *defaults,
    ]
    if hold_out:
        argv.append("--dataset.episodes=[" + ",".join(map(str, training_episodes(root))) + "]")
    return argv + user


def run_lerobot_train(argv: list[str]) -> None:
    """Run LeRobot's trainer in this process with ``argv`` (what the ``lerobot-train`` script does)."""
    from lerobot.scripts.lerobot_train import main

    saved = sys.argv
    sys.argv = ["lerobot-train", *argv]
    try:
        main()
    finally:
        sys.argv = saved
