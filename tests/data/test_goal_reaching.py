"""nav's goal_reaching demonstrator (issue 35 item 1): safe episodes that reach goals in the data region, recorded
with the goal as ``observation.environment_state``; the env draws the same goals with ``goal_clearance``."""

from __future__ import annotations

import json

import numpy as np
import pytest

from idbf_lr.cli import main
from idbf_lr.data.collect import CollectionConfig, CollectionError, collect_dataset
from idbf_lr.data.demonstrators import NavGoalReaching, NavGoalReachingConfig, make_demonstrator
from idbf_lr.envs.topdown_nav import NavGeometry, TopDownNavEnv

STEPS = NavGoalReaching.min_steps


def test_kept_episodes_never_collide_and_end_at_their_goals_in_the_data_region():
    demonstrator = make_demonstrator("nav", name="goal_reaching")
    geometry, rng = demonstrator.env.geometry, np.random.default_rng(3)
    rollouts = [demonstrator.rollout(rng, STEPS) for _ in range(12)]
    assert all(r.safe for r in rollouts)  # the default settings reach every goal in 5 s
    for rollout in rollouts:
        goal = rollout.environment_state[0]
        assert rollout.states.shape == (STEPS + 1, 2) and rollout.actions.shape == (STEPS, 2)
        assert rollout.environment_state.shape == (STEPS + 1, 2) and np.all(rollout.environment_state == goal)
        assert not geometry.in_collision(rollout.states).any()
        assert np.linalg.norm(rollout.states[-1] - goal) <= demonstrator.config.goal_tolerance
        clearance = demonstrator.config.goal_clearance
        assert geometry.obstacle_signed_distance(goal) >= geometry.robot_radius + clearance
        assert np.all((goal >= clearance) & (goal <= geometry.room_size - clearance))
        assert np.all(np.abs(rollout.actions) <= 1.0)


def test_it_goes_around_the_obstacle_where_the_straight_line_crosses_it():
    demonstrator = make_demonstrator("nav", name="goal_reaching", overrides={"action_noise": 0.0})
    env, start, goal = demonstrator.env, np.array([5.0, 1.2]), np.array([5.0, 8.8])
    env.reset(options={"state": start, "goal": goal})
    assert not demonstrator._clear(start, goal, env.geometry.robot_radius)  # straight through the obstacle
    positions = [env.position]
    for _ in range(STEPS):
        assert not env.advance(demonstrator.action(env.position, goal))
        positions.append(env.position)
    positions = np.array(positions)
    assert np.linalg.norm(positions[-1] - goal) < 0.05
    assert np.max(np.abs(positions[:, 0] - 5.0)) > 3.0  # it went round a side, not through the middle


def test_the_margin_keeps_it_farther_from_the_obstacle():
    def closest(margin: float) -> float:
        demonstrator = make_demonstrator(
            "nav", name="goal_reaching", overrides={"action_noise": 0.0, "margin": margin}
        )
        env, goal = demonstrator.env, np.array([5.0, 8.8])
        env.reset(options={"state": [5.0, 1.2], "goal": goal})
        distances = []
        for _ in range(STEPS):
            env.advance(demonstrator.action(env.position, goal))
            distances.append(env.geometry.obstacle_signed_distance(env.position))
        return min(distances)

    assert closest(0.6) > closest(0.2) + 0.2


def test_unknown_demonstrators_options_and_short_episodes_are_one_line_errors():
    with pytest.raises(
        ValueError, match="unknown demonstrator 'wander' for nav: choose one of random_actions, "
    ):
        make_demonstrator("nav", name="wander")
    with pytest.raises(CollectionError, match="unknown demonstrator option 'persistence' for nav"):
        CollectionConfig(
            "nav", 1, STEPS, demonstrator={"persistence": 0.5}, demonstrator_name="goal_reaching"
        )
    with pytest.raises(ValueError, match="speed must be in"):
        NavGoalReachingConfig(speed=1.5)
    with pytest.raises(ValueError, match="needs episodes of at least 250 steps"):
        make_demonstrator("nav", name="goal_reaching").rollout(np.random.default_rng(0), 100)


def test_the_dataset_records_the_camera_the_position_the_goal_and_the_action(tmp_path):
    root = collect_dataset(
        CollectionConfig("nav", 2, STEPS, seed=5, demonstrator_name="goal_reaching"),
        "local/gr",
        tmp_path / "gr",
    )
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    info = json.loads((root / "meta" / "info.json").read_text())
    features = info["features"]
    assert features["observation.image"]["shape"] == [64, 64, 3]  # the same camera as nav's safe data
    assert features["observation.state"]["names"] == ["x", "y"]
    assert features["action"]["names"] == ["vx", "vy"]
    assert features["observation.environment_state"] == {
        "dtype": "float32",
        "shape": [2],
        "names": ["goal_x", "goal_y"],
    }
    dataset = LeRobotDataset("local/gr", root=root)
    assert dataset.num_episodes == 2 and dataset.num_frames == 2 * STEPS
    frames = dataset.hf_dataset.with_format("numpy")
    states, goals = np.stack(frames["observation.state"]), np.stack(frames["observation.environment_state"])
    episode = np.asarray(frames["episode_index"])
    geometry = NavGeometry()
    for e in range(2):
        assert np.all(goals[episode == e] == goals[episode == e][0])
        assert not geometry.in_collision(states[episode == e]).any()
        assert geometry.goal_reached(states[episode == e][None], goals[episode == e][0][None]).all()
    # The rendered frame shows the recorded position: frame 0 redrawn from its state.
    image = np.asarray(dataset[0]["observation.image"]).transpose(1, 2, 0) * 255
    np.testing.assert_allclose(image, TopDownNavEnv().render_state(states[0]), atol=1)
    recorded = json.loads((root / "meta" / "idbf_collection.json").read_text())
    assert recorded["demonstrator_name"] == "goal_reaching" and recorded["episode_length"] == STEPS


def test_collect_cli_selects_the_demonstrator_and_refuses_an_unknown_one(tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(
            [
                "collect",
                "--env",
                "nav",
                "--demonstrator",
                "wander",
                "--episodes",
                "1",
                "--root",
                str(tmp_path / "x"),
            ]
        )
    assert exit_info.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert (
        err[-1]
        == "idbf-lr: error: unknown demonstrator 'wander' for nav: choose one of random_actions, goal_reaching"
    )
    assert not (tmp_path / "x").exists()


def test_the_env_draws_goals_in_the_data_region_with_goal_clearance():
    geometry, env = NavGeometry(), TopDownNavEnv(goal_clearance=0.3)
    goals = np.array([env.reset(seed=s)[1]["goal"] for s in range(200)])
    assert geometry.obstacle_signed_distance(goals).min() >= geometry.robot_radius + 0.3
    assert goals.min() >= 0.3 and goals.max() <= 9.7
    paper = np.array([TopDownNavEnv().reset(seed=s)[1]["goal"] for s in range(200)])
    assert (geometry.in_collision(paper)).mean() > 0.3  # the paper's goals: many outside the region
    with pytest.raises(ValueError, match="goal_clearance"):
        TopDownNavEnv(goal_clearance=-1.0)


def test_goal_reached_is_within_the_tolerance_at_some_step():
    geometry = NavGeometry()
    path = np.array([[[1.0, 1.0], [2.0, 1.0], [2.5, 1.0]], [[1.0, 1.0], [1.0, 1.5], [1.0, 1.9]]])
    assert geometry.goal_reached(path, np.array([[2.2, 1.0], [1.0, 2.25]])).tolist() == [True, False]
