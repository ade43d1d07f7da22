"""The filter in the world model's imagination: the shipped nav filter keeps imagined trajectories nearer the
data than the same references unfiltered, in both imaginations, and the latent-space step is the filter's."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from idbf_lr.eval.barrier import load_episodes
from idbf_lr.eval.evaluate import env_filter_config
from idbf_lr.eval.imagined_loop import ImaginedLoopConfig, box_corners, reference_names
from idbf_lr.eval.trust import barrier_figures
from idbf_lr.filters.barrier_filter import make_idbf_filter
from idbf_lr.filters.outcome import FilterStatus
from idbf_lr.policies.loading import load_policy

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def nav_policy():
    return load_policy(REPO / "policies/nav/idbf", ("idbf",), processors=False).policy.eval()


@pytest.fixture(scope="module")
def nav_episodes(tmp_path_factory, nav_policy):
    from idbf_lr.data.collect import CollectionConfig, collect_dataset

    root = tmp_path_factory.mktemp("imagined") / "nav_test"
    collect_dataset(
        CollectionConfig(env="nav", episodes=20, episode_length=100, seed=1, shard_size=10),
        "local/nav_im",
        root,
    )
    return load_episodes("local/nav_im", root, list(range(20)), nav_policy.config.image_key)


def test_box_corners_and_reference_names():
    corners = box_corners(np.array([-1.0, 0.0]), np.array([1.0, 2.0]))
    assert {tuple(c) for c in corners} == {(-1.0, 0.0), (-1.0, 2.0), (1.0, 0.0), (1.0, 2.0)}
    extremes = box_corners(-np.ones(5), np.ones(5))  # 2 m half-axis points beyond 4 dims
    assert extremes.shape == (10, 5) and (np.abs(extremes).sum(axis=1) == 1.0).all()
    assert reference_names(2, 2) == [
        *(f"corner_{i}" for i in range(4)),
        "steepest_descent",
        "random_walk_0",
        "random_walk_1",
    ]


def test_filter_latents_keeps_the_barrier_condition_or_falls_back(nav_policy, nav_episodes):
    from idbf_lr.certificate.lie import evaluate_lie_derivatives
    from idbf_lr.filters.latent import track_sequence

    action_filter = make_idbf_filter(nav_policy, env_filter_config("nav"))
    on_data = torch.cat([track_sequence(nav_policy, e.images, e.actions) for e in nav_episodes[:2]])
    far = 5.0 * torch.randn(8, nav_policy.latent_dim, generator=torch.Generator().manual_seed(0))
    x = torch.cat([on_data[::3][:56], far])  # 56 latents of the data, 8 far off it
    u_ref = torch.tensor(box_corners(-np.ones(2), np.ones(2)), dtype=torch.float32).repeat(16, 1)
    u, barrier, status = action_filter.filter_latents(x, u_ref)
    b, lie_f, lie_g = (t.double().numpy() for t in evaluate_lie_derivatives(nav_policy, x))
    np.testing.assert_allclose(barrier, b, rtol=1e-6)
    fallback = status == int(FilterStatus.BELOW_FLOOR)
    assert (fallback == (b < 0.0)).all()  # the shipped floor 0
    np.testing.assert_array_equal(u.numpy()[fallback], 0.0)  # nav's fallback stops the robot
    kept = ~fallback & (status != int(FilterStatus.RELAXED))
    margin = lie_f + (lie_g * u.double().numpy()).sum(axis=1) + action_filter.class_k.alpha * (b - 0.1)
    assert kept.sum() >= 40 and fallback.any()
    assert (margin[kept] >= -1e-5).all()
    assert (np.abs(u.numpy()) <= 1.0 + 1e-9).all()


def test_the_shipped_nav_filter_keeps_imagined_trajectories_on_the_data(nav_policy, nav_episodes):
    """Unfiltered, the box's corners held for 100 steps (2 s) leave the data from most starts in the latent
    imagination; filtered, far fewer do. The decoded imagination reads its frames back with the filter's
    tracker, which acts on them; on nav the blur of drawn frames drifts the latent whatever the filter does
    (measured at b0 0 / 0.05 / 0.1: 0.07 / 0.07 / 0.06 of all trajectories leave, docs/journal), so only the
    latent imagination is held to separating them here."""

    def make_filter():
        return make_idbf_filter(nav_policy, env_filter_config("nav"))

    config = ImaginedLoopConfig(starts=32, lookaheads=4, random_walks=1)
    figures = barrier_figures(
        nav_policy, nav_episodes, max_starts=200, make_filter=make_filter, loop_config=config
    )
    loop = figures["imagined_loop"]
    assert loop["horizon_steps"] == 100 and loop["starts"] == 32
    assert loop["trusted_imagination"] in ("latent", "decoded")
    for imagination in ("latent", "decoded"):
        part = loop[imagination]
        assert set(part["references"]) == set(reference_names(2, 1))
        assert 0.0 <= part["replay_exit_rate"] <= 1.0
        corners = [part["references"][f"corner_{i}"] for i in range(4)]
        assert min(c["changed_share"] for c in corners) > 0.3, imagination  # the filter acted
        free = np.mean([c["exit_rate_unfiltered"] for c in corners])
        filtered = np.mean([c["exit_rate_filtered"] for c in corners])
        if imagination == "latent":
            assert free >= 0.8 and filtered <= free - 0.4, (free, filtered)
