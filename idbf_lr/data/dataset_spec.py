"""What training needs to know about a user's own LeRobotDataset, read off its metadata and stats.

Data flow: **dataset** -> trainer. ``idbf-lr train`` without ``--env`` builds its recipe from this: the
camera to learn from (its key and size), the action dimension and box (the dataset's per-dimension action
min and max), whether a state feature exists (the BC density's condition) and its size, the frame rate and
the number of frames.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np


@dataclass(frozen=True)
class DatasetSpec:
    """Attributes: image_key and image_shape ``(C, H, W)``; action_low / action_high ``(m,)`` in dataset
    units; state_key (``None`` if the dataset has no ``observation.state``) and state_dim (its size, 0
    without one); state_mean / state_std ``(state_dim,)`` from the dataset's stats, state units (empty
    without a state or stats); fps (frames per second); total_frames (over all episodes)."""

    image_key: str
    image_shape: tuple[int, int, int]
    action_low: tuple[float, ...]
    action_high: tuple[float, ...]
    state_key: str | None
    fps: float
    state_dim: int = 0
    total_frames: int = 0
    state_mean: tuple[float, ...] = ()
    state_std: tuple[float, ...] = ()

    @property
    def action_dim(self) -> int:
        return len(self.action_low)


def dataset_spec(repo_id: str, root: str | Path, image_key: str | None = None) -> DatasetSpec:
    """The ``DatasetSpec`` of the LeRobotDataset at ``root``.

    Args:
        image_key: the camera to use; ``None`` takes the dataset's only camera.

    Raises:
        ValueError: (one line) no camera, several cameras and no ``image_key``, an unknown ``image_key``,
            or no 1-D float ``action`` feature with min/max stats.
    """
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    if not (Path(root) / "meta" / "info.json").is_file():
        raise ValueError(f"{root} is not a LeRobotDataset (no meta/info.json)")
    meta = LeRobotDatasetMetadata(repo_id, root=root)
    cameras = list(meta.camera_keys)
    if image_key is None:
        if len(cameras) != 1:
            found = ", ".join(cameras) if cameras else "none"
            raise ValueError(f"{root} has {len(cameras)} cameras ({found}): choose one with --image-key")
        image_key = cameras[0]
    elif image_key not in cameras:
        raise ValueError(f"{root} has no camera {image_key!r}; its cameras: {', '.join(cameras) or 'none'}")
    h, w, c = meta.features[image_key]["shape"]
    action = meta.features.get("action")
    if action is None or len(action["shape"]) != 1 or "float" not in action["dtype"]:
        raise ValueError(f"{root} has no 1-D float 'action' feature (found {action})")
    stats = (meta.stats or {}).get("action", {})
    if "min" not in stats or "max" not in stats:
        raise ValueError(f"{root} has no action min/max in meta/stats.json: recompute the dataset's stats")
    low = [float(v) for v in stats["min"]]
    high = [float(v) for v in stats["max"]]
    high = [hi if hi > lo else lo + 1e-3 for lo, hi in zip(low, high, strict=True)]  # a constant dimension
    state = meta.features.get("observation.state")
    state_stats = (meta.stats or {}).get("observation.state", {})
    has_moments = state is not None and "mean" in state_stats and "std" in state_stats
    state_mean = tuple(float(v) for v in np.ravel(state_stats["mean"])) if has_moments else ()
    state_std = tuple(float(v) for v in np.ravel(state_stats["std"])) if has_moments else ()
    return DatasetSpec(
        image_key=image_key,
        image_shape=(int(c), int(h), int(w)),
        action_low=tuple(low),
        action_high=tuple(high),
        state_key="observation.state" if state is not None else None,
        fps=float(meta.fps),
        state_dim=math.prod(state["shape"]) if state is not None else 0,
        total_frames=int(meta.total_frames),
        state_mean=state_mean,
        state_std=state_std,
    )
