"""A single env's step in Python floats (``IDBFQPFilter._filter_one_env``) gives the NumPy path's numbers, field
by field and bit for bit, fallbacks on B included, and leaves NaN/inf and unlike-data steps to the NumPy path."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

from idbf_lr.filters.barrier_filter import IDBFQPFilter
from idbf_lr.filters.outcome import (
    FallbackConfig,
    FilterStatus,
    OneEnvDiagnostics,
    OutOfDistributionConfig,
    images_unlike_data,
)
from idbf_lr.filters.qp import QPConfig
from idbf_lr.policies.idbf.modeling_idbf import IDBFPolicy
from tests.tiny_models import tiny_idbf_config

S = FilterStatus
NO_FLOOR = OutOfDistributionConfig(barrier_floor=-float("inf"))
# A backend, or the PIQP backend with this fallback.
HELD = FallbackConfig(mode="constant", action=(float("nan"), 0.25))
REFERENCE = FallbackConfig(mode="reference_clipped")
ASCENT = FallbackConfig(mode="ascent")
MASKED = {int(FilterStatus.NONFINITE), int(FilterStatus.OOD_OBSERVATION)}  # the NumPy path's masks
FIELDS = (
    "u_ref",
    "u",
    "intervention",
    "status",
    "barrier",
    "residual_before",
    "residual_after",
    "slack",
    "solver",
)


def observations(steps: int, seed: int) -> list[tuple[torch.Tensor, torch.Tensor, torch.Tensor]]:
    """``(image (1, 3, 64, 64), state (1, 2), u_ref (1, 2))`` per step, with a NaN image, a dead camera, an
    image left in 0..255, a NaN action and actions outside the box among them."""
    generator = torch.Generator().manual_seed(seed)
    out = []
    for step in range(steps):
        image = torch.rand(1, 3, 64, 64, generator=generator)
        u_ref = torch.rand(1, 2, generator=generator) * 3 - 1.5  # a third outside the box [-1, 1]
        if step == 5:
            image[0, 1, 3, 3] = float("nan")
        if step == 8:
            image[:] = 0.5
        if step == 11:
            image *= 255.0
        if step == 13:
            u_ref[0, 1] = float("nan")
        out.append((image, torch.rand(1, 2, generator=generator), u_ref))
    return out


@pytest.mark.parametrize(
    ("b0", "memory_frames", "ood", "backend", "min_one_env_steps", "one_env_codes"),
    [
        (0.0, 0, NO_FLOOR, "piqp", 10, (S.UNCHANGED, S.CLAMPED)),
        (0.4, 0, replace(NO_FLOOR, on_infeasible="relax"), "piqp", 10, (S.UNCHANGED, S.PROJECTED, S.CLAMPED)),
        (10.0, 8, OutOfDistributionConfig(on_infeasible="relax", settle_steps=3), "piqp", 1, (S.RELAXED,)),
        (1e3, 0, NO_FLOOR, "piqp", 10, (S.INFEASIBLE,)),  # PIQP gives up; the fallback still applies
        (1e3, 0, replace(NO_FLOOR, settle_steps=0), HELD, 10, (S.INFEASIBLE,)),  # holds u_prev's dim 0
        (1e3, 0, replace(NO_FLOOR, settle_steps=0), REFERENCE, 10, (S.INFEASIBLE,)),
        (1e3, 0, OutOfDistributionConfig.off(), "closed_form", 10, (S.RELAXED,)),
        (
            10.0,
            8,
            OutOfDistributionConfig(on_infeasible="relax", settle_steps=0),
            ASCENT,
            1,
            (S.BELOW_FLOOR,),
        ),
        (
            10.0,
            8,
            OutOfDistributionConfig(on_infeasible="relax", settle_steps=0),
            "closed_form",
            1,
            (S.BELOW_FLOOR,),
        ),
    ],
)
def test_the_one_env_path_equals_the_numpy_path_over_a_rollout(
    b0, memory_frames, ood, backend, min_one_env_steps, one_env_codes
):
    torch.manual_seed(0)
    config = tiny_idbf_config(conv_channels=(4, 8), encoder_prior="dynamics", proprio_state_indices=(1,))
    model = IDBFPolicy(config).eval()
    if ood.barrier_floor is None:  # a floor that B crosses now and then along this rollout
        probe = IDBFQPFilter(model, [-1, -1], [1, 1], b0=b0, ood=OutOfDistributionConfig.off())
        barriers = [
            float(probe.filter({"observation.image": image, "observation.state": state}, u_ref)[1].barrier[0])
            for image, state, u_ref in observations(16, seed=1)
        ]
        ood = OutOfDistributionConfig(
            barrier_floor=sorted(barriers)[8], on_infeasible=ood.on_infeasible, settle_steps=ood.settle_steps
        )
    fallback = backend if isinstance(backend, FallbackConfig) else None
    qp_config = QPConfig("piqp" if fallback else backend)
    filters = [
        IDBFQPFilter(
            model,
            [-1, -1],
            [1, 1],
            b0=b0,
            memory_frames=memory_frames,
            ood=ood,
            qp_config=qp_config,
            fallback=fallback,
        )
        for _ in range(2)
    ]
    filters[1].one_env_path = False
    one_env_steps, statuses, one_env_statuses = 0, set(), set()
    for step, (image, state, u_ref) in enumerate(observations(16, seed=1)):
        if step == 10:
            for f in filters:
                f.reset()
        batch = {"observation.image": image, "observation.state": state}
        (u_one, d_one), (u_numpy, d_numpy) = (f.filter(batch, u_ref) for f in filters)
        status = int(d_numpy.status[0])
        answerable = status not in MASKED  # a fallback on B is decided inside the one-env path
        assert isinstance(d_one, OneEnvDiagnostics) == answerable, (step, status)
        assert not isinstance(d_numpy, OneEnvDiagnostics)
        one_env_steps += answerable
        if answerable:
            one_env_statuses.add(status)
        assert u_one.dtype == u_numpy.dtype and torch.equal(u_one, u_numpy)
        for name in FIELDS:
            one, numpy = getattr(d_one, name), getattr(d_numpy, name)
            assert one.dtype == numpy.dtype and one.shape == numpy.shape, name
            torch.testing.assert_close(one, numpy, rtol=0.0, atol=0.0, equal_nan=True, msg=name)
        statuses.add(status)
        for a, b in zip(
            (filters[0].latent.x_prevs, filters[0].latent.u_prevs, filters[0].latent.x_prev),
            (filters[1].latent.x_prevs, filters[1].latent.u_prevs, filters[1].latent.x_prev),
            strict=True,
        ):
            assert torch.equal(a, b)
        assert torch.equal(filters[0].latent.steps, filters[1].latent.steps)
    assert one_env_steps >= min_one_env_steps and {int(c) for c in one_env_codes} <= one_env_statuses
    assert int(FilterStatus.NONFINITE) in statuses
    assert (int(FilterStatus.OOD_OBSERVATION) in statuses) == (ood.image_range is not None)


def test_with_the_observer_of_bs_rate_the_one_env_path_still_equals_the_numpy_path():
    torch.manual_seed(0)
    config = tiny_idbf_config(conv_channels=(4, 8), encoder_prior="dynamics", proprio_state_indices=(1,))
    model = IDBFPolicy(config).eval()
    ood = replace(NO_FLOOR, on_infeasible="relax")
    filters = [
        IDBFQPFilter(model, [-1, -1], [1, 1], b0=0.4, ood=ood, disturbance_gain=gain)
        for gain in (1.0, 1.0, 0.0)
    ]
    assert filters[0].one_env_path  # the observer keeps a single env on the Python path
    filters[1].one_env_path = False
    one_env_steps, acted = 0, False
    for step, (image, state, u_ref) in enumerate(observations(16, seed=1)):
        if step == 10:
            for f in filters:
                f.reset()
        batch = {"observation.image": image, "observation.state": state}
        (u_one, d_one), (u_numpy, d_numpy), (u_paper, _) = (f.filter(batch, u_ref) for f in filters)
        one_env_steps += isinstance(d_one, OneEnvDiagnostics)
        assert torch.equal(u_one, u_numpy), step
        acted |= isinstance(d_one, OneEnvDiagnostics) and not torch.equal(u_one, u_paper)
        for name in ("status", "barrier", "residual_before", "residual_after", "slack"):
            torch.testing.assert_close(
                getattr(d_one, name), getattr(d_numpy, name), rtol=0.0, atol=0.0, equal_nan=True, msg=name
            )
        np.testing.assert_array_equal(filters[0].rate_observer.average, filters[1].rate_observer.average)
    assert one_env_steps >= 10 and acted  # the observer changed an action, on the Python path


def test_one_env_diagnostics_read_like_filter_diagnostics():
    torch.manual_seed(0)
    model = IDBFPolicy(tiny_idbf_config(conv_channels=(4, 8))).eval()
    flt = IDBFQPFilter(model, [-1, -1], [1, 1], b0=10.0, ood=OutOfDistributionConfig.off())
    u, diagnostics = flt.filter({"observation.image": torch.rand(1, 3, 64, 64)}, torch.tensor([[0.5, -2.0]]))
    assert isinstance(diagnostics, OneEnvDiagnostics)
    logged = diagnostics.to_dict()
    assert set(logged) >= {*FIELDS, "step_time_s", "solve_time_s", "relaxed", "nonfinite"}
    assert (
        logged["u"].shape == (1, 2)
        and logged["barrier"].shape == (1,)
        and logged["status"].dtype == torch.int64
    )
    assert torch.equal(logged["u"].float(), u)
    assert bool(diagnostics.intervened[0]) and diagnostics.step_time_s >= diagnostics.solve_time_s > 0.0


@pytest.mark.parametrize("dtype", [torch.float16, torch.bfloat16])
def test_a_low_precision_reference_takes_the_numpy_path_and_its_roundings(dtype):
    """The NumPy path rounds the action to the reference's dtype and keeps that rounded action as u_{k-1}; a
    float16 or bfloat16 reference is therefore left to it (the one-env path would round once, from float64)."""
    torch.manual_seed(0)
    model = IDBFPolicy(tiny_idbf_config(conv_channels=(4, 8))).eval()
    filters = [
        IDBFQPFilter(model, [-1, -1], [1, 1], b0=0.2, ood=OutOfDistributionConfig.off()) for _ in range(2)
    ]
    filters[1].one_env_path = False
    generator = torch.Generator().manual_seed(3)
    for _ in range(4):
        image = torch.rand(1, 3, 64, 64, generator=generator)
        u_ref = (torch.rand(1, 2, generator=generator) * 3 - 1.5).to(dtype)
        (u_one, d_one), (u_numpy, _) = (f.filter({"observation.image": image}, u_ref) for f in filters)
        assert not isinstance(d_one, OneEnvDiagnostics)
        assert u_one.dtype == dtype and torch.equal(u_one, u_numpy)
    assert torch.equal(filters[0].latent.u_prevs, filters[1].latent.u_prevs)


def test_a_reference_of_the_wrong_shape_is_refused_in_one_line():
    torch.manual_seed(0)
    model = IDBFPolicy(tiny_idbf_config(conv_channels=(4, 8))).eval()
    flt = IDBFQPFilter(model, [-1, -1], [1, 1])
    for u_ref in (torch.zeros(2), torch.zeros(1, 3), torch.zeros(2, 2)):
        with pytest.raises(ValueError, match=r"u_ref must have shape \(B, m\) = \(1, 2\)"):
            flt.filter({"observation.image": torch.rand(1, 3, 64, 64)}, u_ref)


def test_filtering_under_inference_mode_then_resetting_one_env_outside_it():
    """LeRobot filters under ``torch.inference_mode()``; a reset of one env afterwards, outside it, must work."""
    torch.manual_seed(0)
    model = IDBFPolicy(tiny_idbf_config(conv_channels=(4, 8))).eval()
    for batch in (1, 2):
        flt = IDBFQPFilter(model, [-1, -1], [1, 1], memory_frames=8)
        with torch.inference_mode():
            for _ in range(3):
                flt.filter({"observation.image": torch.rand(batch, 3, 64, 64)}, torch.zeros(batch, 2))
        flt.reset([0])
        assert int(flt.latent.steps[0]) == 0 and bool((flt.latent.x_prevs[:, 0] == 0).all())
        with torch.inference_mode():
            flt.reset([0])
            flt.filter({"observation.image": torch.rand(batch, 3, 64, 64)}, torch.zeros(batch, 2))
        assert int(flt.latent.steps[0]) == 1


def test_images_at_the_bounds_are_flagged_as_images_unlike_data_flags_them():
    """The pixel range is float32 and the bounds are kept as float32: a pixel exactly at float32(-0.001) or
    float32(1.001), and a contrast at the threshold, are judged as ``images_unlike_data`` judges them, by the
    one-env path and by the NumPy path."""
    torch.manual_seed(0)
    model = IDBFPolicy(tiny_idbf_config(conv_channels=(4, 8))).eval()
    ood = OutOfDistributionConfig(barrier_floor=-float("inf"))
    cases = []
    for value in (-0.001, 1.001, -0.0011, 1.0011):
        image = torch.rand(1, 3, 64, 64)
        image[0, 0, 0, 0] = float(np.float32(value))
        cases.append(image)
    for spread in (1e-3, 0.99e-3, 1.01e-3):
        image = torch.full((1, 3, 64, 64), 0.4)
        image[0, 1, 2, 2] = 0.4 + spread
        cases.append(image)
    for image in cases:
        expected = bool(images_unlike_data(image, ood)[0])
        one = IDBFQPFilter(model, [-1, -1], [1, 1], ood=ood).filter(
            {"observation.image": image}, torch.zeros(1, 2)
        )
        pair = IDBFQPFilter(model, [-1, -1], [1, 1], ood=ood).filter(
            {"observation.image": image.expand(2, -1, -1, -1)}, torch.zeros(2, 2)
        )
        for status in (int(one[1].status[0]), int(pair[1].status[0])):
            assert (status == int(FilterStatus.OOD_OBSERVATION)) == expected


@pytest.mark.parametrize(("batch", "dtype"), [(1, torch.float32), (1, torch.float64), (3, torch.float64)])
def test_the_returned_action_shares_no_memory_with_the_diagnostics(batch, dtype):
    """A caller may change the action in place (a postprocessor, a clamp): the diagnostics keep what was applied."""
    torch.manual_seed(0)
    model = IDBFPolicy(tiny_idbf_config(conv_channels=(4, 8))).eval()
    flt = IDBFQPFilter(model, [-1, -1], [1, 1], b0=0.2, ood=OutOfDistributionConfig.off())
    u, diagnostics = flt.filter(
        {"observation.image": torch.rand(batch, 3, 64, 64)}, torch.zeros(batch, 2, dtype=dtype)
    )
    applied = diagnostics.u.clone()
    u.add_(10.0)
    assert torch.equal(diagnostics.u, applied)
