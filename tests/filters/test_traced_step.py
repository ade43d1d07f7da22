"""The traced filter step gives the eager filter's numbers, follows weight changes, and refuses what it can't trace."""

from __future__ import annotations

import pytest
import torch
from lerobot.configs.types import FeatureType, PolicyFeature

from idbf_lr.filters.barrier_filter import IDBFQPFilter
from idbf_lr.filters.class_k import ClassK
from idbf_lr.filters.traced_step import TracedFilterStep
from idbf_lr.policies.idbf.configuration_idbf import IDBFConfig
from idbf_lr.policies.idbf.modeling_idbf import IDBFPolicy


def tiny_idbf() -> IDBFPolicy:
    torch.manual_seed(0)
    config = IDBFConfig(
        device="cpu",
        dt=0.02,
        input_features={
            "observation.image": PolicyFeature(FeatureType.VISUAL, (3, 64, 64)),
            "observation.state": PolicyFeature(FeatureType.STATE, (2,)),
        },
        output_features={"action": PolicyFeature(FeatureType.ACTION, (2,))},
        conv_channels=(4, 8),
        image_feature_dim=8,
        encoder_hidden_dims=(8,),
        decoder_hidden_dim=8,
        dynamics_hidden_dims=(8,),
        barrier_hidden_dims=(8,),
        ensemble_size=2,
    )
    policy = IDBFPolicy(config).eval()
    policy.barrier_net.fit_input_normalization(torch.randn(20, config.latent_dim))
    return policy


@pytest.mark.parametrize("batch", [1, 5])
def test_traced_and_eager_filters_agree_over_a_rollout(batch):
    model = tiny_idbf()
    # b0 = 10 makes the constraint bind, so the QP projects and the numbers matter.
    filters = [
        IDBFQPFilter(model, [-1, -1], [1, 1], class_k=ClassK(alpha=1.0, b0=10.0), trace=trace)
        for trace in (True, False)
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
        torch.testing.assert_close(d_traced.margin_before, d_eager.margin_before)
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
