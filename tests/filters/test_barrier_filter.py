"""IDBFQPFilter with the analytic disc model: unchanged / projected / boxed actions, batches, recursion,
NaN handling, and autograd under LeRobot's inference mode."""

from __future__ import annotations

import torch
from analytic_models import DiscBarrierModel, disc_projection, position_image

from idbf_lr.filters.barrier_filter import IDBFQPFilter
from idbf_lr.filters.outcome import FallbackConfig, FilterStatus


def make_filter(model, low=(-2.0, -2.0), high=(2.0, 2.0), **kwargs) -> IDBFQPFilter:
    return IDBFQPFilter(model, list(low), list(high), **kwargs)


def test_safe_reference_action_is_returned_unchanged(disc_model):
    flt = make_filter(disc_model)
    u_ref = torch.tensor([[-0.731, 0.1234567]])  # moving inward from (0.5, 0)
    u, diag = flt.filter({"observation.image": position_image([[0.5, 0.0]])}, u_ref)
    assert torch.equal(u, u_ref)
    assert diag.status.tolist() == [FilterStatus.UNCHANGED]
    assert diag.intervention.item() == 0.0
    assert diag.residual_before.item() > 0


def test_unsafe_reference_is_projected_onto_the_barrier_condition(disc_model):
    flt = make_filter(disc_model)
    x = torch.tensor([[0.9, 0.0]], dtype=torch.float64)
    u_ref = torch.tensor([[1.0, 0.3]], dtype=torch.float64)
    u, diag = flt.filter({"observation.image": position_image(x)}, u_ref)
    x32 = 4.0 * position_image(x)[:, 0, 0, :2].double() - 2.0  # the position as the image stores it
    torch.testing.assert_close(u, disc_projection(x32, u_ref), atol=1e-7, rtol=0)
    assert diag.status.tolist() == [FilterStatus.PROJECTED]
    assert diag.residual_before.item() < 0 and abs(diag.residual_after.item()) < 1e-7
    torch.testing.assert_close(diag.intervention, ((u - u_ref) ** 2).sum(-1) / 4.0)  # box half-range 2


def test_action_box_is_respected(disc_model):
    flt = make_filter(disc_model, low=(-0.5, -0.5), high=(0.5, 0.5))
    u, diag = flt.filter({"observation.image": position_image([[0.0, 0.9]])}, torch.tensor([[2.0, 1.0]]))
    # constraint -1.8 u2 + 0.19 >= 0 -> u2 <= 0.10556; the box caps u1 at 0.5.
    torch.testing.assert_close(u, torch.tensor([[0.5, 0.19 / 1.8]]), atol=1e-5, rtol=0)
    assert bool((u.abs() <= 0.5).all())


def test_batched_filter_equals_one_env_at_a_time():
    positions = torch.tensor([[0.5, 0.0], [0.9, 0.0], [0.0, -0.95], [0.6, 0.6]])
    u_ref = torch.tensor([[-1.0, 0.0], [1.0, 0.3], [0.2, -1.5], [0.5, 0.5]])
    batched, diag = make_filter(DiscBarrierModel()).filter(
        {"observation.image": position_image(positions)}, u_ref
    )
    for i in range(4):
        single, _ = make_filter(DiscBarrierModel()).filter(
            {"observation.image": position_image(positions[i : i + 1])}, u_ref[i : i + 1]
        )
        torch.testing.assert_close(batched[i : i + 1], single)
    assert diag.status.tolist() == [FilterStatus.UNCHANGED] + [FilterStatus.PROJECTED] * 3
    assert diag.barrier.shape == (4,) and diag.u.shape == (4, 2)


def test_latent_recursion_feeds_previous_latent_and_applied_action(disc_model):
    flt = make_filter(disc_model)
    obs0 = {"observation.image": position_image([[0.9, 0.0], [0.1, 0.1]])}
    obs1 = {"observation.image": position_image([[0.8, 0.0], [0.2, 0.1]])}
    u0, _ = flt.filter(obs0, torch.tensor([[1.0, 0.0], [0.0, 0.5]]))
    flt.filter(obs1, torch.tensor([[0.0, 0.0], [0.0, 0.0]]))
    (x_prev0, u_prev0), (x_prev1, u_prev1) = disc_model.calls
    assert torch.equal(x_prev0, torch.zeros(2, 2)) and torch.equal(u_prev0, torch.zeros(2, 2))
    torch.testing.assert_close(x_prev1, 4.0 * obs0["observation.image"][:, 0, 0, :2] - 2.0)
    torch.testing.assert_close(u_prev1, u0)  # the applied (filtered) action, not u_ref
    flt.reset()
    flt.filter(obs0, torch.zeros(2, 2))
    assert torch.equal(disc_model.calls[-1][0], torch.zeros(2, 2))


def test_nan_observation_gives_fallback_and_keeps_the_last_finite_latent(disc_model):
    flt = make_filter(disc_model, fallback=FallbackConfig(mode="constant", action=(0.1, -0.1)))
    flt.filter({"observation.image": position_image([[0.3, 0.0], [0.4, 0.0]])}, torch.zeros(2, 2))
    image = position_image([[0.5, 0.0], [0.5, 0.0]])
    image[0, 1, 3, 3] = float("nan")
    u, diag = flt.filter({"observation.image": image}, torch.tensor([[-1.0, 0.0], [-1.0, 0.0]]))
    assert diag.status.tolist() == [FilterStatus.NONFINITE, FilterStatus.UNCHANGED]
    torch.testing.assert_close(u[0], torch.tensor([0.1, -0.1]))
    assert torch.isnan(diag.barrier[0]) and not torch.isnan(diag.barrier[1])
    torch.testing.assert_close(flt.latent.x_prev, torch.tensor([[0.3, 0.0], [0.5, 0.0]]))


def test_nan_reference_action_gives_fallback(disc_model):
    u, diag = make_filter(disc_model).filter(
        {"observation.image": position_image([[0.5, 0.0]])}, torch.tensor([[float("nan"), 0.0]])
    )
    assert torch.equal(u, torch.zeros(1, 2))
    assert diag.nonfinite.tolist() == [True]


def test_filter_works_under_inference_mode_and_keeps_dtype(disc_model):
    flt = make_filter(disc_model)
    with torch.inference_mode():
        image = position_image([[0.9, 0.0]])
        u, diag = flt.filter({"observation.image": image}, torch.tensor([[1.0, 0.0]]))
    assert u.dtype == torch.float32
    assert diag.status.tolist() == [FilterStatus.PROJECTED]
    assert u[0, 0].item() < 0.2


def test_runtime_margin_b0_tightens_the_constraint():
    model = DiscBarrierModel(alpha=1.0)
    u_ref = torch.tensor([[0.0, 0.0]])
    obs = {"observation.image": position_image([[0.0, 0.9]])}  # B = 0.19
    u_loose, _ = make_filter(model).filter(obs, u_ref)
    u_margin, diag = make_filter(model, alpha=1.0, b0=0.3).filter(obs, u_ref)
    assert torch.equal(u_loose, u_ref)  # standing still satisfies B >= 0
    assert u_margin[0, 1].item() < 0  # ... but not B >= 0.3: it must move inward
    assert diag.residual_after.item() > -1e-7
