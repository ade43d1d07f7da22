"""``SafetyFilteredPolicy``: any LeRobot policy (or callable) with a safety filter on its actions.

Data flow: the last stage of env -> dataset -> trainer -> checkpoint -> **filter** -> env. It is handed a
base policy and an ``ActionFilter`` (``IDBFQPFilter`` or a sampling baseline) built from trained
models; it never trains, and it does not reach back into datasets or training code.

It is a real ``PreTrainedPolicy`` (``select_action``, ``reset``), so LeRobot's rollout/eval code accepts
it (``lerobot.scripts.lerobot_eval.eval_policy`` checks ``isinstance(policy, PreTrainedPolicy)``).

Observations and actions: the wrapper takes the observation batch *as the env gives it* (after
``lerobot.envs.utils.preprocess_observation``: the image under ``"observation.image"``, ``(B, 3, H, W)``
float in ``[0, 1]``) and returns actions in *env units*. The base policy's own processors run inside
the wrapper: ``u_ref = base_postprocessor(base.select_action(base_preprocessor(batch)))``. So in a
LeRobot-style loop give the wrapper identity processors (``identity_processors()``)::

    policy = SafetyFilteredPolicy.from_barrier_model(act_policy, idbf_model, SafetyFilterConfig(
        action_low=[-1, -1], action_high=[1, 1]), base_preprocessor=act_pre, base_postprocessor=act_post)
    pre, post = identity_processors()
    env_pre = env_post = identity_processors()[0]
    eval_policy(env, policy, env_pre, env_post, pre, post, n_episodes=20)   # or rollout(...)
    policy.last_diagnostics  # FilterDiagnostics of the latest step

``save_pretrained(folder)`` writes one checkpoint of the whole filtered policy: its ``config.json`` (a
``SafetyFilterConfig`` that points at ``base_policy/`` and ``barrier/``), the base policy with its processors
under ``base_policy/`` and the barrier model under ``barrier/``, each a checkpoint of its own;
``SafetyFilteredPolicy.from_pretrained(folder)`` puts them back together. Both parts must be LeRobot
``PreTrainedPolicy`` objects and the filter the iDBF-QP (the sampling baselines are not saved).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import torch
from lerobot.configs.policies import PreTrainedConfig
from lerobot.optim.optimizers import OptimizerConfig
from lerobot.policies.pretrained import PreTrainedPolicy
from lerobot.processor import PolicyProcessorPipeline
from lerobot.processor.converters import policy_action_to_transition, transition_to_policy_action
from torch import nn

from idbf_lr.certificate.class_k import ClassK
from idbf_lr.certificate.protocol import LatentBarrierModel
from idbf_lr.filters.barrier_filter import IDBFQPFilter
from idbf_lr.filters.diagnostics import FilterDiagnostics
from idbf_lr.filters.fallback import OutOfDistributionConfig
from idbf_lr.filters.qp import QPConfig

Batch = dict[str, Any]
BASE_POLICY_DIR, BARRIER_DIR = "base_policy", "barrier"  # the parts of a saved filtered policy


class ActionFilter(Protocol):
    """A per-step filter of a batch of reference actions (iDBF-QP or a sampling baseline)."""

    networks: tuple[nn.Module, ...]  # the nn.Modules it evaluates (registered so .eval()/.to() reach them)

    def filter(self, batch: Batch, u_ref: torch.Tensor) -> tuple[torch.Tensor, FilterDiagnostics]:
        """``u_ref (B, m)`` env units -> applied ``u (B, m)`` and diagnostics."""
        ...

    def reset(self, env_ids: torch.Tensor | list[int] | None = None) -> None:
        """Start new episodes (all envs, or the listed ones)."""
        ...


@PreTrainedConfig.register_subclass("safety_filtered")
@dataclass
class SafetyFilterConfig(PreTrainedConfig):
    """Configuration of ``SafetyFilteredPolicy`` and of the iDBF-QP filter it builds.

    Attributes:
        image_key: observation key of the ``(B, 3, H, W)`` image in ``[0, 1]`` fed to the encoder.
        action_low, action_high: the env's action box, ``(m,)``, env action units (nav: -1 and 1).
        alpha: slope of ``gamma``; ``None`` keeps the barrier model's ``alpha`` (the value it was trained
            with; override only to study the filter).
        b0: run-time margin of ``gamma(B) = alpha (B - b0)``; ``None`` keeps the barrier model's
            ``filter_margin`` (the margin shipped with the checkpoint; 0 when it has none, as the paper).
        qp: QP settings and the fallback action (for NaN inputs and out of distribution).
        ood: when the iDBF filter applies the fallback instead of the QP (``OutOfDistributionConfig``;
            default: a dead or out-of-range image, B < 0, an infeasible constraint).
        trace: run the barrier model's networks as one frozen TorchScript graph where it supports it
            (``TracedFilterStep``; same numbers, faster at small batches); ``False``: eager PyTorch.
        base_policy_path, barrier_model_path: in a saved filtered policy, the folders (relative to it)
            of its two parts; ``None`` in a config built in Python.
    """

    device: str | None = "cpu"  # the filter runs on the CPU (PIQP); the base policy keeps its own device
    # Inputs / outputs
    image_key: str = "observation.image"
    action_low: list[float] | None = None
    action_high: list[float] | None = None
    # Barrier condition: gamma(B) = alpha (B - b0), alpha from the barrier model unless overridden
    alpha: float | None = None
    b0: float | None = None
    # Projection
    qp: QPConfig = field(default_factory=QPConfig)
    ood: OutOfDistributionConfig = field(default_factory=OutOfDistributionConfig)
    trace: bool = True
    # Where a saved filtered policy keeps its parts (set by save_pretrained).
    base_policy_path: str | None = None
    barrier_model_path: str | None = None

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.action_low is not None or self.action_high is not None:
            low, high = self.action_low, self.action_high
            if (
                low is None
                or high is None
                or len(low) != len(high)
                or not all(lo < hi for lo, hi in zip(low, high, strict=True))
            ):
                raise ValueError(
                    f"SafetyFilterConfig needs action_low < action_high of equal length, got {low} and {high}"
                )
        if self.alpha is not None and not self.alpha > 0:
            raise ValueError(f"SafetyFilterConfig.alpha must be > 0 (or None), got {self.alpha}")

    def class_k(self, model_alpha: float, model_b0: float = 0.0) -> ClassK:
        """``gamma`` of the filter: the model's ``alpha`` and margin unless this config overrides them."""
        return ClassK(
            alpha=float(model_alpha) if self.alpha is None else self.alpha,
            b0=float(model_b0) if self.b0 is None else self.b0,
        )

    # PreTrainedConfig's abstract surface: the wrapper is evaluated, never trained.
    @property
    def observation_delta_indices(self) -> None:
        return None

    @property
    def action_delta_indices(self) -> None:
        return None

    @property
    def reward_delta_indices(self) -> None:
        return None

    def get_optimizer_preset(self) -> OptimizerConfig:
        raise NotImplementedError("SafetyFilteredPolicy is not trained; train the base policy and the iDBF.")

    def get_scheduler_preset(self) -> None:
        return None

    def validate_features(self) -> None:
        return None


class SafetyFilteredPolicy(PreTrainedPolicy):
    """A base policy whose actions pass through an ``ActionFilter`` before reaching the env.

    Args:
        config: ``SafetyFilterConfig``.
        base_policy: a LeRobot ``PreTrainedPolicy`` (its ``select_action`` is called) or any callable
            ``batch -> (B, m) action``.
        action_filter: the filter (``IDBFQPFilter``, ``BCDensityFilter``, ``EnsembleVarianceFilter``).
        base_preprocessor, base_postprocessor: the base policy's processors (e.g. from
            ``make_pre_post_processors``); identity when None.
    """

    config_class = SafetyFilterConfig
    name = "safety_filtered"

    def __init__(
        self,
        config: SafetyFilterConfig,
        base_policy: PreTrainedPolicy | Callable[[Batch], torch.Tensor],
        action_filter: ActionFilter,
        base_preprocessor: Callable[[Batch], Batch] | None = None,
        base_postprocessor: Callable[[torch.Tensor], torch.Tensor] | None = None,
        **kwargs: Any,
    ) -> None:
        super().__init__(config)
        self.base_policy = base_policy
        self.action_filter = action_filter
        self.filter_networks = nn.ModuleList(action_filter.networks)
        self.base_preprocessor = base_preprocessor
        self.base_postprocessor = base_postprocessor
        self.last_diagnostics: FilterDiagnostics | None = None

    @classmethod
    def from_barrier_model(
        cls,
        base_policy: PreTrainedPolicy | Callable[[Batch], torch.Tensor],
        barrier_model: LatentBarrierModel,
        config: SafetyFilterConfig,
        base_preprocessor: Callable[[Batch], Batch] | None = None,
        base_postprocessor: Callable[[torch.Tensor], torch.Tensor] | None = None,
    ) -> SafetyFilteredPolicy:
        """The paper's setting: ``base_policy`` filtered by the iDBF-QP of ``barrier_model``."""
        if config.action_low is None or config.action_high is None:
            raise ValueError("SafetyFilterConfig.action_low/action_high (the env's action box) must be set")
        action_filter = IDBFQPFilter(
            barrier_model,
            config.action_low,
            config.action_high,
            qp_config=config.qp,
            class_k=config.class_k(barrier_model.alpha, barrier_model.filter_margin),
            image_key=config.image_key,
            trace=config.trace,
            ood=config.ood,
        )
        return cls(config, base_policy, action_filter, base_preprocessor, base_postprocessor)

    def _save_pretrained(self, save_directory: Path) -> None:
        """The config (pointing at ``base_policy/`` and ``barrier/``) and each part as its own checkpoint."""
        barrier = getattr(self.action_filter, "model", None)
        if not isinstance(self.action_filter, IDBFQPFilter) or not isinstance(barrier, PreTrainedPolicy):
            raise ValueError(
                "only an iDBF-QP filter of a PreTrainedPolicy barrier model (an idbf) can be saved"
            )
        if not isinstance(self.base_policy, PreTrainedPolicy):
            raise ValueError(
                "the base policy must be a LeRobot PreTrainedPolicy to be saved, not a plain callable"
            )
        save_directory = Path(save_directory)
        config = dataclasses.replace(
            self.config, base_policy_path=BASE_POLICY_DIR, barrier_model_path=BARRIER_DIR
        )
        config.save_pretrained(save_directory)
        self.base_policy.save_pretrained(save_directory / BASE_POLICY_DIR)
        for processor in (self.base_preprocessor, self.base_postprocessor):
            if callable(getattr(processor, "save_pretrained", None)):  # a LeRobot processor pipeline
                processor.save_pretrained(save_directory / BASE_POLICY_DIR)
        barrier.save_pretrained(save_directory / BARRIER_DIR)

    @classmethod
    def from_pretrained(  # type: ignore[override]
        cls, pretrained_name_or_path: str | Path, *, config: SafetyFilterConfig | None = None, **kwargs: Any
    ) -> SafetyFilteredPolicy:
        """A filtered policy saved by ``save_pretrained``: its config, base policy (with its processors) and
        barrier model, loaded from the folder's ``base_policy/`` and ``barrier/``."""
        from idbf_lr.policies.loading import load_policy  # filters never import policies at module level

        path = Path(pretrained_name_or_path)
        if config is None:
            config = PreTrainedConfig.from_pretrained(path)
        if not isinstance(config, SafetyFilterConfig):
            raise ValueError(
                f"'{path}' holds a '{getattr(config, 'type', '?')}' policy, not 'safety_filtered'"
            )
        if not (config.base_policy_path and config.barrier_model_path):
            raise ValueError(
                f"'{path}' names no base_policy_path / barrier_model_path: save it with save_pretrained"
            )
        base = load_policy(path / config.base_policy_path, device=config.device or "cpu")
        barrier = load_policy(path / config.barrier_model_path, processors=False).policy
        return cls.from_barrier_model(base.policy, barrier, config, base.preprocessor, base.postprocessor)

    def reset(self, env_ids: torch.Tensor | list[int] | None = None) -> None:
        """Call at every env reset: clears the base policy's queues and the filter's latent state.

        ``env_ids``: only these envs of the batch start afresh in the filter (a vector env that
        auto-resets one env); the base policy is then left alone, since LeRobot policies reset as a whole.
        """
        if env_ids is not None:
            self.action_filter.reset(env_ids)
            return
        reset = getattr(self.base_policy, "reset", None)
        if callable(reset):
            reset()
        self.action_filter.reset()

    def reference_action(self, batch: Batch) -> torch.Tensor:
        """The base policy's action ``u_ref (B, m)`` in env units."""
        base_batch = self.base_preprocessor(dict(batch)) if self.base_preprocessor else batch
        select = getattr(self.base_policy, "select_action", None)
        action = select(base_batch) if callable(select) else self.base_policy(base_batch)
        if self.base_postprocessor is not None:
            action = self.base_postprocessor(action)
        action = torch.as_tensor(action)
        return action.unsqueeze(0) if action.ndim == 1 else action

    def filter_step(self, batch: Batch) -> tuple[torch.Tensor, FilterDiagnostics]:
        """One filtered step: ``u (B, m)`` env units, and its ``FilterDiagnostics``."""
        u_ref = self.reference_action(batch)
        u, diagnostics = self.action_filter.filter(batch, u_ref)
        self.last_diagnostics = diagnostics
        return u, diagnostics

    def select_action(self, batch: Batch, **kwargs: Any) -> torch.Tensor:
        """``PreTrainedPolicy`` API: the filtered action ``(B, m)``; diagnostics in ``last_diagnostics``."""
        return self.filter_step(batch)[0]

    def predict_action_chunk(self, batch: Batch, **kwargs: Any) -> torch.Tensor:
        raise NotImplementedError("a safety filter acts one step at a time: call select_action")

    def forward(self, batch: Batch) -> tuple[torch.Tensor, dict | None]:
        raise NotImplementedError("SafetyFilteredPolicy is not trained; train the base policy and the iDBF")

    def get_optim_params(self) -> dict:
        raise NotImplementedError("SafetyFilteredPolicy is not trained; train the base policy and the iDBF")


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
