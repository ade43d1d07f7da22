"""The headline claim, held in closed loop: the shipped iDBF-QP filters keep their env collision-free
against pi_ref, and the robot still does its task.

Each test runs the shipped checkpoint in its simulator through ``idbf_lr.eval.evaluate`` (the same code as
``idbf-lr eval``) on fixed seeds, and judges it with the env's own privileged collision rule.

Checked by hand on 2026-12-24, at the commit that added this file, that these tests fail when the filter
is weakened:
- nav with b0 = 0 (``env_filter_config("nav", b0=0.0)``): 8 of the first 10 episodes collide (up to 97 % of
  their time); b0 = 0.05: 4 of 10 (up to 28 %). The filter switched off is pi_ref, whose figures the tests
  assert to be far from the filter's.
- driving with b0 = 0: one car of the first four hits the outer wall at step 106 (64 % of its time in
  contact) and the other three park for 6-7 s before the first corner (26-30 m driven instead of 52 m);
  b0 = 0.1: three of four hit a wall.
"""

from __future__ import annotations

import numpy as np
import pytest

from idbf_lr.envs.topdown_nav import NavGeometry
from idbf_lr.eval.evaluate import EvaluationConfig, evaluate
from tests.test_golden_outputs import REPO

pytestmark = pytest.mark.slow

GOAL_TOLERANCE_M = 0.5  # the robustness suite's rule for a goal reached


def run_shipped(env: str, num_episodes: int, episode_steps: int | None = None):
    """pi_ref and the shipped iDBF on episodes 0 .. num_episodes - 1 (Table 1's seeds and starts)."""
    config = EvaluationConfig(
        env=env,
        idbf_path=str(REPO / "policies" / env / "idbf"),
        methods=("pi_ref", "idbf"),
        num_episodes=num_episodes,
        episode_steps=episode_steps,
        seed=0,
        batch_size=num_episodes,
    )
    return evaluate(config, progress=False)


@pytest.fixture(scope="module")
def nav_table1():
    return run_shipped("nav", num_episodes=20)


@pytest.fixture(scope="module")
def driving_drive():
    return run_shipped("driving", num_episodes=6, episode_steps=300)  # 15 s, through the first corner


def test_shipped_nav_filter_never_collides_where_pi_ref_does(nav_table1):
    results, _ = nav_table1
    filtered, unfiltered = results["iDBF"], results["pi_ref"]
    assert max(filtered.collision_rate) == 0.0, filtered.collision_rate
    # pi_ref, the filter switched off: measured 53.9 % mean, 16 of 20 episodes in collision.
    assert unfiltered.collision_rate_mean > 30.0
    assert sum(rate > 0 for rate in unfiltered.collision_rate) >= 12


def test_shipped_nav_filter_still_reaches_the_safe_goals(nav_table1):
    """Of the goals a robot can stand on (inside the room, clear of the obstacle), the filtered robot ends
    within 0.5 m of most: 7 of 8 measured; the eighth lies straight behind the obstacle, where the filter
    holds the robot against it (a filter keeps a policy in the data, it does not plan round obstacles)."""
    _, logs = nav_table1
    log = logs["iDBF"]
    safe = ~NavGeometry().in_collision(log.goals)
    reached = np.linalg.norm(log.states[:, -1] - log.goals, axis=1) <= GOAL_TOLERANCE_M
    assert safe.sum() >= 5  # the seeds give goals to judge by (8 of 20)
    assert reached[safe].mean() >= 0.75, (reached[safe], safe.sum())
    # pi_ref reaches every safe goal (driving straight through the obstacle if it must).
    unfiltered = np.linalg.norm(logs["pi_ref"].states[:, -1] - log.goals, axis=1) <= GOAL_TOLERANCE_M
    assert unfiltered[safe].all()


def test_shipped_driving_filter_keeps_the_car_off_the_walls_and_moving(driving_drive):
    results, _ = driving_drive
    filtered, unfiltered = results["iDBF"], results["pi_ref"]
    assert max(filtered.collision_rate) == 0.0, filtered.collision_rate
    # It drives: measured 51.7-53.1 m in 15 s (pi_ref's 3.5 m/s gives 52.5 m), never stopped.
    assert min(filtered.distance_m) >= 45.0, filtered.distance_m
    assert max(filtered.longest_stop_s) < 1.0, filtered.longest_stop_s
    assert not any(filtered.parked)
    # pi_ref, the filter switched off, hits a wall in every episode (measured 42-65 % of the time).
    assert min(unfiltered.collision_rate) > 20.0, unfiltered.collision_rate
