"""The observer of B's rate (``SafetyFilteredConfig.disturbance_gain``): it learns how much slower B rises than
the world model predicts and asks that much more of the constraint, so a filter whose actuator pulls off the
data holds B at its margin where the paper's constraint lets it slide out."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from analytic_models import position_image

from idbf_lr.filters.barrier_filter import make_idbf_filter
from idbf_lr.filters.configuration_safety_filtered import SafetyFilteredConfig
from idbf_lr.filters.outcome import OutOfDistributionConfig
from idbf_lr.filters.rate_observer import BarrierRateObserver
from tests.filters.test_action_chunks import DT, DiscWorldModel


def test_a_constant_shortfall_is_learned_and_only_a_shortfall_tightens():
    observer = BarrierRateObserver(gain=0.5, dt=0.1)
    barrier, tightenings = 0.5, []
    for _ in range(12):  # the model predicts +1/s for two envs; B falls by 0.1/s in env 0, rises 2/s in env 1
        tightenings.append(observer.tightening(np.array([barrier, 0.5 + 0.2 * len(tightenings)])))
        observer.record(
            np.array([barrier, 0.5 + 0.2 * (len(tightenings) - 1)]),
            np.zeros(2),
            np.ones((2, 1)),
            np.ones((2, 1)),
        )
        barrier -= 0.01
    first, last = tightenings[0], tightenings[-1]
    np.testing.assert_array_equal(first, [0.0, 0.0])  # no history yet
    assert last[0] == pytest.approx(1.1, abs=1e-3)  # the shortfall: predicted +1, observed -0.1 (1/s)
    assert last[1] == 0.0  # doing better than the model gives no room and no tightening
    observer.reset([0])
    assert observer.tightening(np.array([0.3, 2.9]))[0] == 0.0  # env 0 starts afresh
    with pytest.raises(ValueError, match="disturbance_gain must be in"):
        BarrierRateObserver(gain=1.5, dt=0.1)


def test_a_non_finite_prediction_records_nothing_and_the_next_finite_step_resumes():
    observer = BarrierRateObserver(gain=1.0, dt=1.0)
    observer.tightening(np.array([0.5]))
    observer.record(np.array([0.5]), np.array([0.0]), np.ones((1, 1)), np.array([[np.nan]]))  # a held action
    assert observer.tightening(np.array([0.0]))[0] == 0.0
    observer.record(np.array([0.0]), np.array([0.0]), np.ones((1, 1)), np.array([[0.2]]))
    assert observer.tightening(np.array([-0.1]))[0] == pytest.approx(0.3)


def biased_filter(gain: float, steps: int, bias: float = 0.6):
    """A disc robot pushed outward (u_ref = (1, 0)) whose actuator adds ``bias`` to x, for ``steps`` steps; the
    filter of the exact world model (``x' = x + dt u``) without the bias, its fallback off (the constraint
    alone). Returns the filter, the robot's last position ``(1, 2)`` and B along the way ``(steps,)``."""
    config = SafetyFilteredConfig(
        action_low=[-1.0, -1.0],
        action_high=[1.0, 1.0],
        b0=0.2,
        ood=OutOfDistributionConfig.off(),
        disturbance_gain=gain,
    )
    action_filter = make_idbf_filter(DiscWorldModel(), config)
    x, barriers = torch.tensor([[0.0, 0.1]]), []
    for _ in range(steps):
        u, diagnostics = action_filter.filter(
            {"observation.image": position_image(x)}, torch.tensor([[1.0, 0.0]])
        )
        barriers.append(float(diagnostics.barrier[0]))
        x = x + DT * (u + torch.tensor([[bias, 0.0]]))
    return action_filter, x, np.array(barriers)


def biased_run(gain: float, steps: int = 120, bias: float = 0.6) -> np.ndarray:
    """B along ``biased_filter``'s run."""
    return biased_filter(gain, steps, bias)[2]


def test_with_an_actuator_bias_the_observer_holds_b_at_its_margin_where_the_paper_lets_it_fall():
    paper, observed = biased_run(gain=0.0), biased_run(gain=0.3)
    assert paper[-20:].max() < 0.0  # the paper's constraint settles off the disc (B < 0)
    assert observed[-20:].min() == pytest.approx(0.2, abs=0.02)  # the observer's settles at b0 = 0.2
    assert observed.min() > 0.0  # and never leaves the disc on the way
    # Without a disturbance only the model's own error is learned (here the second-order term of a step,
    # -dt^2 |u|^2, that the rate dB/dx g u misses): a little more conservative than the paper, never less.
    calm, paper_calm = biased_run(gain=0.3, bias=0.0), biased_run(gain=0.0, bias=0.0)
    assert (calm >= paper_calm - 1e-9).all() and (calm - paper_calm).max() < 0.03


def test_a_barrier_model_without_dt_cannot_take_the_observer():
    from analytic_models import DiscBarrierModel

    config = SafetyFilteredConfig(action_low=[-1.0, -1.0], action_high=[1.0, 1.0], disturbance_gain=0.2)
    with pytest.raises(ValueError, match="disturbance_gain needs a barrier model with a dt"):
        make_idbf_filter(DiscBarrierModel(), config)
    with pytest.raises(ValueError, match="disturbance_gain must be in"):
        SafetyFilteredConfig(disturbance_gain=-0.1)


def test_a_chunk_keeps_the_tightening_the_observer_learned_on_its_imagined_steps():
    from idbf_lr.filters.chunks import filter_chunk

    action_filter, x, _ = biased_filter(0.3, steps=60)
    tightening = action_filter.observed_tightening(1)
    assert tightening[0] > 1.0  # the bias's shortfall, 1/s
    forgetful, _, _ = biased_filter(0.3, steps=60)  # the same run; its imagined steps keep no tightening
    forgetful.observed_tightening = lambda n: None
    outward = torch.tensor([[[1.0, 0.0]] * 5])
    observation = {"observation.image": position_image(x)}
    kept, kept_diagnostics = filter_chunk(action_filter, observation, outward)
    dropped, dropped_diagnostics = filter_chunk(forgetful, observation, outward)
    assert torch.equal(kept[:, 0], dropped[:, 0])  # the observed step is the same filter step
    # Along the imagination the tightened constraint asks B to rise faster: actions further inward, B higher.
    assert bool((kept[0, 1:, 0] < dropped[0, 1:, 0] - 1e-3).all())
    assert bool((kept_diagnostics.barrier[0, 2:] > dropped_diagnostics.barrier[0, 2:]).all())
    assert make_idbf_filter(DiscWorldModel(), SafetyFilteredConfig()).observed_tightening(1) is None
