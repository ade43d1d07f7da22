"""The simulated robots as LeRobot sees them: registry, features, connection, actions, episodes, errors.

Time is a fake clock the tests advance (``conftest.FakeClock``): no test sleeps or reads real time."""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass

import draccus
import numpy as np
import pytest
from lerobot.robots import RobotConfig, make_robot_from_config
from lerobot.utils.errors import DeviceNotConnectedError

from idbf_lr.envs.topdown_nav import NavGeometry
from idbf_lr.robots import DrivingSimRobot, NavSimRobot, NavSimRobotConfig
from tests.robots.conftest import FakeClock

STOP = {"vx": 0.0, "vy": 0.0}


def nav(tmp_path, **kwargs) -> NavSimRobot:
    return make_robot_from_config(NavSimRobotConfig(calibration_dir=tmp_path, **kwargs))


def test_both_types_are_registered_and_built_by_lerobots_factory(tmp_path):
    import lerobot_policy_idbf  # noqa: F401  (what LeRobot's plugin discovery imports)

    for name, cls in (("idbf_nav_sim", NavSimRobot), ("idbf_driving_sim", DrivingSimRobot)):
        config = RobotConfig.get_choice_class(name)(calibration_dir=tmp_path)
        robot = make_robot_from_config(config)
        assert type(robot) is cls and robot.name == name and robot.robot_type == name
        assert not robot.is_connected and robot.is_calibrated


def test_features_are_those_of_a_follower_arm_and_become_lerobot_dataset_features(tmp_path):
    from lerobot.datasets.pipeline_features import (
        aggregate_pipeline_dataset_features,
        create_initial_features,
    )
    from lerobot.processor import make_default_processors

    robot = nav(tmp_path)
    assert robot.observation_features == {
        "x": float,
        "y": float,
        "goal_x": float,
        "goal_y": float,
        "top": (64, 64, 3),
    }
    assert robot.action_features == {"vx": float, "vy": float}
    assert list(robot.cameras) == ["top"]
    _, _, observation_processor = make_default_processors()
    features = aggregate_pipeline_dataset_features(
        observation_processor, create_initial_features(observation=robot.observation_features)
    )
    assert features["observation.state"]["names"] == ["x", "y", "goal_x", "goal_y"]
    assert features["observation.images.top"]["shape"] == (64, 64, 3)


def test_observation_matches_its_features_and_actions_move_the_robot_clipped_to_the_box(tmp_path):
    robot = nav(tmp_path, start=[2.0, 2.0], goal=[9.0, 1.0])
    with pytest.raises(DeviceNotConnectedError):
        robot.get_observation()
    robot.connect()
    observation = robot.get_observation()
    assert set(observation) == set(robot.observation_features)
    assert observation["top"].shape == (64, 64, 3) and observation["top"].dtype == np.uint8
    assert (observation["x"], observation["y"], observation["goal_x"]) == (2.0, 2.0, 9.0)
    sent = robot.send_action({"vx": 3.0, "vy": -0.5})
    assert sent == {"vx": 1.0, "vy": -0.5}  # the box is [-1, 1]^2; the applied action comes back
    after = robot.get_observation()
    assert after["x"] == pytest.approx(2.0 + 5.0 * 0.02) and after["y"] == pytest.approx(
        2.0 - 0.5 * 5.0 * 0.02
    )
    assert not np.array_equal(after["top"], observation["top"])  # the camera sees the move
    robot.disconnect()
    assert not robot.is_connected


def test_a_pause_or_a_read_without_an_action_starts_the_next_episode(tmp_path, clock):
    robot = NavSimRobot(NavSimRobotConfig(calibration_dir=tmp_path, idle_reset_s=0.05), clock=clock)
    robot.connect()
    first = robot.get_observation()
    for _ in range(3):
        robot.send_action(STOP)
        clock.advance(0.02)  # the loop's usual time from an action to the next read
        robot.get_observation()
    assert robot.episode == 0 and robot.episode_steps == 3
    robot.send_action(STOP)
    clock.advance(0.5)  # lerobot-record saving the episode
    second = robot.get_observation()
    assert robot.episode == 1 and robot.episode_steps == 0
    assert (second["goal_x"], second["goal_y"]) != (first["goal_x"], first["goal_y"])
    clock.advance(0.5)
    robot.get_observation()  # a fresh episode is not started again
    assert robot.episode == 1
    robot.send_action(STOP)
    robot.get_observation()
    robot.get_observation()  # the reset phase: read twice without an action
    assert robot.episode == 2
    starts = [robot.env.position]
    robot.new_episode()
    starts.append(robot.env.position)
    assert NavGeometry().obstacle_signed_distance(np.stack(starts)).min() >= 1.0  # drawn collision-free
    robot.disconnect()


def test_a_pause_is_idle_reset_s_and_five_times_the_loops_usual_gap(tmp_path, clock):
    robot = NavSimRobot(NavSimRobotConfig(calibration_dir=tmp_path, idle_reset_s=0.1), clock=clock)
    robot.connect()
    robot.get_observation()

    def step(gap_s: float) -> int:
        """Act, let ``gap_s`` s pass, read; the episode the read landed in."""
        robot.send_action(STOP)
        clock.advance(gap_s)
        robot.get_observation()
        return robot.episode

    assert [step(0.01) for _ in range(4)] == [0] * 4  # the loop's usual gap: 0.01 s
    assert step(0.08) == 0  # 8x the usual gap but under idle_reset_s: no pause
    assert robot.episode_steps == 5
    assert step(0.15) == 1  # over idle_reset_s and over 5x the usual gap (0.024 s): a pause
    # A slow loop (0.05 s from an action to the next read) pauses only at 5x its gap, not at idle_reset_s.
    assert [step(0.05) for _ in range(4)] == [1] * 4
    assert step(0.2) == 1 and robot.episode_steps == 5  # 0.2 s < 5 x 0.05 s: no pause
    assert step(0.5) == 2  # 0.5 s > 5 x 0.08 s (the mean of 0.05 x 4 and 0.2): a pause

    never = NavSimRobot(NavSimRobotConfig(calibration_dir=tmp_path, idle_reset_s=0.0), clock=FakeClock())
    never.connect()
    never.get_observation()
    never.send_action(STOP)
    never.clock.advance(1e6)
    never.get_observation()
    assert never.episode == 0 and never.episode_steps == 1  # idle_reset_s = 0: only a second read resets
    never.get_observation()
    assert never.episode == 1
    never.disconnect()
    robot.disconnect()


def test_the_clock_is_the_robots_not_the_configs_and_real_time_by_default(tmp_path):
    import lerobot_policy_idbf  # noqa: F401  (registers the types with draccus)

    assert "clock" not in {field.name for field in dataclasses.fields(NavSimRobotConfig)}

    @dataclass
    class Command:  # what lerobot-record's config holds of the robot
        robot: RobotConfig

    parsed = draccus.parse(Command, args=["--robot.type=idbf_nav_sim", "--robot.idle_reset_s=0.2"])
    assert type(parsed.robot) is NavSimRobotConfig and parsed.robot.idle_reset_s == 0.2
    assert make_robot_from_config(parsed.robot).clock is time.perf_counter  # LeRobot's factory: real time
    robot = nav(tmp_path)
    robot.clock = clock = FakeClock(start=100.0, tick=0.25)  # an attribute: settable after the factory
    robot.connect()
    robot.get_observation()
    robot.send_action(STOP)
    robot.get_observation()
    # The clock was read at the action and at the next read, 0.25 s apart on it: over the default
    # idle_reset_s (0.1 s), a pause, though no real time passed.
    assert clock.calls == 2 and robot.episode == 1
    robot.disconnect()


def test_the_same_seed_draws_the_same_episodes(tmp_path):
    draws = []
    for _ in range(2):
        robot = nav(tmp_path, seed=3)
        robot.connect()
        draws.append([robot.get_observation()["x"]])
        robot.new_episode()
        draws[-1].append(robot.get_observation()["x"])
        robot.disconnect()
    assert draws[0] == draws[1] and draws[0][0] != draws[0][1]


def test_bad_actions_and_configs_are_one_line_errors(tmp_path):
    robot = nav(tmp_path)
    robot.connect()
    with pytest.raises(
        ValueError, match=r"needs the action entries \['vx', 'vy'\], got \['shoulder_pan.pos'\]"
    ):
        robot.send_action({"shoulder_pan.pos": 0.0})
    with pytest.raises(ValueError, match="non-finite action"):
        robot.send_action({"vx": float("nan"), "vy": 0.0})
    robot.disconnect()
    with pytest.raises(ValueError, match=r"start must be \(x, y\)"):
        NavSimRobotConfig(start=[1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="plain name"):
        NavSimRobotConfig(camera="observation.images.top")


def test_driving_robot_presents_the_cars_state_and_front_camera(tmp_path):
    from idbf_lr.robots import DrivingSimRobotConfig

    robot = make_robot_from_config(
        DrivingSimRobotConfig(calibration_dir=tmp_path, start=[0.0, -15.0, 0.0, 0.0])
    )
    assert list(robot.observation_features) == ["x", "y", "heading", "speed", "front"]
    assert robot.action_features == {"speed_command": float, "steering": float}
    robot.connect()
    robot.get_observation()
    robot.send_action({"speed_command": 1.0, "steering": 0.0})
    observation = robot.get_observation()
    assert observation["x"] > 0.0 and observation["speed"] > 0.0 and observation["front"].shape == (64, 64, 3)
    robot.disconnect()
