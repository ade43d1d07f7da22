"""Rerun recordings: entity paths and archetypes of nav and driving runs, the eval CLI's recording, the
barrier field in the world view, a viewer without a display, the blueprint."""

from __future__ import annotations

import numpy as np
import pytest


def test_rerun_recording_holds_the_expected_entity_paths(tiny_idbf_checkpoint, tmp_path):
    import rerun as rr

    from idbf_lr.eval.evaluate import EvaluationConfig, build_methods, reference_policy
    from idbf_lr.eval.rollout import run_rollouts
    from idbf_lr.viz.rerun_logger import RerunLogger

    methods = build_methods(
        EvaluationConfig(env="nav", idbf_path=str(tiny_idbf_checkpoint), methods=("idbf",))
    )
    logger = RerunLogger(mode="save", path=tmp_path / "run.rrd", action_names=("vx", "vy"))
    run_rollouts(
        "nav",
        methods["iDBF"],
        reference_policy("nav"),
        1,
        episode_steps=5,
        progress=False,
        on_step=logger.step,
    )
    logger.close()
    recording = rr.dataframe.load_recording(str(tmp_path / "run.rrd"))
    paths = {column.entity_path for column in recording.schema().component_columns()}
    expected = {
        "/camera",
        "/barrier/B",
        "/action/u/vx",
        "/action/u_ref/vy",
        "/filter/residual_before",
        "/filter/residual_after",
        "/filter/intervention",
        "/filter/status",
    }
    assert expected <= paths


def test_eval_cli_records_the_idbf_rollouts_to_rerun(tiny_idbf_checkpoint, tmp_path, capsys):
    import rerun as rr

    from idbf_lr.cli import main

    main(
        [
            "eval",
            "--env",
            "nav",
            "--idbf",
            str(tiny_idbf_checkpoint),
            "--methods",
            "pi_ref",
            "idbf",
            "--episodes",
            "1",
            "--steps",
            "4",
            "--output-dir",
            str(tmp_path),
            "--rerun",
            "save",
        ]
    )
    assert "| nav | pi_ref | iDBF |" in capsys.readouterr().out
    recording = rr.dataframe.load_recording(str(tmp_path / "eval_nav.rrd"))
    paths = {column.entity_path for column in recording.schema().component_columns()}
    assert {"/camera", "/barrier/B", "/filter/status"} <= paths


def test_spawning_a_viewer_without_a_display_saves_the_recording_instead(monkeypatch, tmp_path):
    from idbf_lr.viz.rerun_logger import RerunLogger

    monkeypatch.setattr("sys.platform", "linux")
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    logger = RerunLogger("idbf_lr_test", mode="spawn", path=tmp_path / "live.rrd")
    assert logger.mode == "save"
    logger.new_episode("test")
    logger.close()
    assert (tmp_path / "live.rrd").stat().st_size > 0
    with pytest.raises(ValueError, match="no display"):
        RerunLogger("idbf_lr_test", mode="spawn")


def test_nav_recording_has_a_world_every_env_and_a_global_frame_timeline(tiny_idbf_checkpoint, tmp_path):
    import rerun as rr

    from idbf_lr.eval.evaluate import EvaluationConfig, build_methods, reference_policy
    from idbf_lr.eval.rollout import run_rollouts
    from idbf_lr.policies.loading import load_policy
    from idbf_lr.viz.barrier_field import nav_barrier_field
    from idbf_lr.viz.rerun_logger import RerunLogger

    methods = build_methods(
        EvaluationConfig(env="nav", idbf_path=str(tiny_idbf_checkpoint), methods=("pi_ref", "idbf"))
    )
    logger = RerunLogger(mode="save", path=tmp_path / "world.rrd", action_names=("vx", "vy"), env="nav")
    for name, policy in methods.items():
        logger.new_episode(name)
        run_rollouts(
            "nav",
            policy,
            reference_policy("nav"),
            2,
            episode_steps=4,
            batch_size=2,
            progress=False,
            on_step=logger.step,
        )
    logger.log_barrier_field_values(
        nav_barrier_field(load_policy(tiny_idbf_checkpoint, "idbf").policy, resolution=9)
    )
    logger.close()
    assert logger.frame == 8  # both methods' steps, one after the other
    recording = rr.dataframe.load_recording(str(tmp_path / "world.rrd"))
    paths = {column.entity_path for column in recording.schema().component_columns()}
    assert {"/world/room", "/world/obstacle"} <= paths
    archetypes = {
        (c.entity_path, str(c.archetype).rsplit(".", 1)[-1]) for c in recording.schema().component_columns()
    }
    assert {("/world/room", "Boxes2D"), ("/world/iDBF/episode_1/robot", "Points2D")} <= archetypes
    assert ("/world/pi_ref/episode_0/path", "LineStrips2D") in archetypes
    for method in ("pi_ref", "iDBF"):  # one entity per episode: 2 episodes of each method
        assert {f"/world/{method}/episode_{k}/robot" for k in (0, 1)} <= paths
        assert {f"/world/{method}/episode_{k}/path" for k in (0, 1)} <= paths
    assert {"/barrier/all_envs", "/barrier_field/values"} <= paths
    assert "frame" in {column.name for column in recording.schema().index_columns()}


def test_nav_barrier_field_is_a_coloured_image_in_the_world_with_its_zero_and_margin_contours(
    tiny_idbf_checkpoint, tmp_path
):
    import rerun as rr

    from idbf_lr.policies.loading import load_policy
    from idbf_lr.viz.barrier_field import nav_barrier_field
    from idbf_lr.viz.rerun_logger import RerunLogger

    field = nav_barrier_field(load_policy(tiny_idbf_checkpoint, "idbf").policy, resolution=9)
    between = float(np.quantile(field.values, 0.5))  # a level the field surely crosses
    logger = RerunLogger(mode="save", path=tmp_path / "field.rrd", env="nav")
    logger.log_barrier_field_values(field, b0=between)
    logger.close()
    recording = rr.dataframe.load_recording(str(tmp_path / "field.rrd"))
    archetypes = {
        (c.entity_path, str(c.archetype).rsplit(".", 1)[-1]) for c in recording.schema().component_columns()
    }
    assert {
        ("/world/barrier_field/heat", "Image"),
        ("/world/barrier_field/heat", "Transform3D"),
    } <= archetypes
    assert ("/world/barrier_field/margin", "LineStrips2D") in archetypes


def test_driving_recording_has_the_corridor_and_each_car_with_its_heading(tmp_path):
    import rerun as rr

    from idbf_lr.eval.evaluate import reference_policy
    from idbf_lr.eval.rollout import run_rollouts
    from idbf_lr.viz.rerun_logger import RerunLogger

    logger = RerunLogger(
        mode="save", path=tmp_path / "drive.rrd", action_names=("speed", "steer"), env="driving"
    )
    logger.set_margin(0.1)
    logger.new_episode("pi_ref")
    policy = reference_policy("driving")
    run_rollouts(
        "driving", policy, policy, 2, episode_steps=3, batch_size=2, progress=False, on_step=logger.step
    )
    logger.close()
    recording = rr.dataframe.load_recording(str(tmp_path / "drive.rrd"))
    archetypes = {
        (c.entity_path, str(c.archetype).rsplit(".", 1)[-1]) for c in recording.schema().component_columns()
    }
    assert {("/world/corridor/outer", "Boxes2D"), ("/world/corridor/inner", "Boxes2D")} <= archetypes
    for k in (0, 1):
        assert {
            (f"/world/pi_ref/episode_{k}/robot", "Points2D"),
            (f"/world/pi_ref/episode_{k}/heading", "Arrows2D"),
            (f"/world/pi_ref/episode_{k}/path", "LineStrips2D"),
        } <= archetypes
    assert {("/car/speed", "Scalars"), ("/car/progress", "Scalars")} <= archetypes


def test_driving_recording_logs_the_cars_progress_along_the_corridor_across_the_lap_seam(tmp_path):
    import rerun as rr

    from idbf_lr.envs.ego_driving import CorridorGeometry
    from idbf_lr.viz.rerun_logger import RerunLogger

    geometry = CorridorGeometry()
    logger = RerunLogger(mode="save", path=tmp_path / "p.rrd", env="driving")
    arcs = geometry.perimeter - 1.0 + np.arange(4) * 0.5  # crosses arc 0 between the 2nd and 3rd step
    for t, arc in enumerate(arcs):
        (point,), _ = geometry.centre_line(np.array([arc]))
        state = np.array([[point[0], point[1], 0.0, 2.5]])
        logger.step(t, {"observation.state": state}, np.zeros((1, 2)), None)
    logger.close()
    table = rr.dataframe.load_recording(str(tmp_path / "p.rrd")).view(index="step", contents="/car/**")
    columns = table.select().read_all().to_pydict()
    progress = [v[0] for v in columns["/car/progress:Scalars:scalars"]]
    np.testing.assert_allclose(progress, [0.0, 0.5, 1.0, 1.5], atol=1e-6)
    assert [v[0] for v in columns["/car/speed:Scalars:scalars"]] == [2.5] * 4


def _views(container) -> list:
    """Every view of a blueprint container, depth first."""
    import rerun.blueprint as rrb

    found = []
    for item in container.contents:
        found += [item] if isinstance(item, rrb.View) else _views(item)
    return found


@pytest.mark.parametrize("env", ["nav", "driving"])
def test_the_recording_is_sent_a_blueprint_with_camera_world_and_series(env, tmp_path, monkeypatch):
    import rerun as rr
    import rerun.blueprint as rrb

    from idbf_lr.viz.rerun_logger import RerunLogger

    sent = []
    monkeypatch.setattr(
        rr.RecordingStream, "send_blueprint", lambda self, blueprint, **k: sent.append(blueprint)
    )
    logger = RerunLogger(mode="save", path=tmp_path / "b.rrd", env=env)
    logger.close()
    (blueprint,) = sent
    views = _views(blueprint.root_container)
    spatial = {v.origin for v in views if isinstance(v, rrb.Spatial2DView)}
    series = {v.origin for v in views if isinstance(v, rrb.TimeSeriesView)}
    car = {"/car"} if env == "driving" else set()
    assert spatial == {"/camera", "/world"} and series == {"/barrier", "/action", "/filter"} | car
