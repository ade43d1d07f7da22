"""The decoded frame store: the batches it serves equal LeRobotDataset's, and a bad store is never used."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from idbf_lr.data.collect import CollectionConfig, collect_dataset
from idbf_lr.data.frame_cache import HEADER_FILE, FrameCachedDataset, FrameStore, dataset_fingerprint

SEQUENCE = 9  # frames per sample, as the idbf recipe trains


def sequence_dataset(repo_id: str, root: Path, episodes: list[int] | None = None, **kwargs) -> LeRobotDataset:
    fps = json.loads((root / "meta" / "info.json").read_text())["fps"]
    deltas = [i / fps for i in range(SEQUENCE)]
    keys = ("observation.image", "observation.state", "action")
    return LeRobotDataset(
        repo_id, root=root, episodes=episodes, delta_timestamps=dict.fromkeys(keys, deltas), **kwargs
    )


def batches(dataset, indices: list[int], num_workers: int) -> list[dict]:
    torch.manual_seed(0)
    loader = torch.utils.data.DataLoader(
        dataset, batch_size=4, sampler=indices, num_workers=num_workers, shuffle=False
    )
    return list(loader)


def assert_same_batches(expected: list[dict], got: list[dict]) -> None:
    assert len(expected) == len(got)
    for a, b in zip(expected, got, strict=True):
        assert set(a) == set(b)
        for key in a:
            if isinstance(a[key], torch.Tensor):
                assert a[key].dtype == b[key].dtype and a[key].shape == b[key].shape, key
                assert torch.equal(a[key], b[key]), key
            else:
                assert a[key] == b[key], key


@pytest.mark.parametrize("env", ["nav", "driving"])
@pytest.mark.parametrize("num_workers", [0, 2])
def test_cached_batches_equal_lerobot_batches(env, num_workers, request, tmp_path):
    repo_id, root = request.getfixturevalue(f"tiny_{env}_dataset")
    plain = sequence_dataset(repo_id, root)
    cached = FrameCachedDataset(plain, cache_dir=tmp_path)
    # Starts, ends (padded sequences), across episode boundaries, in a shuffled order.
    indices = [0, 59, 19, 20, 21, 5, 40, 12, 58, 33, 1, 39]
    assert_same_batches(batches(plain, indices, 0), batches(cached, indices, num_workers))
    assert cached.num_frames == plain.num_frames and cached.meta is plain.meta  # LeRobot's own attributes


def test_single_frames_and_an_episode_subset_match_too(tiny_nav_dataset, tmp_path):
    repo_id, root = tiny_nav_dataset
    for plain in (LeRobotDataset(repo_id, root=root), sequence_dataset(repo_id, root, episodes=[0, 2])):
        cached = FrameCachedDataset(plain, cache_dir=tmp_path)
        indices = list(range(len(plain)))[::3]
        assert_same_batches(batches(plain, indices, 0), batches(cached, indices, 0))


def test_video_datasets_are_served_from_the_store(tmp_path):
    config = CollectionConfig(env="nav", episodes=2, episode_length=10, seed=0, videos=True, shard_size=1)
    root = collect_dataset(config, "local/vid", tmp_path / "vid")
    plain = sequence_dataset("local/vid", root, video_backend="pyav")
    cached = FrameCachedDataset(plain, cache_dir=tmp_path / "cache")
    indices = [0, 9, 10, 15, 3]
    assert_same_batches(batches(plain, indices, 0), batches(cached, indices, 0))


def test_a_truncated_or_foreign_store_is_rebuilt_never_used(tiny_driving_dataset, tmp_path):
    repo_id, root = tiny_driving_dataset
    plain = sequence_dataset(repo_id, root)
    first = FrameCachedDataset(plain, cache_dir=tmp_path).store
    data_file = FrameStore.data_file(first.folder, "observation.image")
    full = data_file.stat().st_size
    expected = first.read("observation.image", 0, plain.num_frames).copy()

    with open(data_file, "r+b") as f:  # an interrupted build or a full disk
        f.truncate(full // 2)
    store = FrameCachedDataset(plain, cache_dir=tmp_path).store
    assert data_file.stat().st_size == full
    np.testing.assert_array_equal(store.read("observation.image", 0, plain.num_frames), expected)

    header = json.loads((first.folder / HEADER_FILE).read_text())
    header["total_frames"] += 1  # the header of another dataset under this fingerprint
    (first.folder / HEADER_FILE).write_text(json.dumps(header))
    store = FrameCachedDataset(plain, cache_dir=tmp_path).store
    assert store.header.total_frames == plain.num_frames
    np.testing.assert_array_equal(store.read("observation.image", 0, plain.num_frames), expected)


def test_a_changed_dataset_gets_a_new_store(tmp_path):
    config = CollectionConfig(env="nav", episodes=2, episode_length=10, seed=0, shard_size=1)
    root = collect_dataset(config, "local/grow", tmp_path / "grow")
    before = dataset_fingerprint(root)
    FrameCachedDataset(LeRobotDataset("local/grow", root=root), cache_dir=tmp_path / "cache")
    grown = CollectionConfig(env="nav", episodes=3, episode_length=10, seed=0, shard_size=1)
    collect_dataset(grown, "local/grow", root, resume=True)
    assert dataset_fingerprint(root) != before
    plain = LeRobotDataset("local/grow", root=root)
    cached = FrameCachedDataset(plain, cache_dir=tmp_path / "cache")
    assert cached.store.header.total_frames == 30
    indices = list(range(30))
    assert_same_batches(batches(plain, indices, 0), batches(cached, indices, 0))


def test_nothing_is_written_into_the_dataset_folder(tiny_nav_dataset, tmp_path):
    repo_id, root = tiny_nav_dataset
    listing = sorted(str(p.relative_to(root)) for p in root.rglob("*"))
    mode = root.stat().st_mode
    os.chmod(root, 0o555)  # read-only, as a dataset in a shared or hub cache folder would be
    try:
        FrameCachedDataset(LeRobotDataset(repo_id, root=root), cache_dir=tmp_path / "cache")
    finally:
        os.chmod(root, mode)
    assert sorted(str(p.relative_to(root)) for p in root.rglob("*")) == listing


def test_idbf_lr_train_uses_the_frame_store_by_default(tiny_nav_dataset, tmp_path):
    from tests.policies.conftest import offline_env

    repo_id, root = tiny_nav_dataset
    cache = tmp_path / "cache"
    command = [
        sys.executable,
        "-m",
        "idbf_lr.cli",
        "train",
        "--env",
        "nav",
        "--policy.type",
        "bc_density",
        "--root",
        str(root),
        "--repo-id",
        repo_id,
        "--output-dir",
        str(tmp_path / "out"),
        "--no-check",  # the trust report has its own tests
        "--frame-cache-dir",
        str(cache),
        "--",
        "--steps=2",
        "--batch_size=8",
        "--save_freq=2",
        "--num_workers=0",
    ]
    result = subprocess.run(command, capture_output=True, text=True, env=offline_env(), timeout=300)
    assert result.returncode == 0, result.stderr[-3000:]
    assert (cache / dataset_fingerprint(root) / HEADER_FILE).is_file()
    assert (tmp_path / "out" / "checkpoints" / "000002" / "pretrained_model" / "model.safetensors").is_file()


def test_features_a_policy_does_not_read_are_left_out(tiny_nav_dataset, tmp_path):
    repo_id, root = tiny_nav_dataset
    plain = sequence_dataset(repo_id, root)
    cached = FrameCachedDataset(plain, cache_dir=tmp_path, keys=["observation.state", "action"])
    item, expected = cached[7], plain[7]
    assert set(item) == {"observation.state", "action", "observation.state_is_pad", "action_is_pad"}
    for key in item:
        assert torch.equal(item[key], expected[key]), key
    images = FrameCachedDataset(plain, cache_dir=tmp_path, keys=["observation.image", "task"])[7]
    assert set(images) == {"observation.image", "observation.image_is_pad", "task"}
    assert torch.equal(images["observation.image"], expected["observation.image"])
    with pytest.raises(ValueError, match="not in the dataset"):
        FrameCachedDataset(plain, cache_dir=tmp_path, keys=["observation.images.wrist"])


def test_training_serves_an_idbf_the_state_before_its_features_are_known(
    tiny_nav_dataset, tmp_path, monkeypatch
):
    """LeRobot's trainer builds the dataset before it fills the policy's features in: an idbf (whose BC
    density or proprioceptive encoder reads the state) still gets the state, and a key the dataset lacks
    is left out rather than refused."""
    from types import SimpleNamespace

    from lerobot.scripts import lerobot_train

    from idbf_lr.policies.idbf.configuration_idbf import IDBFConfig
    from idbf_lr.train import frame_cached_training

    repo_id, root = tiny_nav_dataset
    plain = sequence_dataset(repo_id, root)
    monkeypatch.setattr(lerobot_train, "make_dataset", lambda cfg: plain)
    idbf = IDBFConfig(device="cpu")
    assert not idbf.input_features  # as at the trainer's make_dataset
    asks_for_more = SimpleNamespace(batch_keys=("observation.image", "action", "observation.speed"))
    with frame_cached_training(tmp_path):
        served = [
            lerobot_train.make_dataset(SimpleNamespace(dataset=SimpleNamespace(streaming=False), policy=p))[3]
            for p in (idbf, asks_for_more)
        ]
    assert {"observation.image", "observation.state", "action"} <= set(served[0])
    assert torch.equal(served[0]["observation.state"], plain[3]["observation.state"])
    assert "observation.state" not in served[1] and "observation.image" in served[1]


def test_processes_that_reach_a_missing_store_together_build_it_once(tiny_nav_dataset, tmp_path, monkeypatch):
    """The ranks of a ``torchrun`` run, or two trainings, may open one missing store at once: the first
    builds it under its lock, the others wait for the lock and read what it built."""
    import threading
    import time

    from idbf_lr.data import frame_cache

    repo_id, root = tiny_nav_dataset
    plain = LeRobotDataset(repo_id, root=root)
    builds: list[int] = []
    build = frame_cache.build_frame_store

    def slow_build(*args, **kwargs):
        builds.append(threading.get_ident())
        time.sleep(0.5)  # the others arrive while it builds
        return build(*args, **kwargs)

    monkeypatch.setattr(frame_cache, "build_frame_store", slow_build)
    together = threading.Barrier(3)
    stores: list[FrameStore] = []

    def open_store() -> None:
        together.wait()
        stores.append(FrameStore.open_or_build(plain, tmp_path, progress=False))

    threads = [threading.Thread(target=open_store) for _ in range(3)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(timeout=60)
    assert len(builds) == 1 and len(stores) == 3
    expected = stores[0].read("observation.image", 0, plain.num_frames)
    for store in stores[1:]:
        np.testing.assert_array_equal(store.read("observation.image", 0, plain.num_frames), expected)
    fingerprint = dataset_fingerprint(root)
    assert sorted(os.listdir(tmp_path)) == [fingerprint, f"{fingerprint}.lock"]
