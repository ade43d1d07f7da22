"""What a filter applies when it cannot trust its inputs: the documented fallback action, and when.

Data flow: used by the filters at the end of env -> dataset -> trainer -> checkpoint -> filter -> env;
imports nothing from the project. A filter in a control loop must never raise, so when the
observation, the base policy's action or the barrier model's outputs hold NaN or inf, the env gets
one of these actions and the step is flagged ``FilterStatus.NONFINITE``. The iDBF filter applies the
same action out of distribution (``OutOfDistributionConfig``): far from the data B and its gradient
mean nothing, and a QP that follows them drives the system away at full speed.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

FallbackMode = Literal["zero", "reference_clipped", "constant"]
OnInfeasible = Literal["fallback", "relax"]


@dataclass(frozen=True)
class FallbackConfig:
    """Which action to apply when a step's inputs are not finite.

    Attributes:
        mode: ``"zero"`` applies ``clip(0, low, high)`` (zero velocity: a brake for both of our envs;
            the default). ``"reference_clipped"`` applies the base policy's action clipped to the box,
            with its NaN entries set to 0 and +-inf to the bound (use it when only the barrier model
            is suspect). ``"constant"`` applies ``clip(action, low, high)`` for a user-given vector.
        action: the constant action, shape ``(m,)``, env action units; only for ``mode="constant"``.
    """

    mode: str = "zero"  # FallbackMode (a str, so a saved SafetyFilteredConfig loads back)
    action: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        if self.mode not in ("zero", "reference_clipped", "constant"):
            raise ValueError(
                f"FallbackConfig.mode must be 'zero', 'reference_clipped' or 'constant', got {self.mode!r}"
            )
        if self.mode == "constant":
            if self.action is None or np.any(np.isinf(self.action)):
                raise ValueError(
                    f"FallbackConfig(mode='constant') needs an action vector (NaN: hold), got {self.action!r}"
                )
        elif self.action is not None:
            raise ValueError(f"FallbackConfig.action is only used with mode='constant' (mode={self.mode!r})")


def fallback_action(
    u_ref: np.ndarray,
    low: np.ndarray,
    high: np.ndarray,
    config: FallbackConfig,
    u_prev: np.ndarray | None = None,
) -> np.ndarray:
    """Fallback actions for a batch, always finite and inside the box.

    Args:
        u_ref: ``(N, m)`` base-policy actions (may hold NaN/inf), env action units.
        low, high: ``(m,)`` action box.
        config: which fallback.
        u_prev: ``(N, m)`` the actions applied at the previous step, for the held (NaN) dimensions of a
            constant fallback; ``None``: 0.

    Returns:
        ``(N, m)`` float64 actions in ``[low, high]``.
    """
    u_ref = np.asarray(u_ref, dtype=np.float64)
    if config.mode == "zero":
        u = np.zeros_like(u_ref)
    elif config.mode == "reference_clipped":
        u = np.nan_to_num(u_ref, nan=0.0, posinf=np.inf, neginf=-np.inf)
    else:
        action = np.asarray(config.action, dtype=np.float64)
        if action.shape != (u_ref.shape[-1],):
            raise ValueError(
                f"FallbackConfig.action has shape {action.shape}, the action space has {u_ref.shape[-1]} dims"
            )
        u = np.broadcast_to(action, u_ref.shape).copy()
        held = np.isnan(u)
        if held.any():
            previous = np.zeros_like(u) if u_prev is None else np.nan_to_num(np.asarray(u_prev, np.float64))
            u[held] = previous[held]
    return np.clip(u, low, high)


@dataclass(frozen=True)
class OutOfDistributionConfig:
    """When the iDBF filter stops trusting B and applies the fallback action instead of the QP's.

    Attributes:
        barrier_floor: B below this (units of B) means the state is off the data: fallback
            (``FilterStatus.BELOW_FLOOR``). ``None`` never.
        on_infeasible: ``"fallback"``: no action in the box meets the barrier condition, so apply the
            fallback (``FilterStatus.INFEASIBLE``); ``"relax"``: the least-violating action of a
            slack-relaxed QP (``FilterStatus.RELAXED``; what the filter did before).
        image_range: pixels outside ``[lo - 1e-3, hi + 1e-3]`` (an image left in 0..255, say) make the
            observation unlike the data (``FilterStatus.OOD_OBSERVATION``). ``None`` never.
        min_image_contrast: an image whose brightest and darkest pixel differ by less than this is
            constant: a dead, covered or saturated camera (``FilterStatus.OOD_OBSERVATION``). ``None``
            never.
        settle_steps: for this many steps after an env's reset the filter does not fall back on B (below
            the floor, infeasible): a recursive latent started from ``x = 0`` takes a few frames to mean
            anything (the driving barrier reads -0.3 at every standing start, +0.2 five frames later, on
            the data too); the QP still filters those steps. With settle steps, a frame the filter could not
            use (``OOD_OBSERVATION``, ``NONFINITE``) also restarts the latent and the settling: after a dead
            camera the car has braked and the latent it held no longer matches it. ``None``: the barrier
            model's ``filter_settle_steps`` (0 when it has none).
    """

    barrier_floor: float | None = 0.0
    on_infeasible: str = "fallback"  # OnInfeasible (a str, so a saved SafetyFilteredConfig loads back)
    image_range: tuple[float, float] | None = (0.0, 1.0)
    min_image_contrast: float | None = 1e-3
    settle_steps: int | None = None

    def __post_init__(self) -> None:
        if self.settle_steps is not None and self.settle_steps < 0:
            raise ValueError(f"OutOfDistributionConfig.settle_steps must be >= 0, got {self.settle_steps}")
        if self.on_infeasible not in ("fallback", "relax"):
            raise ValueError(
                f"OutOfDistributionConfig.on_infeasible must be 'fallback' or 'relax', got {self.on_infeasible!r}"
            )
        if self.image_range is not None and not self.image_range[0] < self.image_range[1]:
            raise ValueError(f"OutOfDistributionConfig.image_range needs lo < hi, got {self.image_range!r}")

    @classmethod
    def off(cls) -> OutOfDistributionConfig:
        """No out-of-distribution fallback: the filter as the paper states it (relaxed QP when infeasible)."""
        return cls(
            barrier_floor=None,
            on_infeasible="relax",
            image_range=None,
            min_image_contrast=None,
            settle_steps=0,
        )
