"""LeRobot's own evaluation loop runs our envs to the time limit and reads `is_success` from them."""

from __future__ import annotations

import pytest


@pytest.mark.parametrize("env_name", ["nav", "driving"])
def test_lerobot_eval_policy_finishes_episodes_and_reports_success(env_name):
    from lerobot.envs.factory import make_env
    from lerobot.scripts.lerobot_eval import eval_policy

    from idbf_lr.envs import EgoDrivingEnvConfig, TopDownNavEnvConfig
    from idbf_lr.filters.processor_safety_filtered import identity_processors
    from idbf_lr.policies.reference import ReferenceConfig, ReferencePolicy

    env_config = (TopDownNavEnvConfig if env_name == "nav" else EgoDrivingEnvConfig)(episode_length=12)
    vec = make_env(env_config, n_envs=2)[env_config.type][0]
    policy = ReferencePolicy(ReferenceConfig(task=env_name, device="cpu"))
    pre, post = identity_processors()
    env_pre, env_post = (
        identity_processors()[0],
        identity_processors()[0],
    )  # dict -> dict, as lerobot-eval uses them
    try:
        info = eval_policy(vec, policy, env_pre, env_post, pre, post, n_episodes=2, start_seed=0)
    finally:
        vec.close()
    assert len(info["per_episode"]) == 2
    assert {episode["success"] for episode in info["per_episode"]} <= {True, False}
    if env_name == "driving":  # the scripted driver does not touch a wall within 12 steps of a start
        assert info["aggregated"]["pc_success"] == 100.0


@pytest.mark.parametrize("env_name", ["nav", "driving"])
def test_is_success_turns_false_at_the_first_collision_and_stays_false(env_name):
    import numpy as np

    from idbf_lr.envs.ego_driving import EgoDrivingEnv
    from idbf_lr.envs.topdown_nav import TopDownNavEnv

    if env_name == "nav":
        env, start, push = TopDownNavEnv(), {"state": (2.0, 5.0), "goal": (8.0, 5.0)}, np.array([1.0, 0.0])
        away = -push
    else:  # bottom side, heading +x; full speed and steering right drives into the outer wall
        env, start = EgoDrivingEnv(), {"state": (0.0, -15.0, 0.0, 0.0)}
        push, away = np.array([1.0, -1.0]), np.array([-1.0, 1.0])
    _, info = env.reset(options=start)
    assert info["is_success"]
    successes = []
    for _ in range(60):
        _, _, _, _, info = env.step(push)
        successes.append(info["is_success"])
        if info["collision"]:
            break
    assert info["collision"] and not successes[-1] and all(successes[:-1])
    for _ in range(5):
        _, _, _, _, info = env.step(away)
    assert not info["is_success"]
    _, info = env.reset(options=start)
    assert info["is_success"]
    env.close()
