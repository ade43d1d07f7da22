"""A tiny, untrained iDBF checkpoint: enough to drive the filter, rollouts, plots and Rerun code paths."""

from __future__ import annotations

import pytest
from lerobot.configs.types import FeatureType, PolicyFeature


@pytest.fixture(scope="session")
def tiny_idbf_checkpoint(tmp_path_factory):
    import torch

    from idbf_lr.policies.idbf.configuration_idbf import IDBFConfig
    from idbf_lr.policies.idbf.modeling_idbf import IDBFPolicy

    torch.manual_seed(0)
    config = IDBFConfig(
        device="cpu",
        dt=0.02,
        input_features={
            "observation.image": PolicyFeature(FeatureType.VISUAL, (3, 64, 64)),
            "observation.state": PolicyFeature(FeatureType.STATE, (2,)),
        },
        output_features={"action": PolicyFeature(FeatureType.ACTION, (2,))},
        conv_channels=(4, 8, 8, 8),
        image_feature_dim=8,
        encoder_hidden_dims=(8,),
        decoder_hidden_dim=8,
        dynamics_hidden_dims=(8,),
        barrier_hidden_dims=(8,),
        ensemble_size=2,
    )
    path = tmp_path_factory.mktemp("ckpt") / "idbf"
    IDBFPolicy(config).save_pretrained(path)
    return path
