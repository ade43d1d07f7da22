import numpy as np
import pytest

from idbf_lr.data.hub import HubError, pull_dataset, push_dataset
from tests.fake_hub import FakeHub


def test_push_then_pull_gives_the_same_dataset(tiny_nav_dataset, tmp_path, monkeypatch):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    repo_id, root = tiny_nav_dataset
    hub = FakeHub(tmp_path / "hub").install(monkeypatch)
    url = push_dataset("someone/idbf_nav", root)
    assert url.endswith("someone/idbf_nav")
    assert (hub.repo_dir("someone/idbf_nav") / "meta" / "info.json").exists()
    assert (hub.repo_dir("someone/idbf_nav") / "README.md").exists()  # the dataset card
    assert "v3.0" in hub.tags["someone/idbf_nav"]

    pulled_root = pull_dataset("someone/idbf_nav", tmp_path / "pulled")
    original = LeRobotDataset(repo_id, root=root)
    pulled = LeRobotDataset("someone/idbf_nav", root=pulled_root)
    assert pulled.num_episodes == original.num_episodes and pulled.num_frames == original.num_frames
    for index in (0, len(original) - 1):
        np.testing.assert_array_equal(pulled[index]["action"], original[index]["action"])
        np.testing.assert_array_equal(
            pulled[index]["observation.image"], original[index]["observation.image"]
        )
    assert not (tmp_path / "pulled.download").exists()


def test_pull_of_a_missing_repo_leaves_nothing_behind(tmp_path, monkeypatch):
    FakeHub(tmp_path / "hub").install(monkeypatch)
    with pytest.raises(HubError, match="pull of nobody/missing failed"):
        pull_dataset("nobody/missing", tmp_path / "pulled")
    assert not (tmp_path / "pulled").exists() and not (tmp_path / "pulled.download").exists()


def test_pull_refuses_to_overwrite_an_existing_root(tmp_path, monkeypatch):
    FakeHub(tmp_path / "hub").install(monkeypatch)
    (tmp_path / "pulled").mkdir()
    with pytest.raises(HubError, match="already exists"):
        pull_dataset("someone/x", tmp_path / "pulled")


def test_push_of_a_folder_that_is_not_a_dataset_fails_clearly(tmp_path, monkeypatch):
    FakeHub(tmp_path / "hub").install(monkeypatch)
    with pytest.raises(HubError, match="not a LeRobotDataset"):
        push_dataset("someone/x", tmp_path)
