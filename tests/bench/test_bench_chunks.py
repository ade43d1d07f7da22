"""The chunk line of `idbf-lr bench filter`: a whole chunk through predict_action_chunk beside as many single
filtered steps, in the same run (issue 35's target)."""

from __future__ import annotations

import pytest


def test_benchmark_chunks_times_a_chunk_beside_as_many_single_steps(tiny_idbf_checkpoint):
    from idbf_lr.bench.filter import benchmark_chunks
    from idbf_lr.data.demonstrators import safe_episode_observations
    from idbf_lr.policies.loading import load_policy

    model = load_policy(str(tiny_idbf_checkpoint), "idbf", processors=False).policy
    episodes = safe_episode_observations("nav", 1, 12, seed=0)
    result = benchmark_chunks(model, "nav", episodes, chunks=3, chunk_length=5)
    assert result["chunk_length"] == 5 and result["chunks"] == 3
    for name in ("chunk_ms", "single_steps_ms"):
        assert 0 < result[f"{name}_p10"] <= result[f"{name}_p50"]
    assert result["chunk_over_single_steps_p50"] > 0 and result["chunk_over_single_steps_p10"] > 0
    assert 0.0 <= result["imagined_changed_share"] <= 1.0 and 0.0 <= result["imagined_fallback_share"] <= 1.0
    with pytest.raises(ValueError, match="episodes of at least 20 frames"):
        benchmark_chunks(model, "nav", episodes, chunks=1, chunk_length=20)
