"""Start-up time of the command line: ``idbf-lr --help`` against a bare ``python -c pass``, in one run.

A ratio, not a threshold: both are timed back to back on the same machine, ``runs`` times each.
"""

from __future__ import annotations

import subprocess
import sys
import time

import numpy as np


def _median_seconds(command: list[str], runs: int) -> float:
    times = []
    for _ in range(runs):
        start = time.perf_counter()
        subprocess.run(command, check=True, capture_output=True)
        times.append(time.perf_counter() - start)
    return float(np.median(times))


def benchmark_cli(runs: int = 5) -> dict[str, float]:
    """Median wall time (s) of ``python -m idbf_lr.cli --help`` and of ``python -c pass``, and their ratio."""
    bare = _median_seconds([sys.executable, "-c", "pass"], runs)
    help_s = _median_seconds([sys.executable, "-m", "idbf_lr.cli", "--help"], runs)
    return {
        "runs": runs,
        "python_pass_s": round(bare, 3),
        "help_s": round(help_s, 3),
        "help_over_pass": round(help_s / bare, 1),
    }
