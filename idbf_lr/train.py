"""``idbf-lr train``: a thin front over LeRobot's own trainer that runs the recipes, with the held-out split.

Data flow: LeRobotDataset -> **lerobot-train** -> checkpoint. This module only assembles draccus flags
for ``lerobot.scripts.lerobot_train`` from one stage of ``idbf_lr.recipes``; every setting it passes can
be overridden by passing the same ``--policy.*`` / ``--*`` flag after ``--``.

Held-out data: the recommended split is a second dataset collected with another seed
(``idbf-lr collect --seed 1 ...``), which costs nothing at training time. ``holdout_fraction=0.1`` instead
leaves the last 10 % of episodes out through ``--dataset.episodes``; LeRobot 0.4.4 then decodes every
frame once to index the subset and samples more slowly, so it is opt-in.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import idbf_lr.policies  # noqa: F401  (registers the policy types with LeRobot)
from idbf_lr.data.collect import load_collection_config
from idbf_lr.policies.checks import check_checkpoint_type
from idbf_lr.recipes import SURVEYED_STAGES, Recipe, dataset_recipe, dataset_stage, recipe
from idbf_lr.splits import split_episodes


def is_main_process() -> bool:
    """Whether this process is the one that writes: global rank 0 of a ``torchrun`` / ``accelerate launch``
    run (LeRobot's trainer saves checkpoints there only), always True in a single process.

    Once LeRobot's trainer has set up accelerate, accelerate's answer; before, the launcher's ``RANK``.
    """
    from accelerate.state import PartialState, is_initialized

    if is_initialized():  # never PartialState() before: it would set up a process group itself
        return PartialState().is_main_process
    return int(os.environ.get("RANK", "0")) == 0


def training_episodes(root: str | Path, holdout_fraction: float = 0.1) -> list[int]:
    """Episode indices ``--holdout-fraction`` trains on: all but ``split_episodes``'s held-out last ones."""
    info = json.loads((Path(root) / "meta" / "info.json").read_text())
    return split_episodes(info["total_episodes"], holdout_fraction).train


def _last_flag(argv: list[str], name: str) -> str | None:
    """The value of the last ``name=value`` flag in ``argv`` (the one draccus applies), or None."""
    values = [a.split("=", 1)[1] for a in argv if a.startswith(name + "=")]
    return values[-1] if values else None


def _checkpoint_type(path: str | Path, what: str) -> str:
    config = Path(path) / "config.json"
    if not config.is_file():
        raise ValueError(f"{what} {path} is not a checkpoint folder (no config.json)")
    return json.loads(config.read_text()).get("type")


def dataset_mismatch(stage: Recipe, root: str | Path) -> str | None:
    """What differs between the collection ``stage`` expects and the one at ``root`` (env, demonstrator
    and simulator options; None when they agree or the dataset records no collection)."""
    collected = load_collection_config(root)
    expected = stage.dataset
    if collected is None or expected is None:
        return None
    same = collected.env == expected.env and collected.demonstrator == expected.demonstrator
    if same and not collected.env_options:
        return None
    return (
        f"the {stage.env} recipe's stage {stage.stage} expects {expected.repo_id} (idbf-lr collect "
        f"{' '.join(expected.collect_flags())}); {root} was collected in {collected.env} with demonstrator "
        f"options {collected.demonstrator} and env options {collected.env_options}"
    )


def train_recipe(
    env: str | None,
    policy_type: str,
    repo_id: str,
    root: str | Path,
    image_key: str | None = None,
    stage: str | None = None,
) -> Recipe:
    """The recipe stage ``idbf-lr train`` runs: one of ``env``'s (``recipes.recipe``) or, with ``env`` None,
    one built for the dataset at ``root`` (``recipes.dataset_recipe``) from its metadata (camera, chosen by
    ``image_key`` when it has several; image size; action box; state; frames) and, for the stages that
    choose networks, a survey of its frames (``idbf_lr.data.frame_survey``). A mismatch between an env
    recipe's collection and the dataset is logged as a warning.
    """
    if not (Path(root) / "meta" / "info.json").exists():
        raise ValueError(f"{root} is not a LeRobotDataset (no meta/info.json)")
    if env is None:
        from idbf_lr.data.dataset_spec import dataset_spec
        from idbf_lr.data.frame_survey import survey_dataset

        name = dataset_stage(policy_type, stage)
        spec = dataset_spec(repo_id, root, image_key)
        survey = survey_dataset(repo_id, root, spec.image_key) if name in SURVEYED_STAGES else None
        return dataset_recipe(policy_type, spec, survey, name)
    if image_key is not None:
        raise ValueError("--image-key is for datasets of your own (without --env)")
    shipped = recipe(policy_type, env, stage)
    mismatch = dataset_mismatch(shipped, root)
    if mismatch is not None:
        logging.warning(mismatch)
    return shipped


def lerobot_train_argv(
    env: str | None,
    policy_type: str,
    repo_id: str,
    root: str | Path,
    output_dir: str | Path,
    extra: list[str] | None = None,
    holdout_fraction: float | None = None,
    init_from: str | Path | None = None,
    frame_cache: bool = True,
    image_key: str | None = None,
    stage: str | None = None,
    bc_density: str | Path | None = None,
    stage_recipe: Recipe | None = None,
) -> list[str]:
    """The ``lerobot-train`` flags this front would run (later flags override earlier ones).

    ``env``: ``nav`` or ``driving`` (the shipped recipes), or ``None`` for a dataset of the user's own: the
    recipe then comes from the dataset's metadata, stats and frames (``train_recipe``). ``stage`` picks
    one of the policy type's stages (default its first; a dataset of your own has ``bc``, ``wm_1``,
    ``wm_2`` and ``idbf``). ``stage_recipe``: the stage's recipe when the caller has built it already
    (``train_recipe`` with the same arguments), so the dataset is not surveyed twice.

    ``init_from``: the checkpoint the stage starts from. One of the same policy type is continued
    (LeRobot's ``--policy.path``): its config, architecture included, is kept and only a fine-tuning
    stage's overrides are applied on top; without a stage that fine-tunes, the recipe's ``--policy.*``
    settings are left out, and flags in ``extra`` still override (e.g. a longer ``--policy.T_pred``). For an
    ``idbf``, a ``latent_world_model`` checkpoint is the world model B is trained on
    (``--policy.world_model_path``). ``bc_density``: the checkpoint the iDBF's contrastive sampler reads
    (``--policy.bc_density_path``).

    ``frame_cache``: the run will read the frame store (``run_lerobot_train(frame_cache=True)``), so the
    DataLoader works in the trainer's process (``--num_workers=0``): a cached batch costs less than a
    worker process competing with the trainer's threads on 2 cores (docs/BENCHMARKS.md).
    Plain decoding keeps one worker. Pass ``--num_workers=N`` after ``--`` on a bigger machine.
    """
    shipped = stage_recipe or train_recipe(env, policy_type, repo_id, root, image_key, stage)
    user = list(extra or [])
    policy_flags = shipped.policy_flags()
    start = None if init_from is None else _checkpoint_type(init_from, "--init-from")
    if start is None:
        if shipped.fine_tunes:
            recipe_name = "your dataset's" if env is None else f"the {env} recipe's"
            raise ValueError(
                f"stage {shipped.stage} continues {recipe_name} stage {shipped.init_from}: pass "
                "--init-from <its checkpoint>"
            )
        # LeRobot finds the type through the lerobot_policy_idbf plugin.
        head = [f"--policy.type={policy_type}"]
    elif start == policy_type:
        head = [f"--policy.path={init_from}"]
        policy_flags = policy_flags if shipped.fine_tunes else []
    elif policy_type == "idbf" and start == "latent_world_model" and not shipped.fine_tunes:
        head = ["--policy.type=idbf", f"--policy.world_model_path={init_from}"]
    else:
        check_checkpoint_type(init_from, policy_type)  # the one-line type mismatch
    frozen = (_last_flag([*policy_flags, *user], "--policy.freeze_world_model") or "false").lower() == "true"
    if (
        policy_type == "idbf"
        and start != policy_type
        and frozen
        and _last_flag([*head, *user], "--policy.world_model_path") is None
    ):
        where = "" if shipped.init_from is None else f" (the recipe's: stage {shipped.init_from})"
        raise ValueError(
            f"idbf trains B on a frozen world model by default: pass --init-from <trained world model>{where} "
            "or --policy.world_model_path=..., or --policy.freeze_world_model=false to train both jointly "
            "from scratch"
        )
    if bc_density is not None:
        if policy_type != "idbf":
            raise ValueError("--bc-density is the iDBF's sampler density: only for --policy idbf")
        if _checkpoint_type(bc_density, "--bc-density") != "bc_density":
            check_checkpoint_type(bc_density, "bc_density")
        policy_flags = [*policy_flags, f"--policy.bc_density_path={bc_density}"]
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
        *shipped.trainer_flags(),
        *policy_flags,
    ]
    if holdout_fraction:
        if not 0.0 < holdout_fraction < 1.0:
            raise ValueError(f"--holdout-fraction must be in (0, 1) for training, got {holdout_fraction}")
        episodes = training_episodes(root, holdout_fraction)
        argv.append("--dataset.episodes=[" + ",".join(map(str, episodes)) + "]")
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

    Several processes (``torchrun`` / ``accelerate launch``): LeRobot's trainer builds the dataset on the
    main process first and the others after a barrier, so the main process builds the frame store and the
    others open it; the store's file lock (``frame_cache.build_lock``) keeps it built once even where
    processes reach it together (another node's local rank 0, two runs sharing a cache).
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

    Launched as several processes (``torchrun`` / ``accelerate launch``), each process runs this; LeRobot's
    trainer shards the batches (effective batch ``--batch_size`` x processes) and saves checkpoints from
    the main process only (``is_main_process``). docs/training.md.
    """
    from lerobot.scripts.lerobot_train import main

    saved = sys.argv
    sys.argv = ["lerobot-train", *argv]
    try:
        with frame_cached_training(frame_cache_dir) if frame_cache else contextlib.nullcontext():
            main()
    finally:
        sys.argv = saved
