"""`idbf-lr bench collect`: a tiny real run through the command and the report it prints; the worker
counts it measures and the collections it makes (at the collector boundary), leaving no dataset behind."""

from __future__ import annotations

import json
import tempfile
from pathlib import Path

import idbf_lr.bench.collect as bench_collect
from idbf_lr.cli import main


def test_bench_collect_prints_raw_and_collected_rates_of_a_tiny_run(tmp_path, monkeypatch, capsys):
    scratch = tmp_path / "scratch"
    scratch.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(scratch))  # where the bench's temporary dataset goes
    main(["bench", "collect", "--envs", "nav", "--episodes", "2", "--episode-length", "10", "--workers", "1"])
    (result,) = json.loads(capsys.readouterr().out)  # one env, stdout pure JSON
    assert set(result) == {
        "env",
        "episodes",
        "episode_length",
        "raw_fps",
        "collect_fps_workers1",
        "ratio_workers1",
    }
    assert (result["env"], result["episodes"], result["episode_length"]) == ("nav", 2, 10)
    assert result["raw_fps"] > 0 and result["collect_fps_workers1"] > 0
    # the ratio is of the unrounded rates; the printed rates are rounded to 0.1 frames/s
    expected = result["collect_fps_workers1"] / result["raw_fps"]
    assert abs(result["ratio_workers1"] - expected) <= 5e-4 + 0.05 / result["raw_fps"] + 1e-9
    assert not list(scratch.rglob("info.json"))  # the collected dataset was temporary (torch may cache here)


def test_bench_collect_times_one_and_n_workers_with_half_as_many_shards_each(tmp_path, monkeypatch):
    calls: list[dict] = []

    def fake_collect(config, repo_id: str, root: Path, workers: int = 1) -> Path:
        calls.append({"config": config, "repo_id": repo_id, "root": Path(root), "workers": workers})
        Path(root).mkdir(parents=True)
        return Path(root)

    monkeypatch.setattr(bench_collect, "collect_dataset", fake_collect)
    monkeypatch.setattr(bench_collect, "raw_step_render_rate", lambda env, frames, length: 1000.0)
    result = bench_collect.benchmark_collection("nav", episodes=5, episode_length=7, workers=3)

    assert [c["workers"] for c in calls] == [1, 3]
    assert [c["config"].shard_size for c in calls] == [3, 1]  # ceil(5 / (2 * workers)): 2 shards per worker
    for call in calls:
        assert (call["config"].env, call["config"].episodes, call["config"].episode_length) == ("nav", 5, 7)
        assert call["repo_id"] == "bench/nav" and not call["root"].exists()  # removed after timing
    assert result["raw_fps"] == 1000.0
    assert set(result) >= {"collect_fps_workers1", "collect_fps_workers3", "ratio_workers1", "ratio_workers3"}
    for count in (1, 3):
        assert result[f"collect_fps_workers{count}"] > 0
        assert abs(result[f"ratio_workers{count}"] - result[f"collect_fps_workers{count}"] / 1000.0) <= 1e-3
