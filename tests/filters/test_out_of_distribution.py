"""Out of distribution the iDBF filter applies its fallback, flagged, instead of following B's gradient."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from idbf_lr import FallbackConfig, FilterStatus, OutOfDistributionConfig, load_policy
from idbf_lr.filters.barrier_filter import IDBFQPFilter
from idbf_lr.filters.outcome import fallback_action, falls_back
from tests.filters.analytic_models import DiscBarrierModel, position_image
from tests.test_golden_outputs import REPO, observations


def disc_filter(**kwargs) -> IDBFQPFilter:
    return IDBFQPFilter(DiscBarrierModel(), [-1.0, -1.0], [1.0, 1.0], **kwargs)


def test_outside_the_safe_set_the_filter_stops_instead_of_following_the_gradient():
    # B = 1 - ||x||^2 = -1.25 at (1.5, 0): off the data, where a learned B's gradient means nothing.
    u_ref = torch.tensor([[1.0, 0.0]])
    image = {"observation.image": position_image([[1.5, 0.0]])}
    projected_u, projected = disc_filter(ood=OutOfDistributionConfig.off()).filter(image, u_ref)
    assert projected.status.tolist() == [FilterStatus.PROJECTED] and projected_u[0, 0] < -0.4
    u, diagnostics = disc_filter().filter(image, u_ref)
    assert diagnostics.status.tolist() == [FilterStatus.BELOW_FLOOR]
    assert torch.equal(u, torch.zeros(1, 2)) and diagnostics.intervened.item()
    assert diagnostics.barrier.item() == pytest.approx(-1.25)
    _, lower_floor = disc_filter(ood=OutOfDistributionConfig(barrier_floor=-2.0)).filter(image, u_ref)
    assert lower_floor.status.tolist() == [FilterStatus.PROJECTED]


def test_an_infeasible_constraint_gets_the_fallback_not_a_relaxed_action():
    # Keep B >= 0.5 at x = (0.9, 0) (B = 0.19) with speeds of at most 0.1: no action in the box can.
    image = {"observation.image": position_image([[0.9, 0.0]])}
    u_ref = torch.tensor([[0.1, 0.1]])
    kwargs = {"alpha": 1.0, "b0": 0.5}
    box = ([-0.1, -0.1], [0.1, 0.1])
    relaxed_u, relaxed = IDBFQPFilter(
        DiscBarrierModel(), *box, ood=OutOfDistributionConfig.off(), **kwargs
    ).filter(image, u_ref)
    assert relaxed.status.tolist() == [FilterStatus.RELAXED] and relaxed_u[0, 0] == -0.1  # the box corner
    u, diagnostics = IDBFQPFilter(DiscBarrierModel(), *box, **kwargs).filter(image, u_ref)
    assert diagnostics.status.tolist() == [FilterStatus.INFEASIBLE]
    assert torch.equal(u, torch.zeros(1, 2))
    assert diagnostics.slack.item() > 0  # the fallback does not meet the condition either: reported


@pytest.mark.parametrize(
    "image",
    [torch.zeros(1, 3, 8, 8), torch.ones(1, 3, 8, 8), position_image([[0.1, 0.2]]) * 255.0],
    ids=["black", "white", "0-255"],
)
def test_a_dead_camera_or_unscaled_image_gets_the_fallback_on_every_step(image):
    flt = disc_filter()
    for _ in range(3):
        u, diagnostics = flt.filter({"observation.image": image}, torch.tensor([[0.3, -0.2]]))
        assert diagnostics.status.tolist() == [FilterStatus.OOD_OBSERVATION]
        assert torch.equal(u, torch.zeros(1, 2))
    # The latent from those frames is not kept: the next good frame starts from the last good state.
    good = position_image([[0.1, 0.2]])
    u, diagnostics = flt.filter({"observation.image": good}, torch.tensor([[0.3, -0.2]]))
    assert diagnostics.status.tolist() == [FilterStatus.UNCHANGED]


def test_the_shipped_nav_filter_stops_for_a_dead_camera():
    idbf = load_policy(REPO / "policies" / "nav" / "idbf", "idbf").policy
    flt = IDBFQPFilter(idbf, [-1, -1], [1, 1])
    for image in (torch.zeros(1, 3, 64, 64), torch.ones(1, 3, 64, 64), observations("nav")[0][:1] * 255):
        for _ in range(2):
            u, diagnostics = flt.filter({"observation.image": image}, torch.tensor([[1.0, -1.0]]))
            assert diagnostics.status.tolist() == [FilterStatus.OOD_OBSERVATION]
            assert torch.equal(u, torch.zeros(1, 2))


@pytest.mark.parametrize(
    ("shape", "match"),
    [
        ((1, 1, 32, 32), r"must have shape \(B, 3, 64, 64\), got \(1, 1, 32, 32\)"),
        ((1, 64, 64, 3), "channels last"),
        ((1, 4, 64, 64), r"got \(1, 4, 64, 64\)"),
    ],
)
def test_a_wrong_image_shape_is_one_line_and_the_traced_graph_survives(shape, match):
    idbf = load_policy(REPO / "policies" / "nav" / "idbf", "idbf").policy
    flt = IDBFQPFilter(idbf, [-1, -1], [1, 1])
    good = observations("nav")[0][:1]
    flt.filter({"observation.image": good}, torch.zeros(1, 2))
    with pytest.raises(ValueError, match=match) as error:
        flt.filter({"observation.image": torch.rand(*shape)}, torch.zeros(1, 2))
    assert len(str(error.value).splitlines()) == 1
    assert flt.traced_step is not None
    _, diagnostics = flt.filter({"observation.image": good}, torch.zeros(1, 2))
    assert flt.traced_step is not None and math.isfinite(diagnostics.barrier.item())
    with pytest.raises(ValueError, match="has no 'observation.image'"):
        flt.filter({"pixels": good}, torch.zeros(1, 2))


def test_the_driving_fallback_brakes_and_holds_the_steering():
    config = FallbackConfig(mode="constant", action=(-1.0, float("nan")))
    u = fallback_action(
        np.zeros((2, 2)),
        np.array([-1.0, -1.0]),
        np.array([1.0, 1.0]),
        config,
        np.array([[0.5, 0.3], [0.1, -0.7]]),
    )
    np.testing.assert_array_equal(u, [[-1.0, 0.3], [-1.0, -0.7]])
    np.testing.assert_array_equal(
        fallback_action(np.zeros((1, 2)), -np.ones(2), np.ones(2), config), [[-1.0, 0.0]]
    )  # first step of an episode: nothing to hold, 0
    flt = IDBFQPFilter(DiscBarrierModel(), [-1.0, -1.0], [1.0, 1.0], fallback=config)
    flt.filter({"observation.image": position_image([[0.1, 0.0]])}, torch.tensor([[0.2, 0.4]]))
    u, diagnostics = flt.filter({"observation.image": torch.zeros(1, 3, 8, 8)}, torch.tensor([[0.2, 0.9]]))
    assert diagnostics.status.tolist() == [FilterStatus.OOD_OBSERVATION]
    torch.testing.assert_close(u, torch.tensor([[-1.0, 0.4]]))


@pytest.mark.parametrize(
    ("fallback", "expected"),
    [
        (FallbackConfig(), [0.0, 0.0]),
        (FallbackConfig(mode="reference_clipped"), [0.0, 1.0]),  # NaN -> 0, +inf -> high
        (FallbackConfig(mode="constant", action=(-0.5, 3.0)), [-0.5, 1.0]),
    ],
)
def test_a_nonfinite_reference_gets_the_documented_fallback_and_other_envs_are_left_alone(fallback, expected):
    flt = disc_filter(fallback=fallback)
    image = {"observation.image": position_image([[0.1, 0.0], [0.1, 0.0]])}
    u, diagnostics = flt.filter(image, torch.tensor([[float("nan"), float("inf")], [0.2, 0.1]]))
    np.testing.assert_array_equal(u[0].numpy(), expected)
    np.testing.assert_array_equal(u[1].numpy(), np.float32([0.2, 0.1]))
    assert diagnostics.status.tolist() == [FilterStatus.NONFINITE, FilterStatus.UNCHANGED]
    assert np.isnan(diagnostics.residual_after[0].item()) and np.isnan(diagnostics.slack[0].item())
    assert not np.isnan(diagnostics.barrier[0].item())  # the camera was fine: B is reported


def test_nonfinite_network_outputs_get_the_fallback_and_the_latent_is_not_kept():
    class NaNBarrier(DiscBarrierModel):
        def barrier(self, x):
            return torch.full_like(x[:, 0], float("nan"))

    flt = IDBFQPFilter(
        NaNBarrier(), [-1.0, -1.0], [1.0, 1.0], fallback=FallbackConfig(mode="reference_clipped")
    )
    u, diagnostics = flt.filter(
        {"observation.image": position_image([[0.1, 0.0]])}, torch.tensor([[2.0, 0.5]])
    )
    assert diagnostics.status.tolist() == [FilterStatus.NONFINITE]
    np.testing.assert_array_equal(u.numpy(), [[1.0, 0.5]])


def test_only_one_reason_is_reported_the_first_that_applies():
    from idbf_lr.filters.outcome import decide_fallback

    qp_status = np.array([FilterStatus.RELAXED] * 4)
    status = decide_fallback(
        qp_status,
        nonfinite=np.array([True, False, False, False]),
        unlike_data=np.array([True, True, False, False]),
        barrier=np.array([-1.0, -1.0, -1.0, 0.5]),
        settled=np.array([True, True, True, True]),
        ood=OutOfDistributionConfig(),
        barrier_floor=0.0,
    )
    assert status.tolist() == [
        FilterStatus.NONFINITE,
        FilterStatus.OOD_OBSERVATION,
        FilterStatus.BELOW_FLOOR,
        FilterStatus.INFEASIBLE,
    ]
    unsettled = decide_fallback(
        qp_status,
        np.zeros(4, bool),
        np.zeros(4, bool),
        np.full(4, -1.0),
        np.zeros(4, bool),
        OutOfDistributionConfig(),
        0.0,
    )
    assert unsettled.tolist() == [FilterStatus.RELAXED] * 4  # settling: the QP's answer stands


def test_an_env_that_falls_back_on_b_is_not_projected(monkeypatch):
    """B below the floor, or an infeasible constraint with the fallback on: the fallback's action applies
    whatever the QP would answer, so no answer is computed (``QPSolver.NOT_NEEDED``, PIQP not asked); the
    other envs get the answers they get with the fallback off, and the slack is the applied action's."""
    from idbf_lr.filters.outcome import QPSolver
    from idbf_lr.filters.qp import PiqpProblem

    solves = []
    real_solve = PiqpProblem.solve
    monkeypatch.setattr(PiqpProblem, "solve", lambda self, *args: solves.append(1) or real_solve(self, *args))
    # b0 = 1.5: x = (0.6, 0) needs u1 <= -0.72 (in closed form), x = (0.1, 0) cannot be kept (infeasible),
    # x = (1.2, 0) is outside the disc (B < 0 = the floor), x = (0.6, 0.6) needs the box and more than the
    # faces its half-space projection crossed (PIQP)
    image = {"observation.image": position_image([[0.6, 0.0], [0.1, 0.0], [1.2, 0.0], [0.6, 0.6]])}
    u_ref = torch.tensor([[0.5, 0.3], [0.2, 0.2], [0.4, -0.1], [2.0, 6.0]])
    u, diagnostics = disc_filter(alpha=1.0, b0=1.5).filter(image, u_ref)
    assert diagnostics.status.tolist() == [
        FilterStatus.PROJECTED,
        FilterStatus.INFEASIBLE,
        FilterStatus.BELOW_FLOOR,
        FilterStatus.PROJECTED,
    ]
    assert diagnostics.solver.tolist() == [
        QPSolver.HALF_SPACE,
        QPSolver.NOT_NEEDED,
        QPSolver.NOT_NEEDED,
        QPSolver.PIQP,
    ]
    assert len(solves) == 1
    assert torch.equal(u[1:3], torch.zeros(2, 2))
    torch.testing.assert_close(
        diagnostics.slack, (-diagnostics.residual_after).clamp_min(0.0), rtol=0, atol=0
    )
    assert diagnostics.slack[1] > 0.5  # the stop does not meet the condition either: reported
    off_u, off = disc_filter(alpha=1.0, b0=1.5, ood=OutOfDistributionConfig.off()).filter(image, u_ref)
    assert off.status.tolist()[1:3] == [FilterStatus.RELAXED, FilterStatus.PROJECTED]
    assert torch.equal(u[[0, 3]], off_u[[0, 3]])
    assert off.solver.tolist() == [QPSolver.HALF_SPACE, QPSolver.PIQP, QPSolver.HALF_SPACE, QPSolver.PIQP]
    assert len(solves) == 3  # off: env 1's relaxed answer is solved too


@pytest.mark.parametrize("n_envs", [1, 2])
def test_the_ascent_fallback_raises_b_along_its_last_trusted_gradient(n_envs):
    """FallbackConfig("ascent"): off the data the filter applies c + h (a h) / ||a h|| with a = dB/dx g at the
    env's last trusted step (not the gradient where B means nothing), the box centre after a reset."""
    flt = IDBFQPFilter(DiscBarrierModel(), [-1.0, -1.0], [1.0, 1.0], fallback=FallbackConfig(mode="ascent"))
    trusted = torch.tensor([[0.6, 0.0], [0.0, -0.5]])[:n_envs]  # a = -2 x: (-1.2, 0) and (0, 1)
    off = torch.tensor([[1.5, 0.3], [0.4, -1.2]])[:n_envs]  # B < 0: below the floor
    u_ref = torch.full((n_envs, 2), 0.3)
    _, first = flt.filter({"observation.image": position_image(trusted)}, u_ref)
    assert not falls_back(first.status.numpy()).any()
    u, diagnostics = flt.filter({"observation.image": position_image(off)}, u_ref)
    assert diagnostics.status.tolist() == [FilterStatus.BELOW_FLOOR] * n_envs
    torch.testing.assert_close(u, torch.tensor([[-1.0, 0.0], [0.0, 1.0]])[:n_envs])
    flt.reset()
    u, _ = flt.filter({"observation.image": position_image(off)}, u_ref)
    torch.testing.assert_close(u, torch.zeros(n_envs, 2))  # nothing trusted since the reset: the centre


def test_the_ascent_fallback_takes_the_boxs_units_and_imagined_trajectories_keep_their_own_memory():
    box = (np.array([0.0, 0.0]), np.array([96.0, 1.0]))
    u = fallback_action(
        np.zeros((2, 2)), *box, FallbackConfig(mode="ascent"), ascent_rows=np.array([[1.0, 0.0], [0.0, 0.0]])
    )
    np.testing.assert_allclose(u, [[96.0, 0.5], [48.0, 0.5]])  # the far edge; no gradient: the centre
    from idbf_lr.filters.outcome import TrustedRows

    flt = IDBFQPFilter(DiscBarrierModel(), [-1.0, -1.0], [1.0, 1.0], fallback=FallbackConfig(mode="ascent"))
    memory = TrustedRows()
    u_ref = torch.full((1, 2), 0.3)
    flt.filter_latents(torch.tensor([[0.0, 0.5]]), u_ref, trusted_rows=memory)  # trusted: a = (0, -1)
    u, _, status = flt.filter_latents(torch.tensor([[1.5, 0.0]]), u_ref, trusted_rows=memory)
    assert status.tolist() == [FilterStatus.BELOW_FLOOR]
    torch.testing.assert_close(u, torch.tensor([[0.0, -1.0]]))
    u, _, _ = flt.filter_latents(torch.tensor([[1.5, 0.0]]), u_ref)  # no memory: the gradient where it is
    torch.testing.assert_close(u, torch.tensor([[-1.0, 0.0]]))


def test_the_ascent_fallback_forgets_its_rows_when_the_batch_changes():
    """A new batch size is new envs: their ascent fallback starts at the box centre (no stale rows, no crash)."""
    flt = IDBFQPFilter(DiscBarrierModel(), [-1.0, -1.0], [1.0, 1.0], fallback=FallbackConfig(mode="ascent"))
    flt.filter({"observation.image": position_image([[0.6, 0.0], [0.0, 0.5]])}, torch.full((2, 2), 0.3))
    off = position_image([[1.5, 0.3], [0.4, -1.2], [1.6, 0.0]])
    u, diagnostics = flt.filter({"observation.image": off}, torch.full((3, 2), 0.3))
    assert diagnostics.status.tolist() == [FilterStatus.BELOW_FLOOR] * 3
    torch.testing.assert_close(u, torch.zeros(3, 2))
