"""The QP when PIQP fails (its solver's solve() reports a non-solved status): SOLVER_FAILED and the exact
closed-form projection on a feasible problem, RELAXED and the relaxed answer on an infeasible one, in the
batched and the one-env path and through the iDBF filter; and the closed form of one half-space inside the
box against BarrierQP's answer on random problems."""

from __future__ import annotations

import numpy as np
import piqp
import pytest
import torch
from analytic_models import DiscBarrierModel, position_image

import idbf_lr.filters.qp as qp_module
from idbf_lr.filters.barrier_filter import IDBFQPFilter
from idbf_lr.filters.outcome import FilterStatus, QPSolver
from idbf_lr.filters.qp import BarrierQP, QPConfig, project_halfspace_box

_REAL_DENSE_SOLVER = piqp.DenseSolver


class FailingSolver:
    """A real ``piqp.DenseSolver`` whose ``solve()`` runs and then reports ``status`` instead of its own."""

    solves = 0

    def __init__(self, status: piqp.Status = piqp.Status.PIQP_MAX_ITER_REACHED) -> None:
        self._solver = _REAL_DENSE_SOLVER()
        self._status = status

    def __getattr__(self, name: str) -> object:
        return getattr(self._solver, name)

    def solve(self) -> piqp.Status:
        type(self).solves += 1
        self._solver.solve()
        return self._status


@pytest.fixture
def failing_piqp(monkeypatch) -> type[FailingSolver]:
    """PIQP's DenseSolver, as the QP module builds it, fails every solve (for QPs built after this)."""
    monkeypatch.setattr(FailingSolver, "solves", 0)
    monkeypatch.setattr(qp_module.piqp, "DenseSolver", FailingSolver)
    return FailingSolver


LOW, HIGH = np.array([-1.0, -1.0]), np.array([1.0, 1.0])


def _halfspace_projection(
    u_ref: np.ndarray, a: np.ndarray, b: np.ndarray, half_width: np.ndarray | None = None
) -> np.ndarray:
    """``u_ref + max(0, b - a.u_ref) / |h a|^2 h^2 a``, row by row: the projection in units of a box of
    half-widths ``h`` (``None``: 1, the plain Euclidean projection)."""
    h2 = np.ones(a.shape[-1]) if half_width is None else np.asarray(half_width) ** 2
    step = np.maximum(0.0, b - (a * u_ref).sum(-1)) / (h2 * a**2).sum(-1)
    return u_ref + step[:, None] * h2 * a


@pytest.mark.parametrize("n_envs", [1, 3], ids=["one_env_path", "batched_path"])
def test_a_failed_solve_of_a_feasible_qp_is_solver_failed_with_the_exact_projection(
    failing_piqp, n_envs: int
):
    qp = BarrierQP(LOW, HIGH)
    # feasible and active: u_ref violates a.u >= b; both coordinates of the half-space projections of rows 0
    # and 1 leave the box (PIQP is asked, and fails), that of row 2 is inside it (the closed form answers,
    # PIQP is not asked)
    u_ref = np.array([[-3.0, 0.5], [0.5, -3.0], [0.0, 0.0]])[:n_envs]
    a = np.array([[1.0, 1.0], [1.0, 1.0], [1.0, 1.0]])[:n_envs]
    b = np.array([0.0, 0.0, 1.8])[:n_envs]
    result = qp.solve(u_ref, a, b)

    asked = min(n_envs, 2)
    assert failing_piqp.solves == asked and result.n_solves == asked  # PIQP was asked, and failed
    statuses = [FilterStatus.SOLVER_FAILED] * 2 + [FilterStatus.PROJECTED]
    assert result.status.tolist() == statuses[:n_envs]
    solvers = [QPSolver.BOX_CLOSED_FORM] * 2 + [QPSolver.HALF_SPACE]
    assert result.solver.tolist() == solvers[:n_envs]
    expected = project_halfspace_box(u_ref, a, b, LOW, HIGH).u
    np.testing.assert_allclose(result.u, expected, rtol=0, atol=1e-12)
    np.testing.assert_allclose(expected, [[-1.0, 1.0], [1.0, -1.0], [0.9, 0.9]][:n_envs], atol=1e-12)
    assert (result.residual_after >= -1e-12).all() and (result.slack <= 1e-12).all()
    assert ((result.u >= LOW) & (result.u <= HIGH)).all()


@pytest.mark.parametrize("n_envs", [1, 2], ids=["one_env_path", "batched_path"])
def test_a_failed_solve_of_an_infeasible_qp_stays_relaxed_with_the_relaxed_answer(failing_piqp, n_envs: int):
    config = QPConfig()
    qp = BarrierQP(LOW, HIGH, config)
    u_ref = np.array([[0.0, 0.0], [0.5, -0.5]])[:n_envs]
    a = np.array([[1.0, 1.0], [0.0, -1.0]])[:n_envs]
    b = np.array([3.0, 1.5])[:n_envs]  # the box reaches a.u = 2 and 1 at most
    result = qp.solve(u_ref, a, b)

    assert failing_piqp.solves == n_envs
    assert result.status.tolist() == [FilterStatus.RELAXED] * n_envs  # so on_infeasible="fallback" applies
    norm = np.linalg.norm(a, axis=1)
    relaxed = project_halfspace_box(u_ref, a / norm[:, None], b / norm, LOW, HIGH, config.slack_penalty).u
    np.testing.assert_allclose(result.u, relaxed, rtol=0, atol=1e-12)
    np.testing.assert_allclose(result.u, [[1.0, 1.0], [0.5, -1.0]][:n_envs], atol=1e-5)
    np.testing.assert_allclose(result.slack, [1.0, 0.5][:n_envs], atol=1e-5)  # b - max over the box of a.u


@pytest.mark.parametrize("n_envs", [1, 2], ids=["one_env_path", "batched_path"])
def test_the_filter_reports_solver_failed_and_applies_the_closed_form_action(failing_piqp, n_envs: int):
    flt = IDBFQPFilter(DiscBarrierModel(), [-1.0, -1.0], [1.0, 1.0])
    # env 0: the half-space projection of u_ref leaves the box, and holding the faces it crossed does not
    # settle it (PIQP is asked, and fails); env 1: it lies inside (the closed form answers, PIQP is not asked)
    positions = torch.tensor([[0.6, 0.6], [0.0, -0.95]], dtype=torch.float64)[:n_envs]
    u_ref = torch.tensor([[2.0, 6.0], [0.2, -1.5]], dtype=torch.float64)[:n_envs]
    u, diagnostics = flt.filter({"observation.image": position_image(positions)}, u_ref)

    assert failing_piqp.solves == 1
    assert diagnostics.status.tolist() == [FilterStatus.SOLVER_FAILED, FilterStatus.PROJECTED][:n_envs]
    assert diagnostics.solver.tolist() == [QPSolver.BOX_CLOSED_FORM, QPSolver.HALF_SPACE][:n_envs]
    x = 4.0 * position_image(positions)[:, 0, 0, :2].double() - 2.0  # the position as the image stores it
    a, b = -2.0 * x, -(1.0 - (x**2).sum(-1))  # DiscBarrierModel's constraint
    exact = project_halfspace_box(u_ref.numpy(), a.numpy(), b.numpy(), [-1.0, -1.0], [1.0, 1.0]).u
    torch.testing.assert_close(u, torch.from_numpy(exact), atol=1e-7, rtol=0)  # not u_ref, not a fallback
    assert (diagnostics.residual_after >= -1e-7).all()


def test_a_half_space_projection_inside_the_box_is_barrier_qps_answer_on_random_problems():
    rng = np.random.default_rng(7)
    inside = 0
    for trial in range(300):
        m = int(rng.integers(2, 5))
        low, high = -rng.uniform(0.3, 2.0, m), rng.uniform(0.3, 2.0, m)
        u_ref = rng.uniform(1.3 * low, 1.3 * high)[None]  # inside the box or a little outside
        a = (rng.normal(size=m) * 10.0 ** rng.uniform(-1, 1))[None]
        b = (a * u_ref).sum(-1) + rng.uniform(0.0, 0.5) * np.abs(a).sum()  # violated by u_ref
        projection = _halfspace_projection(u_ref, a, b, (high - low) / 2)  # BarrierQP's metric
        if not ((projection >= low) & (projection <= high)).all():
            continue
        inside += 1
        for backend in ("piqp", "closed_form"):
            two = [np.repeat(v, 2, axis=0) for v in (u_ref, a, b)]  # two envs: the batched path
            result = BarrierQP(low, high, QPConfig(backend=backend)).solve(*two)
            atol = 1e-6 if backend == "piqp" else 1e-9  # PIQP's tolerance; the closed form is exact
            np.testing.assert_allclose(result.u, np.repeat(projection, 2, 0), atol=atol, err_msg=f"{trial}")
            assert result.status.tolist() == [FilterStatus.PROJECTED] * 2
        one = BarrierQP(low, high).solve(u_ref, a, b)
        np.testing.assert_allclose(one.u, projection, atol=1e-6, err_msg=f"trial {trial}")
    assert inside >= 100  # enough of the random problems had the projection inside the box
