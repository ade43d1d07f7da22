"""Decode every frame once: a disk-backed uint8 frame store and a dataset that serves training from it.

Data flow: LeRobotDataset (PNG or video frames) -> **frame store** (built once) -> ``FrameCachedDataset``
-> DataLoader -> lerobot-train. The dataset on disk stays a plain LeRobotDataset v3.0 (what users push
and pull does not change); the store is a cache next to nothing the hub sees.

Why: a 9-frame ``LeRobotDataset[i]`` costs ~9 ms on this machine, a third of it ``datasets`` copying the
features for each column query and a third PNG decoding, so training waited on data most of the time.
``FrameCachedDataset[i]`` returns the same item (keys, shapes, dtypes and values; tested) from:

- the camera frames of every episode, decoded once into one ``(N, C, H, W)`` uint8 file per camera key
  (``frames_<key>.u8``, 12 KiB per 64 x 64 frame), read with one ``pread`` per sequence of consecutive
  frames (no memory map, so the reader's RSS does not grow with the dataset);
- every other column held in memory as NumPy arrays (nav: 340k frames x a few numbers, ~30 MB).

The store lives in ``<cache_dir>/<fingerprint>/`` (default ``$IDBF_LR_CACHE`` or the user cache dir,
``~/.cache/idbf_lr/frames``), never inside the dataset folder, so a read-only or hub-downloaded dataset
works and ``idbf-lr push`` never uploads it. The fingerprint hashes the dataset's ``meta/`` files (info,
episodes, tasks, stats), so a dataset that changes gets a new store; a store whose header disagrees
with the dataset, or whose data file has the wrong size (an interrupted build), is rebuilt, never used.

Several processes (the ranks of ``torchrun`` / ``accelerate launch``, or two trainings side by side) share
one store: building takes the file lock ``<fingerprint>.lock`` beside it, so it is built once, by the
first process to need it; the others wait for the lock, find the store valid and only read it (reads take
no lock: a store is never changed once built, only replaced whole when it is found broken).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import os
import shutil
import time
from collections.abc import Iterator
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm.auto import tqdm

STORE_FORMAT = 1
HEADER_FILE = "header.json"


def default_cache_dir() -> Path:
    """``$IDBF_LR_CACHE/frames`` if set, else the user cache dir's ``idbf_lr/frames``."""
    if os.environ.get("IDBF_LR_CACHE"):
        return Path(os.environ["IDBF_LR_CACHE"]) / "frames"
    from platformdirs import user_cache_dir

    return Path(user_cache_dir("idbf_lr")) / "frames"


def dataset_fingerprint(root: str | Path) -> str:
    """A hash of the dataset's ``meta/`` folder (info.json, episodes, tasks, stats): 16 hex digits."""
    meta = Path(root) / "meta"
    if not (meta / "info.json").is_file():
        raise FileNotFoundError(f"no LeRobot dataset at {root} (meta/info.json missing)")
    digest = hashlib.sha256(f"idbf_lr frame store v{STORE_FORMAT}".encode())
    for path in sorted(p for p in meta.rglob("*") if p.is_file()):
        digest.update(str(path.relative_to(meta)).encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()[:16]


@dataclass(frozen=True)
class StoreHeader:
    """What a frame store holds; written last, so a store without it is unfinished."""

    fingerprint: str
    codebase_version: str
    total_frames: int
    total_episodes: int
    cameras: dict[str, list[int]]  # camera key -> [C, H, W]
    format: int = STORE_FORMAT
    build_seconds: float = 0.0

    def frame_bytes(self, key: str) -> int:
        return int(np.prod(self.cameras[key]))


class FrameStore:
    """The decoded uint8 frames of one dataset: ``read(key, start, count) -> (count, C, H, W)`` uint8.

    Open one with ``FrameStore.open_or_build(dataset)``. Safe to pickle into DataLoader workers: each
    process opens its own file handles on first read.
    """

    def __init__(self, folder: Path, header: StoreHeader) -> None:
        self.folder, self.header = folder, header
        self._files: dict[str, int] = {}
        self._pid = os.getpid()

    @staticmethod
    def data_file(folder: Path, key: str) -> Path:
        return folder / f"frames_{key.replace('/', '_')}.u8"

    @classmethod
    def open_or_build(
        cls, dataset: Any, cache_dir: str | Path | None = None, progress: bool = True
    ) -> FrameStore:
        """The store of ``dataset`` (a ``LeRobotDataset``), built first if it is missing, stale or broken."""
        fingerprint = dataset_fingerprint(dataset.root)
        folder = Path(cache_dir or default_cache_dir()) / fingerprint
        expected = cls._expected_header(dataset, fingerprint)
        header = cls._valid_header(folder, expected)
        if header is None:
            with build_lock(folder):  # another process may be building it: wait, then look again
                header = cls._valid_header(folder, expected)
                if header is None:
                    header = build_frame_store(dataset, folder, expected, progress=progress)
        return cls(folder, header)

    @staticmethod
    def _expected_header(dataset: Any, fingerprint: str) -> StoreHeader:
        meta = dataset.meta
        cameras = {}
        for key in meta.camera_keys:
            h, w, c = meta.features[key]["shape"]
            cameras[key] = [int(c), int(h), int(w)]
        return StoreHeader(
            fingerprint=fingerprint,
            codebase_version=str(meta.info.get("codebase_version")),
            total_frames=int(meta.total_frames),
            total_episodes=int(meta.total_episodes),
            cameras=cameras,
        )

    @classmethod
    def _valid_header(cls, folder: Path, expected: StoreHeader) -> StoreHeader | None:
        """The stored header if it matches ``expected`` and every data file has its full size."""
        try:
            stored = StoreHeader(**json.loads((folder / HEADER_FILE).read_text()))
        except (OSError, ValueError, TypeError):
            return None
        same = asdict(stored) | {"build_seconds": 0.0} == asdict(expected) | {"build_seconds": 0.0}
        if not same:
            logging.warning("frame store %s does not match the dataset; rebuilding it", folder)
            return None
        for key in stored.cameras:
            path = cls.data_file(folder, key)
            if not path.is_file() or path.stat().st_size != stored.total_frames * stored.frame_bytes(key):
                logging.warning("frame store %s is incomplete (%s); rebuilding it", folder, path.name)
                return None
        return stored

    def _fd(self, key: str) -> int:
        if self._pid != os.getpid():  # a DataLoader worker: do not share the parent's file offsets
            self._files, self._pid = {}, os.getpid()
        if key not in self._files:
            self._files[key] = os.open(self.data_file(self.folder, key), os.O_RDONLY)
        return self._files[key]

    def read(self, key: str, start: int, count: int) -> np.ndarray:
        """Frames ``start .. start + count - 1`` (absolute dataset indices) of camera ``key``: (count, C, H, W)."""
        size = self.header.frame_bytes(key)
        buffer = os.pread(self._fd(key), size * count, size * start)
        if len(buffer) != size * count:
            raise OSError(f"frame store {self.folder} is truncated at frame {start} of '{key}'")
        return np.frombuffer(buffer, dtype=np.uint8).reshape(count, *self.header.cameras[key])

    def __getstate__(self) -> dict:
        return {"folder": self.folder, "header": self.header}

    def __setstate__(self, state: dict) -> None:
        self.__init__(state["folder"], state["header"])

    def __del__(self) -> None:
        if getattr(self, "_pid", None) == os.getpid():
            for fd in getattr(self, "_files", {}).values():
                os.close(fd)


@contextlib.contextmanager
def build_lock(folder: Path) -> Iterator[None]:
    """Hold ``<folder>.lock``, the lock of the store in ``folder``: one process at a time builds it.

    Several processes that open the same store (the ranks of a ``torchrun`` / ``accelerate launch`` run, two
    trainings side by side) take it in turn; the first builds the store, the others find it valid once
    the lock is theirs. A lock held by a process that died is released with it (an OS file lock).
    """
    from filelock import FileLock, Timeout

    folder.parent.mkdir(parents=True, exist_ok=True)
    lock = FileLock(folder.with_name(f"{folder.name}.lock"))
    try:
        lock.acquire(timeout=0)
    except Timeout:
        logging.info("frame store %s: waiting for the process that is building it", folder)
        lock.acquire()
    try:
        yield
    finally:
        lock.release()


def build_frame_store(dataset: Any, folder: Path, header: StoreHeader, progress: bool = True) -> StoreHeader:
    """Decode every camera frame of ``dataset`` once into ``folder`` (atomically: built beside, then moved).

    Image datasets are decoded straight from their parquet files (PIL, as ``datasets`` does); video
    datasets through a plain ``LeRobotDataset`` of the same root, one frame at a time.
    """
    start = time.perf_counter()
    folder.parent.mkdir(parents=True, exist_ok=True)
    staging = folder.with_name(f"{folder.name}.building-{os.getpid()}")
    shutil.rmtree(staging, ignore_errors=True)
    staging.mkdir()
    try:
        for key in header.cameras:
            path = FrameStore.data_file(staging, key)
            if key in dataset.meta.video_keys:
                _write_video_frames(dataset, key, path, header, progress)
            else:
                _write_image_frames(dataset, key, path, header, progress)
        header = StoreHeader(**{**asdict(header), "build_seconds": round(time.perf_counter() - start, 2)})
        (staging / HEADER_FILE).write_text(json.dumps(asdict(header), indent=2))
        shutil.rmtree(folder, ignore_errors=True)
        os.replace(staging, folder)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    logging.info(
        "frame store %s built in %.1f s (%d frames)", folder, header.build_seconds, header.total_frames
    )
    return header


def _write_image_frames(dataset: Any, key: str, path: Path, header: StoreHeader, progress: bool) -> None:
    import io

    import pyarrow.parquet as pq
    from PIL import Image

    c, h, w = header.cameras[key]
    written = 0
    files = sorted((Path(dataset.root) / "data").rglob("*.parquet"))
    with (
        open(path, "wb") as out,
        tqdm(total=header.total_frames, desc=f"decoding {key}", disable=not progress) as bar,
    ):
        for file in files:
            table = pq.read_table(file, columns=["index", key])
            indices = table.column("index").to_numpy()
            if indices.size and not np.array_equal(indices, np.arange(written, written + indices.size)):
                raise ValueError(
                    f"{file} does not continue the frame index at {written}: cannot build a frame store"
                )
            frames = np.empty((indices.size, c, h, w), dtype=np.uint8)
            for i, cell in enumerate(table.column(key).to_pylist()):
                image = (
                    Image.open(io.BytesIO(cell["bytes"])) if cell.get("bytes") else Image.open(cell["path"])
                )
                frames[i] = np.asarray(image.convert("RGB")).transpose(2, 0, 1)
            out.write(frames.tobytes())
            written += indices.size
            bar.update(indices.size)
    if written != header.total_frames:
        raise ValueError(
            f"{key}: {written} frames in the parquet files, info.json says {header.total_frames}"
        )


def _write_video_frames(dataset: Any, key: str, path: Path, header: StoreHeader, progress: bool) -> None:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    plain = LeRobotDataset(dataset.repo_id, root=dataset.root, video_backend=dataset.video_backend)
    with open(path, "wb") as out:
        for i in tqdm(range(header.total_frames), desc=f"decoding {key}", disable=not progress):
            frame = plain[i][key]  # (C, H, W) float in [0, 1], exactly what training would see
            out.write(torch.round(frame * 255.0).to(torch.uint8).numpy().tobytes())


class FrameCachedDataset(torch.utils.data.Dataset):
    """A ``LeRobotDataset`` served from its frame store: ``dataset[i]`` equals the wrapped dataset's ``[i]``.

    Every attribute (``meta``, ``num_frames``, ``episodes``, ``delta_indices``, ...) is the wrapped
    dataset's, so LeRobot's trainer and samplers see the dataset they built. Image transforms, if the
    dataset has any, are applied as ``LeRobotDataset`` applies them. ``__getitems__`` serves a whole
    batch of indices at once (PyTorch's DataLoader calls it): one fancy index per column, one read per
    sample's run of frames, one conversion to float for the batch.

    Args:
        dataset: a ``LeRobotDataset`` (any episode subset, any ``delta_timestamps``).
        cache_dir: where frame stores live (default ``default_cache_dir()``).
        keys: the features to serve (default: every key ``LeRobotDataset`` returns). Given, an item holds
            only these and their ``<key>_is_pad`` masks: a BC density conditioned on the state needs no
            image, and on 2 cores PyTorch's collation of a dozen unused keys costs more than its network
            step. The store keeps every camera's frames either way.
        progress: show a progress bar while a store is built.
    """

    def __init__(
        self,
        dataset: Any,
        cache_dir: str | Path | None = None,
        keys: list[str] | tuple[str, ...] | None = None,
        progress: bool = True,
    ) -> None:
        self.dataset = dataset
        self.store = FrameStore.open_or_build(dataset, cache_dir, progress)
        stored = list(self.store.header.cameras)
        table = dataset.hf_dataset.with_format(None)
        available = [*table.column_names, *(k for k in stored if k not in table.column_names), "task"]
        unknown = sorted(set(keys or []) - set(available))
        if unknown:
            raise ValueError(f"features {unknown} are not in the dataset (it has {sorted(available)})")
        self.keys = None if keys is None else list(keys)
        self.cameras = [key for key in stored if self.keys is None or key in self.keys]
        # index, episode_index and task_index address the data; other columns only when served.
        needed = {"index", "episode_index", "task_index"}
        columns = [
            c
            for c in table.column_names
            if c not in stored and (self.keys is None or c in needed | set(self.keys))
        ]
        arrow = table.select_columns(columns).data.table
        self.columns: dict[str, np.ndarray] = {}
        for name in columns:
            values = arrow.column(name).combine_chunks().to_numpy(zero_copy_only=False)
            if values.dtype == object:  # list features (state, action): one (N, k) array
                values = np.stack(values)
            self.columns[name] = values
        self.served = {k: v for k, v in self.columns.items() if self.keys is None or k in self.keys}
        absolute = self.columns["index"].astype(np.int64)
        self.row_of = np.full(int(absolute.max()) + 1 if absolute.size else 0, -1, dtype=np.int64)
        self.row_of[absolute] = np.arange(absolute.size)
        self.task_names = [str(name) for name in dataset.meta.tasks.index]  # by task_index
        episodes = dataset.meta.episodes  # row e is episode e, as LeRobotDataset indexes it
        self.episode_from = np.asarray(episodes["dataset_from_index"], dtype=np.int64)
        self.episode_to = np.asarray(episodes["dataset_to_index"], dtype=np.int64)

    def __len__(self) -> int:
        return len(self.dataset)

    def __getattr__(self, name: str) -> Any:
        if name in ("dataset", "store", "columns"):  # not yet set (unpickling): never recurse
            raise AttributeError(name)
        return getattr(self.dataset, name)

    def _frames(self, key: str, absolute: np.ndarray) -> np.ndarray:
        """uint8 frames ``(*absolute.shape, C, H, W)``: one read per sample's run of consecutive indices."""
        flat = absolute.reshape(len(absolute), -1)
        out = np.empty((*flat.shape, *self.store.header.cameras[key]), dtype=np.uint8)
        for i, wanted in enumerate(flat):
            first, last = int(wanted.min()), int(wanted.max())
            run = self.store.read(key, first, last - first + 1)  # clamped sequences stay within one episode
            out[i] = run[wanted - first]
        return out.reshape(*absolute.shape, *out.shape[2:])

    def __getitems__(self, indices: list[int]) -> list[dict]:
        """The items at ``indices`` (positions in this dataset), as ``[self[i] for i in indices]``."""
        rows = np.asarray(indices, dtype=np.int64)
        absolute = self.columns["index"][rows].astype(np.int64)
        batch: dict[str, np.ndarray] = {key: values[rows] for key, values in self.served.items()}
        frames = dict.fromkeys(self.cameras, absolute)
        if self.dataset.delta_indices is not None:
            episode = self.columns["episode_index"][rows].astype(np.int64)
            start, end = self.episode_from[episode][:, None], self.episode_to[episode][:, None]
            for key, deltas in self.dataset.delta_indices.items():
                if self.keys is not None and key not in self.keys:
                    continue
                wanted = absolute[:, None] + np.asarray(deltas, dtype=np.int64)[None]
                batch[f"{key}_is_pad"] = (wanted < start) | (wanted >= end)
                clamped = np.clip(wanted, start, end - 1)
                if key in self.cameras:
                    frames[key] = clamped
                elif key in self.columns:
                    batch[key] = self.columns[key][self.row_of[clamped]]
        for key, where in frames.items():
            # NumPy, not torch: in a DataLoader worker beside a busy trainer, torch's intra-op threads make
            # this conversion take milliseconds. The same IEEE float32 division, the same values.
            batch[key] = self._frames(key, where).astype(np.float32) / np.float32(255.0)
        tensors = {
            key: torch.from_numpy(np.ascontiguousarray(values)).unbind(0) for key, values in batch.items()
        }
        serve_task = self.keys is None or "task" in self.keys
        tasks = [self.task_names[int(t)] for t in self.columns["task_index"][rows]] if serve_task else []
        items = [dict(zip(tensors, values, strict=True)) for values in zip(*tensors.values(), strict=True)]
        transforms = self.dataset.image_transforms
        if transforms is not None:
            for item in items:
                for key in self.cameras:
                    item[key] = transforms(item[key])
        for item, task in zip(items, tasks, strict=False):
            item["task"] = task
        return items

    def __getitem__(self, idx: int) -> dict:
        return self.__getitems__([int(idx)])[0]
