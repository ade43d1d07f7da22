"""`idbf-lr push` and `idbf-lr pull` end to end against the fake hub (tests/fake_hub.py): a tiny dataset
pushed and pulled back through the command, loaded with LeRobotDataset; bad input ends in one line."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from idbf_lr.cli import main
from tests.fake_hub import FakeHub


def _stderr_last_line(err: str) -> str:
    lines = [line for line in err.strip().splitlines() if "pybullet build time" not in line]
    return lines[-1]


def test_push_then_pull_through_the_cli_round_trips_the_dataset(
    tiny_nav_dataset, tmp_path, monkeypatch, capsys
):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    repo_id, root = tiny_nav_dataset
    hub = FakeHub(tmp_path / "hub").install(monkeypatch)
    created: list[dict] = []
    create_repo = hub.create_repo

    def recording_create_repo(repo_id: str, **kwargs: object) -> object:
        created.append({"repo_id": repo_id, **kwargs})
        return create_repo(repo_id, **kwargs)

    monkeypatch.setattr(hub, "create_repo", recording_create_repo)

    main(["push", "--repo-id", "someone/idbf_nav", "--root", str(root), "--private"])
    assert capsys.readouterr().out.strip() == "https://huggingface.co/datasets/someone/idbf_nav"
    assert [c["repo_id"] for c in created] == ["someone/idbf_nav"] and created[0]["private"] is True
    stored = hub.repo_dir("someone/idbf_nav")
    assert (stored / "meta" / "info.json").is_file() and (stored / "README.md").is_file()
    assert sorted(p.name for p in (stored / "data").rglob("*.parquet"))  # the frames went up
    assert "v3.0" in hub.tags["someone/idbf_nav"]  # LeRobot's codebase version, what pull resolves

    pulled_root = tmp_path / "pulled"
    main(["pull", "--repo-id", "someone/idbf_nav", "--root", str(pulled_root)])
    summary = json.loads(capsys.readouterr().out)  # stdout is the summary alone: pure JSON
    original = LeRobotDataset(repo_id, root=root)
    assert summary["root"] == str(pulled_root) and summary["env"] == "nav"
    assert (summary["episodes"], summary["frames"]) == (original.num_episodes, original.num_frames)
    assert not (tmp_path / "pulled.download").exists()

    pulled = LeRobotDataset("someone/idbf_nav", root=pulled_root)
    assert (pulled.num_episodes, pulled.num_frames) == (original.num_episodes, original.num_frames)
    for index in (0, len(original) // 2, len(original) - 1):
        for key in ("action", "observation.state", "observation.image", "episode_index", "frame_index"):
            np.testing.assert_array_equal(pulled[index][key], original[index][key])


def test_pull_force_replaces_an_existing_root_and_push_to_a_branch_creates_it(
    tiny_nav_dataset, tmp_path, monkeypatch, capsys
):
    _, root = tiny_nav_dataset
    hub = FakeHub(tmp_path / "hub").install(monkeypatch)
    main(["push", "--repo-id", "someone/idbf_nav", "--root", str(root), "--branch", "dev", "--no-videos"])
    assert "create_branch" in hub.calls
    target = tmp_path / "pulled"
    target.mkdir()
    (target / "stale.txt").write_text("from an earlier pull")
    capsys.readouterr()
    main(["pull", "--repo-id", "someone/idbf_nav", "--root", str(target), "--force"])
    assert json.loads(capsys.readouterr().out)["episodes"] == 3
    assert not (target / "stale.txt").exists() and (target / "meta" / "info.json").is_file()


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["pull", "--repo-id", "nobody/missing", "--root", "{tmp}/pulled"], "pull of nobody/missing failed"),
        (["pull", "--repo-id", "someone/x", "--root", "{tmp}/exists"], "already exists"),
        (["push", "--repo-id", "someone/x", "--root", "{tmp}/exists"], "is not a LeRobotDataset"),
    ],
)
def test_bad_push_or_pull_is_a_one_line_error_and_leaves_nothing_behind(
    argv: list[str], message: str, tmp_path: Path, monkeypatch, capsys
):
    hub = FakeHub(tmp_path / "hub").install(monkeypatch)
    (tmp_path / "exists").mkdir()
    with pytest.raises(SystemExit) as exit_info:
        main([arg.format(tmp=tmp_path) for arg in argv])
    assert exit_info.value.code == 2
    captured = capsys.readouterr()
    last = _stderr_last_line(captured.err)
    assert last.startswith("idbf-lr: error: ") and message in last
    assert "Traceback" not in captured.err and captured.out == ""
    assert not (tmp_path / "pulled").exists() and not (tmp_path / "pulled.download").exists()
    assert list((tmp_path / "exists").iterdir()) == [] and "upload_folder" not in hub.calls
