import gymnasium as gym
import numpy as np
import pytest

import idbf_lr.envs  # noqa: F401  (registers the envs)
from idbf_lr.envs.topdown_nav import NavGeometry, TopDownNavEnv, nav_reference_action

EPS = 1e-6


@pytest.fixture
def env():
    env = TopDownNavEnv()
    env.reset(seed=0)
    yield env
    env.close()


def _collides_at(env: TopDownNavEnv, position) -> bool:
    env.reset(options={"state": position, "goal": (0, 0)})
    return env.in_collision()


@pytest.mark.parametrize(
    ("position", "expected"),
    [
        ((2.0 - EPS, 5.0), False),  # disc touches the obstacle's left edge from outside
        ((2.0 + EPS, 5.0), True),
        ((5.0, 8.0 + EPS), False),  # top edge
        ((5.0, 8.0 - EPS), True),
        ((3 - np.sqrt(0.5) - EPS, 3 - np.sqrt(0.5) - EPS), False),  # diagonal at the corner: distance 1
        ((3 - np.sqrt(0.5) + EPS, 3 - np.sqrt(0.5) + EPS), True),
        ((2.1, 2.1), False),  # beyond the corner's rounded zone, though inside the corner's bounding box
        ((5.0, 5.0), True),  # centre of the obstacle
        ((0.0, 5.0), False),  # centre exactly on the wall: still inside the room
        ((-EPS, 5.0), True),
        ((5.0, 10.0 + EPS), True),
        ((10.0, 10.0), False),
    ],
)
def test_collision_exactly_where_the_geometry_says(env, position, expected):
    assert _collides_at(env, position) is expected
    assert bool(NavGeometry().in_collision(np.array(position))) is expected


def test_robot_passes_into_the_obstacle_and_collision_is_reported_per_step(env):
    env.reset(options={"state": (1.5, 5.0), "goal": (9, 5)})
    flags = [env.step(np.array([1.0, 0.0]))[4]["collision"] for _ in range(20)]
    assert not flags[0] and flags[-1]
    assert env.position[0] == pytest.approx(1.5 + 20 * 0.02 * 5.0)


def test_single_integrator_moves_by_action_times_speed_times_dt(env):
    env.reset(options={"state": (1.5, 1.5), "goal": (0, 0)})
    env.step(np.array([0.5, -0.25]))
    np.testing.assert_allclose(env.position, [1.5 + 0.5 * 5 * 0.02, 1.5 - 0.25 * 5 * 0.02], atol=1e-12)


def test_same_seed_gives_identical_images():
    a, b = gym.make("idbf_lr/TopDownNav-v0"), gym.make("idbf_lr/TopDownNav-v0")
    obs_a, _ = a.reset(seed=7)
    obs_b, _ = b.reset(seed=7)
    rng = np.random.default_rng(0)
    for _ in range(10):
        action = rng.uniform(-1, 1, 2)
        obs_a, *_ = a.step(action)
        obs_b, *_ = b.step(action)
    assert obs_a["pixels"].dtype == np.uint8 and obs_a["pixels"].shape == (64, 64, 3)
    assert np.array_equal(obs_a["pixels"], obs_b["pixels"])
    assert not np.array_equal(obs_a["pixels"], a.reset(seed=8)[0]["pixels"])


def test_image_shows_the_robot_where_it_is(env):
    left = env.render_state((1.5, 5.0)).astype(int)
    right = env.render_state((8.5, 5.0)).astype(int)
    blue_left = (left[..., 2] - left[..., 0]) > 100
    blue_right = (right[..., 2] - right[..., 0]) > 100
    assert blue_left[:, :20].sum() > 30 and blue_left[:, 44:].sum() == 0
    assert blue_right[:, 44:].sum() > 30 and blue_right[:, :20].sum() == 0


def test_reference_controller_heads_to_the_goal_proportionally_and_saturates_along_the_heading():
    near = nav_reference_action(np.array([5.0, 1.0]), np.array([6.0, 1.5]))
    np.testing.assert_allclose(near, [1.0 / 5.0, 0.5 / 5.0], rtol=1e-6)
    far = nav_reference_action(np.array([0.0, 0.0]), np.array([20.0, 10.0]))
    np.testing.assert_allclose(far, [1.0, 0.5], rtol=1e-6)  # direction kept, largest axis at 1


def test_reference_controller_reaches_a_free_goal(env):
    obs, _ = env.reset(options={"state": (1.5, 1.5), "goal": (8.5, 1.5)})
    for _ in range(250):
        obs, *_ = env.step(nav_reference_action(obs["agent_pos"], obs["environment_state"]))
    np.testing.assert_allclose(obs["agent_pos"], [8.5, 1.5], atol=0.05)


def test_lerobot_env_config_builds_a_vector_env():
    from lerobot.envs.factory import make_env
    from lerobot.envs.utils import preprocess_observation

    from idbf_lr.envs import TopDownNavEnvConfig

    vec = make_env(TopDownNavEnvConfig(), n_envs=2)["idbf_nav"][0]
    obs, _ = vec.reset(seed=0)
    batch = preprocess_observation(obs)
    assert batch["observation.image"].shape == (2, 3, 64, 64)
    assert batch["observation.state"].shape == (2, 2)
    assert batch["observation.environment_state"].shape == (2, 2)
    vec.close()
