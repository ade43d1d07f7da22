"""Tiny, untrained model configs shared by tests that only need the code paths, not trained weights."""

from __future__ import annotations

from lerobot.configs.types import FeatureType, PolicyFeature


def tiny_idbf_config(**overrides):
    """An `IDBFConfig` for 64 x 64 nav images with 8-wide networks (instant to build and run)."""
    from idbf_lr.policies.idbf.configuration_idbf import IDBFConfig

    kwargs = {
        "device": "cpu",
        "dt": 0.02,
        "input_features": {
            "observation.image": PolicyFeature(FeatureType.VISUAL, (3, 64, 64)),
            "observation.state": PolicyFeature(FeatureType.STATE, (2,)),
        },
        "output_features": {"action": PolicyFeature(FeatureType.ACTION, (2,))},
        "conv_channels": (4, 8, 8, 8),
        "image_feature_dim": 8,
        "encoder_hidden_dims": (8,),
        "decoder_hidden_dim": 8,
        "dynamics_hidden_dims": (8,),
        "barrier_hidden_dims": (8,),
        "ensemble_size": 2,
    }
    kwargs.update(overrides)
    return IDBFConfig(**kwargs)
