"""`idbf-lr bench filter` on tiny checkpoints: every figure present, the floor and the filter/floor ratios
beside them, traced and eager timed, backends agree; the command times every shipped env by default."""

from __future__ import annotations

import pytest
import torch

from idbf_lr.filters.outcome import QPSolver

BACKENDS = ("piqp", "closed_form")


def check_structure(result: dict, batch_sizes: tuple[int, ...], memory: bool) -> None:
    """The fields a reader of the JSON (and docs/BENCHMARKS.md) relies on: present, and ratios > 0."""
    for suffix in ("", "_eager", "_no_ood", "_observer"):
        assert 0 < result[f"single_env_step_ms_p50{suffix}"] <= result[f"single_env_step_ms_p99{suffix}"]
        assert 0 <= result[f"qp_share_of_step{suffix}"] < 1
    for name in ("floor", "floor_eager") + (("floor_memory",) if memory else ()):
        assert result[f"{name}_single_env_ms_p50"] > 0
    ratios = [
        "single_env_over_floor_p50",
        "single_env_over_floor_p10",
        "single_env_eager_over_floor_p50",
        "eager_over_traced_p50",
        "observer_over_paper_p50",
    ]
    ratios += ["single_env_over_memory_floor_p50", "memory_floor_over_floor_p50"] if memory else []
    for name in ratios:
        assert result[name] > 0
    assert "single_env_overhead_ms_p50" in result and "ood_checks_ms_p50" in result
    for size in batch_sizes:
        assert result[f"floor_env_steps_per_s_batch{size}"] > 0
        assert (f"floor_memory_env_steps_per_s_batch{size}" in result) == memory
        for backend in BACKENDS:
            assert result[f"{backend}_env_steps_per_s_batch{size}"] > 0
            assert 0 <= result[f"{backend}_qp_share_batch{size}"] < 1
            assert result[f"{backend}_over_floor_throughput_batch{size}"] > 0
    assert result["piqp_vs_closed_form_max_abs_diff"] < 1e-6
    for name, target in result["targets"].items():
        assert target["measured"] == result[name] and target["target"][:2] in ("<=", ">=")
    solvers = {solver.name.lower() for solver in QPSolver}
    shares = [result["single_env_solver_share"]]
    shares += [result[f"{backend}_solver_share_batch{size}"] for backend in BACKENDS for size in batch_sizes]
    for share in shares:  # every env answered by exactly one step
        assert set(share) == solvers and abs(sum(share.values()) - 1.0) < 1e-9
    for size in batch_sizes:  # the closed-form backend never asks PIQP
        assert result[f"closed_form_solver_share_batch{size}"]["piqp"] == 0.0
    imagined = result["imagined_rollouts"]
    assert imagined["rows"] == 64 * 7 and imagined["steps"] == 2  # 4 corners, steepest descent, 2 walks
    assert imagined["env_steps_per_s_filtered"] > 0 and imagined["env_steps_per_s_unfiltered"] > 0
    ratio = imagined["env_steps_per_s_filtered"] / imagined["env_steps_per_s_unfiltered"]
    assert imagined["filtered_over_unfiltered"] == ratio and 0.0 <= imagined["fallback_share"] <= 1.0
    assert abs(sum(imagined["solver_share"].values()) - 1.0) < 1e-9


def test_benchmark_filter_reports_the_floor_and_the_ratios_to_it(tiny_idbf_checkpoint):
    from idbf_lr.bench.filter import benchmark_filter

    result = benchmark_filter(
        str(tiny_idbf_checkpoint), "nav", steps=20, batch_sizes=(1, 4), imagined_steps=2
    )
    check_structure(result, (1, 4), memory=False)
    # no batch of 64 timed; the chunk against ten single steps (issue 35)
    assert set(result["targets"]) == {"single_env_over_floor_p50", "chunk_over_single_steps_p50"}
    assert result["chunks"]["chunks"] == 4 and result["chunks"]["chunk_length"] == 10  # steps // 5 chunks
    chunk_target = result["targets"]["chunk_over_single_steps_p50"]
    assert chunk_target == {"target": "<= 1.5", "measured": result["chunks"]["chunk_over_single_steps_p50"]}
    assert result["traced"] and result["latent_copies"] == 1
    assert result["b0"] == 0.0  # the tiny checkpoint ships no margin


def test_benchmark_filter_times_a_finite_memory_with_the_state_against_its_memory_floor(tmp_path):
    from idbf_lr.bench.filter import benchmark_filter
    from idbf_lr.policies.idbf.modeling_idbf import IDBFPolicy
    from tests.tiny_models import tiny_idbf_config

    torch.manual_seed(0)
    config = tiny_idbf_config(
        encoder_prior="dynamics", proprio_state_indices=[1], proprio_in_latent=True, filter_memory_frames=8
    )
    IDBFPolicy(config).save_pretrained(tmp_path / "idbf")
    result = benchmark_filter(str(tmp_path / "idbf"), "nav", steps=12, batch_sizes=(2, 64), imagined_steps=2)
    check_structure(result, (2, 64), memory=True)
    assert result["traced"] and result["latent_copies"] == 4 and result["memory_frames"] == 8
    # a finite memory's batch target is against its memory floor (issue 34)
    assert set(result["targets"]) == {
        "single_env_over_floor_p50",
        "piqp_over_memory_floor_throughput_batch64",
        "chunk_over_single_steps_p50",
    }


def test_bench_filter_without_envs_times_every_shipped_env(monkeypatch, capsys):
    import idbf_lr.bench.filter as bench_filter
    from idbf_lr.cli import build_parser

    timed = []
    monkeypatch.setattr(bench_filter, "benchmark_filter", lambda path, env, steps: timed.append(env) or {})
    args = build_parser().parse_args(["bench", "filter", "--steps", "3"])
    args.func(args)
    assert timed == ["driving", "nav"]
    assert capsys.readouterr().out.count("{}") == 2
    args = build_parser().parse_args(["bench", "filter", "--idbf", "p", "--envs", "nav", "driving"])
    with pytest.raises(ValueError, match="one --envs"):
        args.func(args)
