"""Filter speed: per-step latency of one env, batched throughput, the QP's share, PIQP vs closed form.

Data flow: checkpoint + rendered observations -> timings. The observations are real renders of random
robot states, so the encoder, barrier and QP see what they see in a rollout.
"""

from __future__ import annotations

import time

import numpy as np
import torch


def benchmark_filter(
    policy_path: str, env_name: str = "nav", steps: int = 300, batch_sizes=(1, 64, 1024), seed: int = 0
) -> dict:
    """Timings of ``IDBFQPFilter`` with the checkpoint at ``policy_path`` on one thread."""
    from idbf_lr.data.demonstrators import safe_observation_batch
    from idbf_lr.envs.spec import get_env_spec
    from idbf_lr.filters.barrier_filter import IDBFQPFilter
    from idbf_lr.filters.outcome import OutOfDistributionConfig
    from idbf_lr.filters.qp import QPConfig
    from idbf_lr.policies.loading import load_policy

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        model = load_policy(policy_path, "idbf", processors=False).policy
        spec = get_env_spec(env_name)
        low, high = list(spec.action_low), list(spec.action_high)
        pool_size = 64
        observations = safe_observation_batch(env_name, pool_size, seed)

        def pool(index) -> dict[str, torch.Tensor]:
            """The observations at ``index`` (a slice or an index tensor), image and state."""
            return {key: value[index] for key, value in observations.items()}

        generator = torch.Generator().manual_seed(seed)
        # The configuration a rollout uses: the checkpoint's alpha and shipped run-time margin b0.
        result: dict = {"env": env_name, "policy": str(policy_path), "threads": 1, "b0": model.filter_margin}

        # Traced (the default) and eager networks in the same run; each filter warmed up by one step.
        # And the traced filter without its out-of-distribution checks, for their cost.
        variants = (
            (True, None, ""),
            (False, None, "_eager"),
            (True, OutOfDistributionConfig.off(), "_no_ood"),
        )
        for trace, ood, suffix in variants:
            single = IDBFQPFilter(model, low, high, trace=trace, ood=ood)
            single.filter(pool(slice(0, 1)), torch.zeros(1, 2))
            single.reset()
            step_ms, qp_ms, projected = [], [], 0
            for t in range(steps):
                k = t % pool_size
                batch = pool(slice(k, k + 1))
                u_ref = torch.rand(1, 2, generator=generator) * 2 - 1
                tic = time.perf_counter()
                _, diagnostics = single.filter(batch, u_ref)
                step_ms.append(1000 * (time.perf_counter() - tic))
                qp_ms.append(1000 * diagnostics.solve_time_s)
                projected += int(diagnostics.status[0] != 0)
            result[f"single_env_step_ms_p50{suffix}"] = float(np.percentile(step_ms, 50))
            result[f"single_env_step_ms_p99{suffix}"] = float(np.percentile(step_ms, 99))
            result[f"single_env_qp_ms_p50{suffix}"] = float(np.percentile(qp_ms, 50))
            result[f"qp_share_of_step{suffix}"] = float(np.median(np.asarray(qp_ms) / np.asarray(step_ms)))
            result[f"single_env_steps_with_active_qp{suffix}"] = projected / steps
        result["eager_over_traced_p50"] = (
            result["single_env_step_ms_p50_eager"] / result["single_env_step_ms_p50"]
        )
        result["ood_checks_ms_p50"] = (
            result["single_env_step_ms_p50"] - result["single_env_step_ms_p50_no_ood"]
        )

        for backend in ("piqp", "closed_form"):
            for size in batch_sizes:
                flt = IDBFQPFilter(model, low, high, qp_config=QPConfig(backend=backend))
                batch = pool(torch.randint(pool_size, (size,), generator=generator))
                flt.filter(batch, torch.zeros(size, 2))  # traces this batch size
                repeats = max(3, min(50, 2000 // size))
                qp_s = 0.0
                tic = time.perf_counter()
                for _ in range(repeats):
                    _, diagnostics = flt.filter(batch, torch.rand(size, 2, generator=generator) * 2 - 1)
                    qp_s += diagnostics.solve_time_s
                elapsed = time.perf_counter() - tic
                result[f"{backend}_env_steps_per_s_batch{size}"] = size * repeats / elapsed
                result[f"{backend}_qp_share_batch{size}"] = qp_s / elapsed

        piqp = IDBFQPFilter(model, low, high)
        closed = IDBFQPFilter(model, low, high, qp_config=QPConfig(backend="closed_form"))
        batch = pool(torch.randint(pool_size, (256,), generator=generator))
        u_ref = (torch.rand(256, 2, generator=generator) * 2 - 1).double()  # float64 out: compare to 1e-6
        u_piqp, _ = piqp.filter(batch, u_ref)
        u_closed, _ = closed.filter(batch, u_ref)
        result["piqp_vs_closed_form_max_abs_diff"] = float((u_piqp - u_closed).abs().max())
        return result
    finally:
        torch.set_num_threads(threads)
