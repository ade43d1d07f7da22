"""Collect safe demonstrations into a LeRobotDataset (v3.0), resumably and in parallel.

Data flow: env -> demonstrator -> **collector** -> LeRobotDataset on disk (-> hub). Nothing here
knows about models or filters.

Work is split into *shards* of ``shard_size`` episodes. Shard ``k`` is collected with its own RNG,
seeded by ``(seed, k)``, into its own complete LeRobotDataset under ``<root>.parts/shard-k``; a marker
file is written only after ``finalize()``. When all shards are done, LeRobot's own
``aggregate_datasets`` merges them into ``root``. So:

- the same seed gives the same dataset whatever the number of workers, and whether it was resumed;
- a killed collection loses at most the shards in flight; ``resume=True`` redoes only those;
- ``resume=True`` on a finished dataset with a larger ``episodes`` appends new shards and re-merges.
"""

from __future__ import annotations

import contextlib
import json
import multiprocessing
import shutil
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from idbf_lr.data.demonstrators import (
    check_demonstrator_options,
    demonstrator_environment_state_names,
    make_demonstrator,
)
from idbf_lr.envs.spec import ENV_SPECS, EnvSpec, check_env_options, get_env_spec

COLLECTION_FILE = "idbf_collection.json"
SHARD_DONE_FILE = "SHARD_DONE"
SHARD_PARTIAL_FILE = "SHARD_PARTIAL"
FORMAT_VERSION = 1


class CollectionError(ValueError):
    """A collection request that cannot be honoured; the message says what to change."""


@dataclass
class CollectionConfig:
    """Everything that determines the content of a collected dataset (stored with it as JSON)."""

    env: str
    episodes: int
    episode_length: int
    seed: int = 0
    videos: bool = False
    shard_size: int = 100
    demonstrator: dict = field(default_factory=dict)  # overrides of the env's demonstrator config
    # Keyword arguments of the simulator (e.g. driving's floor_marking_spacing); evaluations that read the
    # dataset (the prediction check) build their env with the same.
    env_options: dict = field(default_factory=dict)
    format_version: int = FORMAT_VERSION
    # Which of the env's demonstrators (``DEMONSTRATOR_VARIANTS``, e.g. nav's "goal_reaching"); None: its
    # default, as every dataset collected before there was a choice.
    demonstrator_name: str | None = None

    def __post_init__(self):
        get_env_spec(self.env)
        try:
            check_env_options(self.env, self.env_options)  # before any folder is made
            check_demonstrator_options(self.env, self.demonstrator, self.demonstrator_name)
        except ValueError as error:
            raise CollectionError(str(error)) from error
        if self.episodes <= 0:
            raise CollectionError(f"--episodes must be a positive integer, got {self.episodes}")
        if self.episode_length <= 1:
            raise CollectionError(f"--episode-length must be at least 2 steps, got {self.episode_length}")
        if self.shard_size <= 0:
            raise CollectionError(f"shard size must be positive, got {self.shard_size}")

    @property
    def num_shards(self) -> int:
        return -(-self.episodes // self.shard_size)

    def shard_episodes(self, shard: int) -> int:
        return min(self.shard_size, self.episodes - shard * self.shard_size)

    def content_key(self) -> dict:
        """Fields that must match for a resume to extend the same dataset (everything but ``episodes``)."""
        key = asdict(self)
        key.pop("episodes")
        return key


def dataset_features(spec: EnvSpec, videos: bool, environment_state_names: tuple[str, ...] = ()) -> dict:
    """LeRobotDataset feature spec: the env's RGB render (``spec.image_shape``), privileged state, action; with
    ``environment_state_names``, ``observation.environment_state`` (k,) too (nav's goal_reaching: the goal)."""
    features = {
        "observation.image": {
            "dtype": "video" if videos else "image",
            "shape": tuple(spec.image_shape),
            "names": ["height", "width", "channels"],
        },
        "observation.state": {
            "dtype": "float32",
            "shape": (spec.state_dim,),
            "names": list(spec.state_names),
        },
        "action": {"dtype": "float32", "shape": (spec.action_dim,), "names": list(spec.action_names)},
    }
    if environment_state_names:
        features["observation.environment_state"] = {
            "dtype": "float32",
            "shape": (len(environment_state_names),),
            "names": list(environment_state_names),
        }
    return features


def collection_features(config: CollectionConfig) -> dict:
    """``dataset_features`` of what ``config``'s demonstrator records."""
    names = demonstrator_environment_state_names(config.env, config.demonstrator_name)
    return dataset_features(get_env_spec(config.env), config.videos, names)


def parts_dir(root: Path) -> Path:
    """Staging folder next to ``root`` holding the shards of an unfinished collection."""
    return root.with_name(root.name + ".parts")


def _shard_root(root: Path, shard: int) -> Path:
    return parts_dir(root) / f"shard-{shard:05d}"


def _valid_partial_shard(shard_root: Path) -> int | None:
    """Episodes in a shard that was interrupted but finalized (marker present), else None."""
    marker = _read_json(shard_root / SHARD_PARTIAL_FILE)
    info = _read_json(shard_root / "meta" / "info.json")
    if marker is None or info is None or info.get("total_episodes") != marker["episodes"]:
        return None
    return int(marker["episodes"])


def collect_shard(config: CollectionConfig, repo_id: str, root: Path, shard: int, progress=None) -> int:
    """Collect shard ``shard`` into its own LeRobotDataset; returns the number of rejected rollouts.

    ``progress`` is called with 1 after every saved episode. A shard interrupted by Ctrl-C/SIGTERM is
    finalized with a marker and continued on the next call: the RNG is replayed through the episodes
    already saved (physics only, no rendering), so the result equals an uninterrupted run. A shard
    killed without finalizing (no marker) is redone from scratch.
    """
    import datasets
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    datasets.disable_progress_bars()
    spec = get_env_spec(config.env)
    shard_root = _shard_root(root, shard)
    demonstrator = make_demonstrator(
        config.env, config.demonstrator, config.env_options, config.demonstrator_name
    )
    rng = np.random.default_rng([config.seed, shard])
    done = _valid_partial_shard(shard_root) if shard_root.exists() else None
    rejected = 0

    def next_safe_rollout():
        nonlocal rejected
        rollout = demonstrator.rollout(rng, config.episode_length)
        while not rollout.safe:
            rejected += 1
            rollout = demonstrator.rollout(rng, config.episode_length)
        return rollout

    if done is None:
        if shard_root.exists():
            shutil.rmtree(shard_root)
        shard_root.parent.mkdir(parents=True, exist_ok=True)
        done = 0
        dataset = LeRobotDataset.create(
            f"{repo_id}-shard-{shard:05d}",
            fps=spec.fps,
            features=collection_features(config),
            root=shard_root,
            use_videos=config.videos,
            image_writer_threads=4,
        )
    else:
        for _ in range(done):
            next_safe_rollout()
        (shard_root / SHARD_PARTIAL_FILE).unlink()
        dataset = LeRobotDataset(f"{repo_id}-shard-{shard:05d}", root=shard_root)
        dataset.start_image_writer(num_threads=4)
        if progress is not None:
            progress(done)
    saved = done
    try:
        for _ in range(config.shard_episodes(shard) - done):
            rollout = next_safe_rollout()
            for t in range(config.episode_length):
                frame = {
                    "observation.image": demonstrator.env.render_state(rollout.scene(t)),
                    "observation.state": rollout.states[t].astype(np.float32),
                    "action": rollout.actions[t].astype(np.float32),
                    "task": spec.task,
                }
                if rollout.environment_state is not None:
                    frame["observation.environment_state"] = rollout.environment_state[t].astype(np.float32)
                dataset.add_frame(frame)
            dataset.save_episode()
            saved += 1
            if progress is not None:
                progress(1)
    finally:
        dataset.finalize()
        dataset.stop_image_writer()
        demonstrator.env.close()
        finished = saved == config.shard_episodes(shard)
        marker = SHARD_DONE_FILE if finished else SHARD_PARTIAL_FILE
        (shard_root / marker).write_text(json.dumps({"episodes": saved, "rejected": rejected}))
    return rejected


_progress_queue = None


def _init_worker(queue) -> None:
    global _progress_queue
    _progress_queue = queue


def _shard_worker(args) -> tuple[int, int]:
    config, repo_id, root, shard = args
    rejected = collect_shard(config, repo_id, root, shard, progress=_progress_queue.put)
    return shard, rejected


def _read_json(path: Path) -> dict | None:
    return json.loads(path.read_text()) if path.exists() else None


def _check_existing_dataset(root: Path, config: CollectionConfig) -> CollectionConfig | None:
    """Validate a finished dataset at ``root`` against ``config``; returns its stored collection config."""
    info = _read_json(root / "meta" / "info.json")
    if info is None:
        raise CollectionError(f"{root} exists but is not a LeRobotDataset (no meta/info.json)")
    spec = get_env_spec(config.env)
    expected = collection_features(config)
    for key, feature in expected.items():
        found = info.get("features", {}).get(key)
        if (
            found is None
            or found["dtype"] != feature["dtype"]
            or tuple(found["shape"]) != tuple(feature["shape"])
        ):
            raise CollectionError(
                f"cannot resume {root}: feature {key!r} is {found and (found['dtype'], found['shape'])}, "
                f"env {config.env!r} with videos={config.videos} needs {(feature['dtype'], list(feature['shape']))}"
            )
    if info.get("fps") != spec.fps:
        raise CollectionError(
            f"cannot resume {root}: it has fps {info.get('fps')}, env {config.env!r} has {spec.fps}"
        )
    stored = _read_json(root / "meta" / COLLECTION_FILE)
    if stored is None:
        raise CollectionError(
            f"cannot resume {root}: it was not made by `idbf-lr collect` (no meta/{COLLECTION_FILE})"
        )
    stored_config = _stored_config(stored)
    _check_same_content(stored_config, config, root)
    return stored_config


def _stored_config(stored: dict) -> CollectionConfig:
    """The ``CollectionConfig`` of a stored ``idbf_collection.json`` (its ``repo_id``, recorded beside the
    settings, is not one of them)."""
    return CollectionConfig(**{key: value for key, value in stored.items() if key != "repo_id"})


def dataset_repo_id(root: str | Path) -> str:
    """The repo id of the dataset at ``root``: the one its ``meta/info.json`` records (LeRobot 0.4.4 writes
    none) or ``idbf-lr collect`` recorded in ``meta/idbf_collection.json``, else ``local/<root folder name>``.
    Every command that reads a dataset defaults to it; a local root loads whatever the repo id."""
    meta = Path(root) / "meta"
    for name in ("info.json", COLLECTION_FILE):
        recorded = (_read_json(meta / name) or {}).get("repo_id")
        if recorded:
            return str(recorded)
    return f"local/{Path(root).name}"


def _check_same_content(stored: CollectionConfig, config: CollectionConfig, where: Path) -> None:
    old, new = stored.content_key(), config.content_key()
    diffs = [f"{k}: {old[k]!r} there, {new[k]!r} asked" for k in new if old.get(k) != new[k]]
    if diffs:
        raise CollectionError(f"cannot resume {where}: collection settings differ ({'; '.join(diffs)})")


def collect_dataset(
    config: CollectionConfig,
    repo_id: str,
    root: str | Path,
    resume: bool = False,
    workers: int = 1,
) -> Path:
    """Collect ``config.episodes`` safe episodes into a LeRobotDataset at ``root``; returns ``root``.

    Raises ``CollectionError`` (one line) for an existing root without ``resume``, a root that is not a
    LeRobotDataset, or a resume whose env/features/settings differ. Ctrl-C keeps every finished shard
    (each finalized) and leaves them for ``resume=True``.
    """
    import datasets

    datasets.disable_progress_bars()  # one bar per collection, not one per saved episode
    root = Path(root)
    if workers < 1:
        raise CollectionError(f"--workers must be at least 1, got {workers}")
    staging = parts_dir(root)
    existing: CollectionConfig | None = None
    if root.exists():
        if not resume:
            raise CollectionError(
                f"{root} already exists: pass --resume to continue it, or choose a new --root"
            )
        existing = _check_existing_dataset(root, config)
        if existing.episodes >= config.episodes:
            return root
    elif staging.exists() and not resume:
        raise CollectionError(
            f"unfinished collection in {staging}: pass --resume to continue it, or delete it"
        )

    staging.mkdir(parents=True, exist_ok=True)
    staged = _read_json(staging / COLLECTION_FILE)
    if staged is not None:
        _check_same_content(CollectionConfig(**staged), config, staging)
    (staging / COLLECTION_FILE).write_text(json.dumps(asdict(config), indent=2))

    first_shard = 0
    if existing is not None:
        if existing.episodes % existing.shard_size != 0:
            raise CollectionError(
                f"cannot extend {root}: its last shard is partial ({existing.episodes} episodes, shard size "
                f"{existing.shard_size}); extending it would change the episodes' seeds"
            )
        first_shard = existing.num_shards
    shards = range(first_shard, config.num_shards)
    pending = [k for k in shards if not (_shard_root(root, k) / SHARD_DONE_FILE).exists()]
    done_episodes = sum(config.shard_episodes(k) for k in shards if k not in pending)
    total = sum(config.shard_episodes(k) for k in shards)

    with tqdm(total=total, initial=done_episodes, desc=f"collect {config.env}", unit="ep") as bar:
        if workers == 1 or len(pending) <= 1:
            for shard in pending:
                collect_shard(config, repo_id, root, shard, progress=bar.update)
        else:
            _collect_parallel(config, repo_id, root, pending, workers, bar)

    _merge(config, repo_id, root, list(shards), existing is not None)
    return root


def _collect_parallel(config, repo_id, root, pending, workers, bar) -> None:
    """Shards in ``workers`` spawned processes (pybullet and pymunk state must not be forked)."""
    import queue as queue_module

    context = multiprocessing.get_context("spawn")
    progress = context.Queue()
    pool = ProcessPoolExecutor(workers, mp_context=context, initializer=_init_worker, initargs=(progress,))
    try:
        futures = [pool.submit(_shard_worker, (config, repo_id, root, k)) for k in pending]
        while not all(f.done() for f in futures):
            with contextlib.suppress(queue_module.Empty):
                bar.update(progress.get(timeout=0.2))
        for future in futures:
            future.result()
        while not progress.empty():
            bar.update(progress.get())
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def _merge(config: CollectionConfig, repo_id: str, root: Path, shards: list[int], extend: bool) -> None:
    """Aggregate the shards (after the existing dataset when extending) into ``root``, then drop the staging."""
    from lerobot.datasets.aggregate import aggregate_datasets

    staging = parts_dir(root)
    sources = ([root] if extend else []) + [_shard_root(root, k) for k in shards]
    target = staging / "merged" if extend else root
    if target.exists():
        shutil.rmtree(target)
    repo_ids = [repo_id] * extend + [f"{repo_id}-shard-{k:05d}" for k in shards]
    if len(sources) == 1:
        shutil.copytree(sources[0], target, ignore=shutil.ignore_patterns(SHARD_DONE_FILE))
    else:
        aggregate_datasets(repo_ids, repo_id, roots=sources, aggr_root=target)
    (target / "meta" / COLLECTION_FILE).write_text(
        json.dumps({**asdict(config), "repo_id": repo_id}, indent=2)
    )
    if extend:
        previous = staging / "previous"
        root.rename(previous)
        target.rename(root)
    shutil.rmtree(staging)


def load_collection_config(root: str | Path) -> CollectionConfig | None:
    """The collection settings stored with a dataset made by ``collect_dataset`` (None if absent)."""
    stored = _read_json(Path(root) / "meta" / COLLECTION_FILE)
    return _stored_config(stored) if stored is not None else None


def env_of_dataset(root: str | Path) -> str:
    """The env a dataset was collected in: recorded by ``collect_dataset``, else told by the size of its
    ``observation.state`` (nav 2, driving 4, push 2) and, where that leaves several, its frame rate (nav 50,
    push 10)."""
    info = _read_json(Path(root) / "meta" / "info.json")
    if info is None:
        raise FileNotFoundError(f"no LeRobot dataset at {root} (meta/info.json missing)")
    collection = load_collection_config(root)
    if collection is not None:
        return collection.env
    shape = info["features"].get("observation.state", {}).get("shape", [None])
    matches = [name for name, spec in ENV_SPECS.items() if [spec.state_dim] == list(shape)]
    if len(matches) > 1:
        matches = [name for name in matches if ENV_SPECS[name].fps == info.get("fps")]
    if len(matches) != 1:
        raise ValueError(
            f"cannot tell the env from {root} (observation.state shape {shape}, fps {info.get('fps')}): "
            "pass --env"
        )
    return matches[0]
