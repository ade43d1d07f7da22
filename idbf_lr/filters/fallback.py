"""What a filter applies when its inputs are not finite: the documented fallback action.

Data flow: used by the filters at the end of env -> dataset -> trainer -> checkpoint -> filter -> env;
imports nothing from the project. A filter in a control loop must never raise, so when the
observation, the base policy's action or the barrier model's outputs hold NaN or inf, the env gets
one of these actions and the step is flagged ``FilterStatus.NONFINITE``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

FallbackMode = Literal["zero", "reference_clipped", "constant"]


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

    mode: FallbackMode = "zero"
    action: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        if self.mode not in ("zero", "reference_clipped", "constant"):
            raise ValueError(
                f"FallbackConfig.mode must be 'zero', 'reference_clipped' or 'constant', got {self.mode!r}"
            )
        if self.mode == "constant":
            if self.action is None or not np.all(np.isfinite(self.action)):
                raise ValueError(
                    f"FallbackConfig(mode='constant') needs a finite action vector, got {self.action!r}"
                )
        elif self.action is not None:
            raise ValueError(f"FallbackConfig.action is only used with mode='constant' (mode={self.mode!r})")


def fallback_action(
    u_ref: np.ndarray, low: np.ndarray, high: np.ndarray, config: FallbackConfig
) -> np.ndarray:
    """Fallback actions for a batch, always finite and inside the box.

    Args:
        u_ref: ``(N, m)`` base-policy actions (may hold NaN/inf), env action units.
        low, high: ``(m,)`` action box.
        config: which fallback.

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
    return np.clip(u, low, high)
