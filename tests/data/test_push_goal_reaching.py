"""push's goal_reaching demonstrator: safe episodes that go to goals in the data region, recorded with the goal
as ``observation.environment_state`` (what ``PushEnv`` gives a policy)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from idbf_lr.data.collect import CollectionConfig, collect_dataset
from idbf_lr.data.demonstrators import PushGoalReachingConfig, make_demonstrator
from idbf_lr.envs.push import PushGeometry

STEPS = 60


def test_kept_episodes_stay_in_the_region_and_end_at_their_goals():
    demonstrator = make_demonstrator("push", name="goal_reaching")
    geometry, rng = demonstrator.env.geometry, np.random.default_rng(1)
    rollouts = [demonstrator.rollout(rng, STEPS) for _ in range(20)]
    kept = [r for r in rollouts if r.safe]
    assert len(kept) >= 17  # a few are bumped out by the objects they push, or end short of the goal
    for rollout in kept:
        goal = rollout.environment_state[0]
        assert np.all(rollout.environment_state == goal) and geometry.in_region(goal)
        assert geometry.in_region(rollout.states).all()
        assert np.linalg.norm(rollout.states[-1] - goal) <= geometry.goal_tolerance
        assert rollout.scenes.shape == (STEPS + 1, demonstrator.env.scene().size)
    for rollout in rollouts:
        if not rollout.safe and len(rollout.actions) < STEPS:  # it left the region: the last state is out
            assert not geometry.in_region(rollout.states[-1])


def test_the_target_leads_the_robot_by_the_lookahead_and_is_the_goal_when_near():
    demonstrator = make_demonstrator("push", name="goal_reaching", overrides={"action_noise": 0.0})
    position, goal = np.array([-0.5, 0.0]), np.array([0.5, 0.0])
    np.testing.assert_allclose(demonstrator.action(position, goal), [-0.42, 0.0])
    np.testing.assert_allclose(demonstrator.action(np.array([0.45, 0.0]), goal), goal)
    with pytest.raises(ValueError, match="lookahead and goal_tolerance must be positive"):
        PushGoalReachingConfig(lookahead=0.0)


def test_the_dataset_records_the_camera_the_position_the_goal_and_the_target(tmp_path):
    root = collect_dataset(
        CollectionConfig("push", 2, STEPS, seed=2, demonstrator_name="goal_reaching"),
        "local/pg",
        tmp_path / "pg",
    )
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    features = json.loads((root / "meta" / "info.json").read_text())["features"]
    assert features["observation.image"]["shape"] == [96, 96, 3]  # push's camera, as its safe data
    assert features["action"]["names"] == ["target_x", "target_y"]
    assert features["observation.environment_state"]["names"] == ["goal_x", "goal_y"]
    frames = LeRobotDataset("local/pg", root=root).hf_dataset.with_format("numpy")
    states, goals = np.stack(frames["observation.state"]), np.stack(frames["observation.environment_state"])
    episode = np.asarray(frames["episode_index"])
    geometry = PushGeometry()
    for e in range(2):
        assert np.all(goals[episode == e] == goals[episode == e][0])
        assert geometry.goal_reached(states[episode == e][None], goals[episode == e][0][None]).all()
