"""The road task: a car with throttle, brake and momentum on a procedural road, its judge and its pi_ref."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import idbf_lr.envs  # noqa: F401  (registers the envs)
from idbf_lr.envs.judge import RoadJudge, get_judge
from idbf_lr.envs.road import (
    FAST_SPEED,
    GOOD_SPEED,
    Road,
    RoadEnv,
    RoadGeometry,
    generate_road,
    road_reference_action,
)
from idbf_lr.envs.spec import get_env_spec

STRAIGHT = {"road": Road.straight()}


@pytest.fixture
def env():
    env = RoadEnv()
    env.reset(seed=0)
    yield env
    env.close()


def _hold(env: RoadEnv, action, steps: int) -> list[float]:
    speeds = []
    for _ in range(steps):
        env.advance(np.asarray(action, dtype=np.float32))
        speeds.append(env.speed)
    return speeds


def test_spaces_match_the_spec_and_the_observation():
    spec, env = get_env_spec("road"), RoadEnv()
    obs, info = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    assert obs["pixels"].shape == spec.image_shape == (96, 96, 3) and obs["pixels"].dtype == np.uint8
    assert obs["agent_pos"].shape == (spec.state_dim,) == (2,) and obs["agent_pos"].dtype == np.float32
    assert obs["environment_state"].shape == (4,) and obs["environment_state"].dtype == np.float32
    np.testing.assert_array_equal(obs["agent_pos"], np.float32([env.speed, env.yaw_rate]))
    np.testing.assert_array_equal(env.action_space.low, spec.action_low)
    np.testing.assert_array_equal(env.action_space.high, spec.action_high)
    assert spec.action_low == (-1.0, 0.0, 0.0) and spec.action_names == ("steer", "throttle", "brake")
    assert spec.fps == 20 and spec.demo_episodes == 300 and spec.demo_episode_steps == 150
    assert np.isnan(spec.fallback_action[0]) and spec.fallback_action[1:] == (0.0, 1.0)
    assert {"collision", "is_success", "road_margin", "state", "distance"} <= set(info)
    assert info["state"].shape == (5,) and not info["collision"] and info["is_success"]
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    assert env.observation_space.contains(obs) and reward == 0.0 and not terminated and not truncated


def test_same_seed_gives_identical_episodes_and_another_seed_does_not():
    a, b = gym.make("idbf_lr/Road-v0"), gym.make("idbf_lr/Road-v0")
    obs_a, _ = a.reset(seed=7)
    obs_b, _ = b.reset(seed=7)
    rng = np.random.default_rng(0)
    for _ in range(15):
        action = rng.uniform([-1, 0, 0], [1, 1, 1]).astype(np.float32)
        obs_a, _, _, _, info_a = a.step(action)
        obs_b, _, _, _, info_b = b.step(action)
    assert np.array_equal(obs_a["pixels"], obs_b["pixels"])
    np.testing.assert_array_equal(info_a["state"], info_b["state"])
    other, _ = a.reset(seed=8)
    assert not np.array_equal(a.unwrapped.road.xy, b.unwrapped.road.xy)
    assert not np.array_equal(other["environment_state"], obs_b["environment_state"])
    a.close()
    b.close()


def test_roads_are_smooth_long_and_never_sharper_than_the_tightest_radius():
    geometry = RoadGeometry()
    road = generate_road(np.random.default_rng(3), geometry)
    assert road.length == pytest.approx(geometry.length)
    assert np.abs(road.kappa).max() <= 1.0 / geometry.tight_radius[0] + 1e-9
    steps = np.linalg.norm(np.diff(road.xy, axis=0), axis=1)
    np.testing.assert_allclose(steps, geometry.spacing, rtol=1e-3)  # arc length is arc length
    assert np.abs(np.diff(road.kappa)).max() < 0.01  # smoothed: no jump of curvature
    curvy = [np.abs(generate_road(np.random.default_rng(k), geometry).kappa).max() for k in range(20)]
    assert min(curvy) > 1.0 / geometry.gentle_radius[1] - 1e-3  # every road bends
    assert max(curvy) > 1.0 / geometry.tight_radius[1]  # and some bend hard


def test_full_throttle_raises_the_speed_the_brake_lowers_it_and_it_persists_without_either(env):
    env.reset(options={"state": [20.0, 0.0, 0.0, 5.0], **STRAIGHT})
    speeds = _hold(env, [0.0, 1.0, 0.0], 20)  # 1 s of full throttle
    assert np.all(np.diff([5.0, *speeds]) > 0) and speeds[-1] == pytest.approx(8.4, abs=0.3)
    env.reset(options={"state": [20.0, 0.0, 0.0, 5.0], **STRAIGHT})
    coasting = _hold(env, [0.0, 0.0, 0.0], 20)  # 1 s of nothing: only drag and rolling resistance
    assert np.all(np.diff([5.0, *coasting]) < 0) and coasting[-1] == pytest.approx(4.65, abs=0.05)
    assert env.distance == pytest.approx(4.8, abs=0.2)  # it kept rolling, about 5 m
    braking = _hold(env, [0.0, 0.0, 1.0], 20)
    assert braking[4] < coasting[-1] - 1.5  # 8 m/s^2: 2 m/s within a quarter of a second
    assert braking[-1] == 0.0 and min(braking) >= 0.0  # it stops, and there is no reverse
    assert _hold(env, [0.0, 0.0, 1.0], 5)[-1] == 0.0 and _hold(env, [0.0, 0.3, 0.0], 5)[-1] > 0.0


def test_the_car_moves_continuously_and_steering_turns_it_faster_at_higher_speed(env):
    rates = {}
    for speed in (2.0, 4.0, 12.0):
        env.reset(options={"state": [20.0, 0.0, 0.0, speed], **STRAIGHT})
        before = env.pose.copy()
        env.advance(np.float32([0.2, 0.0, 0.0]))
        assert np.linalg.norm(env.pose[:2] - before[:2]) <= speed * env.dt + 1e-9  # no teleporting
        rates[speed] = env.yaw_rate
    assert rates[2.0] > 0 and rates[4.0] == pytest.approx(2 * rates[2.0], rel=0.05)  # r = v tan(delta) / L
    env.reset(options={"state": [20.0, 0.0, 0.0, 12.0], **STRAIGHT})
    env.advance(np.float32([1.0, 0.0, 0.0]))
    assert env.yaw_rate == pytest.approx(env.dynamics.lateral_grip / 12.0, rel=0.01)  # the grip caps it
    assert env.measured_state()[1] == env.yaw_rate


def test_a_non_finite_entry_holds_its_previous_value(env):
    env.reset(options={"state": [20.0, 0.0, 0.0, 5.0], **STRAIGHT})
    env.advance(np.float32([0.3, 1.0, 0.0]))
    env.advance(np.float32([np.nan, 0.0, 1.0]))  # the spec's fallback: steering held, full brake
    np.testing.assert_array_equal(env.last_action, [np.float32(0.3), 0.0, 1.0])


def test_leaving_the_road_is_a_collision_and_the_judge_agrees():
    env, judge = RoadEnv(), RoadJudge()
    env.reset(options={"state": [20.0, 0.0, 0.0, 8.0], **STRAIGHT})
    assert not env.off_road()
    margins, collisions = [], []
    for _ in range(40):
        _, _, _, _, info = env.step(np.float32([0.6, 0.3, 0.0]))
        margins.append(info["road_margin"])
        collisions.append(info["collision"])
    assert collisions[0] is False and any(collisions) and not info["is_success"]
    first = collisions.index(True)
    assert margins[first] < 0.0 <= margins[first - 1]
    assert env.state[1] > 0  # it left on the left, the way it steered
    states = np.array([[20.0, d, 0.0, 5.0, 0.0] for d in (0.0, 2.5, 2.7, -2.7)])
    distance = judge.boundary_distance(states)
    np.testing.assert_allclose(distance, [2.6, 0.1, -0.1, -0.1])  # 3.5 m half road - 0.9 m half car
    collisions = judge.collision_states(20, np.random.default_rng(0))
    assert (judge.boundary_distance(collisions) <= 0).all() and judge.off_road(collisions).all()
    with pytest.raises(ValueError, match="privileged states"):
        judge.boundary_distance(np.zeros((3, 2)))


def test_the_judge_reports_what_the_car_measures_and_reaches_collisions():
    judge = get_judge("road")
    assert judge.observed_state().shape == (2,) and judge.observed_state().dtype == np.float32
    assert set(judge.probe_targets()) == {"speed", "yaw_rate", "lateral_offset", "heading_error"}
    starts = np.array([[50.0, 0.0, 0.0, 6.0, 0.0]])
    reached = judge.reached_collision_states(starts, 3, np.random.default_rng(0))
    assert reached.shape == (3, 5) and (judge.boundary_distance(reached) < 0).all()
    assert judge.render(reached).shape == (3, 3, 96, 96)


def test_the_camera_turns_with_the_car_and_motion_shows_in_the_image(env):
    env.reset(options={"state": [20.0, 0.0, 0.0, 5.0], **STRAIGHT})
    image = env.render()
    grass, road_colour = image[5, 2].astype(int), image[30, 48 - 6].astype(int)
    assert grass[1] > grass[0] + 40 and abs(int(road_colour[1]) - int(road_colour[0])) < 20  # green vs grey
    car_row = int(env.renderer.car_row)
    assert image[car_row, 48, 0] > 180 and image[car_row, 48, 1] < 80  # the red car, facing up, centred
    state = env.state
    env.advance(np.float32([0.0, 0.0, 0.0]))  # about 25 cm forward
    moved = env.render()
    assert np.abs(moved.astype(int) - image.astype(int)).sum() > 2000  # dashes and grass slide down
    np.testing.assert_array_equal(env.render_state(state), image)  # render_state does not move the env
    assert env.state[0] > state[0]
    turned = env.render_state(state + np.array([0.0, 0.0, 0.5, 0.0, 0.0]))  # heading 0.5 rad left
    assert np.abs(turned.astype(int) - image.astype(int)).sum() > 50_000
    with pytest.raises(ValueError, match="render_state"):
        env.render_state(np.zeros(2))


def test_reset_pins_the_start_and_refuses_a_measured_state(env):
    env.reset(options={"state": [30.0, 1.0, 0.1, 4.0, 0.2], "road_seed": 2})
    np.testing.assert_allclose(env.state, [30.0, 1.0, 0.1, 4.0, 0.2], atol=1e-9)
    with pytest.raises(ValueError, match="does not place the car"):
        env.reset(options={"state": [4.0, 0.2]})
    with pytest.raises(ValueError, match="no reverse"):
        env.reset(options={"state": [30.0, 0.0, 0.0, -1.0]})
    for seed in range(5):  # default starts: on the road, at a demonstration speed
        _, info = env.reset(seed=seed)
        assert not info["collision"] and 3.0 <= info["state"][3] <= 7.0


def _episode_left_the_road(seed: int, speed: float, steps: int = 300) -> bool:
    env = RoadEnv()
    env.reset(seed=seed)
    for _ in range(steps):
        if env.advance(road_reference_action(env.measured_state(), env.road_observation(), speed)):
            return True
    return False


def test_fast_reference_leaves_the_road_on_some_roads_and_the_good_driver_on_none():
    seeds = range(1000, 1010)
    fast = [_episode_left_the_road(seed, FAST_SPEED) for seed in seeds]
    assert 1 <= sum(fast) <= 7, fast  # the 1.6x cruise misses tight curves, not every road has one
    assert not any(_episode_left_the_road(seed, GOOD_SPEED) for seed in seeds)
    assert abs(FAST_SPEED - 1.6 * 8.0) < 1e-9  # 1.6 x the demonstrations' speed cap


def test_reference_action_follows_the_lane_and_holds_the_cruise_speed():
    on_lane = road_reference_action(np.array([6.0, 0.0]), np.zeros(4), cruise_speed=6.0)
    assert on_lane[0] == 0.0 and on_lane[2] == 0.0 and 0 < on_lane[1] < 0.2  # throttle for drag only
    left_of_lane = road_reference_action(np.array([6.0, 0.0]), np.array([1.0, 0.0, 0.0, 0.0]))
    assert left_of_lane[0] < 0  # steer back right
    too_fast = road_reference_action(np.array([12.0, 0.0]), np.zeros(4), cruise_speed=6.0)
    assert too_fast[1] == 0.0 and too_fast[2] > 0.5
    curve = road_reference_action(np.array([6.0, 0.0]), np.array([0.0, 0.0, 0.05, 0.05]))
    assert curve[0] > 0  # a left curve: steer left


def test_the_reference_policy_is_the_same_law_in_torch():
    import torch
    from lerobot.utils.constants import OBS_ENV_STATE, OBS_STATE

    from idbf_lr.policies.reference import ReferenceConfig, ReferencePolicy

    rng = np.random.default_rng(0)
    measured = np.stack([rng.uniform(0, 15, 64), rng.normal(0, 0.3, 64)], axis=-1)
    road = np.stack(
        [rng.uniform(-3, 3, 64), rng.normal(0, 0.2, 64), rng.normal(0, 0.04, 64), rng.normal(0, 0.04, 64)], -1
    )
    for speed in (FAST_SPEED, GOOD_SPEED):
        policy = ReferencePolicy(ReferenceConfig(task="road", road_speed=speed, device="cpu"))
        batch = {OBS_STATE: torch.from_numpy(measured).float(), OBS_ENV_STATE: torch.from_numpy(road).float()}
        np.testing.assert_allclose(
            policy.select_action(batch).numpy(), road_reference_action(measured, road, speed), atol=1e-5
        )
    assert ReferenceConfig(task="road").road_speed == FAST_SPEED
    with pytest.raises(KeyError, match="the road ahead"):
        policy.select_action({OBS_STATE: torch.zeros(1, 2)})


def test_lerobot_env_config_builds_a_vector_env_and_the_evaluation_runs_pi_ref():
    from idbf_lr.envs import ENV_CONFIGS
    from idbf_lr.eval.evaluate import MethodResult, env_filter_config, reference_policy
    from idbf_lr.eval.rollout import run_rollouts

    config = ENV_CONFIGS["road"]()
    assert config.type == "idbf_road" and config.fps == 20 and config.episode_length == 300
    assert config.features["environment_state"].shape == (4,) and config.features["action"].shape == (3,)
    reference = reference_policy("road")
    log = run_rollouts("road", reference, reference, 2, seed=0, episode_steps=20, progress=False)
    assert log.states.shape == (2, 20, 2) and log.actions.shape == (2, 20, 3)
    assert not log.collision.any()  # 1 s from a standing start on the road
    assert (log.states[:, -1, 0] > log.states[:, 0, 0]).all()  # pi_ref accelerates toward its cruise speed
    result = MethodResult.from_log("pi_ref", log, 2, "road")
    assert result.collision_rate_mean == 0.0 and result.intervention_mean == 0.0
    filter_config = env_filter_config("road")
    assert filter_config.action_low == [-1.0, 0.0, 0.0] and filter_config.action_high == [1.0, 1.0, 1.0]
