"""The iDBF-QP (CBF-QP) projection: the closest action to u_ref that keeps the barrier condition.

Data flow: the last numeric step of env -> dataset -> trainer -> checkpoint -> filter -> env. It gets
plain arrays (``a``, ``b`` from the barrier model, ``u_ref`` from the base policy) and returns actions;
it knows nothing of models, tensors, LeRobot or envs, and must not reach back into them.

Per env the problem is (``m`` action dims, env action units)::

    min_u ||(u - u_ref) / h||^2   s.t.   a^T u >= b,   low <= u <= high

with ``h = (high - low) / 2`` the box's half-widths: the distance is measured in the box's own units, so
actions in mixed units (radians and pixels, a throttle in [0, 1]) weigh alike. ``BarrierQP`` solves it in
those normalised units, ``v = (u - c) / h`` with ``c`` the box's centre (the box becomes ``[-1, 1]^m``),
and converts at the boundary; inputs and answers are in env units. For the box ``[-1, 1]^m`` (nav, driving,
push) the two coincide; road's throttle and brake in ``[0, 1]`` weigh 4x a unit of steering in ``[-1, 1]``, and
a dataset's own box (its actions' range) is normalised too. Tolerances and the slack below are in those
normalised units (half-widths of the box).

with ``a = dB/dx g(x)`` and ``b = -(dB/dx f(x) + gamma(B(x)))``. When no ``u`` in the box meets the
constraint, it is relaxed with a penalised slack, ``a^T u + s >= b, s >= 0``, cost ``+ rho s^2``
(``a`` normalised first); with ``rho = 1e6`` the answer is the least-violating action to about 1e-6.

Two solvers give the same answer (checked in tests/filters to 1e-6 on random instances):

- ``BarrierQP``: PIQP ``DenseSolver`` problems set up once and ``update``-d every step. For a batch it
  loops over the envs with one solver for the hard problem and one for the slack problem: PIQP's
  interior-point method has no warm start and the Hessian is constant, so a solver per env would only
  cost memory (``bench.benchmark_qp`` times both). Three exact answers come first, vectorised over the
  batch, and PIQP solves only the envs none settles (``QPSolver`` says which answered each env):
  an env whose ``clip(u_ref)`` already satisfies the constraint keeps it (KKT with a zero multiplier);
  a feasible env whose half-space projection ``u_ref + max(0, b - a^T u_ref) a / ||a||^2`` lies inside
  the box gets it (the optimum without the box is feasible for it, so KKT with zero box multipliers);
  else the coordinates that projection pushed out of the box are held on the faces they crossed and the
  others projected onto ``a^T u = b`` (``BarrierQP._on_faces``), kept where the result meets the constraint
  with equality (then ``u = clip(u_ref + lam a)`` with ``lam >= 0``: KKT again).
- ``project_halfspace_box``: the exact, vectorised closed form. With multiplier ``lam >= 0`` the optimum
  is ``u(lam) = clip(u_ref + lam a, low, high)``; ``a^T u(lam)`` is piecewise linear and nondecreasing
  in ``lam``, so the root of ``a^T u(lam) + lam / rho = b`` is found exactly between sorted breakpoints.

The QP only projects: the caller decides what to do with non-finite inputs or a state off the data
(``idbf_lr.filters.outcome.decide_fallback``) and hands it finite arrays; NaN/inf inputs and wrong
shapes raise ``ValueError``. A failed PIQP solve gives the closed-form answer and
``FilterStatus.SOLVER_FAILED`` where the constraint is feasible in the box; where it is not (PIQP gives up on
slack problems whose violation is about 100 action units or more), the closed form is the relaxed QP's
answer and the status stays ``RELAXED``, so ``on_infeasible="fallback"`` still applies.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from functools import cached_property
from typing import NamedTuple

import numpy as np
import piqp

from idbf_lr.filters.conversions import ordered_dot
from idbf_lr.filters.outcome import FilterStatus, QPSolver

_TINY_NORM = 1e-12  # ||a|| below this: the constraint does not depend on u
# Plain ints of the status codes (IntEnum attribute access costs microseconds in the per-step path).
_UNCHANGED = int(FilterStatus.UNCHANGED)
_PROJECTED = int(FilterStatus.PROJECTED)
_RELAXED = int(FilterStatus.RELAXED)
_CLAMPED = int(FilterStatus.CLAMPED)
_SOLVER_FAILED = int(FilterStatus.SOLVER_FAILED)
_NO_SOLVE, _HALF_SPACE = int(QPSolver.NONE), int(QPSolver.HALF_SPACE)
_PIQP, _BOX_CLOSED_FORM = int(QPSolver.PIQP), int(QPSolver.BOX_CLOSED_FORM)
_NOT_NEEDED, _BOX_FACES = int(QPSolver.NOT_NEEDED), int(QPSolver.BOX_FACES)
# How far a^T u may miss b (normalised units, relative to max(1, |b|)) for the box-faces step to call its
# answer exact: float64 rounding of a few terms, far below PIQP's tolerances.
FACE_TOLERANCE = 1e-12


@dataclass(frozen=True)
class QPConfig:
    """Settings of the projection.

    Attributes:
        backend: ``"piqp"`` (PIQP DenseSolver per env, the default) or ``"closed_form"``
            (``project_halfspace_box`` over the whole batch at once; faster for large batches).
        eps_abs: PIQP absolute tolerance on the primal and dual residuals (relative ones are 0). With
            the constraint row normalised to ``||a|| = 1`` this is in action units.
        eps_duality_gap: PIQP absolute and relative duality-gap tolerance. Where the constraint is
            only just active (``u_ref`` a hair outside it) the error in ``u`` grows like ``sqrt(gap)``,
            hence far below ``eps_abs`` (tests/filters/test_qp.py holds the answer to 1e-6 on random and
            near-degenerate instances).
        max_iter: PIQP iteration cap (a solve takes a few dozen at most).
        slack_penalty: ``rho`` of the slack cost ``rho s^2``, with ``s`` in action units (``a`` is
            normalised first). Only used when the constraint is infeasible inside the box.
    """

    backend: str = "piqp"  # "piqp" | "closed_form" (a str, so a saved SafetyFilteredConfig loads back)
    eps_abs: float = 1e-9
    eps_duality_gap: float = 1e-14
    max_iter: int = 100
    slack_penalty: float = 1e6

    def __post_init__(self) -> None:
        if self.backend not in ("piqp", "closed_form"):
            raise ValueError(f"QPConfig.backend must be 'piqp' or 'closed_form', got {self.backend!r}")
        if not (self.eps_abs > 0.0 and self.eps_duality_gap > 0.0):
            raise ValueError(
                f"QPConfig tolerances must be > 0, got eps_abs={self.eps_abs!r}, "
                f"eps_duality_gap={self.eps_duality_gap!r}"
            )
        if self.max_iter < 1:
            raise ValueError(f"QPConfig.max_iter must be >= 1, got {self.max_iter!r}")
        if not self.slack_penalty > 0.0:
            raise ValueError(f"QPConfig.slack_penalty must be > 0, got {self.slack_penalty!r}")


class QPResult:
    """Solution of a batch of ``N`` projections (float64 numpy arrays, env action units).

    Attributes:
        u: ``(N, m)`` filtered actions, inside the box.
        status: ``(N,)`` int64 ``FilterStatus`` codes: ``UNCHANGED``, ``CLAMPED`` (only the box acted),
            ``PROJECTED`` (the constraint acted), ``RELAXED`` or ``SOLVER_FAILED``.
        residual_before: ``(N,)`` ``a^T u_ref - b``: >= 0 when ``u_ref`` meets the barrier condition.
        residual_after: ``(N,)`` ``a^T u - b``; >= 0 up to solver tolerance unless relaxed.
        slack: ``(N,)`` ``max(0, -residual_after)``: how far the constraint is violated.
        solve_time_s: wall time of the whole ``solve`` call, seconds.
        n_solves: number of PIQP solves (0 for the closed form or when no env needed one).
        solver: ``(N,)`` int64 ``QPSolver`` codes, which step answered each env.

    The residuals and the slack are computed when first read (the filter computes its own, at the action it
    applies), ``residual_after`` at ``u`` as it is then: read them before writing into ``u``.
    """

    def __init__(
        self,
        u: np.ndarray,
        status: np.ndarray,
        solve_time_s: float,
        n_solves: int,
        solver: np.ndarray,
        constraint: tuple[np.ndarray, np.ndarray, np.ndarray],
    ) -> None:
        self.u, self.status, self.solver = u, status, solver
        self.solve_time_s, self.n_solves = solve_time_s, n_solves
        self._constraint = constraint  # (a, b, u_ref) as solved

    @cached_property
    def residual_before(self) -> np.ndarray:
        a, b, u_ref = self._constraint
        return (a * u_ref).sum(axis=1) - b

    @cached_property
    def residual_after(self) -> np.ndarray:
        a, b, _ = self._constraint
        return (a * self.u).sum(axis=1) - b

    @cached_property
    def slack(self) -> np.ndarray:
        return np.maximum(0.0, -self.residual_after)

    @property
    def relaxed(self) -> np.ndarray:
        """``(N,)`` bool: the constraint was infeasible in the box and was relaxed."""
        return self.status == FilterStatus.RELAXED


class OneProjection(NamedTuple):
    """``BarrierQP.solve_one``'s answer for one env, in Python floats: ``u`` (``m`` floats), the ``FilterStatus``
    code, the fields of ``QPResult`` for that env and the ``QPSolver`` code."""

    u: list[float]
    status: int
    residual_before: float
    residual_after: float
    slack: float
    n_solves: int
    solver: int


def _one_projection(
    u: list[float],
    status: int,
    u_ref: list[float],
    a: list[float],
    b: float,
    residual_after: float,
    n_solves: int,
    solver: int,
) -> OneProjection:
    """``OneProjection`` of one env's answer ``u``, with ``a^T u_ref - b`` and the slack at ``residual_after``."""
    return OneProjection(
        u=u,
        status=status,
        residual_before=ordered_dot(a, u_ref) - b,
        residual_after=residual_after,
        slack=max(0.0, -residual_after),
        n_solves=n_solves,
        solver=solver,
    )


class Projection(NamedTuple):
    """Closed-form solution: ``u (N, m)``, multiplier ``(N,)`` of ``a^T u + s >= b`` for the cost
    ``1/2 ||u - u_ref||^2 + rho/2 s^2`` (``inf`` when infeasible and ``rho = inf``), slack ``(N,)``."""

    u: np.ndarray
    multiplier: np.ndarray
    slack: np.ndarray


def project_halfspace_box(
    u_ref: np.ndarray,
    a: np.ndarray,
    b: np.ndarray,
    low: np.ndarray,
    high: np.ndarray,
    slack_penalty: float = np.inf,
) -> Projection:
    """Exact vectorised solution of ``min ||u - u_ref||^2 + rho s^2 s.t. a^T u + s >= b, s >= 0, u in box``.

    With ``slack_penalty = inf`` (no slack) an infeasible instance returns the limit ``rho -> inf``: the
    box corner that maximises ``a^T u`` (``clip(u_ref)`` in dims where ``a_i = 0``), with ``slack > 0``.
    Inputs must be finite; ``a`` is used as given (not normalised).

    Args:
        u_ref: ``(N, m)`` reference actions.
        a: ``(N, m)`` constraint rows.
        b: ``(N,)`` constraint offsets.
        low, high: ``(m,)`` or ``(N, m)`` box bounds, ``low <= high``.
        slack_penalty: ``rho`` > 0, or ``inf`` for the hard constraint.

    Returns:
        ``Projection(u (N, m), multiplier (N,), slack (N,))``.
    """
    r = np.asarray(u_ref, dtype=np.float64)
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    low = np.broadcast_to(np.asarray(low, dtype=np.float64), r.shape)
    high = np.broadcast_to(np.asarray(high, dtype=np.float64), r.shape)
    inv_rho = 0.0 if np.isinf(slack_penalty) else 1.0 / slack_penalty
    n = r.shape[0]

    # Breakpoints of u_i(lam) = clip(r_i + lam a_i): where r_i + lam a_i crosses low_i or high_i.
    with np.errstate(divide="ignore", invalid="ignore"):
        crossings = np.concatenate([(low - r) / a, (high - r) / a], axis=1)
    crossings = np.where(np.isfinite(crossings) & (crossings > 0.0), crossings, 0.0)
    lams = np.sort(np.concatenate([np.zeros((n, 1)), crossings], axis=1), axis=1)  # (N, 2m+1)
    u_at = np.clip(r[:, None, :] + lams[:, :, None] * a[:, None, :], low[:, None, :], high[:, None, :])
    phi = np.einsum("nkm,nm->nk", u_at, a) + lams * inv_rho  # nondecreasing in lam

    reached = phi >= b[:, None]
    k = np.argmax(reached, axis=1)  # first breakpoint where phi >= b
    rows = np.arange(n)
    lam = np.zeros(n)
    inside = reached.any(axis=1) & (k > 0)
    k_in = k[inside]
    lam_lo, lam_hi = lams[inside, k_in - 1], lams[inside, k_in]
    phi_lo, phi_hi = phi[inside, k_in - 1], phi[inside, k_in]
    lam[inside] = lam_lo + (b[inside] - phi_lo) * (lam_hi - lam_lo) / (phi_hi - phi_lo)
    beyond = ~reached.any(axis=1)  # past the last breakpoint every a_i != 0 is saturated
    lam[beyond] = lams[beyond, -1] + (b[beyond] - phi[rows, -1][beyond]) * slack_penalty

    with np.errstate(invalid="ignore"):  # lam = inf times a_i = 0
        u = np.clip(r + lam[:, None] * a, low, high)
    if np.isinf(slack_penalty) and beyond.any():
        corner = np.where(a > 0.0, high, np.where(a < 0.0, low, np.clip(r, low, high)))
        u[beyond] = corner[beyond]
    slack = np.maximum(0.0, b - np.einsum("nm,nm->n", u, a))
    return Projection(u=u, multiplier=lam, slack=slack)


class PiqpProblem:
    """One PIQP DenseSolver for one env's problem (``BarrierQP`` holds two; the QP bench times one), in the shifted variable ``d = u - u_ref``.

    ``min 1/2 ||d||^2 (+ rho/2 s^2)  s.t.  a^T d (+ s) >= b - a^T u_ref,  low - u_ref <= d <= high - u_ref``.
    Shifting keeps the objective at ``1/2 ||u - u_ref||^2`` (PIQP would otherwise drop the constant
    ``1/2 ||u_ref||^2``), so the duality-gap tolerance is relative to the distance that matters. Set up
    once with placeholder data; ``solve`` overwrites ``G``, ``h_l`` and the box in place and calls
    ``update`` (Hessian and cost vector never change). Matrices are F-contiguous float64, as PIQP wants.
    """

    def __init__(self, low: np.ndarray, high: np.ndarray, config: QPConfig, with_slack: bool) -> None:
        m = low.shape[0]
        n = m + int(with_slack)
        self._m, self._low_list, self._high_list = m, low.tolist(), high.tolist()
        hessian = np.eye(n)
        if with_slack:
            hessian[m, m] = config.slack_penalty
        self._g = np.asfortranarray(np.full((1, n), 1.0))
        self._h_l = np.array([-1.0])
        self._x_l = np.concatenate([low, [0.0]]) if with_slack else low.copy()
        self._x_u = np.concatenate([high, [np.inf]]) if with_slack else high.copy()

        self._solver = piqp.DenseSolver()
        settings = self._solver.settings
        settings.eps_abs = config.eps_abs
        settings.eps_rel = 0.0
        settings.eps_duality_gap_abs = config.eps_duality_gap
        settings.eps_duality_gap_rel = config.eps_duality_gap
        settings.max_iter = config.max_iter
        settings.preconditioner_iter = 0  # rows are normalised already; saves a few microseconds
        settings.compute_timings = False
        settings.verbose = False
        self._solver.setup(
            np.asfortranarray(hessian),
            np.zeros(n),
            None,
            None,
            self._g,
            self._h_l,
            np.array([np.inf]),
            self._x_l,
            self._x_u,
        )

    def solve(
        self, u_ref: np.ndarray | list[float], a: np.ndarray | list[float], b: float
    ) -> list[float] | None:
        """Optimal u (m floats) for one env, or None when PIQP does not report PIQP_SOLVED."""
        u_ref, a = [float(v) for v in u_ref], [float(v) for v in a]
        g, x_l, x_u, low, high = self._g, self._x_l, self._x_u, self._low_list, self._high_list
        shift = 0.0
        for i in range(self._m):  # element writes into the set-up arrays: no temporaries
            g[0, i] = a[i]
            x_l[i] = low[i] - u_ref[i]
            x_u[i] = high[i] - u_ref[i]
            shift += a[i] * u_ref[i]
        self._h_l[0] = b - shift
        self._solver.update(G=g, h_l=self._h_l, x_l=x_l, x_u=x_u)
        if self._solver.solve() != piqp.Status.PIQP_SOLVED:
            return None
        return [r + d for r, d in zip(u_ref, self._solver.result.x[: self._m].tolist(), strict=True)]


class BarrierQP:
    """Batched iDBF-QP projection onto ``{u in [low, high] : a^T u >= b}`` (see the module docstring).

    Args:
        low, high: ``(m,)`` action box in env action units, finite, ``low < high``.
        config: solver settings.

    Example::

        qp = BarrierQP(low=[-1, -1], high=[1, 1])
        res = qp.solve(u_ref, a, b)  # (N, m), (N, m), (N,) -> QPResult; res.u is (N, m)
    """

    def __init__(self, low: np.ndarray, high: np.ndarray, config: QPConfig | None = None) -> None:
        self.low = np.asarray(low, dtype=np.float64).reshape(-1)
        self.high = np.asarray(high, dtype=np.float64).reshape(-1)
        if self.low.shape != self.high.shape or self.low.size == 0:
            raise ValueError(
                f"action box bounds must have equal shape (m,), got {self.low.shape}, {self.high.shape}"
            )
        if not (
            np.all(np.isfinite(self.low)) and np.all(np.isfinite(self.high)) and np.all(self.low < self.high)
        ):
            raise ValueError(f"action box needs finite low < high, got low={self.low}, high={self.high}")
        self.config = config or QPConfig()
        self.action_dim = self.low.shape[0]
        self.center, self.half_width = (self.high + self.low) / 2.0, (self.high - self.low) / 2.0
        unit_box = bool(np.all(self.low == -1.0) and np.all(self.high == 1.0))
        # Any other box: the same problem in normalised units, v = (u - center) / half_width in [-1, 1]^m.
        self._normalised = (
            None if unit_box else BarrierQP(-np.ones(self.action_dim), np.ones(self.action_dim), config)
        )
        self._center_list, self._half_list = self.center.tolist(), self.half_width.tolist()
        self._low_list, self._high_list = self.low.tolist(), self.high.tolist()
        if self.config.backend == "piqp":
            self._hard = PiqpProblem(self.low, self.high, self.config, with_slack=False)
            self._soft = PiqpProblem(self.low, self.high, self.config, with_slack=True)

    def solve(
        self,
        u_ref: np.ndarray,
        a: np.ndarray,
        b: np.ndarray,
        checked: bool = False,
        unused: np.ndarray | None = None,
        relax: np.ndarray | bool | None = None,
    ) -> QPResult:
        """Project a batch of reference actions.

        Args:
            u_ref: ``(N, m)`` base-policy actions, env action units, finite.
            a: ``(N, m)`` constraint rows ``dB/dx g(x)``, finite.
            b: ``(N,)`` constraint offsets ``-(dB/dx f(x) + gamma(B(x)))``, finite.
            checked: the caller guarantees float64 arrays of these shapes, all finite (the filter
                does); skips the checks, which cost about a third of a one-env solve.
            unused: ``(N,)`` bool, envs whose answer the caller will not apply (it falls back there): not
                projected (``u = clip(u_ref)``, ``QPSolver.NOT_NEEDED`` where that violates the constraint,
                whose status stays ``PROJECTED``). ``None``: none.
            relax: ``(N,)`` bool, envs whose relaxed answer the caller applies if infeasible; an infeasible
                env outside it is ``RELAXED`` but not solved (``u = clip(u_ref)``, ``NOT_NEEDED``).
                ``None`` or ``True``: every env; ``False``: none.

        Returns:
            ``QPResult`` with ``u`` ``(N, m)`` float64.
        """
        start = time.perf_counter()
        if not checked:
            u_ref, a, b = self._check_inputs(u_ref, a, b)
        relax = None if relax is True else relax
        if self._normalised is not None and not (u_ref.shape[0] == 1 and self.action_dim < 8):
            return self._solve_normalised(u_ref, a, b, start, unused, relax)
        if u_ref.shape[0] == 1 and self.action_dim < 8:
            one_unused = unused is not None and bool(unused[0])
            one_relax = relax is None or (relax is not False and bool(relax[0]))
            return self._solve_one(u_ref, a, b, start, one_unused, one_relax)
        # Exact shortcut: if clip(u_ref) meets the constraint it is the optimum (zero multiplier).
        u = np.minimum(np.maximum(u_ref, self.low), self.high)
        at_clip = (a * u).sum(axis=1)
        admissible = at_clip >= b
        status = np.where(admissible, np.where((u == u_ref).all(axis=1), _UNCHANGED, _CLAMPED), _PROJECTED)
        solver = np.zeros(u.shape[0], dtype=np.int64)  # QPSolver.NONE
        violated = ~admissible
        if unused is not None and unused.any():
            solver[violated & unused] = _NOT_NEEDED
            violated &= ~unused
        active = np.flatnonzero(violated)
        n_solves = self._project(u_ref, a, b, active, u, status, solver, relax) if active.size else 0

        return QPResult(u, status, time.perf_counter() - start, n_solves, solver, (a, b, u_ref))

    def _solve_normalised(
        self,
        u_ref: np.ndarray,
        a: np.ndarray,
        b: np.ndarray,
        start: float,
        unused: np.ndarray | None,
        relax: np.ndarray | bool | None,
    ) -> QPResult:
        """``solve`` of a box other than ``[-1, 1]^m``. Whether ``clip(u_ref)`` meets the constraint is decided
        in env units (so ``UNCHANGED`` envs keep ``u_ref`` and ``CLAMPED`` ones ``clip(u_ref)`` exactly); the
        others are the unit-box problem in ``v = (u - c) / h`` (``a_v = a h``, ``b_v = b - a^T c``), mapped
        back."""
        u = np.minimum(np.maximum(u_ref, self.low), self.high)
        admissible = (a * u).sum(axis=1) >= b
        status = np.where(admissible, np.where((u == u_ref).all(axis=1), _UNCHANGED, _CLAMPED), _PROJECTED)
        solver = np.zeros(u.shape[0], dtype=np.int64)  # QPSolver.NONE
        n_solves = 0
        rows = np.flatnonzero(~admissible)
        if rows.size:
            c, h, a_rows = self.center, self.half_width, a[rows]
            inner = self._normalised.solve(
                (u_ref[rows] - c) / h,
                a_rows * h,
                b[rows] - (a_rows * c).sum(axis=1),
                checked=True,
                unused=None if unused is None else unused[rows],
                relax=relax if relax is None or relax is False else relax[rows],
            )
            u[rows] = np.clip(c + h * inner.u, self.low, self.high)
            # rounding in v may find clip(v_ref) admissible where it is not in env units: still PROJECTED
            status[rows] = np.where(np.isin(inner.status, (_UNCHANGED, _CLAMPED)), _PROJECTED, inner.status)
            solver[rows], n_solves = inner.solver, inner.n_solves
        return QPResult(u, status, time.perf_counter() - start, n_solves, solver, (a, b, u_ref))

    def _project(
        self,
        u_ref: np.ndarray,
        a: np.ndarray,
        b: np.ndarray,
        active: np.ndarray,
        u: np.ndarray,
        status: np.ndarray,
        solver: np.ndarray,
        relax: np.ndarray | bool | None,
    ) -> int:
        """Answer the envs ``active`` (int indices) whose ``clip(u_ref)`` violates the constraint, in place in
        ``u (N, m)``, ``status (N,)`` and ``solver (N,)``: the half-space projection where it lies in the box,
        the backend for the others, nothing for an infeasible env outside ``relax``. Returns the number of
        PIQP solves."""
        a_active = a[active]
        squared_norm = (a_active * a_active).sum(axis=1)
        degenerate = squared_norm <= _TINY_NORM**2  # 0 >= b > 0: nothing u can do, keep clip(u_ref)
        if degenerate.any():
            status[active[degenerate]] = _RELAXED
            keep = ~degenerate
            active, a_active, squared_norm = active[keep], a_active[keep], squared_norm[keep]
        b_active, r = b[active], u_ref[active]
        # The half-space projection; inside the box it is the answer (and proves the row feasible).
        lam = np.maximum((b_active - (a_active * r).sum(axis=1)) / squared_norm, 0.0)
        half_space = r + lam[:, None] * a_active
        inside = ((half_space >= self.low) & (half_space <= self.high)).all(axis=1)
        if inside.all():
            u[active] = half_space
            solver[active] = _HALF_SPACE
            return 0
        if inside.any():
            u[active[inside]] = half_space[inside]
            solver[active[inside]] = _HALF_SPACE
            rest = ~inside
            active, a_active, b_active, r, squared_norm, half_space = (
                active[rest],
                a_active[rest],
                b_active[rest],
                r[rest],
                squared_norm[rest],
                half_space[rest],
            )
        # The others, normalised: ||a|| = 1 makes tolerances and rho action units.
        norm = np.sqrt(squared_norm)
        a_n, b_n = a_active / norm[:, None], b_active / norm
        feasible = (
            np.where(a_n > 0.0, a_n * self.high, a_n * self.low).sum(axis=1) >= b_n
        )  # max_box a^T u >= b
        if not feasible.all():
            status[active[~feasible]] = _RELAXED
            if relax is not None:
                unrelaxed = ~feasible if relax is False else ~feasible & ~relax[active]
                solver[active[unrelaxed]] = _NOT_NEEDED
                keep = ~unrelaxed
                active, r, a_n, b_n, feasible = active[keep], r[keep], a_n[keep], b_n[keep], feasible[keep]
                half_space = half_space[keep]
                if not active.size:
                    return 0
        # A feasible row's optimum with the box faces the half-space projection crossed held, where exact.
        faces, on_faces = self._on_faces(r, a_n, b_n, half_space, feasible)
        if on_faces.any():
            u[active[on_faces]] = faces[on_faces]
            solver[active[on_faces]] = _BOX_FACES
            if on_faces.all():
                return 0
            rest = ~on_faces
            active, r, a_n, b_n, feasible = active[rest], r[rest], a_n[rest], b_n[rest], feasible[rest]
        rho = np.where(feasible, np.inf, self.config.slack_penalty)
        if self.config.backend == "closed_form":
            u[active] = self._closed_form(r, a_n, b_n, rho)
            solver[active] = _BOX_CLOSED_FORM
            return 0
        return self._piqp_rows(active, r, a_n, b_n, feasible, rho, u, status, solver)

    def _on_faces(
        self, r: np.ndarray, a_n: np.ndarray, b_n: np.ndarray, half_space: np.ndarray, feasible: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """The exact answer where one more closed-form step settles a row whose half-space projection left the
        box: ``(u (k, m), settled (k,))`` for normalised rows ``a_n``, ``b_n``, ``u_ref = r`` and their half-space
        projections ``half_space`` (each ``(k, m)``/``(k,)``).

        The coordinates the half-space projection pushed out of the box are held on the faces they crossed
        and the others projected onto ``a^T u = b``: ``lam = (b - sum_held a_i face_i - sum_free a_i r_i) /
        sum_free a_i^2``. Where ``lam >= 0`` and ``u = clip(r + lam a)`` meets ``a^T u = b`` (to
        ``FACE_TOLERANCE``), ``u`` satisfies the KKT conditions (stationarity with the box's multipliers,
        ``lam >= 0``, the constraint active), so it is the optimum; elsewhere the held set was wrong and the
        backend answers."""
        low, high = self.low, self.high
        held = (half_space < low) | (half_space > high)
        face = np.minimum(np.maximum(half_space, low), high)
        free_a = np.where(held, 0.0, a_n)
        free_norm = (free_a * free_a).sum(axis=1)
        fixed = np.where(held, a_n * face, a_n * r).sum(axis=1)
        usable = feasible & (free_norm > _TINY_NORM**2)
        lam = (b_n - fixed) / np.where(usable, free_norm, 1.0)
        u = np.minimum(np.maximum(r + lam[:, None] * a_n, low), high)
        error = (a_n * u).sum(axis=1) - b_n
        settled = usable & (lam >= 0.0) & (np.abs(error) <= FACE_TOLERANCE * np.maximum(1.0, np.abs(b_n)))
        return u, settled

    def _piqp_rows(
        self,
        active: np.ndarray,
        r: np.ndarray,
        a_n: np.ndarray,
        b_n: np.ndarray,
        feasible: np.ndarray,
        rho: np.ndarray,
        u: np.ndarray,
        status: np.ndarray,
        solver: np.ndarray,
    ) -> int:
        """PIQP for the envs ``active`` (normalised rows ``a_n``, ``b_n``), in place as ``_project``; a failed
        solve gets the closed form (``SOLVER_FAILED`` where the row is feasible). Returns the solves."""
        # Python floats in the loop: per env, NumPy indexing costs more than PIQP's solve.
        rows = zip(active.tolist(), r.tolist(), a_n.tolist(), b_n.tolist(), feasible.tolist(), strict=True)
        low_list, high_list = self._low_list, self._high_list
        solver[active] = _PIQP
        for j, (env, r_env, a_env, b_env, feasible_env) in enumerate(rows):
            x = (self._hard if feasible_env else self._soft).solve(r_env, a_env, b_env)
            if x is None:
                sl = slice(j, j + 1)
                x = self._closed_form(r[sl], a_n[sl], b_n[sl], rho[sl])[0].tolist()
                solver[env] = _BOX_CLOSED_FORM
                if feasible_env:  # infeasible: the closed form is the relaxed QP's answer (RELAXED)
                    status[env] = _SOLVER_FAILED
            u[env] = [min(max(v, lo), hi) for v, lo, hi in zip(x, low_list, high_list, strict=True)]
        return len(active)

    def _solve_one(
        self, u_ref: np.ndarray, a: np.ndarray, b: np.ndarray, start: float, unused: bool, relax: bool
    ) -> QPResult:
        """``solve`` for one env through ``solve_one``, as a ``QPResult``."""
        one = self.solve_one(u_ref[0].tolist(), a[0].tolist(), float(b[0]), unused, relax)
        status, solver = np.array([one.status], dtype=np.int64), np.array([one.solver], dtype=np.int64)
        result = QPResult(
            np.array([one.u]), status, time.perf_counter() - start, one.n_solves, solver, (a, b, u_ref)
        )
        result.residual_before = np.array([one.residual_before])  # solve_one has them, in floats
        result.residual_after = np.array([one.residual_after])
        result.slack = np.array([one.slack])
        return result

    def solve_one(
        self, u_ref: list[float], a: list[float], b: float, unused: bool = False, relax: bool = True
    ) -> OneProjection:
        """One env's projection in Python floats: ``u_ref``, ``a`` (``m`` floats each, finite), ``b``, and
        ``solve``'s ``unused`` and ``relax`` for this env; the same steps in the same order as the batched
        path of ``solve``, so the same float64 numbers (tests/filters/test_qp.py compares every field), in a
        fraction of its time. NumPy sums fewer than 8 terms in order, hence only for ``m < 8`` (``solve``
        checks; callers of this one must)."""
        if self._normalised is not None:
            return self._solve_one_normalised(u_ref, a, b, unused, relax)
        r, row, offset = u_ref, a, b
        low, high = self._low_list, self._high_list
        u = [min(max(v, lo), hi) for v, lo, hi in zip(r, low, high, strict=True)]
        at_clip = ordered_dot(row, u)
        n_solves, solver = 0, _NO_SOLVE
        if at_clip >= offset:
            status = _UNCHANGED if u == r else _CLAMPED
            residual_after = at_clip - offset
        elif unused:
            status, solver = _PROJECTED, _NOT_NEEDED
            residual_after = at_clip - offset
        else:
            squared_norm = ordered_dot(row, row)
            if squared_norm <= _TINY_NORM**2:  # 0 >= b > 0: nothing u can do, keep clip(u_ref)
                status = _RELAXED
            else:
                u, status, solver, n_solves = self._active_one(r, row, offset, squared_norm, u, relax)
            residual_after = ordered_dot(row, u) - offset
        return _one_projection(u, status, r, row, offset, residual_after, n_solves, solver)

    def _solve_one_normalised(
        self, u_ref: list[float], a: list[float], b: float, unused: bool, relax: bool
    ) -> OneProjection:
        """``solve_one`` of a box other than ``[-1, 1]^m``, the same steps as ``_solve_normalised``."""
        low, high = self._low_list, self._high_list
        u = [min(max(v, lo), hi) for v, lo, hi in zip(u_ref, low, high, strict=True)]
        at_clip = ordered_dot(a, u)
        n_solves, solver = 0, _NO_SOLVE
        if at_clip >= b:
            status = _UNCHANGED if u == u_ref else _CLAMPED
        else:
            c, h = self._center_list, self._half_list
            one = self._normalised.solve_one(
                [(v - ci) / hi for v, ci, hi in zip(u_ref, c, h, strict=True)],
                [ai * hi for ai, hi in zip(a, h, strict=True)],
                b - ordered_dot(a, c),
                unused,
                relax,
            )
            u = [
                min(max(ci + hi * v, lo), up)
                for v, ci, hi, lo, up in zip(one.u, c, h, low, high, strict=True)
            ]
            status = _PROJECTED if one.status in (_UNCHANGED, _CLAMPED) else one.status
            n_solves, solver = one.n_solves, one.solver
        return _one_projection(u, status, u_ref, a, b, ordered_dot(a, u) - b, n_solves, solver)

    def _active_one(
        self, r: list[float], a: list[float], b: float, squared_norm: float, clipped: list[float], relax: bool
    ) -> tuple[list[float], int, int, int]:
        """``_project`` for one env whose ``clipped = clip(u_ref)`` violates ``a^T u >= b``: ``(u, status,
        QPSolver code, PIQP solves)``, the same float64 steps in the same order."""
        low, high = self._low_list, self._high_list
        lam = max((b - ordered_dot(a, r)) / squared_norm, 0.0)
        half_space = [ri + lam * ai for ri, ai in zip(r, a, strict=True)]
        if all(lo <= v <= hi for v, lo, hi in zip(half_space, low, high, strict=True)):
            return half_space, _PROJECTED, _HALF_SPACE, 0
        norm = math.sqrt(squared_norm)
        a_n, b_n = [v / norm for v in a], b / norm
        best_box = ordered_dot(a_n, [hi if v > 0.0 else lo for v, lo, hi in zip(a_n, low, high, strict=True)])
        feasible = best_box >= b_n
        if not feasible and not relax:  # infeasible, and the caller falls back: no relaxed answer
            return clipped, _RELAXED, _NOT_NEEDED, 0
        if feasible:
            faces = self._on_faces_one(r, a_n, b_n, half_space)
            if faces is not None:
                return faces, _PROJECTED, _BOX_FACES, 0
        if self.config.backend == "closed_form":
            return (
                self._closed_one(r, a_n, b_n, feasible),
                _PROJECTED if feasible else _RELAXED,
                _BOX_CLOSED_FORM,
                0,
            )
        x = (self._hard if feasible else self._soft).solve(r, a_n, b_n)
        status, solver = (_PROJECTED if feasible else _RELAXED), _PIQP
        if x is None:
            x, solver = self._closed_one(r, a_n, b_n, feasible), _BOX_CLOSED_FORM
            status = (
                _SOLVER_FAILED if feasible else _RELAXED
            )  # infeasible: the closed form is the relaxed answer
        return [min(max(v, lo), hi) for v, lo, hi in zip(x, low, high, strict=True)], status, solver, 1

    def _on_faces_one(
        self, r: list[float], a_n: list[float], b_n: float, half_space: list[float]
    ) -> list[float] | None:
        """``_on_faces`` for one feasible row in Python floats, the same float64 steps in the same order:
        the answer, or ``None`` where the step does not settle the row."""
        low, high = self._low_list, self._high_list
        held = [v < lo or v > hi for v, lo, hi in zip(half_space, low, high, strict=True)]
        face = [min(max(v, lo), hi) for v, lo, hi in zip(half_space, low, high, strict=True)]
        free_a = [0.0 if h else ai for h, ai in zip(held, a_n, strict=True)]
        free_norm = ordered_dot(free_a, free_a)
        fixed = 0.0
        for h, ai, fi, ri in zip(held, a_n, face, r, strict=True):
            fixed += ai * fi if h else ai * ri
        if not free_norm > _TINY_NORM**2:
            return None
        lam = (b_n - fixed) / free_norm
        u = [min(max(ri + lam * ai, lo), hi) for ri, ai, lo, hi in zip(r, a_n, low, high, strict=True)]
        error = ordered_dot(a_n, u) - b_n
        if lam >= 0.0 and abs(error) <= FACE_TOLERANCE * max(1.0, abs(b_n)):
            return u
        return None

    def _closed_one(self, r: list[float], a_n: list[float], b_n: float, feasible: bool) -> list[float]:
        """The closed-form answer of one normalised row, as floats."""
        rho = np.array([np.inf if feasible else self.config.slack_penalty])
        return self._closed_form(np.array([r]), np.array([a_n]), np.array([b_n]), rho)[0].tolist()

    def _closed_form(self, r: np.ndarray, a: np.ndarray, b: np.ndarray, rho: np.ndarray) -> np.ndarray:
        """Closed-form answers for rows with hard (``rho = inf``) or slack (finite ``rho``) constraints."""
        u = np.empty_like(r)
        hard = np.isinf(rho)
        if hard.any():
            u[hard] = project_halfspace_box(r[hard], a[hard], b[hard], self.low, self.high).u
        if (~hard).any():
            soft = ~hard
            u[soft] = project_halfspace_box(
                r[soft], a[soft], b[soft], self.low, self.high, self.config.slack_penalty
            ).u
        return u

    def _check_inputs(
        self, u_ref: np.ndarray, a: np.ndarray, b: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        u_ref = np.asarray(u_ref, dtype=np.float64)
        a = np.asarray(a, dtype=np.float64)
        b = np.asarray(b, dtype=np.float64).reshape(-1)
        m = self.action_dim
        if u_ref.ndim != 2 or u_ref.shape[1] != m:
            raise ValueError(f"u_ref must have shape (N, {m}), got {u_ref.shape}")
        if a.shape != u_ref.shape:
            raise ValueError(f"a must have the shape of u_ref {u_ref.shape}, got {a.shape}")
        if b.shape != (u_ref.shape[0],):
            raise ValueError(f"b must have shape ({u_ref.shape[0]},), got {b.shape}")
        if not (np.isfinite(u_ref).all() and np.isfinite(a).all() and np.isfinite(b).all()):
            raise ValueError("BarrierQP.solve needs finite u_ref, a and b (the filter decides the fallback)")
        return u_ref, a, b
