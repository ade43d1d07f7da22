"""The privileged judges of each env: collision states really are collisions, in both envs."""

from __future__ import annotations

import numpy as np
import pytest

from idbf_lr.data.demonstrators import make_demonstrator
from idbf_lr.envs.judge import DrivingJudge, EnvJudge, NavJudge, get_judge
from idbf_lr.eval.barrier import roc_auc


@pytest.fixture(scope="module", params=["nav", "driving"])
def geometry(request) -> EnvJudge:
    return get_judge(request.param)


def safe_starts(geometry: EnvJudge, count: int, rng: np.random.Generator) -> np.ndarray:
    """Demonstration start states (what held-out episodes would give)."""
    demonstrator = make_demonstrator(geometry.name)
    return np.stack([demonstrator.rollout(rng, 2).states[0] for _ in range(count)])


def in_collision(geometry: EnvJudge, states: np.ndarray) -> np.ndarray:
    if isinstance(geometry, NavJudge):
        return np.asarray(geometry.env.geometry.in_collision(states))
    return np.array([geometry.env.wall_distance(s) <= geometry.env.contact_tolerance for s in states])


def test_sampled_and_reached_collision_states_are_collisions(geometry):
    rng = np.random.default_rng(0)
    starts = safe_starts(geometry, 8, rng)
    assert not in_collision(geometry, starts).any()
    sampled = geometry.collision_states(20, rng)
    reached = geometry.reached_collision_states(starts, 20, rng)
    assert sampled.shape == reached.shape == (20, starts.shape[1])
    assert in_collision(geometry, sampled).all()
    assert in_collision(geometry, reached).all()
    # Reached by driving: at the boundary, not deep inside it.
    assert np.all(geometry.boundary_distance(reached) > -0.3)


def test_reached_collision_states_name_the_shortfall(geometry):
    rng = np.random.default_rng(0)
    with pytest.raises(RuntimeError, match="reached a collision"):
        geometry.reached_collision_states(safe_starts(geometry, 2, rng), 5, rng, max_steps=1)


def test_roc_auc_ranks_and_ties():
    assert roc_auc(np.array([2.0, 3.0]), np.array([0.0, 1.0])) == 1.0
    assert roc_auc(np.array([0.0]), np.array([1.0])) == 0.0
    assert roc_auc(np.array([1.0]), np.array([1.0])) == 0.5


def test_contact_side_tells_front_side_and_rear_contacts_apart():
    geometry = get_judge("driving")
    assert isinstance(geometry, DrivingJudge)
    g = geometry.env.geometry
    # The bottom corridor's inner wall lies at y = -inner_half_size: slide each car up to it until contact.
    y_wall = -g.inner_half_size

    def touching(heading: float, start_y: float) -> np.ndarray:
        state = np.array([0.0, start_y, heading, 0.0])
        while geometry.env.wall_distance(state) > 0.0:
            state[1] += 0.01
        return state

    front = touching(np.pi / 2, y_wall - 2.0)  # facing the wall
    rear = touching(-np.pi / 2, y_wall - 2.0)  # facing away from it
    side = touching(0.0, y_wall - 0.3)  # parallel to it
    assert list(geometry.contact_side(np.stack([front, side, rear]))) == ["front", "side", "rear"]
    assert not hasattr(get_judge("nav"), "contact_side")  # only the driving judge has one
    with pytest.raises(ValueError, match="unknown env 'mars'"):
        get_judge("mars")


def test_roc_auc_equals_the_pairwise_count_with_ties():
    rng = np.random.default_rng(0)
    positive, negative = np.round(rng.normal(1, 1, 300), 1), np.round(rng.normal(0, 1, 200), 1)
    pairs = (positive[:, None] > negative[None]).sum() + 0.5 * (positive[:, None] == negative[None]).sum()
    assert roc_auc(positive, negative) == pytest.approx(pairs / (300 * 200), abs=1e-12)
