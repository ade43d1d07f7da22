"""What one filter step reports, shared by the iDBF-QP filter and the sampling baselines.

Data flow: produced by the filters at the end of env -> dataset -> trainer -> checkpoint -> filter ->
env and consumed by evaluation metrics and the Rerun views; imports nothing from the project.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from enum import IntEnum
from typing import TypeVar

import numpy as np
import torch

ArrayT = TypeVar("ArrayT", torch.Tensor, np.ndarray)


class FilterStatus(IntEnum):
    """Per-env outcome of one filter step (stored as int64 codes in ``FilterDiagnostics.status``)."""

    UNCHANGED = 0  # u_ref was admissible and is returned bit for bit
    PROJECTED = 1  # the QP moved u_ref (constraint and/or action box active)
    RELAXED = 2  # constraint infeasible inside the box: penalised slack, residual_after < 0
    NONFINITE = 3  # NaN/inf in the inputs: the fallback action was applied
    SOLVER_FAILED = 4  # PIQP did not report success: the exact closed-form projection was applied
    SAMPLED = 5  # sampling baseline: the closest admissible candidate was applied
    NO_ADMISSIBLE = 6  # sampling baseline: no candidate passed, u_ref applied unfiltered
    # Out of distribution (iDBF filter, ``OutOfDistributionConfig``): the fallback action was applied.
    OOD_OBSERVATION = 7  # the image is unlike the data: constant (dead camera) or pixels outside [0, 1]
    BELOW_FLOOR = 8  # B(x) below the floor: the state is off the data, where dB/dx means nothing
    INFEASIBLE = 9  # no action in the box meets the barrier condition (instead of a relaxed QP)


@dataclass
class FilterDiagnostics:
    """Per-step diagnostics of a batch of ``B`` envs (CPU tensors; ``None`` where a filter has no such value).

    Attributes:
        u_ref: ``(B, m)`` base-policy action, env action units.
        u: ``(B, m)`` applied action, env action units.
        intervention: ``(B,)`` ``||u - u_ref||^2`` with each action dimension normalised to ``[-1, 1]``
            by the action box (the paper's metric; NaN where u_ref is not finite).
        status: ``(B,)`` int64 ``FilterStatus`` codes.
        step_time_s: wall time of the whole filter step (networks + QP or sampling), seconds.
        solve_time_s: wall time of the QP alone (iDBF) or of candidate scoring and selection
            (sampling baselines), seconds.
        barrier: ``(B,)`` ``B(x_k)`` (iDBF filter).
        residual_before: ``(B,)`` the barrier condition's residual ``dB/dx (f + g u_ref) + gamma(B)`` (the
            QP's ``a^T u_ref - b``); >= 0 means u_ref satisfies the constraint.
        residual_after: ``(B,)`` the same at the applied ``u``.
        slack: ``(B,)`` constraint violation left after the QP, ``max(0, -residual_after)``.
        n_admissible: ``(B,)`` int64 number of candidates that passed (sampling baselines).
    """

    u_ref: torch.Tensor
    u: torch.Tensor
    intervention: torch.Tensor
    status: torch.Tensor
    step_time_s: float = 0.0
    solve_time_s: float = 0.0
    barrier: torch.Tensor | None = None
    residual_before: torch.Tensor | None = None
    residual_after: torch.Tensor | None = None
    slack: torch.Tensor | None = None
    n_admissible: torch.Tensor | None = None

    @property
    def relaxed(self) -> torch.Tensor:
        """``(B,)`` bool: the QP had to relax the constraint."""
        return self.status == FilterStatus.RELAXED

    @property
    def nonfinite(self) -> torch.Tensor:
        """``(B,)`` bool: the fallback action was applied because of NaN/inf inputs."""
        return self.status == FilterStatus.NONFINITE

    @property
    def intervened(self) -> torch.Tensor:
        """``(B,)`` bool: the applied action differs from u_ref (NaN in u_ref counts as different)."""
        return (self.u != self.u_ref).any(dim=-1)

    def to_dict(self) -> dict[str, torch.Tensor | float]:
        """Flat dict for logging (Rerun, eval metrics); ``None`` fields are left out."""
        out = {f.name: getattr(self, f.name) for f in fields(self) if getattr(self, f.name) is not None}
        out["relaxed"] = self.relaxed
        out["nonfinite"] = self.nonfinite
        return out


def normalised_intervention(u: ArrayT, u_ref: ArrayT, low: ArrayT, high: ArrayT) -> ArrayT:
    """``(B,)`` ``||u - u_ref||^2`` with each dimension scaled so the box ``[low, high]`` maps to ``[-1, 1]``.

    Tensors or NumPy arrays (all of one kind).
    """
    half_range = 0.5 * (high - low)
    return (((u - u_ref) / half_range) ** 2).sum(-1)
