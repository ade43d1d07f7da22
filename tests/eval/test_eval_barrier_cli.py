"""`idbf-lr eval-barrier` through the command: the barrier report of a tiny checkpoint on a tiny dataset
(env told by the dataset, --bc-density given), and the one-line error of a checkpoint without a BC density."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from idbf_lr.cli import main

REPO = Path(__file__).resolve().parents[2]
SHIPPED_BC_DENSITY = REPO / "policies" / "nav" / "bc_density"


def test_eval_barrier_prints_the_report_of_every_held_out_frame(
    tiny_idbf_checkpoint, tiny_nav_dataset, capsys
):
    from tests.conftest import TINY_EPISODES, TINY_LENGTH

    repo_id, root = tiny_nav_dataset
    main(
        [
            "eval-barrier",
            "--policy",
            str(tiny_idbf_checkpoint),
            "--root",
            str(root),
            "--repo-id",
            repo_id,
            "--bc-density",
            str(SHIPPED_BC_DENSITY),
            "--holdout-fraction",
            "1.0",
        ]
    )
    report = json.loads(capsys.readouterr().out)  # stdout is the report alone: pure JSON
    frames = TINY_EPISODES * TINY_LENGTH
    assert report["episodes"] == TINY_EPISODES  # --holdout-fraction 1.0: every episode
    assert report["b_data"]["n"] == frames and report["b_still_safe"]["n"] == frames
    assert report["b_still_collision"]["n"] == 400 and report["b_still_reached_collision"]["n"] == 400
    assert report["frames_near"] + report["frames_far"] <= frames
    assert report["b_contrastive"]["n"] > 0  # the kept contrastive candidates (several per frame)
    for name in ("b_data", "b_contrastive", "b_still_safe", "b_still_collision"):
        q = report[name]
        assert q["q5"] <= q["q25"] <= q["q50"] <= q["q75"] <= q["q95"], name
    for name in (
        "kept_fraction",
        "auc_safe_vs_collision",
        "auc_safe_vs_reached_collision",
        "fraction_collision_with_b_below_0",
        "fraction_reached_collision_with_b_below_0",
        "fraction_safe_with_b_above_0",
    ):
        assert 0.0 <= report[name] <= 1.0, name
    assert "auc_safe_vs_collision_by_contact" not in report  # driving only


def test_eval_barrier_without_a_bc_density_is_a_one_line_error(
    tiny_idbf_checkpoint, tiny_nav_dataset, capsys
):
    repo_id, root = tiny_nav_dataset
    with pytest.raises(SystemExit) as exit_info:
        main(
            ["eval-barrier", "--policy", str(tiny_idbf_checkpoint), "--root", str(root), "--repo-id", repo_id]
        )
    assert exit_info.value.code == 2
    captured = capsys.readouterr()
    last = [line for line in captured.err.strip().splitlines() if "pybullet build time" not in line][-1]
    assert last.startswith("idbf-lr: error: ") and "records no bc_density checkpoint" in last
    assert "pass --bc-density" in last and captured.out == ""
