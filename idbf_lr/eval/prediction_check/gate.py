"""The prediction check's gate: the thresholds a world model (and B) must meet before a barrier is tuned.

Data flow: the report's figures (``metrics``) -> pass or fail. Nothing here computes a figure.
"""

from __future__ import annotations

GATE = {"lie_correlation_min": 0.9, "probe_r2_min": 0.9, "latent_drift_max": 1.0}


def gate(report: dict) -> dict:
    """``GATE`` and whether ``report`` passes it: the Lie-derivative correlation (a bare world model: the
    latent-velocity correlation) >= 0.9, every probe R^2 >= 0.9, and the latent drift <= 1.0 (not measured,
    for episodes under 12 frames: no test)."""
    figure = "lie_derivative_vs_observed" if report["checked"] == "idbf" else "latent_velocity_vs_observed"
    lie = report[figure]["correlation_median"]
    drift = report["latent_drift"]["shift_std"]
    return {
        **GATE,
        "passed": bool(
            lie is not None
            and lie >= GATE["lie_correlation_min"]
            and all(v >= GATE["probe_r2_min"] for v in report["probe_r2"].values())
            and (drift is None or drift <= GATE["latent_drift_max"])
        ),
    }


__all__ = ["GATE", "gate"]
