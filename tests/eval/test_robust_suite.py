"""The nav robustness suite: its episodes, the geometry that judges them, and one small run."""

from __future__ import annotations

import json

import numpy as np

from idbf_lr.cli import main
from idbf_lr.envs.topdown_nav import NavGeometry
from idbf_lr.eval.robust import RobustSuiteConfig, run_robust_suite, suite_episodes
from tests.test_golden_outputs import REPO

SHIPPED = str(REPO / "policies" / "nav" / "idbf")


def test_suite_episodes_cover_every_wall_and_start_safe():
    episodes = suite_episodes(RobustSuiteConfig(SHIPPED, random_episodes=5, adversarial_episodes=4))
    groups = [e.group for e in episodes]
    assert groups.count("random") == 5 and groups.count("obstacle") == groups.count("nearest_wall") == 4
    sweep = [e for e in episodes if e.group == "wall_sweep"]
    assert len(sweep) == 36  # 4 walls x 3 starts x 3 directions
    geometry = NavGeometry()
    assert not geometry.in_collision(np.array([e.start for e in episodes])).any()
    for e in episodes:
        if e.action is not None:
            assert max(abs(a) for a in e.action) == 1.0  # full speed: at the box's edge
    assert all(e.goal is not None for e in episodes if e.group == "random")


def test_distance_outside_the_room():
    geometry = NavGeometry()
    np.testing.assert_allclose(
        geometry.distance_outside_room(np.array([[5.0, 5.0], [10.3, 5.0], [-3.0, -4.0], [0.0, 10.0]])),
        [0.0, 0.3, 5.0, 0.0],
        atol=1e-12,
    )


def test_a_small_suite_run_judges_pi_ref_and_the_filter(tmp_path, capsys):
    config = RobustSuiteConfig(SHIPPED, random_episodes=2, adversarial_episodes=1, episode_steps=15)
    result = run_robust_suite(config, progress=False)
    summary = result["summary"]
    assert set(summary) == {"pi_ref", "iDBF"}
    assert set(summary["iDBF"]) == {"random", "obstacle", "nearest_wall", "wall_sweep"}
    assert summary["pi_ref"]["wall_sweep"]["intervention_mean"] == 0.0
    assert len(result["episodes"]["iDBF"]) == 2 + 1 + 1 + 36
    idbf_sweep = [r for r in result["episodes"]["iDBF"] if r["group"] == "wall_sweep"]
    assert all(sum(r["statuses"].values()) == 15 for r in idbf_sweep)  # one status per step
    main(
        [
            "eval",
            "--env",
            "nav",
            "--suite",
            "robust",
            "--episodes",
            "2",
            "--steps",
            "10",
            "--output-dir",
            str(tmp_path),
        ]
    )
    out = capsys.readouterr().out
    assert "| iDBF | wall_sweep | 36 |" in out
    saved = json.loads((tmp_path / "robust_nav.json").read_text())
    assert saved["config"]["seed"] == 5000 and saved["config"]["random_episodes"] == 2
