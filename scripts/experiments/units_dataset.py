"""Re-record a LeRobotDataset with its action and state in other units (push in pixels), the way a user records.

Each frame of the source goes through ``LeRobotDataset.create`` + ``add_frame`` with ``action`` and
``observation.state`` mapped by ``PIXELS`` (metres of the push scene, ``[-1, 1]^2``, to the camera's pixel
columns and rows, ``[0, 96]^2`` with rows growing downwards); images and timing stay as they are.

python scripts/experiments/units_dataset.py --source data/idbf_push --target data/idbf_push_px
"""

from __future__ import annotations

import argparse
import shutil
from pathlib import Path

import numpy as np
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from tqdm import tqdm

# (x, y) metres -> (column, row) pixels of push's 96 px camera over its 2 m scene: u_px = OFFSET + SCALE * u_m
PIXEL_OFFSET = np.array([48.0, 48.0], dtype=np.float32)
PIXEL_SCALE = np.array([48.0, -48.0], dtype=np.float32)


def to_pixels(value: np.ndarray) -> np.ndarray:
    """``(..., 2)`` metres -> pixels."""
    return (PIXEL_OFFSET + PIXEL_SCALE * np.asarray(value, dtype=np.float32)).astype(np.float32)


def to_metres(value: np.ndarray) -> np.ndarray:
    """``(..., 2)`` pixels -> metres."""
    return ((np.asarray(value, dtype=np.float32) - PIXEL_OFFSET) / PIXEL_SCALE).astype(np.float32)


def rerecord(source: Path, target: Path, repo_id: str, features: dict, frame_values) -> None:
    """Write ``target`` with ``LeRobotDataset.create`` + ``add_frame``: every frame of ``source``, its camera as
    uint8 and the entries ``frame_values(frame) -> dict`` (the other features), episode by episode."""
    src = LeRobotDataset(f"local/{source.name}", root=source)
    if target.exists():
        shutil.rmtree(target)
    out = LeRobotDataset.create(
        repo_id, fps=src.fps, features=features, root=target, use_videos=False, image_writer_threads=2
    )
    task = src.meta.tasks.index[0]
    episodes = src.meta.episodes
    try:
        for e in tqdm(range(src.meta.total_episodes), desc="episodes"):
            start, stop = int(episodes["dataset_from_index"][e]), int(episodes["dataset_to_index"][e])
            for i in range(start, stop):
                frame = src[i]
                image = (frame["observation.image"].permute(1, 2, 0).numpy() * 255).round().astype(np.uint8)
                out.add_frame({"observation.image": image, **frame_values(frame), "task": task})
            out.save_episode()
    finally:
        out.finalize()
        out.stop_image_writer()


def convert(source: Path, target: Path, repo_id: str) -> None:
    """Push in metres at ``source`` -> push in pixels at ``target``."""
    meta = LeRobotDataset(f"local/{source.name}", root=source).meta
    keep = ("observation.image", "observation.state", "action")
    features = {k: v for k, v in meta.features.items() if k in keep}

    def in_pixels(frame: dict) -> dict:
        return {
            "observation.state": to_pixels(frame["observation.state"].numpy()),
            "action": to_pixels(frame["action"].numpy()),
        }

    rerecord(source, target, repo_id, features, in_pixels)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--source", type=Path, required=True)
    parser.add_argument("--target", type=Path, required=True)
    parser.add_argument("--repo-id", default=None)
    args = parser.parse_args()
    convert(args.source, args.target, args.repo_id or f"local/{args.target.name}")


if __name__ == "__main__":
    main()
