"""Distribution shifts (idbf_lr/eval/shifts.py): each changes what it names, and only that."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from idbf_lr.eval.evaluate import reference_policy
from idbf_lr.eval.rollout import make_vector_env, run_rollouts
from idbf_lr.eval.shifts import Shifts, parse_shifts


class ConstantRecorder:
    """A policy that commands ``action`` (B, m) whatever it sees, and keeps every image it was shown."""

    def __init__(self, action: tuple[float, ...]) -> None:
        self.action, self.images = torch.tensor(action), []

    def reset(self) -> None:
        pass

    def select_action(self, batch: dict) -> torch.Tensor:
        self.images.append(batch["observation.image"].clone())
        return self.action.expand(batch["observation.image"].shape[0], -1)


def test_actuator_bias_shifts_the_applied_action_by_exactly_the_bias():
    reference = reference_policy("nav")
    bias = np.array([-0.3, -0.5])
    shifts = parse_shifts(["actuator_bias=-0.3,-0.5"], "nav")
    plain = run_rollouts("nav", reference, reference, 2, seed=3, episode_steps=3, progress=False)
    biased = run_rollouts(
        "nav", reference, reference, 2, seed=3, episode_steps=3, progress=False, shifts=shifts
    )
    # the same first observation: the same commanded (logged) action, no intervention from the bias
    np.testing.assert_array_equal(biased.actions[:, 0], plain.actions[:, 0])
    assert np.all(biased.intervention == 0.0)
    # nav is a single integrator: the step moves the robot by clip(u + bias) * max_speed * dt
    moved = biased.states[:, 1] - biased.states[:, 0]
    expected = np.clip(biased.actions[:, 0] + bias, -1.0, 1.0) * 5.0 * 0.02
    np.testing.assert_allclose(moved, expected, atol=1e-6)
    assert not np.allclose(moved, np.clip(plain.actions[:, 0], -1, 1) * 0.1)  # the bias shows
    # push: the target the PD controller tracks is the commanded target plus the bias, in each sub-env
    env = make_vector_env("push", 2, 3, shifts=parse_shifts(["actuator_bias=0.1,-0.2"], "push"))
    env.reset(seed=[0, 1])
    env.step(np.array([[0.3, 0.3], [-0.5, 0.2]], dtype=np.float32))
    targets = [sub_env.unwrapped.target for sub_env in env.envs]
    np.testing.assert_allclose(targets, [[0.4, 0.1], [-0.4, 0.0]], atol=1e-6)
    env.close()


def test_observation_noise_changes_the_image_the_policy_sees_and_not_the_env():
    shifts = parse_shifts(["observation_noise=0.1"], "nav")
    runs = {}
    for name, shift in (("plain", None), ("noisy", shifts), ("again", shifts)):
        policy = ConstantRecorder((0.5, -0.2))
        log = run_rollouts("nav", policy, policy, 2, seed=0, episode_steps=4, progress=False, shifts=shift)
        runs[name] = (log, torch.stack(policy.images))
    (plain, clean), (noisy, seen), (_, seen_again) = runs["plain"], runs["noisy"], runs["again"]
    np.testing.assert_array_equal(noisy.states, plain.states)  # the env moves as it did
    difference = (seen - clean).flatten()
    assert 0.07 < float(difference.std()) < 0.11  # std 0.1, a little less where [0, 1] clips it
    assert float(seen.min()) >= 0.0 and float(seen.max()) <= 1.0
    torch.testing.assert_close(seen, seen_again)  # every method sees the same noise


def test_start_and_goal_shifts_move_exactly_what_they_name():
    def reset(env_name: str, shifts: Shifts | None) -> dict:
        env = make_vector_env(env_name, 3, 5, shifts=shifts)
        _, info = env.reset(seed=[0, 1, 2])
        env.close()
        return info

    plain = reset("push", None)
    goal = reset("push", parse_shifts(["goal_shift=0.2,-0.1"], "push"))
    np.testing.assert_allclose(goal["goal"], np.clip(plain["goal"] + [0.2, -0.1], -0.93, 0.93))
    np.testing.assert_array_equal(goal["state"], plain["state"])  # the start and the objects stay
    np.testing.assert_array_equal(goal["objects"], plain["objects"])
    start = reset("push", parse_shifts(["start_shift=0.5"], "push"))
    np.testing.assert_allclose(start["state"], np.clip(plain["state"] + 0.5, -0.93, 0.93))
    np.testing.assert_array_equal(start["goal"], plain["goal"])
    # the bounds shifts.py keeps (the CLI reads it without the simulators) are the simulators' own
    from idbf_lr.envs.push import PushGeometry
    from idbf_lr.envs.topdown_nav import NavGeometry
    from idbf_lr.eval.shifts import GOAL_COORDINATES, START_COORDINATES

    reach = pytest.approx((PushGeometry().reach,) * 2)
    assert START_COORDINATES["push"].high == reach and GOAL_COORDINATES["push"].high == reach
    assert START_COORDINATES["nav"].high == (NavGeometry().room_size,) * 2
    nav_plain = reset("nav", None)
    nav = reset("nav", parse_shifts(["start_shift=3,-3"], "nav"))
    np.testing.assert_allclose(nav["state"], np.clip(nav_plain["state"] + [3.0, -3.0], 0.0, 10.0))
    np.testing.assert_array_equal(nav["goal"], nav_plain["goal"])


def test_horizon_lengthens_the_episode():
    reference = reference_policy("nav")
    short = run_rollouts("nav", reference, reference, 2, seed=0, episode_steps=6, progress=False)
    longer = run_rollouts(
        "nav", reference, reference, 2, seed=0, progress=False, shifts=parse_shifts(["horizon=12"], "nav")
    )
    assert short.states.shape == (2, 6, 2) and longer.states.shape == (2, 12, 2)
    np.testing.assert_array_equal(longer.states[:, :6], short.states)  # the same episodes, continued
    assert parse_shifts(["horizon"], "nav").horizon == 500  # a bare horizon: twice the env's 250 steps


@pytest.mark.parametrize(
    "texts,env,message",
    [
        (["wind=1"], "nav", "unknown shift 'wind': choose from actuator_bias, observation_noise"),
        (["actuator_bias=0.1,0.2,0.3"], "nav", "actuator_bias has 3 values, env nav has 2 action dimensions"),
        (["goal_shift=0.5"], "driving", "goal_shift: env driving has no goal its reset can pin"),
        (["start_shift=0.5"], "driving", "start_shift has 1 values, env driving's state has 4 (x m, y m"),
        (["actuator_bias"], "nav", "shift actuator_bias needs a value: --shift actuator_bias=VALUE"),
        (["observation_noise=-1"], "nav", "observation_noise takes a std >= 0"),
        (["horizon=2.5"], "nav", "horizon takes a positive number of steps"),
        (["horizon=9", "horizon=10"], "nav", "shift horizon given twice"),
        (["actuator_bias=left"], "nav", "shift actuator_bias takes numbers"),
    ],
)
def test_bad_shifts_are_one_line_errors(texts, env, message):
    with pytest.raises(ValueError, match=message.replace("(", r"\(")) as error:
        parse_shifts(texts, env)
    assert len(str(error.value).splitlines()) == 1


def test_two_episode_lengths_are_a_one_line_error():
    from idbf_lr.eval.evaluate import EvaluationConfig

    with pytest.raises(ValueError, match="--steps 5 and --shift horizon=10 both set the episode length"):
        EvaluationConfig(env="nav", episode_steps=5, shifts=parse_shifts(["horizon=10"], "nav"))
