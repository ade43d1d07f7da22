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

import contextlib
import json
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import idbf_lr.policies  # noqa: F401  (registers the policy types with LeRobot)
from idbf_lr.policies.checks import check_checkpoint_type
from idbf_lr.recipes import dataset_recipe, recipe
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
    env: str | None,
    policy_type: str,
    repo_id: str,
    root: str | Path,
    output_dir: str | Path,
    extra: list[str] | None = None,
    hold_out: bool = False,
    init_from: str | Path | None = None,
    frame_cache: bool = True,
    image_key: str | None = None,
) -> list[str]:
    """The ``lerobot-train`` flags this front would run (later flags override earlier ones).

    ``env``: ``nav`` or ``driving`` (the shipped recipes), or ``None`` for a dataset of the user's own: the
    recipe then comes from the dataset's metadata and stats (``recipes.dataset_recipe``: its camera, chosen
    by ``image_key`` when it has several, its image size and its action box).

    ``init_from``: a checkpoint of the same policy type to fine-tune from (LeRobot's ``--policy.path``):
    its config (architecture included) is kept, the per-env ``--policy.*`` defaults are not applied,
    and flags in ``extra`` still override it (for example a longer ``--policy.T_pred``).

    ``frame_cache``: the run will read the frame store (``run_lerobot_train(frame_cache=True)``), so the
    DataLoader works in the trainer's process (``--num_workers=0``): a cached batch takes ~10 ms, less
    than a worker process competing with the trainer's threads costs on 2 cores (docs/BENCHMARKS.md).
    Plain decoding keeps one worker. Pass ``--num_workers=N`` after ``--`` on a bigger machine.
    """
    if not (Path(root) / "meta" / "info.json").exists():
        raise ValueError(f"{root} is not a LeRobotDataset (no meta/info.json)")
    if env is None:
        from idbf_lr.data.dataset_spec import dataset_spec

        shipped = dataset_recipe(policy_type, dataset_spec(repo_id, root, image_key))
    else:
        if image_key is not None:
            raise ValueError("--image-key is for datasets of your own (without --env)")
        shipped = recipe(policy_type, env)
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
        head = [f"--policy.path={init_from}"]
        defaults = shipped.flags(include_policy=False)
    else:
        head = [
            f"--policy.type={policy_type}"
        ]  # LeRobot finds the type through the lerobot_policy_idbf plugin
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
        f"--num_workers={0 if frame_cache else 1}",
        *defaults,
    ]
    if hold_out:
        argv.append("--dataset.episodes=[" + ",".join(map(str, training_episodes(root))) + "]")
    return argv + user


@contextlib.contextmanager
def frame_cached_training(cache_dir: str | Path | None = None) -> Iterator[None]:
    """While active, LeRobot's trainer reads its dataset through a ``FrameCachedDataset``.

    LeRobot 0.4.4 offers no supported way to choose the training dataset's class: ``DatasetConfig`` has
    no type field, the policy's processors run on batches the DataLoader already decoded, and
    ``lerobot_*`` plugins register policies, envs and processor steps only. So ``idbf-lr train``, which
    runs LeRobot's trainer in its own process, hands it a dataset factory at the one seam it has:
    ``lerobot.scripts.lerobot_train.make_dataset``, wrapped (LeRobot still builds the dataset, with its
    episodes, delta timestamps, transforms and stats) and restored on exit. ``lerobot-train`` run
    directly is never affected. Streaming datasets are passed through unchanged. For this package's
    policy types the items hold only the keys ``forward`` reads (the config's ``batch_keys``).
    """
    from lerobot.scripts import lerobot_train

    from idbf_lr.data.frame_cache import FrameCachedDataset

    original = getattr(lerobot_train, "make_dataset", None)
    if original is None:
        raise RuntimeError(
            "this LeRobot version's lerobot_train has no make_dataset to wrap: run with --no-frame-cache"
        )

    def make_dataset(cfg: Any) -> Any:  # cfg: LeRobot's TrainPipelineConfig
        dataset = original(cfg)
        if cfg.dataset.streaming:
            return dataset
        keys = getattr(cfg.policy, "batch_keys", None)  # this package's policy types say what they read
        if keys is not None:
            keys = [k for k in keys if k in dataset.meta.features]
        return FrameCachedDataset(dataset, cache_dir, keys=keys)

    lerobot_train.make_dataset = make_dataset
    try:
        yield
    finally:
        lerobot_train.make_dataset = original


def run_lerobot_train(
    argv: list[str], frame_cache: bool = True, frame_cache_dir: str | Path | None = None
) -> None:
    """Run LeRobot's trainer in this process with ``argv`` (what the ``lerobot-train`` script does).

    ``frame_cache``: serve the dataset from its decoded frame store (``idbf_lr.data.frame_cache``; the
    store is built on first use, with a progress bar). ``False`` is plain ``lerobot-train``.
    """
    from lerobot.scripts.lerobot_train import main

    saved = sys.argv
    sys.argv = ["lerobot-train", *argv]
    try:
        with frame_cached_training(frame_cache_dir) if frame_cache else contextlib.nullcontext():
            main()
    finally:
        sys.argv = saved
