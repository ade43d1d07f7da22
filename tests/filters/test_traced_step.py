"""The traced filter step gives the eager filter's numbers, follows weight changes, and refuses what it can't trace."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from idbf_lr.filters.barrier_filter import IDBFQPFilter, TracedFilterStep
from idbf_lr.policies.idbf.modeling_idbf import IDBFPolicy
from tests.tiny_models import tiny_idbf_config


def tiny_idbf(**overrides) -> IDBFPolicy:
    torch.manual_seed(0)
    config = tiny_idbf_config(conv_channels=(4, 8), **overrides)
    policy = IDBFPolicy(config).eval()
    return policy


@pytest.mark.parametrize(("batch", "encoder_prior"), [(1, "none"), (5, "none"), (5, "dynamics")])
def test_traced_and_eager_filters_agree_over_a_rollout(batch, encoder_prior):
    model = tiny_idbf(encoder_prior=encoder_prior)
    # b0 = 10 makes the constraint bind, so the QP projects and the numbers matter.
    filters = [
        IDBFQPFilter(model, [-1, -1], [1, 1], alpha=1.0, b0=10.0, trace=trace) for trace in (True, False)
    ]
    assert filters[0].traced_step is not None and filters[1].traced_step is None
    generator = torch.Generator().manual_seed(1)
    for _ in range(4):  # the recursive latent carries over steps
        image = torch.rand(batch, 3, 64, 64, generator=generator)
        u_ref = torch.rand(batch, 2, generator=generator) * 2 - 1
        (u_traced, d_traced), (u_eager, d_eager) = (
            f.filter({"observation.image": image}, u_ref) for f in filters
        )
        torch.testing.assert_close(u_traced, u_eager)
        torch.testing.assert_close(d_traced.barrier, d_eager.barrier)
        torch.testing.assert_close(d_traced.residual_before, d_eager.residual_before)
        torch.testing.assert_close(filters[0].latent.x_prev, filters[1].latent.x_prev)
    assert bool((d_eager.status != 0).any())


def test_traced_step_follows_in_place_weight_changes():
    model = tiny_idbf()
    step = TracedFilterStep(model)
    image, x, u = torch.rand(1, 3, 64, 64), torch.zeros(1, model.latent_dim), torch.zeros(1, 2)
    before = step(image, x, u)[1]
    with torch.no_grad():
        model.barrier_net.net[-1].bias.add_(1.0)  # what an optimiser step or load_state_dict does
    after = step(image, x, u)[1]
    torch.testing.assert_close(after, before + 1.0)


def test_traced_step_refuses_models_without_a_closed_form_gradient(disc_model):
    assert not TracedFilterStep.supports(disc_model)
    with pytest.raises(TypeError, match="barrier_with_gradient"):
        TracedFilterStep(disc_model)
    model = tiny_idbf().train()
    with pytest.raises(RuntimeError, match="eval mode"):
        TracedFilterStep(model)(torch.rand(1, 3, 64, 64), torch.zeros(1, model.latent_dim), torch.zeros(1, 2))


def test_traced_step_follows_moved_weights_and_refresh_sees_replaced_ones():
    model = tiny_idbf()
    step = TracedFilterStep(model)
    image, x, u = torch.rand(1, 3, 64, 64), torch.zeros(1, model.latent_dim), torch.zeros(1, 2)
    before = step(image, x, u)[1]
    bias = model.barrier_net.net[-1].bias
    bias.data = bias.data + 1.0  # new storage, no in-place version bump
    torch.testing.assert_close(step(image, x, u)[1], before + 1.0)
    state = {k: v.clone() for k, v in model.state_dict().items()}
    state["barrier_net.net.2.bias"] = state["barrier_net.net.2.bias"] + 1.0
    model.load_state_dict(state, assign=True)  # new parameter objects: only refresh() sees them
    step.refresh()
    torch.testing.assert_close(step(image, x, u)[1], before + 2.0)


def test_traced_filter_flags_nan_observations_and_survives_a_batch_size_change():
    model = tiny_idbf()
    flt = IDBFQPFilter(model, [-1, -1], [1, 1])
    image = torch.rand(3, 3, 64, 64)
    image[1, 0, 5, 5] = float("nan")
    u, diagnostics = flt.filter({"observation.image": image}, torch.zeros(3, 2))
    assert torch.isfinite(u).all()
    assert diagnostics.status[1] != 0 and diagnostics.status[0] != diagnostics.status[1]
    u, diagnostics = flt.filter({"observation.image": torch.rand(2, 3, 64, 64)}, torch.zeros(2, 2))
    assert u.shape == (2, 2) and torch.isfinite(diagnostics.barrier).all()
    with torch.inference_mode():
        u, _ = flt.filter({"observation.image": torch.rand(2, 3, 64, 64)}, torch.zeros(2, 2))
    assert torch.isfinite(u).all()


@pytest.mark.parametrize("trace", [True, False])
def test_a_proprio_idbf_filters_on_the_observed_state(trace):
    """An iDBF whose encoder reads the state (proprio_state_indices): the filter passes the observation's
    state to it (as an input of the traced graph, or eagerly), and names the missing key otherwise."""
    torch.manual_seed(0)
    model = IDBFPolicy(tiny_idbf_config(conv_channels=(4, 8), proprio_state_indices=(1,))).eval()
    barrier_filter = IDBFQPFilter(model, [-1, -1], [1, 1], alpha=1.0, b0=10.0, trace=trace)
    assert (barrier_filter.traced_step is not None) == trace
    image, u_ref = torch.rand(2, 3, 64, 64), torch.zeros(2, 2)
    speeds = torch.tensor([[0.0, 0.0], [0.0, 3.0]])
    _, diagnostics = barrier_filter.filter({"observation.image": image, "observation.state": speeds}, u_ref)
    expected = model.barrier(
        model.encode(image, torch.zeros(2, model.latent_dim), torch.zeros(2, 2), state=speeds)
    )
    torch.testing.assert_close(diagnostics.barrier, expected.double(), atol=1e-5, rtol=1e-5)
    barrier_filter.reset()
    with pytest.raises(ValueError, match="reads 'observation.state'.*lacks"):
        barrier_filter.filter({"observation.image": image}, u_ref)


@pytest.mark.parametrize("batch", [1, 3])
def test_traced_and_eager_filters_with_finite_memory_and_proprio_agree_over_a_rollout(batch):
    """The finite-memory tracker's copies run inside the traced graph (one graph for K copies) with the
    state as an input: the same actions, barriers and every copy's latent as the eager filter, across
    the copies' restarts and a reset of one env."""
    torch.manual_seed(0)
    config = tiny_idbf_config(
        conv_channels=(4, 8), encoder_prior="dynamics", proprio_state_indices=(1,), proprio_in_latent=True
    )
    model = IDBFPolicy(config).eval()
    filters = [
        IDBFQPFilter(model, [-1, -1], [1, 1], alpha=1.0, b0=10.0, memory_frames=8, trace=trace)
        for trace in (True, False)
    ]
    assert filters[0].traced_step is not None and filters[0].latent.copies == 4
    generator = torch.Generator().manual_seed(1)
    for step in range(14):  # two restarts of each copy
        if step == 9:
            for f in filters:
                f.reset([0])
        image = torch.rand(batch, 3, 64, 64, generator=generator)
        state = torch.rand(batch, 2, generator=generator)
        u_ref = torch.rand(batch, 2, generator=generator) * 2 - 1
        (u_traced, d_traced), (u_eager, d_eager) = (
            f.filter({"observation.image": image, "observation.state": state}, u_ref) for f in filters
        )
        torch.testing.assert_close(u_traced, u_eager)
        torch.testing.assert_close(d_traced.barrier, d_eager.barrier)
        torch.testing.assert_close(d_traced.status, d_eager.status)
        torch.testing.assert_close(filters[0].latent.x_prevs, filters[1].latent.x_prevs)
        torch.testing.assert_close(filters[0].latent.x_prev, filters[1].latent.x_prev)


def test_the_graphs_pixel_range_flags_what_images_unlike_data_flags():
    """``pixel_range`` (inside the traced graph) with ``pixels_unlike_data`` against ``outcome.images_unlike_data``:
    a dead camera, an image left in 0..255, a faint one, a normal one; and the range is NaN/inf exactly where
    the image is not finite (a NaN pixel anywhere, an infinity either way)."""
    from idbf_lr.filters.barrier_filter import pixel_range
    from idbf_lr.filters.outcome import (
        OutOfDistributionConfig,
        image_check_bounds,
        images_unlike_data,
        pixels_unlike_data,
    )

    torch.manual_seed(0)
    images = torch.rand(7, 3, 8, 8)
    images[0] = 0.5  # dead camera
    images[1] *= 255.0  # not scaled to [0, 1]
    images[2] = 0.5 + 1e-4 * images[2]  # contrast below 1e-3
    images[4, 0, 1, 1] = float("nan")
    images[5, 2, 7, 7] = float("inf")
    images[6, 0, 0, 0] = -float("inf")
    pixels = pixel_range(images).double().numpy()
    assert np.isfinite(pixels).all(axis=1).tolist() == [True] * 4 + [False] * 3
    for ood in (
        OutOfDistributionConfig(),
        OutOfDistributionConfig.off(),
        OutOfDistributionConfig(image_range=None),
    ):
        bounds = tuple(float(np.float32(b)) for b in image_check_bounds(ood))  # as the filter keeps them
        expected = images_unlike_data(images[:4], ood)
        assert pixels_unlike_data(*pixels[:4].T, bounds).tolist() == expected.tolist()
        one_by_one = [bool(pixels_unlike_data(*row, bounds)) for row in pixels[:4].tolist()]
        assert one_by_one == expected.tolist()  # Python floats, as the one-env path reads them
    assert expected.tolist() == [True, False, True, False]  # image_range=None: 0..255 passes


def test_a_batchs_pixel_bounds_flag_each_image_unlike_the_data_by_its_own_range(monkeypatch):
    """``pixel_bounds`` bound each image's pixel range (the batch's smallest and largest pixel, the spread of
    every 8th row); the traced filter checks a batch through them and reads each image's own range only
    where they flag something, so it flags exactly the images ``images_unlike_data`` flags, as the eager
    filter does: a pixel over 1 on a row the spread skips, an image constant on every 8th row but not
    elsewhere (like the data), a dead camera, a NaN pixel."""
    import idbf_lr.filters.barrier_filter as barrier_filter
    from idbf_lr.filters.barrier_filter import pixel_bounds, pixel_range
    from idbf_lr.filters.outcome import FilterStatus, OutOfDistributionConfig, images_unlike_data

    generator = torch.Generator().manual_seed(3)
    images = torch.rand(6, 3, 64, 64, generator=generator)
    images[1, 0, 3, 5] = 1.5  # out of range, on a row the spread bound does not read
    images[2, :, ::8] = 0.5  # the spread bound is 0, the image is not constant
    images[3] = 0.25  # dead camera
    images[4, 2, 9, 9] = float("nan")
    finite = [0, 1, 2, 3, 5]
    bounds, ranges = pixel_bounds(images[finite]), pixel_range(images[finite])
    assert (bounds[:, 0] <= ranges[:, 0]).all() and (bounds[:, 1] >= ranges[:, 1]).all()
    assert (bounds[:, 2] <= ranges[:, 2]).all() and bounds[2, 2] == 0.0 < ranges[2, 2]
    assert torch.equal(pixel_bounds(images[2:3]), pixel_range(images[2:3]))  # one env: its own range
    unlike = images_unlike_data(images[finite], OutOfDistributionConfig())
    assert unlike.tolist() == [False, True, False, True, False]

    exact_passes = []

    def counted(image: torch.Tensor) -> torch.Tensor:
        exact_passes.append(image.shape[0])
        return pixel_range(image)

    monkeypatch.setattr(barrier_filter, "pixel_range", counted)
    model = tiny_idbf()
    for trace in (True, False):
        flt = IDBFQPFilter(model, [-1, -1], [1, 1], trace=trace)
        _, diagnostics = flt.filter({"observation.image": images}, torch.zeros(6, 2))
        status = diagnostics.status.tolist()
        assert [code == FilterStatus.OOD_OBSERVATION for code in status] == [
            False,
            True,
            False,
            True,
            False,
            False,
        ]
        assert status[4] == FilterStatus.NONFINITE
    assert exact_passes == [6, 6]  # traced and eager: the bounds flagged the batch, one pass over its images
    exact_passes.clear()
    for trace in (True, False):
        flt = IDBFQPFilter(model, [-1, -1], [1, 1], trace=trace)
        for _ in range(3):  # a batch like the data: the bounds clear it, no pass over its images
            _, diagnostics = flt.filter({"observation.image": images[[0, 5]]}, torch.zeros(2, 2))
            assert FilterStatus.OOD_OBSERVATION not in diagnostics.status.tolist()
        assert exact_passes == []
        flt.filter(
            {"observation.image": images[[0, 2]]}, torch.zeros(2, 2)
        )  # image 2's spread bound flags it
        assert exact_passes == [2]
        exact_passes.clear()
