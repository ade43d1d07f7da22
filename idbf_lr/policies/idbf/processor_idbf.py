"""Pre/post-processing of the iDBF: the world model's pipeline (images, state and actions in raw units).

Where this sits: dataset -> trainer (preprocessor) and checkpoint -> filter. The state stays raw
because only the frozen BC density reads it, through that checkpoint's own preprocessor.
"""

from __future__ import annotations

from typing import Any

import torch
from lerobot.processor import PolicyAction, PolicyProcessorPipeline

from idbf_lr.policies.idbf.configuration_idbf import IDBFConfig
from idbf_lr.policies.latent_world_model.processor_latent_world_model import (
    make_latent_world_model_pre_post_processors,
)


def make_idbf_pre_post_processors(
    config: IDBFConfig, dataset_stats: dict[str, dict[str, torch.Tensor]] | None = None
) -> tuple[
    PolicyProcessorPipeline[dict[str, Any], dict[str, Any]],
    PolicyProcessorPipeline[PolicyAction, PolicyAction],
]:
    """Same steps as the latent world model's: rename -> batch dim -> device -> normalize (identity)."""
    return make_latent_world_model_pre_post_processors(config, dataset_stats=dataset_stats)
