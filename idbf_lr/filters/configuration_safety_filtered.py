"""``SafetyFilteredConfig``: the LeRobot config of a filtered policy (``--policy.type=safety_filtered``).

Where this sits: the filter stage (checkpoint -> **filter** -> env). LeRobot's factory finds
``SafetyFilteredPolicy`` in ``modeling_safety_filtered`` and ``make_safety_filtered_pre_post_processors``
in ``processor_safety_filtered`` by this module's name, so ``lerobot-eval --policy.path=<a saved filtered
policy>`` builds the whole filter. The config names the filter's two parts (folders relative to the
checkpoint, or hub repo ids), the action box and the filter settings; it imports no model code
(``idbf_lr.filters.barrier_filter.make_idbf_filter`` builds the filter from it).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from lerobot.configs.policies import PreTrainedConfig
from lerobot.optim.optimizers import OptimizerConfig

from idbf_lr.filters.live_view import RerunViewConfig
from idbf_lr.filters.outcome import FallbackConfig, OutOfDistributionConfig
from idbf_lr.filters.qp import QPConfig


@PreTrainedConfig.register_subclass("safety_filtered")
@dataclass
class SafetyFilteredConfig(PreTrainedConfig):
    """Configuration of ``SafetyFilteredPolicy`` and of the iDBF-QP filter it builds.

    Attributes:
        image_key: observation key of the ``(B, 3, H, W)`` image in ``[0, 1]`` fed to the encoder. In a
            LeRobot robot loop (``lerobot-record``) a robot's camera is ``observation.images.<name>``: the
            default ``observation.image`` (a single-camera env's key) then reads the robot's camera if it
            has exactly one; with several, name one (``--policy.image_key=observation.images.front``).
        action_low, action_high: the env's action box, ``(m,)``, env action units (nav: -1 and 1);
            ``None``: the box the barrier was trained in (its checkpoint's ``action_box``).
        alpha: slope of ``gamma``; ``None`` keeps the barrier model's ``alpha`` (the value it was trained
            with; override only to study the filter).
        b0: run-time margin of ``gamma(B) = alpha (B - b0)``; ``None`` keeps the barrier model's
            ``filter_margin`` (the margin shipped with the checkpoint; 0 when it has none, as the paper).
        qp: solver settings of the projection.
        ood: when the iDBF filter applies the fallback instead of the QP (``OutOfDistributionConfig``;
            default: a dead or out-of-range image, B < 0, an infeasible constraint).
        fallback: which action it applies then, and for NaN/inf inputs (``FallbackConfig``; default zero).
        memory_frames: frames the filter's latent remembers (``LatentTracker``; 0: unbounded, the
            paper); ``None`` keeps the barrier model's ``filter_memory_frames``.
        disturbance_gain: 0 (the paper's filter) or ``lambda`` in (0, 1]: per env, an average of how much
            slower B rises than the world model predicts tightens the constraint by that much
            (``idbf_lr.filters.rate_observer``), against a disturbance the model does not know (an actuator
            bias, a slope). Closed-loop steps only; a chunk's imagined steps keep the model's rates.
        trace: run the barrier model's networks as one frozen TorchScript graph where it supports it
            (``TracedFilterStep``; same numbers, faster at small batches); ``False``: eager PyTorch.
        base_policy_path, barrier_model_path: in a saved filtered policy, its two parts: folders relative
            to the checkpoint (what ``save_pretrained`` writes) or hub repo ids; ``None`` in a config built
            in Python.
        log_statistics: log one line per batch of episodes (env steps, actions changed, summed
            intervention, status counts) when the policy is reset, for loops such as ``lerobot-eval``.
        rerun: the live view of every step (B, u_ref vs u, status) in Rerun: by default into the loop's
            own recording when it has one (``lerobot-record --display_data=true``); ``RerunViewConfig``.
    """

    device: str | None = "cpu"  # the filter runs on the CPU (PIQP); the base policy keeps its own device
    # Inputs / outputs
    image_key: str = "observation.image"
    action_low: list[float] | None = None
    action_high: list[float] | None = None
    # Barrier condition: gamma(B) = alpha (B - b0), alpha from the barrier model unless overridden
    alpha: float | None = None
    b0: float | None = None
    # Projection and fallback
    qp: QPConfig = field(default_factory=QPConfig)
    ood: OutOfDistributionConfig = field(default_factory=OutOfDistributionConfig)
    fallback: FallbackConfig = field(default_factory=FallbackConfig)
    memory_frames: int | None = None
    disturbance_gain: float = 0.0
    trace: bool = True
    # Where a saved filtered policy keeps its parts (set by save_pretrained).
    base_policy_path: str | None = None
    barrier_model_path: str | None = None
    log_statistics: bool = True
    rerun: RerunViewConfig = field(default_factory=RerunViewConfig)

    def __post_init__(self) -> None:
        super().__post_init__()
        low, high = self.action_low, self.action_high
        if (low is None) != (high is None):
            raise ValueError(
                "SafetyFilteredConfig needs both action_low and action_high, or neither (the barrier's box)"
            )
        if low is not None and (
            len(low) != len(high) or not all(lo < hi for lo, hi in zip(low, high, strict=True))
        ):
            raise ValueError(
                f"SafetyFilteredConfig needs action_low < action_high of equal length, got {low} and {high}"
            )
        if self.alpha is not None and not self.alpha > 0:
            raise ValueError(f"SafetyFilteredConfig.alpha must be > 0 (or None), got {self.alpha}")
        if not 0.0 <= self.disturbance_gain <= 1.0:
            raise ValueError(
                f"SafetyFilteredConfig.disturbance_gain must be in [0, 1] (0: off), got {self.disturbance_gain}"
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
