"""``SafetyFilteredConfig``: the LeRobot config of a filtered policy (``--policy.type=safety_filtered``).

Where this sits: the filter stage (checkpoint -> **filter** -> env). LeRobot's factory finds
``SafetyFilteredPolicy`` in ``modeling_safety_filtered`` and ``make_safety_filtered_pre_post_processors``
in ``processor_safety_filtered`` by this module's name, so ``lerobot-eval --policy.path=<a saved filtered
policy>`` builds the whole filter. The config names the filter's two parts (folders relative to the
checkpoint, or hub repo ids), the action box and the filter settings; it imports no model code.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from lerobot.configs.policies import PreTrainedConfig
from lerobot.optim.optimizers import OptimizerConfig

from idbf_lr.certificate.class_k import ClassK
from idbf_lr.filters.fallback import OutOfDistributionConfig
from idbf_lr.filters.qp import QPConfig


@PreTrainedConfig.register_subclass("safety_filtered")
@dataclass
class SafetyFilteredConfig(PreTrainedConfig):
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
        constraint: ``"lie"`` (the paper's continuous-time condition) or ``"k_step"`` (the discrete condition
            on the world model's ``horizon_steps``-step prediction, linearised at u_ref; see
            ``idbf_lr.certificate.k_step``).
        horizon_steps: k of the ``"k_step"`` constraint.
        memory_frames: frames the filter's latent remembers (``FiniteMemoryTracker``; 0: unbounded, the
            paper); ``None`` keeps the barrier model's ``filter_memory_frames``.
        trace: run the barrier model's networks as one frozen TorchScript graph where it supports it
            (``TracedFilterStep``; same numbers, faster at small batches); ``False``: eager PyTorch.
        base_policy_path, barrier_model_path: in a saved filtered policy, its two parts: folders relative
            to the checkpoint (what ``save_pretrained`` writes) or hub repo ids; ``None`` in a config built
            in Python.
        log_statistics: log one line per batch of episodes (env steps, actions changed, summed
            intervention, status counts) when the policy is reset, for loops such as ``lerobot-eval``.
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
    constraint: str = "lie"
    horizon_steps: int = 10
    memory_frames: int | None = None
    trace: bool = True
    # Where a saved filtered policy keeps its parts (set by save_pretrained).
    base_policy_path: str | None = None
    barrier_model_path: str | None = None
    log_statistics: bool = True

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
                    f"SafetyFilteredConfig needs action_low < action_high of equal length, got {low} and {high}"
                )
        if self.alpha is not None and not self.alpha > 0:
            raise ValueError(f"SafetyFilteredConfig.alpha must be > 0 (or None), got {self.alpha}")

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
