"""The standard pre/post-processing pipeline shared by the idbf-lr policy plugins (LeRobot's steps).

Where this sits: dataset -> trainer (preprocessor) and checkpoint -> filter. Saved next to the
weights by `lerobot-train` and reloaded with `PolicyProcessorPipeline.from_pretrained`. What is
normalised follows each config's `normalization_mapping` (the world model keeps images and actions
raw; the BC density MEAN_STD-normalises the state).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import torch
from lerobot.configs.policies import PreTrainedConfig
from lerobot.configs.types import PipelineFeatureType, PolicyFeature
from lerobot.processor import (
    AddBatchDimensionProcessorStep,
    DeviceProcessorStep,
    NormalizerProcessorStep,
    PolicyAction,
    PolicyProcessorPipeline,
    ProcessorStep,
    ProcessorStepRegistry,
    RenameObservationsProcessorStep,
    UnnormalizerProcessorStep,
)
from lerobot.processor.converters import policy_action_to_transition, transition_to_policy_action
from lerobot.processor.core import EnvTransition, TransitionKey
from lerobot.utils.constants import POLICY_POSTPROCESSOR_DEFAULT_NAME, POLICY_PREPROCESSOR_DEFAULT_NAME


@ProcessorStepRegistry.register(name="idbf_lr_one_entry_features")
@dataclass
class OneEntryFeaturesStep(ProcessorStep):
    """Gives one-entry features back their entry dimension: LeRobot stores a shape-(1,) feature (a 1-D
    ``observation.state``, a 1-D ``action``) as a scalar column, so a batch of them arrives as (B,) or, with
    ``delta_timestamps``, (B, L) instead of (B, 1) / (B, L, 1).

    Attributes:
        keys: the features of shape (1,) (observation keys or ``action``). A tensor of such a key whose last
            dimension is not 1 (or a 0-d one) gets a trailing dimension; (1,) and (..., 1) pass unchanged.
    """

    keys: list[str] = field(default_factory=list)

    @staticmethod
    def _restore(value: Any) -> Any:
        if isinstance(value, torch.Tensor) and (value.dim() == 0 or value.shape[-1] != 1):
            return value.unsqueeze(-1)
        return value

    def __call__(self, transition: EnvTransition) -> EnvTransition:
        transition = transition.copy()
        observation = transition.get(TransitionKey.OBSERVATION)
        if isinstance(observation, dict):
            transition[TransitionKey.OBSERVATION] = {
                k: self._restore(v) if k in self.keys else v for k, v in observation.items()
            }
        if "action" in self.keys and transition.get(TransitionKey.ACTION) is not None:
            transition[TransitionKey.ACTION] = self._restore(transition[TransitionKey.ACTION])
        return transition

    def get_config(self) -> dict[str, Any]:
        return {"keys": list(self.keys)}

    def transform_features(
        self, features: dict[PipelineFeatureType, dict[str, PolicyFeature]]
    ) -> dict[PipelineFeatureType, dict[str, PolicyFeature]]:
        """The features' shapes are the configured ones: unchanged."""
        return features


def one_entry_keys(config: PreTrainedConfig) -> list[str]:
    """The input and output features of ``config`` whose shape is (1,)."""
    features = {**(config.input_features or {}), **(config.output_features or {})}
    return sorted(key for key, feature in features.items() if tuple(feature.shape) == (1,))


def make_standard_pre_post_processors(
    config: PreTrainedConfig,
    dataset_stats: dict[str, dict[str, torch.Tensor]] | None = None,
) -> tuple[
    PolicyProcessorPipeline[dict[str, Any], dict[str, Any]],
    PolicyProcessorPipeline[PolicyAction, PolicyAction],
]:
    """Preprocessor: rename -> one-entry features (``OneEntryFeaturesStep``) -> add batch dim -> device ->
    normalize; postprocessor: unnormalize -> cpu."""
    input_steps = [
        RenameObservationsProcessorStep(rename_map={}),
        OneEntryFeaturesStep(keys=one_entry_keys(config)),
        AddBatchDimensionProcessorStep(),
        DeviceProcessorStep(device=config.device),
        NormalizerProcessorStep(
            features={**config.input_features, **config.output_features},
            norm_map=config.normalization_mapping,
            stats=dataset_stats,
            device=config.device,
        ),
    ]
    output_steps = [
        UnnormalizerProcessorStep(
            features=config.output_features, norm_map=config.normalization_mapping, stats=dataset_stats
        ),
        DeviceProcessorStep(device="cpu"),
    ]
    return (
        PolicyProcessorPipeline[dict[str, Any], dict[str, Any]](
            steps=input_steps, name=POLICY_PREPROCESSOR_DEFAULT_NAME
        ),
        PolicyProcessorPipeline[PolicyAction, PolicyAction](
            steps=output_steps,
            name=POLICY_POSTPROCESSOR_DEFAULT_NAME,
            to_transition=policy_action_to_transition,
            to_output=transition_to_policy_action,
        ),
    )
