"""Floor markings make forward motion visible in the egocentric camera; plain floor and walls hide it."""

from __future__ import annotations

import numpy as np
import pytest

from idbf_lr.envs.ego_driving import EgoDrivingEnv


def forward_change(env: EgoDrivingEnv) -> float:
    """Mean absolute pixel change after 0.75 m straight along the bottom side of the corridor."""
    env.reset(options={"state": [0.0, -15.0, 0.0, 3.0]})
    before = env.render().astype(int)
    for _ in range(5):
        env.advance(np.array([0.2, 0.0]))
    assert env.state[0] == pytest.approx(0.75, abs=0.05)
    return float(np.abs(env.render().astype(int) - before).mean())


def test_forward_motion_is_invisible_on_the_plain_floor_and_visible_with_markings():
    plain, marked = EgoDrivingEnv(), EgoDrivingEnv(floor_marking_spacing=1.0)
    assert forward_change(plain) == 0.0  # why the driving latent cannot carry the car's speed
    assert forward_change(marked) > 5.0
    # Markings are paint: they change no contact or distance.
    for env in (plain, marked):
        env.reset(options={"state": [0.0, -15.0, 0.0, 0.0]})
    assert plain.wall_distance() == marked.wall_distance()
    with pytest.raises(ValueError, match="floor_marking_spacing"):
        EgoDrivingEnv(floor_marking_spacing=-1.0)


def test_env_options_are_recorded_with_the_data_and_used_by_the_prediction_check(tmp_path, capsys):
    import json

    from idbf_lr.cli import main
    from idbf_lr.data.collect import load_collection_config
    from tests.test_golden_outputs import REPO

    root = tmp_path / "marked"
    main(
        [
            "collect",
            "--env",
            "driving",
            "--episodes",
            "2",
            "--episode-length",
            "30",
            "--seed",
            "1",
            "--root",
            str(root),
            "--repo-id",
            "local/marked",
            "--env-option",
            "floor_marking_spacing=1.0",
        ]
    )
    assert load_collection_config(root).env_options == {"floor_marking_spacing": 1.0}
    capsys.readouterr()
    main(
        [
            "eval-model",
            "--policy.path",
            str(REPO / "policies" / "driving" / "idbf"),
            "--root",
            str(root),
            "--repo-id",
            "local/marked",
            "--holdout-fraction",
            "1.0",
            "--prediction-check",
            "--drives",
            "1",
        ]
    )
    report = json.loads(capsys.readouterr().out)
    assert report["env_options"] == {"floor_marking_spacing": 1.0}
    with pytest.raises(SystemExit):
        main(
            [
                "collect",
                "--env",
                "driving",
                "--episodes",
                "1",
                "--root",
                str(tmp_path / "bad"),
                "--env-option",
                "paint",
            ]
        )


def test_evaluation_envs_take_the_same_options():
    from idbf_lr.eval.rollout import make_vector_env

    vec = make_vector_env("driving", 1, 5, {"floor_marking_spacing": 1.0, "initial_heading_noise": 0.3})
    try:
        assert vec.envs[0].unwrapped.floor_marking_spacing == 1.0
        assert vec.envs[0].unwrapped.initial_heading_noise == 0.3
    finally:
        vec.close()
    plain = make_vector_env("driving", 1, 5)
    try:
        assert plain.envs[0].unwrapped.initial_heading_noise == 0.1  # the paper's protocol by default
    finally:
        plain.close()
    with pytest.raises(ValueError, match="unknown env option 'paint'"):
        make_vector_env("driving", 1, 5, {"paint": 1})


def test_an_unknown_env_option_is_refused_before_anything_is_written(tmp_path, capsys):
    from idbf_lr.cli import main

    with pytest.raises(SystemExit) as exit_info:
        main(
            [
                "collect",
                "--env",
                "driving",
                "--episodes",
                "1",
                "--root",
                str(tmp_path / "d"),
                "--env-option",
                "paint=1",
            ]
        )
    assert exit_info.value.code == 2 and "unknown env option 'paint' for driving" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []
