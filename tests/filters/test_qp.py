"""BarrierQP (PIQP) and project_halfspace_box against an independent active-set enumeration, KKT checks,
infeasible and non-finite instances."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from idbf_lr.filters.outcome import FallbackConfig, FilterStatus, QPSolver
from idbf_lr.filters.qp import BarrierQP, PiqpProblem, QPConfig, project_halfspace_box


def enumerate_active_sets(r, a, b, low, high):
    """Independent exact solver of min ||u - r||^2 s.t. a^T u >= b, low <= u <= high (feasible).

    Every active set (each coordinate free / at low / at high, constraint active or not) gives an
    equality-constrained minimiser; the optimum is the primal-feasible one of least cost.
    """
    m = r.shape[0]
    best, best_cost = None, np.inf
    for fixing in itertools.product((None, "low", "high"), repeat=m):
        u = r.copy()
        fixed = np.array([f is not None for f in fixing])
        for i, f in enumerate(fixing):
            if f is not None:
                u[i] = low[i] if f == "low" else high[i]
        for constraint_active in (False, True):
            v = u.copy()
            if constraint_active:
                free = ~fixed
                norm2 = a[free] @ a[free]
                if norm2 == 0.0:
                    continue
                lam = (b - a[fixed] @ v[fixed] - a[free] @ r[free]) / norm2
                v[free] = r[free] + lam * a[free]
            tol = 1e-12 * (1 + np.abs(b))
            if np.all(v >= low - 1e-12) and np.all(v <= high + 1e-12) and a @ v >= b - tol:
                cost = np.sum((v - r) ** 2)
                if cost < best_cost:
                    best, best_cost = v, cost
    return best


def enumerate_in_box_units(r, a, b, low, high):
    """The exact answer of ``BarrierQP``'s problem, min ||(u - r) / h||^2 (``h`` the box's half-widths), by
    ``enumerate_active_sets`` in ``v = (u - c) / h`` on the unit box, with the row normalised there."""
    c, h = (high + low) / 2.0, (high - low) / 2.0
    a_v, b_v = a * h, b - a @ c
    norm = max(float(np.linalg.norm(a_v)), 1e-300)
    ones = np.ones_like(c)
    return c + h * enumerate_active_sets((r - c) / h, a_v / norm, b_v / norm, -ones, ones)


def random_instances(n: int, seed: int):
    """Mostly active, feasible instances with varied dims, boxes, scales and u_ref inside or outside the box."""
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < n:
        m = int(rng.integers(2, 4))
        low = -rng.uniform(0.2, 2.0, m)
        high = rng.uniform(0.2, 2.0, m)
        r = rng.uniform(1.4 * low, 1.4 * high)
        a = rng.normal(size=m) * 10.0 ** rng.uniform(-2, 2)
        best = np.where(a > 0, a * high, a * low).sum()
        at_clip = a @ np.clip(r, low, high)
        # 1/6 inactive, the rest active & feasible (short of the box's best, where rounding in the QP's
        # normalised units may call it infeasible)
        b = at_clip + rng.uniform(-0.2, 0.999) * (best - at_clip)
        out.append((r, a, b, low, high))
    return out


def assert_kkt(u, lam, r, a, b, low, high, tol=1e-6):
    """KKT of min 1/2 ||u - r||^2 s.t. a^T u >= b, box, with constraint multiplier lam (scaled to a)."""
    scale = np.linalg.norm(a)
    assert lam >= -tol, "dual feasibility of the constraint"
    assert np.all(u >= low - tol) and np.all(u <= high + tol), "primal feasibility (box)"
    assert a @ u - b >= -tol * scale, "primal feasibility (constraint)"
    assert abs(lam * (a @ u - b)) <= tol * max(1.0, scale), "complementary slackness (constraint)"
    v = (u - r) - lam * a  # = mu_low - mu_high: stationarity leaves only box multipliers
    at_low, at_high = np.isclose(u, low, atol=tol), np.isclose(u, high, atol=tol)
    free = ~(at_low | at_high)
    assert np.all(np.abs(v[free]) <= tol * max(1.0, scale)), "stationarity on free coordinates"
    assert np.all(v[at_low & ~at_high] >= -tol * max(1.0, scale)), "dual feasibility (lower bound)"
    assert np.all(v[at_high & ~at_low] <= tol * max(1.0, scale)), "dual feasibility (upper bound)"


def test_piqp_and_closed_form_match_active_set_enumeration_on_1000_random_instances():
    instances = random_instances(1000, seed=0)
    answered = np.zeros(len(QPSolver), dtype=int)
    for r, a, b, low, high in instances:
        exact = enumerate_active_sets(r, a, b, low, high)
        res = BarrierQP(low, high).solve(r[None], a[None], np.array([b]))
        closed = project_halfspace_box(r[None], a[None], np.array([b]), low, high)
        assert res.status[0] in (FilterStatus.UNCHANGED, FilterStatus.CLAMPED, FilterStatus.PROJECTED)
        np.testing.assert_allclose(res.u[0], enumerate_in_box_units(r, a, b, low, high), atol=1e-6, rtol=0)
        np.testing.assert_allclose(closed.u[0], exact, atol=1e-6, rtol=0)
        assert_kkt(closed.u[0], closed.multiplier[0], r, a, b, low, high)
        answered[res.solver[0]] += 1
        assert res.n_solves == int(res.solver[0] == QPSolver.PIQP)
        if res.solver[0] in (QPSolver.HALF_SPACE, QPSolver.BOX_FACES):  # exact, not to PIQP's tolerance
            scale = float(np.abs(np.concatenate([low, high])).max())
            np.testing.assert_allclose(
                res.u[0], enumerate_in_box_units(r, a, b, low, high), atol=1e-12 * scale, rtol=0
            )
    # the three exact steps and PIQP really answered (184 / 335 / 422 / 59 of the 1000 at seed 0)
    assert (
        answered[QPSolver.NONE] > 100
        and answered[QPSolver.HALF_SPACE] > 200
        and answered[QPSolver.BOX_FACES] > 250
        and answered[QPSolver.PIQP] > 20
    )


def adversarial_instances(
    seed: int,
) -> list[tuple[str, np.ndarray, np.ndarray, float, np.ndarray, np.ndarray]]:
    """``(kind, u_ref, a, b, low, high)``, feasible and active (``clip(u_ref)`` violates ``a^T u >= b``): random;
    degenerate rows (zero, 1e-15 or 1e-11-norm entries); u_ref and the half-space projection on the box's
    boundary; tiny (1e-6) and huge (1e6) boxes with rows scaled by 1e-4 .. 1e8."""
    rng = np.random.default_rng(seed)
    out = []

    def add(kind, r, a, low, high, depth):
        """The instance whose offset lies ``depth`` of the way from a^T clip(r) to the box's best a^T u."""
        best = np.where(a > 0, a * high, a * low).sum()
        at_clip = a @ np.clip(r, low, high)
        b = at_clip + depth * (best - at_clip)
        # Active after rounding, and well-conditioned: not resting on a 1e-11 entry (where the answer moves
        # by 1e-5 with b's last bit, for any solver).
        if best - at_clip > 1e-6 * np.linalg.norm(a) * np.abs(high - low).max() and b > at_clip:
            out.append((kind, r, a, b, low, high))

    for _ in range(150):
        m = int(rng.integers(2, 4))
        low, high = -rng.uniform(0.2, 2.0, m), rng.uniform(0.2, 2.0, m)
        r = rng.uniform(1.3 * low, 1.3 * high)
        add("random", r, rng.normal(size=m), low, high, rng.uniform(0.01, 1.0))
        a = rng.normal(size=m)
        a[rng.integers(m)] = [0.0, 1e-15, 1e-11][int(rng.integers(3))]
        if rng.uniform() < 0.3:
            a = a / np.linalg.norm(a) * 2e-11  # a row just above the degenerate threshold
        add("degenerate_a", r, a, low, high, rng.uniform(0.01, 1.0))
        r_edge = r.copy()
        i = int(rng.integers(m))
        r_edge[i] = [low[i], high[i]][int(rng.integers(2))]  # u_ref on a face of the box
        a_edge = rng.normal(size=m)
        a_edge[i] = 0.0 if rng.uniform() < 0.5 else a_edge[i]  # the projection slides along that face
        add("on_boundary", r_edge, a_edge, low, high, rng.uniform(0.01, 1.0))
        j = int(rng.integers(m))
        axis = np.zeros(m)
        axis[j] = rng.choice([-1.0, 1.0]) * 10.0 ** rng.uniform(-2, 2)
        inner = np.clip(r, 0.5 * low, 0.5 * high)
        out.append(("onto_a_face", inner, axis, axis[j] * (high[j] if axis[j] > 0 else low[j]), low, high))
        for kind, scale, row_scale in (("tiny", 1e-6, 10.0 ** rng.uniform(-4, 0)), ("huge", 1e6, 1e8)):
            add(
                kind,
                r * scale,
                rng.normal(size=m) * row_scale,
                low * scale,
                high * scale,
                rng.uniform(0.01, 1),
            )
    return out


def test_the_closed_form_steps_are_piqps_and_the_active_set_answer_on_adversarial_problems():
    """Where ``BarrierQP`` answers in closed form (the half-space projection inside the box; the box faces it
    crossed held and the rest projected) its answer is the exact optimum, PIQP's to its tolerance and the
    active-set enumeration's to rounding, on random and adversarial instances; the others go to PIQP, which
    gives the enumeration's answer; the batch and one env at a time agree bit for bit. The reference is computed in units of the box; PIQP's answers hold to 1e-6
    action units or 1e-6 of a large box (its tolerances are absolute: on a 1e-6 box it is off by up to 10 %
    of the box), the closed form's to 1e-12 of the box at every scale."""
    config = QPConfig()
    answered: dict[str, list[int]] = {}
    for kind, r, a, b, low, high in adversarial_instances(seed=11):
        qp = BarrierQP(low, high, config)
        two = qp.solve(np.stack([r, r]), np.stack([a, a]), np.array([b, b]))
        one = qp.solve(r[None], a[None], np.array([b]))
        for field in ("u", "status", "solver", "residual_after"):
            np.testing.assert_array_equal(getattr(two, field)[:1], getattr(one, field), err_msg=kind)
        status = int(one.status[0])
        if status == FilterStatus.RELAXED:  # b is the box's best a^T u exactly: rounding calls it infeasible
            # the least violation: ~1e-6 action units (rho = 1e6) in units of the normalised row
            assert kind == "onto_a_face" and one.slack[0] <= 1e-5 * np.linalg.norm(a), kind
        else:
            assert status in (FilterStatus.PROJECTED, FilterStatus.SOLVER_FAILED), kind
        # The reference in units of the box (the QP's own) and of the row, where both are 1.
        scale = float(np.abs(np.concatenate([low, high])).max())
        exact = enumerate_in_box_units(r, a, b, low, high)
        c, h = (high + low) / 2.0, (high - low) / 2.0
        a_v, b_v = a * h, b - a @ c
        norm = float(np.linalg.norm(a_v))
        ones = np.ones_like(c)
        v_piqp = PiqpProblem(-ones, ones, config, with_slack=False).solve((r - c) / h, a_v / norm, b_v / norm)
        piqp_answer = c + h * np.asarray(v_piqp)
        u, solver = one.u[0], int(one.solver[0])
        answered.setdefault(kind, []).append(solver)
        piqp_tolerance = 1e-6 * scale  # PIQP's tolerances are absolute, in units of the box
        if status == FilterStatus.RELAXED:
            piqp_tolerance = 1e-5 * scale  # the slack problem's answer, rho = 1e6 from the edge
        np.testing.assert_allclose(u, exact, atol=piqp_tolerance, rtol=0, err_msg=kind)
        np.testing.assert_allclose(piqp_answer, exact, atol=piqp_tolerance, rtol=0, err_msg=kind)
        if solver == QPSolver.BOX_FACES:  # exact: the enumeration's answer to rounding
            np.testing.assert_allclose(u, exact, atol=1e-12 * scale, rtol=0, err_msg=kind)
            assert ((u >= low) & (u <= high)).all() and one.n_solves == 0
        elif solver == QPSolver.HALF_SPACE:
            v_ref = (r - c) / h
            half_space = c + h * (v_ref + max(0.0, b_v - a_v @ v_ref) / (a_v @ a_v) * a_v)
            np.testing.assert_allclose(u, half_space, atol=1e-12 * scale, rtol=0, err_msg=kind)
            np.testing.assert_allclose(u, exact, atol=1e-12 * scale, rtol=0, err_msg=kind)
            assert ((u >= low) & (u <= high)).all() and one.n_solves == 0
        else:  # PIQP, or the closed form after PIQP failed
            assert one.n_solves == 1 and solver == (
                QPSolver.BOX_CLOSED_FORM if status == FilterStatus.SOLVER_FAILED else QPSolver.PIQP
            ), kind
    for kind, solvers in answered.items():  # every kind has both: the closed form settles some, PIQP the rest
        assert solvers.count(QPSolver.HALF_SPACE) >= 10 and solvers.count(QPSolver.PIQP) >= 1, (kind, solvers)
        if kind != "onto_a_face":  # its optimum is the face itself: the half-space step or PIQP
            assert solvers.count(QPSolver.BOX_FACES) >= 10, (kind, solvers)


def test_batched_solve_matches_one_env_at_a_time_and_the_closed_form_backend():
    instances = [inst for inst in random_instances(300, seed=2) if inst[0].shape[0] == 2]
    low, high = -np.ones(2), np.ones(2)
    r = np.stack([np.clip(i[0], -1.4, 1.4) for i in instances])
    a = np.stack([i[1] for i in instances])
    b = np.array(
        [a_i @ np.clip(r_i, low, high) + 0.3 * np.abs(a_i).sum() for r_i, a_i in zip(r, a, strict=True)]
    )
    qp = BarrierQP(low, high)
    batched = qp.solve(r, a, b)
    single = np.stack([qp.solve(r[i : i + 1], a[i : i + 1], b[i : i + 1]).u[0] for i in range(len(r))])
    closed = BarrierQP(low, high, QPConfig(backend="closed_form")).solve(r, a, b)
    np.testing.assert_allclose(batched.u, single, atol=1e-12)
    np.testing.assert_allclose(batched.u, closed.u, atol=1e-6)
    np.testing.assert_array_equal(batched.status, closed.status)
    assert closed.n_solves == 0


def test_admissible_reference_is_returned_unchanged_without_a_solve():
    qp = BarrierQP([-1, -1], [1, 1])
    u_ref = np.array([[0.3, -0.7], [0.123456789, 0.987654321]])
    a = np.array([[1.0, 0.0], [0.0, -2.0]])
    b = np.array([0.3, -5.0])  # first exactly on the boundary, second well inside
    res = qp.solve(u_ref, a, b)
    assert np.array_equal(res.u, u_ref)
    assert np.all(res.status == FilterStatus.UNCHANGED)
    assert res.n_solves == 0
    np.testing.assert_allclose(res.residual_before, [0.0, 5.0 - 2 * 0.987654321])
    np.testing.assert_array_equal(res.residual_before, res.residual_after)


def test_reference_outside_box_is_clipped_when_the_clipped_action_is_admissible():
    res = BarrierQP([-1, -1], [1, 1]).solve(np.array([[3.0, -0.5]]), np.array([[0.0, 1.0]]), np.array([-1.0]))
    np.testing.assert_array_equal(res.u, [[1.0, -0.5]])
    assert res.status[0] == FilterStatus.CLAMPED  # the box acted, not the barrier
    assert res.n_solves == 0


def test_projection_lands_on_the_constraint_and_inside_the_box():
    # u1 <= 0.25 and box [-1, 1]^2: from (0.9, 1.7) the answer is (0.25, 1).
    res = BarrierQP([-1, -1], [1, 1]).solve(np.array([[0.9, 1.7]]), np.array([[-2.0, 0.0]]), np.array([-0.5]))
    np.testing.assert_allclose(res.u, [[0.25, 1.0]], atol=1e-9)
    assert res.status[0] == FilterStatus.PROJECTED
    assert abs(res.residual_after[0]) < 1e-8
    assert res.residual_before[0] == pytest.approx(-1.3)


@pytest.mark.parametrize("backend", ["piqp", "closed_form"])
def test_infeasible_constraint_is_relaxed_and_flagged_without_raising(backend):
    # u1 + u2 >= 3 and 2 u1 - u2 >= 10 are unreachable in the unit box: the least-violating corners win.
    qp = BarrierQP([-1, -1], [1, 1], QPConfig(backend=backend))
    a = np.array([[1.0, 1.0], [2.0, -1.0]])
    b = np.array([3.0, 10.0])
    res = qp.solve(np.array([[0.0, 0.2], [0.5, 0.5]]), a, b)
    assert np.all(res.status == FilterStatus.RELAXED) and np.all(res.relaxed)
    np.testing.assert_allclose(res.u, [[1.0, 1.0], [1.0, -1.0]], atol=1e-5)
    np.testing.assert_allclose(res.slack, b - np.einsum("nm,nm->n", a, res.u), atol=1e-12)
    np.testing.assert_allclose(res.slack, [1.0, 7.0], atol=1e-4)


def test_a_far_infeasible_constraint_stays_relaxed_where_piqp_gives_up():
    """A violation of ~1000 action units: PIQP's slack problem does not converge, the closed form answers, and
    the status stays RELAXED (so ``on_infeasible="fallback"`` applies), in the batch and for one env."""
    qp = BarrierQP([-1, -1], [1, 1])
    a, b = np.array([[1.0, 1.0], [1.0, 1.0]]), np.array([1000.0, 1.5])
    res = qp.solve(np.array([[0.0, 0.2], [0.0, 0.2]]), a, b)
    assert res.status.tolist() == [int(FilterStatus.RELAXED), int(FilterStatus.PROJECTED)]
    np.testing.assert_allclose(res.u[0], [1.0, 1.0], atol=1e-9)
    one = qp.solve_one([0.0, 0.2], [1.0, 1.0], 1000.0)
    assert one.status == int(FilterStatus.RELAXED) and one.n_solves == 1
    np.testing.assert_allclose(one.u, [1.0, 1.0], atol=1e-9)


def test_piqp_slack_problem_matches_closed_form_with_the_same_penalty():
    rng = np.random.default_rng(3)
    low, high = -np.ones(2), np.ones(2)
    qp = BarrierQP(low, high, QPConfig(slack_penalty=100.0))
    r = rng.uniform(-1.5, 1.5, (200, 2))
    a = rng.normal(size=(200, 2))
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    b = np.abs(a).sum(axis=1) + rng.uniform(0.01, 2.0, 200)  # all infeasible
    res = qp.solve(r, a, b)
    closed = project_halfspace_box(r, a, b, low, high, slack_penalty=100.0)
    assert np.all(res.relaxed)
    np.testing.assert_allclose(res.u, closed.u, atol=1e-6)


def test_constraint_without_dependence_on_u():
    res = BarrierQP([-1, -1], [1, 1]).solve(
        np.array([[0.5, 0.5], [0.5, 2.0]]), np.zeros((2, 2)), np.array([-1.0, 1.0])
    )
    assert res.status[0] == FilterStatus.UNCHANGED
    assert res.status[1] == FilterStatus.RELAXED
    np.testing.assert_array_equal(res.u, [[0.5, 0.5], [0.5, 1.0]])
    assert res.slack[1] == 1.0


@pytest.mark.parametrize("where", ["u_ref", "a", "b"])
def test_the_qp_refuses_nonfinite_inputs_the_filter_decides_the_fallback(where):
    qp = BarrierQP([-1, -1], [1, 1])
    u_ref = np.array([[0.5, 0.5], [0.2, 0.1]])
    a = np.array([[1.0, 0.0], [1.0, 0.0]])
    b = np.array([0.0, 0.0])
    if where == "u_ref":
        u_ref[0, 1] = np.nan
    elif where == "a":
        a[0, 1] = np.inf
    else:
        b[0] = np.nan
    with pytest.raises(ValueError, match="finite"):
        qp.solve(u_ref, a, b)


def test_a_clamp_by_the_box_alone_is_told_from_a_barrier_projection():
    qp = BarrierQP([-1, -1], [1, 1])
    u_ref = np.array([[2.0, 0.0], [0.5, 0.0], [0.5, 0.0]])
    a = np.array([[1.0, 0.0], [1.0, 0.0], [1.0, 0.0]])
    b = np.array([0.0, 0.0, 0.8])  # the first: clip(u_ref) meets the constraint; the last: it does not
    res = qp.solve(u_ref, a, b)
    assert res.status.tolist() == [FilterStatus.CLAMPED, FilterStatus.UNCHANGED, FilterStatus.PROJECTED]
    np.testing.assert_allclose(res.u[0], [1.0, 0.0])
    np.testing.assert_allclose(res.u[2], [0.8, 0.0], atol=1e-7)


def test_wrong_shapes_and_bad_settings_raise_value_errors():
    qp = BarrierQP([-1, -1], [1, 1])
    with pytest.raises(ValueError, match="u_ref"):
        qp.solve(np.zeros((2, 3)), np.zeros((2, 3)), np.zeros(2))
    with pytest.raises(ValueError, match="b must"):
        qp.solve(np.zeros((2, 2)), np.zeros((2, 2)), np.zeros(3))
    with pytest.raises(ValueError, match="low < high"):
        BarrierQP([1, -1], [1, 1])
    with pytest.raises(ValueError, match="backend"):
        QPConfig(backend="osqp")
    with pytest.raises(ValueError, match="constant"):
        FallbackConfig(mode="constant")


@pytest.mark.parametrize(("backend", "dims"), [("piqp", 2), ("closed_form", 2), ("piqp", 3), ("piqp", 7)])
def test_one_env_fast_path_gives_the_batched_answer_bit_for_bit(backend, dims):
    """``BarrierQP.solve`` answers one env in Python floats: every field equals the batched NumPy path's
    exactly (the same operations in the same order), on admissible, clamped, active, infeasible and
    degenerate instances."""
    rng = np.random.default_rng(3)
    n = 400
    low = np.array([-1.0, -0.5, -2.0, -1.0, -0.3, -1.0, -1.5])[:dims]
    high = np.array([1.0, 2.0, 0.5, 1.0, 0.3, 3.0, 1.5])[:dims]
    r = rng.uniform(-2.0, 2.5, (n, dims))
    a = rng.normal(size=(n, dims))
    a[:20] = 0.0  # degenerate rows: the constraint does not depend on u
    b = rng.normal(scale=2.0, size=n)  # admissible, active and infeasible instances
    qp = BarrierQP(low, high, QPConfig(backend=backend))
    batched = qp.solve(r, a, b)
    singles = [qp.solve(r[i : i + 1], a[i : i + 1], b[i : i + 1]) for i in range(n)]
    for field in ("u", "status", "residual_before", "residual_after", "slack"):
        np.testing.assert_array_equal(
            np.concatenate([getattr(s, field) for s in singles]), getattr(batched, field)
        )
    assert sum(s.n_solves for s in singles) == batched.n_solves
    seen = set(batched.status.tolist())
    assert seen >= {int(FilterStatus.CLAMPED), int(FilterStatus.PROJECTED), int(FilterStatus.RELAXED)}
    assert int(FilterStatus.UNCHANGED) in seen or dims > 3  # r rarely lands inside a 7-dim box


@pytest.mark.parametrize("n_envs", [1, 4], ids=["one_env_path", "batched_path"])
def test_answers_the_caller_will_not_apply_are_not_computed(monkeypatch, n_envs):
    """``unused`` envs are not projected (``clip(u_ref)``, ``NOT_NEEDED``), infeasible envs outside ``relax``
    are ``RELAXED`` without a relaxed answer; every other env gets the answer it gets alone."""
    qp = BarrierQP([-1, -1], [1, 1])
    # active & feasible (both coordinates of the half-space projection leave the box: PIQP), infeasible,
    # infeasible, as row 0
    u_ref = np.array([[-3.0, 0.5], [0.0, 1.5], [0.5, 0.5], [-3.0, 0.5]])
    a = np.array([[1.0, 1.0], [1.0, 1.0], [1.0, 1.0], [1.0, 1.0]])
    b = np.array([0.0, 3.0, 3.0, 0.0])
    unused = np.array([True, False, False, False])
    relax = np.array([True, False, True, True])
    solves = []
    real_solve = PiqpProblem.solve
    monkeypatch.setattr(PiqpProblem, "solve", lambda self, *args: solves.append(1) or real_solve(self, *args))
    alone = [qp.solve(u_ref[i : i + 1], a[i : i + 1], b[i : i + 1]) for i in range(n_envs)]
    solves.clear()
    sl = slice(0, n_envs)
    result = qp.solve(u_ref[sl], a[sl], b[sl], unused=unused[sl], relax=relax[sl])
    expected_solver = [QPSolver.NOT_NEEDED, QPSolver.NOT_NEEDED, QPSolver.PIQP, QPSolver.PIQP][:n_envs]
    assert result.solver.tolist() == expected_solver
    assert len(solves) == result.n_solves == expected_solver.count(QPSolver.PIQP)
    status = [FilterStatus.PROJECTED, FilterStatus.RELAXED, FilterStatus.RELAXED, FilterStatus.PROJECTED]
    assert result.status.tolist() == status[:n_envs]
    np.testing.assert_array_equal(result.u[:2], np.clip(u_ref[: min(n_envs, 2)], -1, 1))
    for i in range(2, n_envs):  # the envs whose answers are wanted: as alone
        for field in ("u", "status", "residual_after", "solver"):
            np.testing.assert_array_equal(getattr(result, field)[i], getattr(alone[i], field)[0])
    np.testing.assert_array_equal(result.residual_before, np.concatenate([s.residual_before for s in alone]))
    none_relaxed = qp.solve(u_ref[sl], a[sl], b[sl], relax=False)  # one bool for every env
    as_mask = qp.solve(u_ref[sl], a[sl], b[sl], relax=np.zeros(n_envs, dtype=bool))
    for field in ("u", "status", "solver"):
        np.testing.assert_array_equal(getattr(none_relaxed, field), getattr(as_mask, field))
    assert (none_relaxed.solver[none_relaxed.status == FilterStatus.RELAXED] == QPSolver.NOT_NEEDED).all()


@pytest.mark.parametrize("n_envs", [1, 64], ids=["one_env_path", "batched_path"])
def test_the_projection_does_not_depend_on_the_units_of_each_action(n_envs):
    """An action box in other units per dimension (pixels, a throttle in [0, 1], milliradians) gives the same
    filtered action, converted: the QP measures distance in units of the box, not of the raw numbers."""
    rng = np.random.default_rng(5)
    r = rng.uniform(-1.5, 1.5, (n_envs, 3))
    a = rng.normal(size=(n_envs, 3))
    at_clip, best = (a * np.clip(r, -1, 1)).sum(axis=1), np.abs(a).sum(axis=1)
    b = at_clip + rng.uniform(0.05, 0.9, n_envs) * (best - at_clip)  # active and feasible
    unit = BarrierQP(-np.ones(3), np.ones(3)).solve(r, a, b)
    scale, offset = np.array([48.0, 0.5, 1e-3]), np.array([48.0, 0.5, 0.0])  # [0, 96] px, [0, 1], mrad
    # u = offset + scale v: the constraint a^T v >= b in the new units is (a / scale)^T u >= b + (a / scale)^T offset
    a_units = a / scale
    b_units = b + (a_units * offset).sum(axis=1)
    other = BarrierQP(offset - scale, offset + scale).solve(offset + scale * r, a_units, b_units)
    np.testing.assert_allclose((other.u - offset) / scale, unit.u, rtol=0, atol=1e-6)
    np.testing.assert_array_equal(other.status, unit.status)
    assert (other.status == FilterStatus.PROJECTED).all()
    # the raw-number metric (what the QP solved before it worked in units of the box) gives another answer
    raw = project_halfspace_box(offset + scale * r, a_units, b_units, offset - scale, offset + scale).u
    assert np.abs(raw - other.u).max() > 1e-2
