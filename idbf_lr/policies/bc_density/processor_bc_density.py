"""Pre/post-processing pipelines of the BC density (LeRobot's registered processor steps).

Where this sits: dataset -> trainer (preprocessor) and checkpoint -> filter. Saved next to the
weights by `lerobot-train` and reloaded with `PolicyProcessorPipeline.from_pretrained`. With the
default normalization mapping the state is MEAN_STD-normalised (the stats are saved with the
pipeline) while images and actions (raw units, so densities stay comparable) pass through unchanged.
"""

from __future__ import annotations

from typing import Any

import torch
from lerobot.processor import PolicyAction, PolicyProcessorPipeline

from idbf_lr.policies.bc_density.configuration_bc_density import BCDensityConfig
from idbf_lr.policies.processors import make_standard_pre_post_processors


def make_bc_density_pre_post_processors(
    config: BCDensityConfig,
    dataset_stats: dict[str, dict[str, torch.Tensor]] | None = None,
) -> tuple[
    PolicyProcessorPipeline[dict[str, Any], dict[str, Any]],
    PolicyProcessorPipeline[PolicyAction, PolicyAction],
]:
    """Preprocessor: rename -> add batch dim -> device -> normalize (state MEAN_STD); postprocessor: -> cpu."""
    return make_standard_pre_post_processors(config, dataset_stats=dataset_stats)
