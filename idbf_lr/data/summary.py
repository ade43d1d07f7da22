"""What a LeRobotDataset on disk holds: env, episodes, frames, fps, features and collection settings.

Data flow: dataset -> a JSON-able summary (``idbf-lr collect``, ``pull`` and ``info`` print it). Reads
only the local folder's metadata, offline; nothing here collects, trains or reaches the hub.
"""

from __future__ import annotations

import contextlib
import sys
from dataclasses import asdict
from pathlib import Path

from idbf_lr.data.collect import env_of_dataset, load_collection_config


def dataset_summary(root: str | Path) -> dict:
    """Env, episodes, frames, fps, features and collection settings of the LeRobotDataset at ``root``
    (read through LeRobot's ``LeRobotDatasetMetadata``, offline)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    root = Path(root)
    if not (root / "meta" / "info.json").exists():
        raise ValueError(f"{root} is not a LeRobotDataset (no meta/info.json)")
    with contextlib.redirect_stdout(sys.stderr):  # LeRobot's loader prints; callers print JSON
        meta = LeRobotDatasetMetadata(f"local/{root.name}", root=root)
    collection = load_collection_config(root)
    try:
        env = env_of_dataset(root)
    except ValueError:
        env = None
    return {
        "root": str(root),
        "env": env,
        "codebase_version": meta.info.get("codebase_version"),
        "episodes": meta.total_episodes,
        "frames": meta.total_frames,
        "fps": meta.fps,
        "features": {k: {"dtype": v["dtype"], "shape": list(v["shape"])} for k, v in meta.features.items()},
        "collection": asdict(collection) if collection is not None else None,
    }


__all__ = ["dataset_summary"]
