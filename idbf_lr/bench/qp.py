"""Latency of the iDBF-QP projection: PIQP per solve against the vectorised closed form.

Data flow: a measuring tool beside the filter stage of env -> dataset -> trainer -> checkpoint -> filter
-> env; it builds random QP instances itself and touches no model, env or dataset. The tests call
``benchmark_qp`` and ``python -m idbf_lr.bench.qp`` prints it; ``idbf-lr bench filter`` times the whole
filter step instead (``idbf_lr.bench.filter``).
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass

import numpy as np

from idbf_lr.filters.qp import BarrierQP, PiqpProblem, QPConfig, project_halfspace_box


@dataclass
class QPBenchmark:
    """Per-env latencies in microseconds (one thread) and the PIQP / closed-form disagreement.

    ``piqp_*``: one ``update`` + ``solve`` of a set-up DenseSolver. ``barrier_qp_*``: ``BarrierQP.solve``
    of one env (checks, fast path and bookkeeping included). ``closed_form_*``: ``project_halfspace_box``
    of one env per call. ``*_batched_us``: batch time divided by its size. ``per_env_solvers_us``: the same
    batch with a set-up solver per env instead of one shared solver.
    """

    n_instances: int
    action_dim: int
    piqp_p50_us: float
    piqp_p99_us: float
    barrier_qp_p50_us: float
    barrier_qp_p99_us: float
    closed_form_p50_us: float
    closed_form_p99_us: float
    piqp_batched_us: float
    per_env_solvers_us: float
    closed_form_batched_us: float
    max_abs_diff: float

    def format(self) -> str:
        """Human-readable table."""
        return "\n".join(
            f"{k:>24}: {v:.4g}" if isinstance(v, float) else f"{k:>24}: {v}" for k, v in asdict(self).items()
        )


def random_active_instances(
    n: int, action_dim: int = 2, seed: int = 0
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Feasible instances whose constraint is active at ``clip(u_ref)`` (the ones that need a solve).

    Returns ``u_ref (n, m)``, unit-norm ``a (n, m)``, ``b (n,)``, and the box ``[-1, 1]^m`` as ``low, high``.
    """
    rng = np.random.default_rng(seed)
    low, high = -np.ones(action_dim), np.ones(action_dim)
    u_ref = rng.uniform(-1.2, 1.2, (n, action_dim))
    a = rng.normal(size=(n, action_dim))
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    at_ref = np.einsum("nm,nm->n", a, np.clip(u_ref, low, high))
    best = np.abs(a).sum(axis=1)  # max over the box of a^T u
    b = at_ref + rng.uniform(0.0, 1.0, n) * (best - at_ref)
    return u_ref, a, b, low, high


def _percentiles(times_s: list[float]) -> tuple[float, float]:
    t = np.asarray(times_s) * 1e6
    return float(np.percentile(t, 50)), float(np.percentile(t, 99))


def benchmark_qp(n_instances: int = 2000, action_dim: int = 2, seed: int = 0) -> QPBenchmark:
    """Measure per-solve latency p50/p99 of PIQP and of the closed form on random active instances."""
    u_ref, a, b, low, high = random_active_instances(n_instances, action_dim, seed)
    config = QPConfig()
    problem = PiqpProblem(low, high, config, with_slack=False)
    qp = BarrierQP(low, high, config)
    clock = time.perf_counter

    piqp_t, qp_t, cf_t = [], [], []
    u_piqp = np.empty_like(u_ref)
    for i in range(n_instances):
        t0 = clock()
        x = problem.solve(u_ref[i], a[i], b[i])
        piqp_t.append(clock() - t0)
        u_piqp[i] = x if x is not None else np.nan
        t0 = clock()
        qp.solve(u_ref[i : i + 1], a[i : i + 1], b[i : i + 1])
        qp_t.append(clock() - t0)
        t0 = clock()
        project_halfspace_box(u_ref[i : i + 1], a[i : i + 1], b[i : i + 1], low, high)
        cf_t.append(clock() - t0)

    t0 = clock()
    qp.solve(u_ref, a, b)
    piqp_batched = (clock() - t0) / n_instances

    pool = [PiqpProblem(low, high, config, with_slack=False) for _ in range(min(n_instances, 256))]
    t0 = clock()
    for i in range(n_instances):
        pool[i % len(pool)].solve(u_ref[i], a[i], b[i])
    per_env = (clock() - t0) / n_instances

    t0 = clock()
    u_cf = project_halfspace_box(u_ref, a, b, low, high).u
    cf_batched = (clock() - t0) / n_instances

    return QPBenchmark(
        n_instances=n_instances,
        action_dim=action_dim,
        piqp_p50_us=_percentiles(piqp_t)[0],
        piqp_p99_us=_percentiles(piqp_t)[1],
        barrier_qp_p50_us=_percentiles(qp_t)[0],
        barrier_qp_p99_us=_percentiles(qp_t)[1],
        closed_form_p50_us=_percentiles(cf_t)[0],
        closed_form_p99_us=_percentiles(cf_t)[1],
        piqp_batched_us=piqp_batched * 1e6,
        per_env_solvers_us=per_env * 1e6,
        closed_form_batched_us=cf_batched * 1e6,
        max_abs_diff=float(np.nanmax(np.abs(u_piqp - u_cf))),
    )


if __name__ == "__main__":
    print(benchmark_qp().format())
