"""Sampling baselines: closest admissible candidate, fallback to u_ref, recursion, NaN handling."""

from __future__ import annotations

import torch
from analytic_models import DiscBarrierModel, position_image

from idbf_lr.filters.baselines import (
    BCDensityFilter,
    EnsembleVarianceFilter,
    SamplingConfig,
    closest_admissible,
)
from idbf_lr.filters.outcome import FilterStatus

BOX = ([-1.0, -1.0], [1.0, 1.0])


def left_half_density(batch, candidates):
    """Density 1 on u1 <= 0, 0 elsewhere."""
    return (candidates[..., 0] <= 0.0).to(candidates.dtype)


def test_closest_admissible_agrees_with_brute_force():
    gen = torch.Generator().manual_seed(0)
    u_ref = torch.rand(16, 2, generator=gen)
    candidates = torch.rand(16, 50, 2, generator=gen)
    admissible = torch.rand(16, 50, generator=gen) > 0.7
    admissible[3] = False
    index, found, n_admissible = closest_admissible(u_ref, candidates, admissible)
    for i in range(16):
        ok = admissible[i].nonzero().flatten()
        assert found[i].item() == (len(ok) > 0) and n_admissible[i].item() == len(ok)
        if len(ok):
            dist = ((candidates[i, ok] - u_ref[i]) ** 2).sum(-1)
            assert index[i].item() == ok[dist.argmin()].item()


def test_bc_density_filter_picks_the_closest_admissible_candidate():
    config = SamplingConfig(threshold=0.5, n_candidates=200, seed=7)
    flt = BCDensityFilter(left_half_density, *BOX, config)
    u_ref = torch.tensor([[0.6, 0.2], [-0.3, 0.9], [0.9, -0.9]])
    u, diag = flt.filter({}, u_ref)
    candidates = BCDensityFilter(left_half_density, *BOX, config).sample_candidates(3)  # same seed
    for i in range(3):
        ok = candidates[i, candidates[i, :, 0] <= 0.0]
        expected = ok[((ok - u_ref[i].double()) ** 2).sum(-1).argmin()]
        torch.testing.assert_close(u[i].double(), expected, atol=1e-6, rtol=0)
    assert diag.status.tolist() == [FilterStatus.SAMPLED] * 3
    assert diag.n_admissible.tolist() == [(candidates[i, :, 0] <= 0).sum().item() for i in range(3)]


def test_no_admissible_candidate_applies_u_ref_unfiltered():
    flt = BCDensityFilter(lambda batch, c: torch.zeros(c.shape[:2]), *BOX, SamplingConfig(threshold=0.35))
    u_ref = torch.tensor([[0.25, -0.5], [3.0, 0.0]])
    u, diag = flt.filter({}, u_ref)
    assert torch.equal(u, u_ref)
    assert diag.status.tolist() == [FilterStatus.NO_ADMISSIBLE] * 2
    assert diag.intervention.tolist() == [0.0, 0.0]
    assert diag.intervened.tolist() == [False, False]  # u_ref applied as it is


def test_include_reference_keeps_an_admissible_u_ref_unchanged():
    flt = BCDensityFilter(left_half_density, *BOX, SamplingConfig(threshold=0.5, include_reference=True))
    u_ref = torch.tensor([[-0.25, 0.5], [0.5, 0.5]])
    u, diag = flt.filter({}, u_ref)
    assert torch.equal(u[0], u_ref[0]) and u[1, 0].item() <= 0.0
    assert diag.status.tolist() == [FilterStatus.UNCHANGED, FilterStatus.SAMPLED]


def test_sampling_is_reproducible_from_the_seed():
    make = lambda: BCDensityFilter(left_half_density, *BOX, SamplingConfig(threshold=0.5, seed=3))  # noqa: E731
    u_ref = torch.full((5, 2), 0.5)
    torch.testing.assert_close(make().filter({}, u_ref)[0], make().filter({}, u_ref)[0])


def test_nan_reference_or_nan_score_gives_the_fallback_action():
    def density(batch, candidates):
        out = left_half_density(batch, candidates)
        out[1] = float("nan")
        return out

    flt = BCDensityFilter(density, *BOX, SamplingConfig(threshold=0.5))
    u, diag = flt.filter({}, torch.tensor([[float("nan"), 0.0], [0.5, 0.5], [0.5, 0.5]]))
    assert diag.status.tolist() == [FilterStatus.NONFINITE, FilterStatus.NONFINITE, FilterStatus.SAMPLED]
    assert torch.equal(u[:2], torch.zeros(2, 2))


def test_ensemble_variance_filter_uses_the_recursive_latent():
    model = DiscBarrierModel()

    def variance(x, candidates):  # "uncertain" when the candidate moves away from the origin
        return torch.clamp((x.unsqueeze(1) * candidates).sum(-1), min=0.0)

    flt = EnsembleVarianceFilter(model, variance, *BOX, SamplingConfig(threshold=1e-3, seed=0))
    obs = {"observation.image": position_image([[0.5, 0.0], [0.0, -0.5]])}
    u, diag = flt.filter(obs, torch.tensor([[1.0, 0.0], [0.0, -1.0]]))
    x = 4.0 * obs["observation.image"][:, 0, 0, :2] - 2.0
    assert bool(((x * u).sum(-1) <= 1e-3).all())
    assert diag.status.tolist() == [FilterStatus.SAMPLED] * 2
    flt.filter(obs, torch.zeros(2, 2))
    torch.testing.assert_close(model.calls[-1][0], x)
    torch.testing.assert_close(model.calls[-1][1], u)
    flt.reset()
    flt.filter(obs, torch.zeros(2, 2))
    assert torch.equal(model.calls[-1][1], torch.zeros(2, 2))
