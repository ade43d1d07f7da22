"""LeRobot's own evaluation loop runs our envs to the time limit and reads `is_success` from them."""

from __future__ import annotations

import pytest

# Episode length and the outcome of pi_ref on seeds 0-3 (True: no collision), as a replay in the env
# itself finds: the nav reference runs into the obstacle or a wall on seeds 1 and 3 (steps 10 and 11 of
# 12), the driving reference (straight ahead at 3.5 m/s) into a wall on seeds 0 and 1 (steps 104 and 135).
KNOWN_OUTCOME = {"nav": (12, [True, False, True, False]), "driving": (140, [False, False, True, True])}


def replayed_success(env_name: str, seed: int, steps: int) -> bool:
    """Whether pi_ref, run on the env class itself from ``reset(seed=seed)``, meets no collision in ``steps``."""
    from idbf_lr.envs.ego_driving import EgoDrivingEnv, driving_reference_action
    from idbf_lr.envs.topdown_nav import TopDownNavEnv, nav_reference_action

    env = TopDownNavEnv() if env_name == "nav" else EgoDrivingEnv()
    obs, _ = env.reset(seed=seed)
    collided = False
    for _ in range(steps):
        if env_name == "nav":
            action = nav_reference_action(obs["agent_pos"], obs["environment_state"])
        else:
            action = driving_reference_action(obs["agent_pos"])
        obs, _, _, _, info = env.step(action)
        collided |= info["collision"]
    env.close()
    return not collided


@pytest.mark.parametrize("env_name", ["nav", "driving"])
def test_lerobot_eval_policy_reports_each_episode_s_success_as_the_env_s_collision_rule(env_name):
    from lerobot.envs.factory import make_env
    from lerobot.scripts.lerobot_eval import eval_policy

    from idbf_lr.envs import EgoDrivingEnvConfig, TopDownNavEnvConfig
    from idbf_lr.filters.processor_safety_filtered import identity_processors
    from idbf_lr.policies.reference import ReferenceConfig, ReferencePolicy

    steps, outcome = KNOWN_OUTCOME[env_name]
    env_config = (TopDownNavEnvConfig if env_name == "nav" else EgoDrivingEnvConfig)(episode_length=steps)
    vec = make_env(env_config, n_envs=2)[env_config.type][0]
    policy = ReferencePolicy(ReferenceConfig(task=env_name, device="cpu"))
    pre, post = identity_processors()
    env_pre, env_post = (
        identity_processors()[0],
        identity_processors()[0],
    )  # dict -> dict, as lerobot-eval uses them
    try:  # two batches of two envs: seeds 0, 1 then 2, 3
        info = eval_policy(vec, policy, env_pre, env_post, pre, post, n_episodes=4, start_seed=0)
    finally:
        vec.close()
    episodes = info["per_episode"]
    assert [episode["seed"] for episode in episodes] == [0, 1, 2, 3]
    assert [episode["success"] for episode in episodes] == outcome
    assert outcome == [replayed_success(env_name, seed, steps) for seed in range(4)]
    assert info["aggregated"]["pc_success"] == 50.0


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
