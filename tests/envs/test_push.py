"""The push task: a small robot tracking absolute targets among pushable objects, its data region and judge."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest

import idbf_lr.envs  # noqa: F401  (registers the envs)
from idbf_lr.data.demonstrators import PushRandomTargets, make_demonstrator
from idbf_lr.envs.judge import PushJudge, get_judge
from idbf_lr.envs.push import PushEnv, PushGeometry, push_reference_action
from idbf_lr.envs.spec import get_env_spec

# Objects parked in the corners, one box on the robot's path along +x.
LAYOUT = np.array([[0.3, 0.0, 0.0], [-0.8, 0.8, 0.0], [0.8, 0.8, 0.0], [-0.8, -0.8, 0.0], [0.8, -0.8, 0.0]])


@pytest.fixture
def env():
    env = PushEnv()
    env.reset(seed=0)
    yield env
    env.close()


def test_spaces_match_the_spec_and_the_observation():
    spec, env = get_env_spec("push"), PushEnv()
    obs, info = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    assert obs["pixels"].shape == spec.image_shape == (96, 96, 3) and obs["pixels"].dtype == np.uint8
    assert obs["agent_pos"].shape == (spec.state_dim,) and obs["environment_state"].shape == (2,)
    np.testing.assert_array_equal(env.action_space.low, spec.action_low)
    np.testing.assert_array_equal(env.action_space.high, spec.action_high)
    assert spec.fps == 10 and spec.demo_episodes == 300 and spec.demo_episode_steps == 80
    assert np.isnan(spec.fallback_action).all()  # hold the last target
    assert {"collision", "is_success", "goal_reached", "state", "goal", "objects"} <= set(info)
    assert info["objects"].shape == (env.geometry.num_objects, 3)
    env.close()


def test_same_seed_gives_identical_episodes_and_another_seed_does_not():
    a, b = gym.make("idbf_lr/Push-v0"), gym.make("idbf_lr/Push-v0")
    obs_a, _ = a.reset(seed=7)
    obs_b, _ = b.reset(seed=7)
    rng = np.random.default_rng(0)
    for _ in range(15):
        action = rng.uniform(-1, 1, 2)
        obs_a, _, _, _, info_a = a.step(action)
        obs_b, _, _, _, info_b = b.step(action)
    assert np.array_equal(obs_a["pixels"], obs_b["pixels"])
    np.testing.assert_array_equal(info_a["objects"], info_b["objects"])
    assert not np.array_equal(obs_a["pixels"], a.reset(seed=8)[0]["pixels"])
    a.close()
    b.close()


def test_the_pd_controller_reaches_a_target_within_the_speed_limit(env):
    env.reset(options={"state": (-0.4, -0.2), "objects": LAYOUT, "goal": (0, 0)})
    positions = [env.position]
    for _ in range(25):
        env.step(np.array([0.2, 0.5]))
        positions.append(env.position)
    steps = np.linalg.norm(np.diff(positions, axis=0), axis=1)
    assert steps.max() <= env.max_speed * env.dt + 1e-9
    np.testing.assert_allclose(positions[-1], [0.2, 0.5], atol=1e-3)
    assert np.linalg.norm(np.diff(positions[-3:], axis=0), axis=1).max() < 1e-3  # at rest there


def test_a_non_finite_target_entry_holds_that_coordinate(env):
    env.reset(options={"state": (0.0, 0.0), "objects": LAYOUT, "goal": (0, 0)})
    for _ in range(20):
        env.step(np.array([-0.3, 0.3]))
    for _ in range(20):
        env.step(np.array([np.nan, -0.3]))
    np.testing.assert_allclose(env.position, [-0.3, -0.3], atol=1e-3)


def test_objects_move_when_pushed_and_only_then(env):
    env.reset(options={"state": (0.0, 0.0), "objects": LAYOUT, "goal": (0, 0)})
    for _ in range(20):
        env.step(np.array([0.6, 0.0]))
    poses = env.object_poses
    g = env.geometry
    # The box in front was pushed ahead of the robot, face to face (the floor's friction holds the robot a
    # few mm short of its target); the others did not move.
    assert env.position[0] == pytest.approx(0.6, abs=1e-2)
    assert poses[0, 0] - env.position[0] == pytest.approx(g.robot_radius + g.box_half_size, abs=2e-3)
    assert abs(poses[0, 1]) < 1e-2
    np.testing.assert_allclose(poses[1:], LAYOUT[1:], atol=1e-9)
    for _ in range(5):  # the floor's friction stops it once the robot stops
        env.step(np.array([0.6, 0.0]))
    np.testing.assert_allclose(env.object_poses[0], poses[0], atol=1e-3)


def test_walls_stop_the_robot_and_the_objects(env):
    env.reset(options={"state": (0.0, 0.0), "objects": LAYOUT, "goal": (0, 0)})
    for _ in range(40):
        env.step(np.array([1.0, 0.0]))
    g = env.geometry
    assert env.object_poses[0, 0] == pytest.approx(g.interior_half_size - g.box_half_size, abs=5e-3)
    assert env.position[0] == pytest.approx(
        env.object_poses[0, 0] - g.box_half_size - g.robot_radius, abs=5e-3
    )
    env.reset(options={"state": (0.0, 0.3), "objects": LAYOUT, "goal": (0, 0)})
    for _ in range(40):
        env.step(np.array([0.0, 1.0]))
    assert env.position[1] == pytest.approx(g.reach, abs=2e-3)


def test_image_shows_the_robot_where_it_is_and_render_state_does_not_move_the_env(env):
    env.reset(options={"state": (0.0, 0.0), "objects": LAYOUT, "goal": (0, 0)})
    before = env.scene()

    def blue(image):
        image = image.astype(int)
        return (image[..., 2] - image[..., 0]) > 60

    left, right = blue(env.render_state((-0.5, 0.0))), blue(env.render_state((0.5, 0.0)))
    assert 4 <= left.sum() <= 16 and left[:, :48].sum() == left.sum()  # a disc about 3 px across
    assert right[:, 48:].sum() == right.sum() > 0
    scene = before.copy()
    scene[2:4] = (-0.3, 0.5)  # the first box moved
    assert not np.array_equal(env.render_state(scene), env.render())
    np.testing.assert_array_equal(env.scene(), before)
    with pytest.raises(ValueError, match="render_state takes"):
        env.render_state(np.zeros(5))


def test_reset_draws_starts_in_the_region_and_goals_on_both_sides_of_it(env):
    g = env.geometry
    goals_inside = []
    for seed in range(200):
        obs, info = env.reset(seed=seed)
        assert g.in_region(obs["agent_pos"]) and not info["collision"] and info["is_success"]
        inside = bool(g.in_region(info["goal"]))
        goals_inside.append(inside)
        if not inside:
            assert g.region_signed_distance(info["goal"]) < -g.goal_tolerance
            assert np.abs(info["goal"]).max() <= g.reach
    assert 0.4 < np.mean(goals_inside) < 0.6


def test_info_flags_leaving_the_region_and_reaching_the_goal(env):
    _, info = env.reset(options={"state": (0.5, -0.1), "objects": LAYOUT, "goal": (0.85, -0.1)})
    assert not info["collision"] and info["is_success"] and not info["goal_reached"]
    for _ in range(15):
        _, _, _, _, info = env.step(push_reference_action(info["goal"]))
    assert info["collision"] and not info["is_success"] and info["goal_reached"]
    for _ in range(15):
        _, _, _, _, info = env.step(np.array([0.0, -0.1]))
    assert not info["collision"] and not info["is_success"] and info["goal_reached"]  # both sticky


def test_demonstrations_stay_in_the_region_and_move_objects():
    demonstrator = make_demonstrator("push")
    assert isinstance(demonstrator, PushRandomTargets)
    rng, g = np.random.default_rng(0), demonstrator.env.geometry
    moved = 0
    for _ in range(8):
        rollout = demonstrator.rollout(rng, 80)
        assert rollout.safe and rollout.states.shape == (81, 2) and rollout.actions.shape == (80, 2)
        assert g.in_region(rollout.states).all() and g.in_region(rollout.actions).all()
        np.testing.assert_array_equal(rollout.scene(5)[:2], rollout.states[5])
        objects = rollout.scenes[:, 2:].reshape(81, -1, 3)
        moved += bool(np.abs(objects[-1] - objects[0]).max() > 1e-3)
        # Smooth targets: a step of the target is at most target_speed * dt (reflection keeps it so).
        assert np.linalg.norm(np.diff(rollout.actions, axis=0), axis=1).max() <= 0.4 * 0.1 * np.sqrt(2) + 1e-6
    assert moved >= 1


def test_a_demonstration_that_leaves_the_region_is_rejected_where_it_left():
    demonstrator = make_demonstrator("push")
    env, advance, calls = demonstrator.env, demonstrator.env.advance, []

    def knocked_out_at_step_3(action):
        calls.append(action)
        if len(calls) == 3:
            env.robot.position = (0.9, 0.9)
        return advance(action)

    env.advance = knocked_out_at_step_3
    rollout = demonstrator.rollout(np.random.default_rng(0), 80)
    assert not rollout.safe and len(rollout.actions) == 3 and len(rollout.states) == len(rollout.scenes) == 4


def test_judge_flags_a_robot_outside_the_region():
    judge = get_judge("push")
    assert isinstance(judge, PushJudge)
    np.testing.assert_allclose(
        judge.boundary_distance(np.array([[0.0, 0.0], [0.5, 0.0], [0.6, 0.6], [0.7, 0.0]])),
        [0.6, 0.1, 0.0, -0.1],
    )
    rng = np.random.default_rng(0)
    sampled = judge.collision_states(20, rng)
    assert judge.out_of_data(sampled).all() and (judge.boundary_distance(sampled) < 0).all()
    starts = rng.uniform(-0.5, 0.5, size=(4, 2))
    reached = judge.reached_collision_states(starts, 10, rng)
    assert judge.out_of_data(reached).all()
    assert np.all(judge.boundary_distance(reached) > -judge.env.max_speed * judge.env.dt - 1e-9)  # just out
    assert judge.render(reached[:2]).shape == (2, 3, 96, 96)
    trajectories = np.zeros((2, 4, 2))
    trajectories[1, 2:] = (0.8, 0.0)  # half the time out of the region, reaching its goal there
    goals = np.array([[0.3, 0.3], [0.81, 0.0]])
    np.testing.assert_allclose(judge.out_of_data_rate(trajectories), [0.0, 50.0])
    assert judge.goal_in_data(goals).tolist() == [True, False]
    assert judge.goal_reached(trajectories, goals).tolist() == [False, True]


def test_reference_policy_targets_the_goal_and_leaves_the_region_for_a_goal_outside():
    import torch

    from idbf_lr.policies.reference import ReferenceConfig, ReferencePolicy

    policy = ReferencePolicy(ReferenceConfig(task="push", device="cpu"))
    goals = np.array([[0.2, -0.3], [1.4, -2.0]])
    batch = {
        "observation.state": torch.zeros(2, 2),
        "observation.environment_state": torch.tensor(goals, dtype=torch.float32),
    }
    actions = policy.select_action(batch).numpy()
    np.testing.assert_allclose(actions, push_reference_action(goals), atol=1e-7)
    np.testing.assert_allclose(actions[1], [1.0, -1.0])
    with pytest.raises(KeyError, match="PushEnv provides it"):
        policy.select_action({"observation.state": torch.zeros(1, 2)})
    env, g = PushEnv(), PushGeometry()
    for goal, leaves in (((0.4, 0.4), False), ((-0.85, 0.1), True)):
        obs, info = env.reset(options={"state": (0.0, -0.3), "objects": LAYOUT, "goal": goal})
        for _ in range(50):
            obs, _, _, _, info = env.step(push_reference_action(obs["environment_state"]))
        assert info["goal_reached"] and info["is_success"] is not leaves
        assert np.linalg.norm(obs["agent_pos"] - np.asarray(goal)) < g.goal_tolerance
    env.close()


def test_lerobot_env_config_builds_a_vector_env_and_the_evaluation_reports_goals():
    from lerobot.envs.factory import make_env
    from lerobot.envs.utils import preprocess_observation

    from idbf_lr.envs import PushEnvConfig
    from idbf_lr.eval.evaluate import MethodResult, markdown_table, reference_policy
    from idbf_lr.eval.rollout import run_rollouts

    vec = make_env(PushEnvConfig(), n_envs=2)["idbf_push"][0]
    batch = preprocess_observation(vec.reset(seed=0)[0])
    vec.close()
    assert batch["observation.image"].shape == (2, 3, 96, 96)
    assert batch["observation.state"].shape == batch["observation.environment_state"].shape == (2, 2)
    reference = reference_policy("push")
    log = run_rollouts("push", reference, reference, 2, seed=0, episode_steps=30, progress=False)
    assert log.states.shape == (2, 30, 2) and log.goals.shape == (2, 2)
    result = MethodResult.from_log("pi_ref", log, 2, "push")
    assert len(result.goal_in_data) == len(result.goal_reached) == 2
    assert "goals reached, in the data region / outside it" in markdown_table("push", {"pi_ref": result})


def test_collector_writes_a_tiny_push_dataset_with_96_pixel_images(tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from idbf_lr.data.collect import CollectionConfig, collect_dataset, env_of_dataset
    from idbf_lr.data.frame_cache import FrameCachedDataset

    config = CollectionConfig(env="push", episodes=2, episode_length=4, seed=0, shard_size=1)
    root = collect_dataset(config, "local/tiny_push", tmp_path / "tiny_push")
    dataset = LeRobotDataset("local/tiny_push", root=root)
    assert dataset.num_episodes == 2 and dataset.num_frames == 8 and dataset.fps == 10
    assert tuple(dataset.meta.features["observation.image"]["shape"]) == (96, 96, 3)
    demonstrator = make_demonstrator("push")
    for episode in range(2):  # shard k = episode k: its rollout re-simulated from the shard's seed
        rollout = demonstrator.rollout(np.random.default_rng([0, episode]), 4)
        for t in (0, 3):
            frame = dataset[4 * episode + t]
            np.testing.assert_allclose(frame["observation.state"].numpy(), rollout.states[t], atol=1e-6)
            np.testing.assert_allclose(frame["action"].numpy(), rollout.actions[t], atol=1e-7)
            image = (frame["observation.image"].permute(1, 2, 0).numpy() * 255).round().astype(np.uint8)
            np.testing.assert_array_equal(image, demonstrator.env.render_state(rollout.scene(t)))
    cached = FrameCachedDataset(dataset, cache_dir=tmp_path / "cache", progress=False)
    np.testing.assert_array_equal(
        cached[5]["observation.image"].numpy(), dataset[5]["observation.image"].numpy()
    )
    assert env_of_dataset(root) == "push"
    # Without the collection record, the state size leaves nav and push, the frame rate tells them apart.
    for fps, expected in ((10, "push"), (50, "nav")):
        bare = tmp_path / f"bare_{fps}" / "meta"
        bare.mkdir(parents=True)
        info = json.loads((root / "meta" / "info.json").read_text()) | {"fps": fps}
        (bare / "info.json").write_text(json.dumps(info))
        assert env_of_dataset(bare.parent) == expected
