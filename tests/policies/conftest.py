"""Fixtures for the policy tests: tiny LeRobotDatasets written once per session.

Where this sits: dataset -> trainer. The datasets mimic what the project's collector writes
(`observation.image` 64x64 RGB stored as `image`, privileged `observation.state`, `action` in
[-1, 1]) but hold random content, so tests run in seconds. The lead may swap them for the shared
collector fixture in `tests/conftest.py`.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

os.environ.setdefault("HF_HUB_OFFLINE", "1")


@dataclass(frozen=True)
class TinyDataset:
    """A tiny local LeRobotDataset: where it lives and how it was made."""

    repo_id: str
    root: Path
    fps: int
    num_episodes: int
    frames_per_episode: int
    state_dim: int
    action_dim: int = 2


def _write_tiny_dataset(
    root: Path, repo_id: str, fps: int, num_episodes: int, frames: int, state_dim: int, seed: int
) -> TinyDataset:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    features = {
        "observation.image": {
            "dtype": "image",
            "shape": (64, 64, 3),
            "names": ["height", "width", "channels"],
        },
        "observation.state": {"dtype": "float32", "shape": (state_dim,), "names": None},
        "action": {"dtype": "float32", "shape": (2,), "names": None},
    }
    dataset = LeRobotDataset.create(repo_id, fps, features, root=root, use_videos=False)
    rng = np.random.default_rng(seed)
    for _ in range(num_episodes):
        state = rng.uniform(-1.0, 1.0, size=state_dim).astype(np.float32)
        for _ in range(frames):
            action = rng.uniform(-1.0, 1.0, size=2).astype(np.float32)
            image = rng.integers(0, 256, size=(64, 64, 3), dtype=np.uint8)
            dataset.add_frame(
                {
                    "observation.image": image,
                    "observation.state": state.copy(),
                    "action": action,
                    "task": "nav",
                }
            )
            state[:2] += 0.02 * action
        dataset.save_episode()
    dataset.finalize()
    return TinyDataset(repo_id, root, fps, num_episodes, frames, state_dim)


@pytest.fixture(scope="session")
def tiny_nav_dataset(tmp_path_factory: pytest.TempPathFactory) -> TinyDataset:
    """3 episodes x 20 frames, fps 50, state (2,), random 64x64 images and actions in [-1, 1]."""
    root = tmp_path_factory.mktemp("datasets") / "tiny_nav"
    return _write_tiny_dataset(root, "local/tiny_nav", 50, 3, 20, 2, seed=0)


@pytest.fixture(scope="session")
def tiny_driving_dataset(tmp_path_factory: pytest.TempPathFactory) -> TinyDataset:
    """2 episodes x 12 frames, fps 20, state (4,): a second env shape for mismatch tests."""
    root = tmp_path_factory.mktemp("datasets") / "tiny_driving"
    return _write_tiny_dataset(root, "local/tiny_driving", 20, 2, 12, 4, seed=1)
