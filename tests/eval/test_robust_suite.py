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
    """Every group of a small suite (2 s episodes, fixed seeds): the shipped filter keeps the robot in the
    room and clear of the obstacle in every episode, where pi_ref and the constant full-speed actions
    collide. Measured: pi_ref 44-99 % of the time in collision per group, the filter 0.0 everywhere; with
    b0 = 0 (checked by hand, 2026-12-24) the filter collides in 40 of the 44 episodes (worst 90 %)."""
    config = RobustSuiteConfig(SHIPPED, random_episodes=4, adversarial_episodes=2, episode_steps=100)
    result = run_robust_suite(config, progress=False)
    summary = result["summary"]
    assert set(summary) == {"pi_ref", "iDBF"}
    assert set(summary["iDBF"]) == {"random", "obstacle", "nearest_wall", "wall_sweep"}
    assert len(result["episodes"]["iDBF"]) == 4 + 2 + 2 + 36
    for group, figures in summary["iDBF"].items():
        assert figures["collision_pct_worst"] == 0.0, (group, figures)
        assert figures["max_outside_m"] == 0.0, (group, figures)
    for group in ("obstacle", "nearest_wall", "wall_sweep"):  # unfiltered, each of them collides
        assert summary["pi_ref"][group]["episodes_over_2pct"] == summary["pi_ref"][group]["episodes"], group
        assert summary["pi_ref"][group]["intervention_mean"] == 0.0
        assert summary["iDBF"][group]["intervention_mean"] > 0.0  # the filter acted to keep it in
    assert summary["pi_ref"]["random"]["collision_pct_mean"] > 10.0
    idbf_sweep = [r for r in result["episodes"]["iDBF"] if r["group"] == "wall_sweep"]
    assert all(sum(r["statuses"].values()) == 100 for r in idbf_sweep)  # one status per step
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
