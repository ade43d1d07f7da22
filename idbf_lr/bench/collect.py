"""Collection throughput next to the raw simulator step+render rate, measured in the same run.

Data flow: exercises env -> demonstrator -> collector -> LeRobotDataset, writing to a temp folder.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np

from idbf_lr.data.collect import CollectionConfig, collect_dataset
from idbf_lr.data.demonstrators import make_demonstrator


def raw_step_render_rate(env_name: str, frames: int, episode_length: int = 100, seed: int = 0) -> float:
    """Frames per second of ``env.step`` (physics + 64x64 render) under random actions."""
    demonstrator = make_demonstrator(env_name)
    env = demonstrator.env
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    start = time.perf_counter()
    for t in range(frames):
        if t % episode_length == 0:
            env.reset(seed=int(rng.integers(2**31)))
        env.step(rng.uniform(-1, 1, size=2))
    rate = frames / (time.perf_counter() - start)
    env.close()
    return rate


def benchmark_collection(env_name: str, episodes: int, episode_length: int, workers: int = 2) -> dict:
    """Collected frames/s with 1 and ``workers`` processes, the raw rate, and their ratios."""
    frames = episodes * episode_length
    raw = raw_step_render_rate(env_name, frames, episode_length)
    result = {
        "env": env_name,
        "episodes": episodes,
        "episode_length": episode_length,
        "raw_fps": round(raw, 1),
    }
    for count in sorted({1, workers}):
        config = CollectionConfig(
            env=env_name,
            episodes=episodes,
            episode_length=episode_length,
            seed=0,
            shard_size=max(1, -(-episodes // (2 * count))),
        )
        with tempfile.TemporaryDirectory() as tmp:
            start = time.perf_counter()
            collect_dataset(config, f"bench/{env_name}", Path(tmp) / "ds", workers=count)
            fps = frames / (time.perf_counter() - start)
        result[f"collect_fps_workers{count}"] = round(fps, 1)
        result[f"ratio_workers{count}"] = round(fps / raw, 3)
    return result
