"""`idbf-lr bench cli`: the command's start-up time against a bare interpreter, in one run."""

from __future__ import annotations

from idbf_lr.bench.cli import benchmark_cli


def test_bench_cli_times_help_against_a_bare_interpreter():
    result = benchmark_cli(runs=1)
    assert result["help_s"] > 0 and result["python_pass_s"] > 0
    assert result["help_over_pass"] > 0 and result["runs"] == 1  # a ratio to read, not a timing to pass
