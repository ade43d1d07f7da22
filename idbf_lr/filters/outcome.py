"""What one filter step did and why: its status, the fallback (when and which action) and its diagnostics.

Data flow: produced by the filters at the end of env -> dataset -> trainer -> checkpoint -> filter -> env
and consumed by evaluation metrics and the Rerun views; imports nothing from the project.

A filter in a control loop must never raise on bad *values*. Each step of each env ends in one
``FilterStatus``: the QP's answer (``UNCHANGED``, ``CLAMPED``, ``PROJECTED``, ``RELAXED``,
``SOLVER_FAILED``), a sampling baseline's (``SAMPLED``, ``NO_ADMISSIBLE``), or one reason to apply the
fallback action instead, decided in one place (``decide_fallback``), first reason first:

1. ``NONFINITE``: NaN or inf in the image, the base policy's action or the networks' outputs;
2. ``OOD_OBSERVATION``: an image unlike the data (constant: a dead camera; pixels outside the data's range);
3. ``BELOW_FLOOR``: ``B(x)`` below ``OutOfDistributionConfig.barrier_floor``: the state is off the data,
   where B and dB/dx mean nothing and a QP that follows them drives the system away at full speed;
4. ``INFEASIBLE``: no action in the box meets the barrier condition.

3 and 4 wait ``settle_steps`` after a reset (a recursive latent started from ``x = 0`` needs a few frames).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from enum import IntEnum
from functools import cached_property
from typing import TYPE_CHECKING, Literal, TypeVar

import numpy as np
import torch

if TYPE_CHECKING:  # a type only: this module imports nothing from the project at run time
    from idbf_lr.policies.idbf.demonstration_bank import DemonstrationBank

ArrayT = TypeVar("ArrayT", torch.Tensor, np.ndarray)
FallbackMode = Literal["zero", "reference_clipped", "constant", "ascent", "data"]
OnInfeasible = Literal["fallback", "relax"]
# One neighbour: on road's validation seeds (70 episodes) averaging 10 steered between the demonstrations'
# corrections to either side and left the road more (3.9 % against 1.2 %; docs/journal/2026-12-24-data-fallback.md).
DATA_FALLBACK_NEIGHBOURS = 1


class FilterStatus(IntEnum):
    """Per-env outcome of one filter step (stored as int64 codes in ``FilterDiagnostics.status``)."""

    UNCHANGED = 0  # u_ref was admissible and is returned bit for bit
    PROJECTED = 1  # the barrier condition moved u_ref (the QP's constraint was active)
    RELAXED = 2  # constraint infeasible inside the box: penalised slack, residual_after < 0
    NONFINITE = 3  # NaN/inf in the inputs: the fallback action was applied
    SOLVER_FAILED = 4  # PIQP did not report success on a feasible QP: the exact closed-form projection
    SAMPLED = 5  # sampling baseline: the closest admissible candidate was applied
    NO_ADMISSIBLE = 6  # sampling baseline: no candidate passed, u_ref applied unfiltered
    # Out of distribution (iDBF filter, ``OutOfDistributionConfig``): the fallback action was applied.
    OOD_OBSERVATION = 7  # the image is unlike the data: constant (dead camera) or pixels outside [0, 1]
    BELOW_FLOOR = 8  # B(x) below the floor: the state is off the data, where dB/dx means nothing
    INFEASIBLE = 9  # no action in the box meets the barrier condition (instead of a relaxed QP)
    CLAMPED = 10  # only the action box acted: u = clip(u_ref) already met the barrier condition


class QPSolver(IntEnum):
    """Which step of ``BarrierQP`` answered an env (``FilterDiagnostics.solver``, int64 codes); the status says
    what the answer did, this one how it was found."""

    NONE = 0  # no projection: clip(u_ref) met the constraint, or the row does not depend on u
    HALF_SPACE = 1  # the half-space projection of u_ref, inside the box: exact (KKT), in closed form
    PIQP = 2  # PIQP's interior-point solve
    BOX_CLOSED_FORM = 3  # project_halfspace_box: the closed-form backend, or the answer after PIQP failed
    NOT_NEEDED = 4  # not projected: the env falls back (its fallback was decided before the answer)
    BOX_FACES = 5  # held on the box faces the half-space projection crossed, the rest projected: exact (KKT)


FALLBACK_STATUSES = (
    FilterStatus.NONFINITE,
    FilterStatus.OOD_OBSERVATION,
    FilterStatus.BELOW_FLOOR,
    FilterStatus.INFEASIBLE,
)


# Plain ints and a lookup table of the codes (IntEnum access and np.isin cost microseconds per step).
_RELAXED, _NONFINITE = int(FilterStatus.RELAXED), int(FilterStatus.NONFINITE)
_OOD_OBSERVATION, _BELOW_FLOOR = int(FilterStatus.OOD_OBSERVATION), int(FilterStatus.BELOW_FLOOR)
_INFEASIBLE = int(FilterStatus.INFEASIBLE)
_FALLS_BACK = np.isin(np.arange(max(FilterStatus) + 1), [int(code) for code in FALLBACK_STATUSES])


@dataclass(frozen=True)
class FallbackConfig:
    """Which action the filter applies when it does not trust its inputs (``FALLBACK_STATUSES``).

    Attributes:
        mode: ``"zero"`` applies ``clip(0, low, high)`` (zero velocity: a brake for both of our envs;
            the default). ``"reference_clipped"`` applies the base policy's action clipped to the box,
            with its NaN entries set to 0 and +-inf to the bound (use it when only the barrier model
            is suspect). ``"constant"`` applies ``clip(action, low, high)`` for a user-given vector.
            ``"ascent"``: the action that raises B fastest, from the data's own barrier: at the last step
            the filter trusted (no fallback), with ``a = dB/dx g`` there, ``u = c + h * (a h) / ||a h||``
            (``c``, ``h`` the box's centre and half-widths): the point of the box's inscribed ellipsoid
            where ``a^T u`` is largest, each dimension in proportion to how much it raises B (the box centre
            before any trusted step). A system with momentum brakes and steers back where B says the data
            is; an absolute position target aims back into the data, whatever the action's units.
            ``"data"``: the demonstrations' own action at the nearest data latents (the mean over the
            ``neighbours`` nearest in the barrier checkpoint's ``DemonstrationBank``, written by ``idbf-lr check
            --calibrate``), clipped to the box; ``"zero"``'s action where the observation was unusable (a
            lost frame, a dead camera: its latent means nothing). A vehicle drives back into the data the
            way the demonstrations drove, where a stop would leave it at rest, off the data, for good.
        action: the constant action, shape ``(m,)``, env action units; only for ``mode="constant"``.
            A NaN entry holds that dimension at the previous step's applied action.
        neighbours: for ``mode="data"``, how many nearest bank latents' actions are averaged (1: the
            nearest demonstration's own action; a mean of corrections to either side can be neither).
    """

    mode: str = "zero"  # FallbackMode (a str, so a saved SafetyFilteredConfig loads back)
    action: tuple[float, ...] | None = None
    neighbours: int = DATA_FALLBACK_NEIGHBOURS

    def __post_init__(self) -> None:
        if self.mode not in ("zero", "reference_clipped", "constant", "ascent", "data"):
            raise ValueError(
                "FallbackConfig.mode must be 'zero', 'reference_clipped', 'constant', 'ascent' or 'data', "
                f"got {self.mode!r}"
            )
        if self.mode == "constant":
            if self.action is None or np.any(np.isinf(self.action)):
                raise ValueError(
                    f"FallbackConfig(mode='constant') needs an action vector (NaN: hold), got {self.action!r}"
                )
        elif self.action is not None:
            raise ValueError(f"FallbackConfig.action is only used with mode='constant' (mode={self.mode!r})")
        if not (isinstance(self.neighbours, int) and self.neighbours >= 1):
            raise ValueError(f"FallbackConfig.neighbours must be an integer >= 1, got {self.neighbours!r}")


@dataclass(frozen=True)
class OutOfDistributionConfig:
    """When the iDBF filter stops trusting B and applies the fallback action instead of the QP's.

    Attributes:
        barrier_floor: B below this (units of B) means the state is off the data: fallback
            (``FilterStatus.BELOW_FLOOR``). ``None``: the barrier model's ``filter_barrier_floor``;
            ``-inf``: never.
        on_infeasible: ``"fallback"``: no action in the box meets the barrier condition, so apply the
            fallback (``FilterStatus.INFEASIBLE``); ``"relax"``: the least-violating action of a
            slack-relaxed QP (``FilterStatus.RELAXED``; the paper's filter).
        image_range: pixels outside ``[lo - 1e-3, hi + 1e-3]`` (an image left in 0..255, say) make the
            observation unlike the data (``FilterStatus.OOD_OBSERVATION``). ``None`` never.
        min_image_contrast: an image whose brightest and darkest pixel differ by less than this is
            constant: a dead, covered or saturated camera (``FilterStatus.OOD_OBSERVATION``). ``None``
            never.
        settle_steps: for this many steps after an env's reset the filter does not fall back on B (below
            the floor, infeasible): a recursive latent started from ``x = 0`` takes a few frames to mean
            anything; the QP still filters those steps. With settle steps, a frame the filter could not use
            (``OOD_OBSERVATION``, ``NONFINITE``) also restarts the latent and the settling: the robot moved
            under the fallback, so the latent it held no longer matches it. ``None``: the barrier model's
            ``filter_settle_steps``.
    """

    barrier_floor: float | None = None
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
            barrier_floor=-math.inf,
            on_infeasible="relax",
            image_range=None,
            min_image_contrast=None,
            settle_steps=0,
        )


def images_unlike_data(image: torch.Tensor, ood: OutOfDistributionConfig) -> np.ndarray:
    """``(B,)`` bool for finite ``image (B, C, H, W)``: constant (dead camera) or pixels outside the data's
    range (``OutOfDistributionConfig.image_range``, ``min_image_contrast``)."""
    if ood.image_range is None and ood.min_image_contrast is None:
        return np.zeros(image.shape[0], dtype=bool)
    # NumPy on the CPU image: ~10 us, where torch reductions cost ~70 us at batch 1.
    flat = image.detach().reshape(image.shape[0], -1).to("cpu", torch.float32).numpy()
    low, high = flat.min(axis=1), flat.max(axis=1)
    return pixels_unlike_data(low, high, high - low, image_check_bounds(ood))


def pixels_unlike_data(
    low: np.ndarray | float,
    high: np.ndarray | float,
    spread: np.ndarray | float,
    bounds: tuple[float, float, float],
) -> np.ndarray | bool:
    """``(B,)`` bool (or one bool for floats): an image whose smallest pixel is ``low``, largest ``high`` and
    ``spread = high - low`` (as the caller computed it) is unlike the data, with ``bounds = (below, above,
    contrast)`` from ``image_check_bounds``; False where the values are NaN."""
    below, above, contrast = bounds
    return (low < below) | (high > above) | (spread < contrast)


def image_check_bounds(ood: OutOfDistributionConfig) -> tuple[float, float, float]:
    """``(below, above, contrast)``: an image is unlike the data when its smallest pixel is below
    ``below``, its largest above ``above`` or their difference below ``contrast`` (``pixels_unlike_data``);
    a check that is off gives a bound never crossed."""
    below, above = (-math.inf, math.inf) if ood.image_range is None else ood.image_range
    contrast = -math.inf if ood.min_image_contrast is None else ood.min_image_contrast
    return below - 1e-3, above + 1e-3, contrast


def decide_fallback(
    qp_status: np.ndarray,
    nonfinite: np.ndarray,
    unlike_data: np.ndarray,
    barrier: np.ndarray,
    settled: np.ndarray,
    ood: OutOfDistributionConfig,
    barrier_floor: float,
) -> np.ndarray:
    """Every fallback decision of a step: ``(B,)`` int64 status, the QP's or the first reason to fall back.

    Args:
        qp_status: ``(B,)`` the projection's ``FilterStatus`` codes.
        nonfinite: ``(B,)`` bool, NaN/inf in the image, u_ref or the networks' outputs.
        unlike_data: ``(B,)`` bool, the image is unlike the data (``images_unlike_data``).
        barrier: ``(B,)`` ``B(x)`` (any value where ``nonfinite``).
        settled: ``(B,)`` bool, the env is at least ``settle_steps`` past its reset.
        ood: when to fall back (``on_infeasible``).
        barrier_floor: B below it is off the data (resolved: the config's, else the checkpoint's).
    """
    status = np.array(qp_status, dtype=np.int64)
    usable_settled = ~nonfinite & settled
    # The reasons from last to first, so that the first one that applies is written last.
    if ood.on_infeasible == "fallback":
        infeasible = usable_settled & (status == _RELAXED)
        if infeasible.any():
            status[infeasible] = _INFEASIBLE
    if barrier_floor > -math.inf:
        below = np.less(barrier, barrier_floor, out=np.zeros(status.shape, dtype=bool), where=usable_settled)
        if below.any():
            status[below] = _BELOW_FLOOR
    if unlike_data.any():
        status[unlike_data & ~nonfinite] = _OOD_OBSERVATION
    if nonfinite.any():
        status[nonfinite] = _NONFINITE
    return status


def falls_back(status: np.ndarray) -> np.ndarray:
    """``(B,)`` bool: the step's status is one whose action is the fallback."""
    status = np.asarray(status)
    try:
        return _FALLS_BACK[status]
    except IndexError:  # not a FilterStatus code
        return np.isin(status, [int(code) for code in FALLBACK_STATUSES])


def fallback_action(
    u_ref: np.ndarray,
    low: np.ndarray,
    high: np.ndarray,
    config: FallbackConfig,
    u_prev: np.ndarray | None = None,
    ascent_rows: np.ndarray | None = None,
    latents: np.ndarray | None = None,
    bank: DemonstrationBank | None = None,
) -> np.ndarray:
    """Fallback actions for a batch, always finite and inside the box.

    Args:
        u_ref: ``(N, m)`` base-policy actions (may hold NaN/inf), env action units.
        low, high: ``(m,)`` action box.
        config: which fallback.
        u_prev: ``(N, m)`` the actions applied at the previous step, for the held (NaN) dimensions of a
            constant fallback; ``None``: 0.
        ascent_rows: ``(N, m)`` ``dB/dx g`` at each env's last trusted step, for ``mode="ascent"`` (``None``
            or a zero or non-finite row: the box centre).
        latents: ``(N, d)`` the envs' current latents, for ``mode="data"``.
        bank: the barrier checkpoint's ``DemonstrationBank``, for ``mode="data"``.

    Returns:
        ``(N, m)`` float64 actions in ``[low, high]``.
    """
    u_ref = np.asarray(u_ref, dtype=np.float64)
    if config.mode == "ascent":
        return ascent_action(ascent_rows, low, high, u_ref.shape[0])
    if config.mode == "data":
        if bank is None or latents is None:
            raise ValueError(
                "FallbackConfig(mode='data') needs the barrier's DemonstrationBank and the latents"
            )
        return np.clip(np.nan_to_num(bank.actions_at(latents, config.neighbours), nan=0.0), low, high)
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


def ascent_action(rows: np.ndarray | None, low: np.ndarray, high: np.ndarray, n: int) -> np.ndarray:
    """``(n, m)`` float64: ``c + h * (a h) / ||a h||`` per row ``a`` of ``rows (n, m)`` (``FallbackConfig``'s
    ``"ascent"``), the box centre ``c`` where a row is ``None``, zero or not finite."""
    low, high = np.asarray(low, dtype=np.float64), np.asarray(high, dtype=np.float64)
    centre, half = (high + low) / 2.0, (high - low) / 2.0
    u = np.broadcast_to(centre, (n, centre.shape[0])).copy()
    if rows is None:
        return u
    scaled = np.asarray(rows, dtype=np.float64) * half
    norm = np.linalg.norm(scaled, axis=1)
    usable = np.isfinite(norm) & (norm > 1e-12)
    u[usable] += half * scaled[usable] / norm[usable, None]
    return np.clip(u, low, high)


class TrustedRows:
    """Per env, ``dB/dx g`` ``(m,)`` at the last step the filter trusted (applied no fallback): what the
    ``"ascent"`` fallback follows once B stops being trustworthy. Zero rows (the box centre) until then."""

    def __init__(self) -> None:
        self.rows: np.ndarray | None = None

    def update(self, rows: np.ndarray, trusted: np.ndarray) -> None:
        """Keep ``rows (B, m)`` of the ``trusted (B,)`` envs (a new batch size starts from zeros)."""
        if self.rows is None or self.rows.shape != rows.shape:
            self.rows = np.zeros(rows.shape, dtype=np.float64)
        self.rows[trusted] = rows[trusted]

    def get(self, envs: np.ndarray, batch_size: int) -> np.ndarray | None:
        """The rows of ``envs`` (bool mask or indices) of a batch of ``batch_size`` envs; ``None`` (the box
        centre) before any step or when the batch size changed since (the envs are not the same)."""
        if self.rows is None or self.rows.shape[0] != batch_size:
            return None
        return self.rows[envs]

    def reset(self, env_ids=None) -> None:
        """Forget every env, or the listed ones (indices)."""
        if self.rows is None or env_ids is None:
            self.rows = None
        else:
            self.rows[np.asarray(env_ids, dtype=np.int64).reshape(-1)] = 0.0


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
        solver: ``(B,)`` int64 ``QPSolver`` codes: which step of the QP answered (iDBF filter; also where a
            fallback then replaced the answer).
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
    solver: torch.Tensor | None = None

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

    @property
    def barrier_acted(self) -> torch.Tensor:
        """``(B,)`` bool: the barrier moved the action (``PROJECTED``, ``RELAXED``, ``SOLVER_FAILED``),
        as opposed to the action box alone (``CLAMPED``) or a fallback."""
        codes = [int(FilterStatus.PROJECTED), int(FilterStatus.RELAXED), int(FilterStatus.SOLVER_FAILED)]
        return torch.isin(self.status, torch.tensor(codes))

    def to_dict(self) -> dict[str, torch.Tensor | float]:
        """Flat dict for logging (Rerun, eval metrics); ``None`` fields are left out."""
        out = {f.name: getattr(self, f.name) for f in fields(self) if getattr(self, f.name) is not None}
        out["relaxed"] = self.relaxed
        out["nonfinite"] = self.nonfinite
        return out


def _lazy_tensor(name: str, dtype: torch.dtype) -> cached_property:
    """A ``OneEnvDiagnostics`` field: ``torch.tensor(self._values[name], dtype)``, made when first read."""
    return cached_property(lambda self: torch.tensor(self._values[name], dtype=dtype))


class OneEnvDiagnostics(FilterDiagnostics):
    """``FilterDiagnostics`` of a one-env step, kept as the Python floats the step computed and made into
    tensors (float64, int64 ``status``, shapes ``(1, m)`` and ``(1,)``) when a field is first read: right after
    the networks each tensor construction costs 5-20 us, more than the rest of a one-env step."""

    def __init__(
        self,
        u_ref: list[float],
        u: list[float],
        intervention: float,
        status: int,
        step_time_s: float,
        solve_time_s: float,
        barrier: float,
        residual_before: float,
        residual_after: float,
        slack: float,
        solver: int,
    ) -> None:
        self._values = {
            "u_ref": [u_ref],
            "u": [u],
            "intervention": [intervention],
            "status": [status],
            "barrier": [barrier],
            "residual_before": [residual_before],
            "residual_after": [residual_after],
            "slack": [slack],
            "solver": [solver],
        }
        self.step_time_s, self.solve_time_s, self.n_admissible = step_time_s, solve_time_s, None

    u_ref = _lazy_tensor("u_ref", torch.float64)
    u = _lazy_tensor("u", torch.float64)
    intervention = _lazy_tensor("intervention", torch.float64)
    status = _lazy_tensor("status", torch.int64)
    barrier = _lazy_tensor("barrier", torch.float64)
    residual_before = _lazy_tensor("residual_before", torch.float64)
    residual_after = _lazy_tensor("residual_after", torch.float64)
    slack = _lazy_tensor("slack", torch.float64)
    solver = _lazy_tensor("solver", torch.int64)


def _from_array(name: str) -> cached_property:
    """A ``BatchDiagnostics`` field: ``self._arrays[name]`` as a (contiguous) tensor, made when first read."""
    return cached_property(lambda self: torch.from_numpy(np.ascontiguousarray(self._arrays[name])))


class BatchDiagnostics(FilterDiagnostics):
    """``FilterDiagnostics`` of a batch step, kept as the float64/int64 NumPy arrays the step computed; each field
    becomes a tensor when first read, and the derived ones (intervention, residuals, slack) are computed then:
    right after the networks each NumPy or torch call costs several microseconds, and a caller that reads a
    few fields should not pay for all of them.

    Args:
        u_ref: ``(B, m)`` the reference as given (NaN/inf kept).
        u: ``(B, m)`` the applied action.
        status, solver: ``(B,)`` int64 ``FilterStatus`` and ``QPSolver`` codes.
        barrier: ``(B,)`` ``B(x_k)``, NaN where the frame was lost.
        constraint: ``(a (B, m), b (B,), r (B, m))``, the constraint rows, offsets and reference the QP saw
            (neutral zeros where the step was not finite): ``residual_before = a^T r - b``, ``residual_after =
            a^T u - b``.
        nonfinite: ``(B,)`` bool, residuals and slack are NaN there; ``None``: none.
        box: ``(low, high)``, ``(m,)`` each, the action box (for the intervention).
    """

    def __init__(
        self,
        *,
        u_ref: np.ndarray,
        u: np.ndarray,
        status: np.ndarray,
        solver: np.ndarray,
        barrier: np.ndarray,
        constraint: tuple[np.ndarray, np.ndarray, np.ndarray],
        nonfinite: np.ndarray | None,
        box: tuple[np.ndarray, np.ndarray],
        step_time_s: float,
        solve_time_s: float,
    ) -> None:
        self._arrays = {"u_ref": u_ref, "u": u, "status": status, "solver": solver, "barrier": barrier}
        self._constraint, self._nonfinite, self._box = constraint, nonfinite, box
        self.step_time_s, self.solve_time_s, self.n_admissible = step_time_s, solve_time_s, None

    u_ref = _from_array("u_ref")
    u = _from_array("u")
    status = _from_array("status")
    solver = _from_array("solver")
    barrier = _from_array("barrier")

    @cached_property
    def intervention(self) -> torch.Tensor:
        return torch.from_numpy(normalised_intervention(self._arrays["u"], self._arrays["u_ref"], *self._box))

    @cached_property
    def residual_before(self) -> torch.Tensor:
        a, b, r = self._constraint
        return torch.from_numpy(self._masked((a * r).sum(axis=1) - b))

    @cached_property
    def residual_after(self) -> torch.Tensor:
        a, b, _ = self._constraint
        return torch.from_numpy(self._masked((a * self._arrays["u"]).sum(axis=1) - b))

    @cached_property
    def slack(self) -> torch.Tensor:
        return torch.from_numpy(np.maximum(0.0, -self.residual_after.numpy()))

    def _masked(self, values: np.ndarray) -> np.ndarray:
        """``values`` with NaN where the step was not finite."""
        return values if self._nonfinite is None else np.where(self._nonfinite, np.nan, values)


def normalised_intervention(u: ArrayT, u_ref: ArrayT, low: ArrayT, high: ArrayT) -> ArrayT:
    """``(B,)`` ``||u - u_ref||^2`` with each dimension scaled so the box ``[low, high]`` maps to ``[-1, 1]``.

    Tensors or NumPy arrays (all of one kind).
    """
    half_range = 0.5 * (high - low)
    return (((u - u_ref) / half_range) ** 2).sum(-1)
