"""LeRobot's own robot loop, in-process: ``lerobot-record --robot.type=idbf_nav_sim`` with the shipped
filtered nav policy and ``--display_data=true``; the dataset it writes and the Rerun recording it shows.

LeRobot's loop and the robot run on one fake clock (``conftest.FakeClock``): the loop's waits for its fps
advance it, and so does saving an episode, by ``SAVE_S``; no real time is waited for or read, so a busy
machine changes neither the episodes' lengths nor where the robot sees the pause between them."""

from __future__ import annotations

import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[2]
FPS, EPISODES = 50, 2
EPISODE_S = 0.5  # --dataset.episode_time_s (s on the fake clock)
SAVE_S = 2.0  # what saving an episode takes on the fake clock (s): a real save's time, over idle_reset_s


@pytest.fixture
def saved_lerobot_recording(tmp_path, monkeypatch):
    """LeRobot's ``init_rerun`` with a file in place of the spawned viewer (the machine is headless): the
    same global recording, written to ``tmp_path/record.rrd``."""
    import lerobot.scripts.lerobot_record as lerobot_record
    import rerun as rr
    from rerun.recording_stream import bindings

    path = tmp_path / "record.rrd"

    def init_rerun(session_name: str = "lerobot_control_loop", ip=None, port=None) -> None:
        rr.init(session_name)
        rr.save(str(path))

    monkeypatch.setattr(lerobot_record, "init_rerun", init_rerun)
    yield path
    recording = rr.get_global_data_recording()
    if recording is not None:
        recording.flush()
    bindings.set_global_data_recording(None)  # later tests see no active recording


@pytest.fixture
def recorded(tmp_path, monkeypatch, saved_lerobot_recording):
    """``lerobot-record`` with the config its command line gives (``--robot.type=idbf_nav_sim
    --policy.path=policies/nav/filtered_reference --display_data=true ...``), built in Python: LeRobot's
    own ``record()`` and ``record_loop`` run it (its CLI parser alone would take longer than the test)."""
    import lerobot.scripts.lerobot_record as lerobot_record
    import rerun as rr

    from idbf_lr.robots import NavSimRobotConfig
    from tests.robots.conftest import FakeClock

    lerobot_record.register_third_party_plugins()  # what main() does first: imports lerobot_policy_idbf
    root = tmp_path / "eval_nav"
    policy = REPO / "policies/nav/filtered_reference"
    monkeypatch.setattr(sys, "argv", ["lerobot-record", f"--policy.path={policy}"])  # read by RecordConfig
    config = lerobot_record.RecordConfig(
        robot=NavSimRobotConfig(calibration_dir=tmp_path / "calibration"),
        dataset=lerobot_record.DatasetRecordConfig(
            repo_id="me/eval_nav",
            single_task="reach the goal",
            root=root,
            fps=FPS,
            episode_time_s=EPISODE_S,
            reset_time_s=0,
            num_episodes=EPISODES,
            push_to_hub=False,
        ),
        display_data=True,
        play_sounds=False,
    )
    assert config.policy.type == "safety_filtered"
    # One fake clock for LeRobot's record_loop (its time.perf_counter, and precise_sleep moves it on) and for
    # the robot (given through LeRobot's own factory); saving an episode moves it on by SAVE_S, so the robot
    # sees the pause between the two episodes whatever the machine's load.
    clock = FakeClock()
    monkeypatch.setattr(lerobot_record, "time", SimpleNamespace(perf_counter=clock))
    monkeypatch.setattr(lerobot_record, "precise_sleep", clock.advance)
    robots = []
    make_robot_from_config = lerobot_record.make_robot_from_config

    def make_robot_on_the_fake_clock(robot_config):
        robot = make_robot_from_config(robot_config)
        robot.clock = clock
        robots.append(robot)
        return robot

    monkeypatch.setattr(lerobot_record, "make_robot_from_config", make_robot_on_the_fake_clock)
    save_episode = lerobot_record.LeRobotDataset.save_episode

    def save_episode_taking_save_s(self, *args, **kwargs):
        clock.advance(SAVE_S)
        return save_episode(self, *args, **kwargs)

    monkeypatch.setattr(lerobot_record.LeRobotDataset, "save_episode", save_episode_taking_save_s)
    lerobot_record.record(config)
    rr.get_global_data_recording().flush()
    (robot,) = robots
    return root, saved_lerobot_recording, robot


def test_lerobot_record_writes_filtered_rollouts_and_shows_the_barrier_beside_lerobots_data(recorded):
    import rerun.dataframe as rdf
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root, rrd, robot = recorded
    dataset = LeRobotDataset("me/eval_nav", root=root)
    assert dataset.num_episodes == EPISODES and dataset.fps == FPS
    assert dataset.meta.robot_type == "idbf_nav_sim"
    features = dataset.meta.features
    assert features["action"]["names"] == ["vx", "vy"]
    assert features["observation.state"]["names"] == ["x", "y", "goal_x", "goal_y"]
    assert features["observation.images.top"]["dtype"] == "video"
    assert features["observation.images.top"]["shape"] in ((64, 64, 3), [64, 64, 3])
    actions = np.stack(dataset.hf_dataset["action"])
    states = np.stack(dataset.hf_dataset["observation.state"])
    episode = np.asarray(dataset.hf_dataset["episode_index"])
    assert np.abs(actions).max() <= 1.0 + 1e-6  # inside the box
    # The robot started one new episode for each pause: exactly one per saved episode but the last.
    assert robot.episode == EPISODES - 1 and not robot.is_connected
    for k in range(EPISODES):  # a rollout per episode: one goal, moves of at most one step's travel
        steps = states[episode == k]
        # episode_time_s at fps on the fake clock; +- 1 for the sum of 1/fps steps in floating point
        assert abs(len(steps) - EPISODE_S * FPS) <= 1, f"episode {k}: {len(steps)} steps"
        assert len(np.unique(steps[:, 2:], axis=0)) == 1, (
            f"episode {k}: goals {np.unique(steps[:, 2:], axis=0)}"
        )
        assert np.abs(np.diff(steps[:, :2], axis=0)).max() <= 5.0 * 0.02 + 1e-5, f"episode {k} jumps"
    first, second = states[episode == 0], states[episode == 1]
    assert not np.array_equal(first[0, 2:], second[0, 2:]), f"no new goal after {len(first)} steps"

    recording = rdf.load_recording(str(rrd))
    entities = {column.entity_path for column in recording.schema().component_columns()}
    lerobots = {"/observation.top", "/observation.x", "/observation.goal_y", "/action.vx", "/action.vy"}
    filters = {
        "/safety_filter/barrier/B",
        "/safety_filter/barrier/b0",
        "/safety_filter/action/u_ref/vx",
        "/safety_filter/action/u/vy",
        "/safety_filter/filter/intervention",
        "/safety_filter/events",
    }
    assert lerobots <= entities and filters <= entities, sorted(entities)
    assert any(entity.startswith("/safety_filter/status/") for entity in entities)

    def series(entity: str) -> np.ndarray:
        table = recording.view(index="log_tick", contents=entity).select().read_all()
        column = next(name for name in table.column_names if name.startswith(entity + ":Scalars"))
        return np.array([row[0] for row in table.column(column).to_pylist() if row is not None])

    # One row per recorded step, and the applied u the filter logged is the action the dataset holds.
    np.testing.assert_allclose(series("/safety_filter/action/u/vx"), actions[:, 0], atol=1e-6)
    np.testing.assert_allclose(series("/action.vy"), actions[:, 1], atol=1e-6)
    barrier = series("/safety_filter/barrier/B")
    assert len(barrier) == len(actions) and np.isfinite(barrier).all()
    assert (series("/safety_filter/filter/intervention") >= 0).all()
