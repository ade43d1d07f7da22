"""Pre/post-processing pipelines of the latent world model (LeRobot's registered processor steps).

Where this sits: dataset -> trainer (preprocessor) and checkpoint -> filter. Saved next to the
weights by `lerobot-train` and reloaded with `PolicyProcessorPipeline.from_pretrained`. With the
default normalization mapping images ([0, 1]) and actions ([-1, 1]) pass through unchanged.
"""

from __future__ import annotations

from typing import Any

import torch
from lerobot.processor import PolicyAction, PolicyProcessorPipeline

from idbf_lr.policies.latent_world_model.configuration_latent_world_model import LatentWorldModelConfig
from idbf_lr.policies.processors import make_standard_pre_post_processors


def make_latent_world_model_pre_post_processors(
    config: LatentWorldModelConfig,
    dataset_stats: dict[str, dict[str, torch.Tensor]] | None = None,
) -> tuple[
    PolicyProcessorPipeline[dict[str, Any], dict[str, Any]],
    PolicyProcessorPipeline[PolicyAction, PolicyAction],
]:
    """Preprocessor: rename -> add batch dim -> device -> normalize; postprocessor: unnormalize -> cpu."""
    return make_standard_pre_post_processors(config, dataset_stats=dataset_stats)
