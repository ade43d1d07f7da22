"""`idbf-lr bench filter` on a tiny checkpoint: every figure present, traced and eager timed, backends agree."""

from __future__ import annotations


def test_benchmark_filter_reports_latency_throughput_qp_share_and_agreement(tiny_idbf_checkpoint):
    from idbf_lr.bench.filter import benchmark_filter

    result = benchmark_filter(str(tiny_idbf_checkpoint), "nav", steps=20, batch_sizes=(1, 4))
    for suffix in ("", "_eager"):
        assert 0 < result[f"single_env_step_ms_p50{suffix}"] <= result[f"single_env_step_ms_p99{suffix}"]
        assert 0 <= result[f"qp_share_of_step{suffix}"] < 1
    assert result["eager_over_traced_p50"] > 0
    for backend in ("piqp", "closed_form"):
        for size in (1, 4):
            assert result[f"{backend}_env_steps_per_s_batch{size}"] > 0
            assert 0 <= result[f"{backend}_qp_share_batch{size}"] < 1
    assert result["piqp_vs_closed_form_max_abs_diff"] < 1e-6
    assert result["b0"] == 0.0  # the tiny checkpoint ships no margin
