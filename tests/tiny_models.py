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


def tiny_act_config(image_side: int = 8, chunk_size: int = 3, n_action_steps: int = 3):
    """A random-init LeRobot `ACTConfig` (16-wide, one layer each way, no VAE, no pretrained backbone) for an
    ``(3, image_side, image_side)`` camera, a 2-D state and a 2-D action."""
    from lerobot.policies.act.configuration_act import ACTConfig

    return ACTConfig(
        input_features={
            "observation.image": PolicyFeature(FeatureType.VISUAL, (3, image_side, image_side)),
            "observation.state": PolicyFeature(FeatureType.STATE, (2,)),
        },
        output_features={"action": PolicyFeature(FeatureType.ACTION, (2,))},
        pretrained_backbone_weights=None,
        dim_model=16,
        n_heads=2,
        dim_feedforward=32,
        n_encoder_layers=1,
        n_decoder_layers=1,
        chunk_size=chunk_size,
        n_action_steps=n_action_steps,
        use_vae=False,
        device="cpu",
    )
