"""The filter as LeRobot processors: the ``idbf_safety_filter`` step, and the ``safety_filtered`` pipelines.

Where this sits: the filter stage (checkpoint -> **filter** -> env). Two ways to put the iDBF-QP behind a
LeRobot policy:

1. ``IDBFSafetyFilterStep``, a ``ProcessorStep`` registered as ``idbf_safety_filter``, appended to any
   policy's *postprocessor* (``with_safety_filter``). A postprocessor sees only the action, so the filtered
   pipeline takes ``(action, observation)``: the policy's action and the env's observation batch (image
   in [0, 1], as the env gives it). It saves and loads with the pipeline's own JSON (the step's config
   names the barrier checkpoint: a folder or a hub repo id).
2. ``SafetyFilteredPolicy`` (``modeling_safety_filtered``), which runs its base policy's own processors
   inside itself, so its outer pipelines (``make_safety_filtered_pre_post_processors``) only keep LeRobot's
   contract: the preprocessor has the ``rename_observations_processor`` and ``device_processor`` steps
   that ``lerobot-eval`` overrides, the postprocessor returns the action on the CPU.

``identity_processors`` are pass-through pipelines for LeRobot's rollout loops.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Any

import torch
from lerobot.processor import (
    DeviceProcessorStep,
    PolicyProcessorPipeline,
    ProcessorStep,
    ProcessorStepRegistry,
    RenameObservationsProcessorStep,
)
from lerobot.processor.converters import (
    batch_to_transition,
    create_transition,
    policy_action_to_transition,
    transition_to_batch,
    transition_to_policy_action,
)
from lerobot.processor.core import EnvTransition, TransitionKey
from lerobot.utils.constants import POLICY_POSTPROCESSOR_DEFAULT_NAME, POLICY_PREPROCESSOR_DEFAULT_NAME

from idbf_lr.filters.barrier_filter import IDBFQPFilter, make_idbf_filter
from idbf_lr.filters.configuration_safety_filtered import SafetyFilteredConfig
from idbf_lr.filters.outcome import FallbackConfig, FilterDiagnostics, OutOfDistributionConfig

SAFETY_FILTER_STEP = "idbf_safety_filter"
DIAGNOSTICS_KEY = (
    "safety_filter"  # where the step puts its diagnostics in the transition's complementary data
)


@ProcessorStepRegistry.register(SAFETY_FILTER_STEP)
@dataclass
class IDBFSafetyFilterStep(ProcessorStep):
    """Projects the transition's action onto the iDBF-QP's admissible set, given its observation.

    Reads ``observation[image_key]`` ``(B, 3, H, W)`` (or ``(3, H, W)``) in [0, 1] and ``action`` ``(B, m)``
    (or ``(m,)``) in env units; writes the filtered action (same shape) and puts the step's
    ``FilterDiagnostics.to_dict()`` in ``complementary_data["safety_filter"]`` (also ``last_diagnostics``).
    Keeps the recursive latent state between calls: ``reset()`` at every episode start (LeRobot's
    pipelines reset their steps with ``pipeline.reset()``).

    Attributes:
        barrier_path: the idbf checkpoint, a folder or a hub repo id.
        action_low, action_high: the action box ``(m,)``; ``None``: the box the barrier was trained in
            (``IDBFConfig.action_box``).
        b0: run-time margin; ``None``: the checkpoint's ``filter_margin``.
        image_key: observation key of the camera image; ``None``: the barrier's (``IDBFConfig.image_key``).
        fallback_action: the action ``(m,)`` applied out of distribution and on NaN inputs, clipped to the
            box (NaN entries: hold that dimension of u_ref); ``None``: zero (a stop).
        ood: apply the fallback out of distribution (dead image, B below the floor, infeasible).
        device: where the barrier's networks run (the QP runs on the CPU).
    """

    barrier_path: str = ""
    action_low: list[float] | None = None
    action_high: list[float] | None = None
    b0: float | None = None
    image_key: str | None = None
    fallback_action: list[float] | None = None
    ood: bool = True
    device: str = "cpu"
    last_diagnostics: FilterDiagnostics | None = field(default=None, init=False, repr=False)
    _filter: IDBFQPFilter | None = field(default=None, init=False, repr=False)

    def __post_init__(self) -> None:
        if not self.barrier_path:
            raise ValueError(
                "IDBFSafetyFilterStep needs barrier_path (an idbf checkpoint folder or hub repo id)"
            )
        if (self.action_low is None) != (self.action_high is None):
            raise ValueError("IDBFSafetyFilterStep needs both action_low and action_high, or neither")

    @property
    def action_filter(self) -> IDBFQPFilter:
        """The iDBF-QP filter, built from ``barrier_path`` on first use."""
        if self._filter is None:
            from idbf_lr.policies.loading import (  # filters -> policies: loading
                load_policy,
                resolve_checkpoint,
            )

            barrier = load_policy(resolve_checkpoint(self.barrier_path), "idbf", self.device, False).policy
            self._filter = make_idbf_filter(barrier, self.filter_config(barrier.config.image_key))
        return self._filter

    def filter_config(self, barrier_image_key: str) -> SafetyFilteredConfig:
        """The step's settings as the ``SafetyFilteredConfig`` the filter is built from."""
        return SafetyFilteredConfig(
            image_key=self.image_key or barrier_image_key,
            action_low=self.action_low,
            action_high=self.action_high,
            b0=self.b0,
            ood=OutOfDistributionConfig() if self.ood else OutOfDistributionConfig.off(),
            fallback=FallbackConfig()
            if self.fallback_action is None
            else FallbackConfig(mode="constant", action=tuple(self.fallback_action)),
        )

    def __call__(self, transition: EnvTransition) -> EnvTransition:
        observation = transition.get(TransitionKey.OBSERVATION)
        action = transition.get(TransitionKey.ACTION)
        image_key = self.action_filter.image_key
        if not isinstance(observation, dict) or image_key not in observation:
            raise ValueError(
                f"{SAFETY_FILTER_STEP} needs the observation with '{image_key}' in the transition: call the "
                "filtered postprocessor with (action, observation) (see with_safety_filter)"
            )
        if not isinstance(action, torch.Tensor):
            raise ValueError(
                f"{SAFETY_FILTER_STEP} filters tensor actions (B, m), got {type(action).__name__}"
            )
        image = observation[image_key]
        unbatched = action.ndim == 1
        batch = {image_key: image.unsqueeze(0) if image.ndim == 3 else image}
        u_ref = action.unsqueeze(0) if unbatched else action
        u, diagnostics = self.action_filter.filter(batch, u_ref.detach().to("cpu", torch.float32))
        self.last_diagnostics = diagnostics
        out = dict(transition)
        out[TransitionKey.ACTION] = (u[0] if unbatched else u).to(action.device, action.dtype)
        complementary = dict(out.get(TransitionKey.COMPLEMENTARY_DATA) or {})
        complementary[DIAGNOSTICS_KEY] = diagnostics.to_dict()
        out[TransitionKey.COMPLEMENTARY_DATA] = complementary
        return out

    def reset(self) -> None:
        if self._filter is not None:
            self._filter.reset()

    def get_config(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in fields(self) if f.init}

    def transform_features(self, features: dict) -> dict:
        return features  # the action keeps its shape and meaning


def policy_action_observation_to_transition(action_observation: tuple[torch.Tensor, dict]) -> EnvTransition:
    """``(action (B, m), observation batch)`` -> a transition holding both (what the filter step reads)."""
    if not (isinstance(action_observation, tuple) and len(action_observation) == 2):
        raise ValueError(
            "a filtered postprocessor takes (action, observation): the policy's action and the env's batch"
        )
    action, observation = action_observation
    return create_transition(action=action, observation=observation)


def with_safety_filter(
    postprocessor: PolicyProcessorPipeline, step: IDBFSafetyFilterStep
) -> PolicyProcessorPipeline:
    """A copy of a policy's postprocessor with ``step`` appended, called as ``post((action, observation))``.

    The step runs last, on the action in env units. Load a saved one with
    ``PolicyProcessorPipeline.from_pretrained(folder, config_filename=...,
    to_transition=policy_action_observation_to_transition, to_output=transition_to_policy_action)``.
    """
    return PolicyProcessorPipeline(
        steps=[*postprocessor.steps, step],
        name=postprocessor.name,
        to_transition=policy_action_observation_to_transition,
        to_output=transition_to_policy_action,
    )


def make_safety_filtered_pre_post_processors(
    config: SafetyFilteredConfig, dataset_stats: dict[str, Any] | None = None
) -> tuple[PolicyProcessorPipeline, PolicyProcessorPipeline]:
    """LeRobot's factory hook for ``safety_filtered``: rename (nothing) + device in, CPU action out.

    ``dataset_stats`` is accepted for the factory's signature and unused: normalisation belongs to the
    base policy's processors, which the wrapper runs itself.
    """
    pre = PolicyProcessorPipeline(
        steps=[
            RenameObservationsProcessorStep(rename_map={}),
            DeviceProcessorStep(device=config.device or "cpu"),
        ],
        name=POLICY_PREPROCESSOR_DEFAULT_NAME,
        to_transition=batch_to_transition,
        to_output=transition_to_batch,
    )
    post = PolicyProcessorPipeline(
        steps=[DeviceProcessorStep(device="cpu")],
        name=POLICY_POSTPROCESSOR_DEFAULT_NAME,
        to_transition=policy_action_to_transition,
        to_output=transition_to_policy_action,
    )
    return pre, post


def identity_processors() -> tuple[PolicyProcessorPipeline, PolicyProcessorPipeline]:
    """Pre/post processors that pass the batch and the action through, for LeRobot's rollout loops."""
    pre = PolicyProcessorPipeline(steps=[], name="safety_filter_preprocessor")
    post = PolicyProcessorPipeline(
        steps=[],
        name="safety_filter_postprocessor",
        to_transition=policy_action_to_transition,
        to_output=transition_to_policy_action,
    )
    return pre, post
