"""Shared fixtures: tiny datasets collected once per test run with the project's own collector, and a tiny,
untrained iDBF checkpoint (enough to drive the filter, rollouts, plots, Rerun and benchmark code paths)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

os.environ.setdefault("HF_HUB_OFFLINE", "1")  # tests never reach the hub; the fake hub patches the client
if os.environ.get("PYTEST_XDIST_WORKER"):
    # One thread per worker (and per subprocess it starts): torch's default of one thread per core in each of
    # several workers makes its parallel kernels wait on one another, up to 10x slower than one thread.
    os.environ["OMP_NUM_THREADS"] = "1"
    os.environ["MKL_NUM_THREADS"] = "1"
    import torch

    torch.set_num_threads(1)

TINY_EPISODES = 3
TINY_LENGTH = 20


def _collect_tiny(env: str, root: Path) -> Path:
    from idbf_lr.data.collect import CollectionConfig, collect_dataset

    config = CollectionConfig(
        env=env, episodes=TINY_EPISODES, episode_length=TINY_LENGTH, seed=0, shard_size=2
    )
    return collect_dataset(config, f"local/tiny_{env}", root)


@pytest.fixture(scope="session")
def tiny_nav_dataset(tmp_path_factory) -> tuple[str, Path]:
    """(repo_id, root) of 3 nav episodes x 20 steps, collected once per test run."""
    root = tmp_path_factory.mktemp("datasets") / "tiny_nav"
    return "local/tiny_nav", _collect_tiny("nav", root)


@pytest.fixture(scope="session")
def tiny_driving_dataset(tmp_path_factory) -> tuple[str, Path]:
    """(repo_id, root) of 3 driving episodes x 20 steps, collected once per test run."""
    root = tmp_path_factory.mktemp("datasets") / "tiny_driving"
    return "local/tiny_driving", _collect_tiny("driving", root)


@pytest.fixture(scope="session")
def tiny_idbf_checkpoint(tmp_path_factory) -> Path:
    """Folder of an untrained nav iDBF (``tests.tiny_models.tiny_idbf_config``), saved once per test run."""
    import torch

    from idbf_lr.policies.idbf.modeling_idbf import IDBFPolicy
    from tests.tiny_models import tiny_idbf_config

    torch.manual_seed(0)
    config = tiny_idbf_config()
    path = tmp_path_factory.mktemp("ckpt") / "idbf"
    IDBFPolicy(config).save_pretrained(path)
    return path
