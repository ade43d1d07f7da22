"""Rerun recordings and their blueprint: per-episode entities on the ``step`` / ``time`` timelines (values
matching the rollout log), the filter status as a categorical series, world views whose bounds hold the
scene and every robot and goal, one tab per episode, methods told apart, the barrier field's colour rule,
driving's corridor, cars and speed / progress panels, the eval CLI's recording, a viewer without a display."""

from __future__ import annotations

import numpy as np
import pytest

ROOM = 10.0


def _entity_paths(path) -> set[str]:
    import rerun as rr

    recording = rr.dataframe.load_recording(str(path))
    return {column.entity_path for column in recording.schema().component_columns()}


def _archetypes(path) -> set[tuple[str, str]]:
    import rerun as rr

    recording = rr.dataframe.load_recording(str(path))
    return {
        (c.entity_path, str(c.archetype).rsplit(".", 1)[-1]) for c in recording.schema().component_columns()
    }


def _column(path, entity: str, component: str, index: str = "step") -> tuple[list[int], list]:
    """(steps, values) of one component of ``entity``, rows where it was logged."""
    import rerun as rr

    view = rr.dataframe.load_recording(str(path)).view(index=index, contents=entity)
    table = view.select().read_all().to_pydict()
    name = f"{entity}:{component}"
    rows = [(t, v) for t, v in zip(table[index], table[name], strict=True) if v is not None]
    return [t for t, _ in rows], [v for _, v in rows]


def _rgb(packed: int) -> tuple[int, int, int]:
    return (packed >> 24) & 255, (packed >> 16) & 255, (packed >> 8) & 255


def _views(container) -> list:
    """Every view of a blueprint container, depth first."""
    import rerun.blueprint as rrb

    found = []
    for item in container.contents:
        found += [item] if isinstance(item, rrb.View) else _views(item)
    return found


def _contents(view) -> list[str]:
    return [view.contents] if isinstance(view.contents, str) else list(view.contents)


def _bounds(view) -> tuple[list[float], list[float]]:
    (bounds,) = view.properties["VisualBounds2D"].range.as_arrow_array().to_pylist()
    return bounds["x_range"], bounds["y_range"]


def _tabs(blueprint) -> dict:
    return {tab.name: tab for tab in blueprint.root_container.contents}


def _record_nav(checkpoint, path, episodes: int = 2, steps: int = 4):
    """pi_ref (one batch) and iDBF (one episode per batch) on nav; the logger and both rollout logs."""
    from idbf_lr.eval.evaluate import EvaluationConfig, build_methods, reference_policy
    from idbf_lr.eval.rollout import run_rollouts
    from idbf_lr.viz.rerun_logger import RerunLogger

    methods = build_methods(
        EvaluationConfig(env="nav", idbf_path=str(checkpoint), methods=("pi_ref", "idbf"))
    )
    logger = RerunLogger(mode="save", path=path, action_names=("vx", "vy"), env="nav")
    logger.set_margin(0.1)
    logs = {}
    for name, policy in methods.items():
        logger.new_episode(name)
        logs[name] = run_rollouts(
            "nav",
            policy,
            reference_policy("nav"),
            episodes,
            episode_steps=steps,
            batch_size=episodes if name == "pi_ref" else 1,
            progress=False,
            on_step=logger.step,
        )
    logger.close()
    return logger, logs


@pytest.fixture(scope="module")
def nav_recording(tiny_idbf_checkpoint, tmp_path_factory):
    path = tmp_path_factory.mktemp("rerun") / "nav.rrd"
    logger, logs = _record_nav(tiny_idbf_checkpoint, path)
    return path, logger, logs


def test_every_episode_has_its_own_series_camera_and_robot_on_the_episode_timelines(nav_recording):
    import rerun as rr

    path, logger, logs = nav_recording
    paths = _entity_paths(path)
    for k in (0, 1):
        idbf = f"/episodes/iDBF/episode_{k}"
        assert {
            f"{idbf}/camera",
            f"{idbf}/barrier/B",
            f"{idbf}/action/u/vx",
            f"{idbf}/action/u_ref/vy",
            f"{idbf}/filter/residual_before",
            f"{idbf}/filter/residual_after",
            f"{idbf}/filter/intervention",
        } <= paths
        assert any(p.startswith(f"{idbf}/status/") for p in paths)
        assert {f"/episodes/pi_ref/episode_{k}/camera", f"/episodes/pi_ref/episode_{k}/action/u/vx"} <= paths
        assert not any(p.startswith(f"/episodes/pi_ref/episode_{k}/barrier") for p in paths)  # unfiltered
        # episode k of the iDBF (its own batch) is the rollout log's episode k, step by step
        steps, values = _column(path, f"{idbf}/barrier/B", "Scalars:scalars")
        assert steps == [0, 1, 2, 3]
        np.testing.assert_allclose([v[0] for v in values], logs["iDBF"].barrier[k], rtol=1e-6)
    schema = rr.dataframe.load_recording(str(path)).schema()
    assert {"step", "time"} <= {c.name for c in schema.index_columns()}
    steps, values = _column(path, "/episodes/iDBF/episode_1/barrier/B", "Scalars:scalars", index="time")
    assert [int(round(t / np.timedelta64(20, "ms"))) for t in steps] == [0, 1, 2, 3]  # nav: 50 steps/s
    assert logger.episode_counts == {"pi_ref": 2, "iDBF": 2} and logger.filtered == {"iDBF"}


def test_filter_status_is_a_categorical_series_with_one_entity_per_status(nav_recording):
    from idbf_lr.filters.outcome import FilterStatus
    from idbf_lr.viz.rerun_logger import STATUS_ROWS

    path, _, logs = nav_recording
    paths = _entity_paths(path)
    assert not any(p.startswith("/episodes/iDBF/episode_0/filter/status") for p in paths)
    for k in (0, 1):
        seen = set()
        for code in np.unique(logs["iDBF"].status[k]):
            status = FilterStatus(int(code))
            steps, values = _column(
                path, f"/episodes/iDBF/episode_{k}/status/{status.name}", "Scalars:scalars"
            )
            assert steps == list(np.flatnonzero(logs["iDBF"].status[k] == code))
            assert {v[0] for v in values} == {float(STATUS_ROWS[status])}
            seen.add(f"/episodes/iDBF/episode_{k}/status/{status.name}")
        assert {p for p in paths if p.startswith(f"/episodes/iDBF/episode_{k}/status/")} == seen
    assert ("/episodes/iDBF/episode_0/camera", "EncodedImage") in _archetypes(path)


def test_methods_are_told_apart_by_colour_in_the_world(nav_recording):
    from idbf_lr.viz.rerun_logger import METHOD_COLORS, STATUS_COLORS

    path, _, _ = nav_recording
    archetypes = _archetypes(path)
    for method in ("pi_ref", "iDBF"):
        for k in (0, 1):
            root = f"/world/{method}/episode_{k}"
            assert {(f"{root}/robot", "Points2D"), (f"{root}/path/0", "LineStrips2D")} <= archetypes
            assert (f"{root}/goal", "Points2D") in archetypes
    _, pi_ref = _column(path, "/world/pi_ref/episode_0/robot", "Points2D:colors")
    _, idbf = _column(path, "/world/iDBF/episode_0/robot", "Points2D:colors")
    assert {_rgb(v[0]) for v in pi_ref} == {METHOD_COLORS["pi_ref"]}
    assert {_rgb(v[0]) for v in idbf} <= set(STATUS_COLORS.values())
    _, pi_ref_path = _column(path, "/world/pi_ref/episode_0/path/0", "LineStrips2D:colors")
    _, idbf_path = _column(path, "/world/iDBF/episode_0/path/0", "LineStrips2D:colors")
    assert {_rgb(v[0]) for v in pi_ref_path} == {METHOD_COLORS["pi_ref"]} != {_rgb(v[0]) for v in idbf_path}
    _, labels = _column(path, "/world/iDBF/episode_1/robot", "Points2D:labels")
    assert labels[0] == ["iDBF 1"]


def test_blueprint_opens_on_the_time_timeline_with_a_tab_per_episode_and_views_of_that_episode(
    nav_recording,
):
    import rerun.blueprint as rrb

    path, logger, _ = nav_recording
    blueprint = logger.blueprint()
    assert blueprint.time_panel.timeline == "time"
    assert blueprint.time_panel.time == round(3 * 0.02 * 1e9)  # the cursor at the last step
    tabs = _tabs(blueprint)
    assert list(tabs) == ["episode 0", "episode 1", "all episodes"]
    assert blueprint.root_container.active_tab == 0
    recorded = _entity_paths(path)
    for k in (0, 1):
        views = _views(tabs[f"episode {k}"])
        worlds = [v for v in views if isinstance(v, rrb.Spatial2DView) and v.origin == "/world"]
        assert [w.name for w in worlds] == [
            f"pi_ref (unfiltered), episode {k}",
            f"iDBF (filtered), episode {k}",
        ]
        for world, method in zip(worlds, ("pi_ref", "iDBF"), strict=True):
            robots = [c for c in _contents(world) if c.startswith(f"/world/{method}")]
            assert robots == [f"/world/{method}/episode_{k}/**"]
            assert {"/world/room", "/world/obstacle", "/world/barrier_field/**"} <= set(_contents(world))
        series = {v.name: v for v in views if isinstance(v, rrb.TimeSeriesView)}
        assert set(series) == {
            "B(x_k): below 0 = out of distribution",
            "u_ref vs applied u",
            "filter residuals",
            "filter status",
        }
        assert _contents(series["filter status"]) == [f"/episodes/iDBF/episode_{k}/status/**"]
        for view in series.values():  # one episode at a time: its own entities and the B = 0 / b0 lines
            for content in _contents(view):
                assert content in ("/barrier/zero", "/barrier/b0") or f"/episode_{k}/" in content
                prefix = content.removesuffix("/**")
                assert any(p == prefix or p.startswith(prefix + "/") for p in recorded), content
        cameras = {v.origin for v in views if isinstance(v, rrb.Spatial2DView) and v.origin != "/world"}
        assert cameras == {f"/episodes/pi_ref/episode_{k}/camera", f"/episodes/iDBF/episode_{k}/camera"}
    every = _views(tabs["all episodes"])
    assert [_contents(v)[-1] for v in every if isinstance(v, rrb.Spatial2DView)] == [
        "/world/pi_ref/**",
        "/world/iDBF/**",
    ]
    logger.episode_tabs = 1
    try:
        assert list(_tabs(logger.blueprint())) == ["episode 0", "all episodes"]
    finally:
        logger.episode_tabs = 8


def test_world_view_bounds_hold_the_room_and_everywhere_a_robot_or_goal_went(tmp_path):
    import rerun.blueprint as rrb

    from idbf_lr.viz.rerun_logger import RerunLogger

    path = tmp_path / "bounds.rrd"
    logger = RerunLogger(mode="save", path=path, action_names=("vx", "vy"), env="nav")
    logger.new_episode("pi_ref")
    positions = [[[-4.0, 5.0], [5.0, 5.0]], [[-6.0, 12.5], [5.0, 5.0]]]  # episode 0 leaves the room
    goals = np.array([[1.0, 1.0], [15.0, -3.0]])  # episode 1's goal is outside it
    for t, xy in enumerate(positions):
        batch = {"observation.state": np.array(xy), "observation.environment_state": goals}
        logger.step(t, batch, np.zeros((2, 2)), None)
    logger.close()
    tabs = _tabs(logger.blueprint())

    def world_bounds(tab):
        (world,) = [v for v in _views(tab) if isinstance(v, rrb.Spatial2DView) and v.origin == "/world"]
        return _bounds(world)

    def view_points(entity):  # robot and goal centres in view coordinates, from the recording
        return np.array([v[0] for v in _column(path, entity, "Points2D:positions")[1]])

    for tab, k in (("episode 0", 0), ("episode 1", 1), ("all episodes", None)):
        (x0, x1), (y0, y1) = world_bounds(tabs[tab])
        ks = [0, 1] if k is None else [k]
        robots = np.concatenate([view_points(f"/world/pi_ref/episode_{j}/robot") for j in ks])
        goal = np.concatenate([view_points(f"/world/pi_ref/episode_{j}/goal") for j in ks])
        inside = np.concatenate([robots - 1.0, robots + 1.0, goal, [[0.0, 0.0], [ROOM, ROOM]]])
        assert x0 <= inside[:, 0].min() and inside[:, 0].max() <= x1
        assert y0 <= inside[:, 1].min() and inside[:, 1].max() <= y1
        assert inside[:, 0].min() - x0 <= 1.8 + 1e-9 and x1 - inside[:, 0].max() <= 1.8 + 1e-9  # fits them
    assert world_bounds(tabs["episode 1"])[0][0] == pytest.approx(-1.5)  # episode 0's excursion not here
    assert world_bounds(tabs["episode 0"])[0][0] == pytest.approx(-6.0 - 1.0 - 1.5)
    assert world_bounds(tabs["episode 1"])[0][1] == pytest.approx(15.0 + 0.3 + 1.5)


def test_barrier_field_is_red_below_zero_in_the_world_view_with_its_zero_and_margin_contours(tmp_path):
    import rerun as rr

    from idbf_lr.viz.barrier_field import BarrierField, barrier_colors
    from idbf_lr.viz.rerun_logger import RerunLogger

    xs = ys = np.linspace(-0.5, 10.5, 12)
    values = np.tile(xs - 5.0, (12, 1))  # B < 0 on the room's left half
    logger = RerunLogger(mode="save", path=tmp_path / "field.rrd", env="nav")
    logger.log_barrier_field_values(BarrierField(xs, ys, values), b0=2.0)
    logger.close()
    archetypes = _archetypes(tmp_path / "field.rrd")
    assert {
        ("/world/barrier_field/heat", "Image"),
        ("/world/barrier_field/heat", "Transform3D"),
    } <= archetypes
    assert {
        ("/world/barrier_field/zero", "LineStrips2D"),
        ("/world/barrier_field/margin", "LineStrips2D"),
    } <= (archetypes)
    table = (
        rr.dataframe.load_recording(str(tmp_path / "field.rrd"))
        .view(index="step", contents="/world/barrier_field/heat")
        .select_static()
        .read_all()
        .to_pydict()
    )
    pixels = np.frombuffer(bytes(table["/world/barrier_field/heat:Image:buffer"][0][0]), dtype=np.uint8)
    image = pixels.reshape(12, 12, 3)
    np.testing.assert_array_equal(image, barrier_colors(values[::-1]))
    left, right = image[:, 0].astype(int), image[:, -1].astype(int)
    assert (left[:, 0] > left[:, 2] + 50).all() and (right[:, 2] > right[:, 0] + 50).all()  # red < 0 < blue
    assert logger.view_bounds()[0][0] == pytest.approx(-1.0 - 1.5)  # the field's cells are in view


def test_driving_recording_has_the_corridor_cars_with_headings_and_speed_and_progress_panels(tmp_path):
    import rerun.blueprint as rrb

    from idbf_lr.envs.ego_driving import CorridorGeometry
    from idbf_lr.eval.evaluate import reference_policy
    from idbf_lr.eval.rollout import run_rollouts
    from idbf_lr.viz.rerun_logger import RerunLogger

    path = tmp_path / "drive.rrd"
    logger = RerunLogger(mode="save", path=path, action_names=("speed", "steer"), env="driving")
    policy = reference_policy("driving")
    for method in ("pi_ref", "cautious"):
        logger.new_episode(method)
        run_rollouts(
            "driving", policy, policy, 2, episode_steps=3, batch_size=2, progress=False, on_step=logger.step
        )
    logger.close()
    archetypes = _archetypes(path)
    assert {("/world/corridor/outer", "Boxes2D"), ("/world/corridor/inner", "Boxes2D")} <= archetypes
    for method in ("pi_ref", "cautious"):
        for k in (0, 1):
            assert {
                (f"/world/{method}/episode_{k}/robot", "Points2D"),
                (f"/world/{method}/episode_{k}/heading", "Arrows2D"),
                (f"/world/{method}/episode_{k}/path/0", "LineStrips2D"),
                (f"/episodes/{method}/episode_{k}/car/speed", "Scalars"),
                (f"/episodes/{method}/episode_{k}/car/progress", "Scalars"),
            } <= archetypes
    tab = _tabs(logger.blueprint())["episode 1"]
    views = _views(tab)
    series = {v.name: _contents(v) for v in views if isinstance(v, rrb.TimeSeriesView)}
    assert series["speed (m/s)"] == [
        "/episodes/pi_ref/episode_1/car/speed",
        "/episodes/cautious/episode_1/car/speed",
    ]
    assert series["progress along the corridor (m)"][0] == "/episodes/pi_ref/episode_1/car/progress"
    worlds = [v for v in views if isinstance(v, rrb.Spatial2DView) and v.origin == "/world"]
    half = CorridorGeometry().outer_half_size
    for world in worlds:
        (x0, x1), (y0, y1) = _bounds(world)
        assert x0 <= -half and x1 >= half and y0 <= -half and y1 >= half  # the whole corridor fits


def test_driving_recording_logs_the_cars_progress_along_the_corridor_across_the_lap_seam(tmp_path):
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
    root = "/episodes/rollout/episode_0/car"
    _, progress = _column(tmp_path / "p.rrd", f"{root}/progress", "Scalars:scalars")
    np.testing.assert_allclose([v[0] for v in progress], [0.0, 0.5, 1.0, 1.5], atol=1e-6)
    assert [v[0] for v in _column(tmp_path / "p.rrd", f"{root}/speed", "Scalars:scalars")[1]] == [2.5] * 4


def test_eval_cli_records_the_idbf_rollouts_to_rerun(tiny_idbf_checkpoint, tmp_path, capsys):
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
    paths = _entity_paths(tmp_path / "eval_nav.rrd")
    assert {"/episodes/iDBF/episode_0/camera", "/episodes/iDBF/episode_0/barrier/B"} <= paths
    assert "/world/iDBF/episode_0/robot" in paths
    assert not any(p.startswith("/episodes/pi_ref") for p in paths)  # eval records the iDBF alone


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


@pytest.mark.parametrize("env", ["nav", "driving"])
def test_a_blueprint_is_sent_at_the_start_of_each_batch_and_at_close(env, tmp_path, monkeypatch):
    import rerun as rr

    from idbf_lr.viz.rerun_logger import RerunLogger

    sent = []
    monkeypatch.setattr(
        rr.RecordingStream, "send_blueprint", lambda self, blueprint, **k: sent.append(blueprint)
    )
    logger = RerunLogger(mode="save", path=tmp_path / "b.rrd", env=env)
    state = np.zeros((1, 4))
    logger.new_episode("pi_ref")
    logger.step(0, {"observation.state": state}, np.zeros((1, 2)), None)
    logger.close()
    assert len(sent) == 3 and all(b.time_panel.timeline == "time" for b in sent)
    assert list(_tabs(sent[0])) == ["recording"]  # before any step: the world and the series
    assert list(_tabs(sent[-1])) == ["episode 0", "all episodes"]


@pytest.mark.parametrize("env", ["nav", "driving", "push", "road"])
def test_how_to_read_this_speaks_of_a_world_view_only_where_one_is_drawn(env, tmp_path):
    from idbf_lr.viz.rerun_logger import WORLD_ENVS, RerunLogger

    logger = RerunLogger("idbf_lr_test", mode="save", path=tmp_path / "legend.rrd", env=env)
    legend = logger._legend()
    logger.close()
    assert ("**World**" in legend) == (env in WORLD_ENVS)
    assert "Tabs" in legend and ("**Camera**" in legend) == (env not in WORLD_ENVS)
