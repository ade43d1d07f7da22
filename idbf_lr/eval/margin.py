"""A margin from data alone: the filter's b0 and its out-of-distribution floor, calibrated on held-out
demonstrations and on the world model's trajectories off them; no simulator, no collision labels.

Data flow: the barrier figures of the trust report (``idbf_lr.eval.trust.barrier_figures``) -> two numbers
written into the idbf checkpoint's ``config.json`` (``filter_margin``, ``filter_barrier_floor``), which
every filter built from it then uses (``idbf-lr check --calibrate``).

The rule, conformal in spirit, on the world model's trajectories from held-out latents under held random
actions, counted where they leave the data within the barrier's look-ahead (``contrastive_steps``): their
latent's nearest-neighbour distance to held-out latents, each coordinate in units of the world model's
prediction error on it, exceeds what held-out data shows:

- exits: B at the first step outside; B is above the ``QUANTILE`` quantile on at most ``1 - QUANTILE`` of
  these exits, so a filter that keeps B above it acts before the system leaves;
- doomed points: B at points before an exit from which even the action that raises B fastest, for twice
  the look-ahead, still leaves the data (a system whose actions act with a lag must be stopped earlier;
  ``idbf_lr.eval.trust.doomed_barriers``); counted when at least
  ``1 - QUANTILE`` of the leaving trajectories hold one (rarer, they lie within the accepted risk), then B
  is above their ``QUANTILE`` quantile on at most ``1 - QUANTILE`` of them.

``b0`` is the larger of the two, capped at the median of B on held-out data (above it the filter would
act on most demonstrated states) and kept >= 0. The floor, below which the filter stops trusting B, is
the lowest ``FLOOR_QUANTILE`` of B on held-out data, and never above 0.

``QUANTILE`` was chosen on validation seeds of nav, driving and push (docs/journal).
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

QUANTILE = 0.98
FLOOR_QUANTILE = 0.01
MIN_EXITS = 500  # so that the 1 - QUANTILE tail holds ten of them
CALIBRATION_STARTS = 8000  # held-out latents the calibration propagates (the report alone: 2000)


@dataclass(frozen=True)
class MarginCalibration:
    """The calibrated run-time settings and the figures behind them (units of B)."""

    b0: float
    barrier_floor: float
    exit_quantile_b: float  # QUANTILE quantile of B where trajectories leave the data
    doomed_quantile_b: float | None  # QUANTILE quantile of B at doomed points (None: too few to count)
    doomed_share: float  # leaving trajectories with a doomed point
    data_median_b: float  # the cap
    capped: bool  # b0 was lowered to the data's median
    exits: int  # trajectories that left the data

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def calibrate_margin(
    b_exit: np.ndarray,
    b_data: np.ndarray,
    b_doomed: np.ndarray | None = None,
    doomed_trajectories: int = 0,
) -> MarginCalibration:
    """``b0`` and the floor from B where the world model's trajectories leave the data (``b_exit``, ``(N,)``,
    one per trajectory; ``-inf`` where B is not finite), B on settled held-out frames (``b_data``, ``(M,)``)
    and B at the points the world model cannot bring back (``b_doomed``, ``(K,)``; ``None`` or empty: none),
    which lie on ``doomed_trajectories`` of the ``N``.

    Raises a one-line ``ValueError`` when fewer than ``MIN_EXITS`` trajectories left the data.
    """
    b_exit = np.asarray(b_exit, dtype=np.float64)
    b_data = np.asarray(b_data, dtype=np.float64)
    if b_exit.size < MIN_EXITS:
        raise ValueError(
            f"only {b_exit.size} of the world model's trajectories left the data (need {MIN_EXITS}): "
            "no margin can be calibrated from it (propagate more held-out latents: --off-data-starts)"
        )
    exit_b = float(np.quantile(b_exit, QUANTILE))
    doomed_share = doomed_trajectories / b_exit.size
    counted = b_doomed is not None and len(b_doomed) > 0 and doomed_share >= 1.0 - QUANTILE
    doomed_b = float(np.quantile(b_doomed, QUANTILE)) if counted else None
    level = exit_b if doomed_b is None else max(exit_b, doomed_b)
    median = float(np.median(b_data))
    b0 = max(0.0, min(level, median))
    floor = min(0.0, float(np.quantile(b_data, FLOOR_QUANTILE)))
    return MarginCalibration(
        b0=b0,
        barrier_floor=floor,
        exit_quantile_b=exit_b,
        doomed_quantile_b=doomed_b,
        doomed_share=doomed_share,
        data_median_b=median,
        capped=level > median,
        exits=int(b_exit.size),
    )


def write_margin(checkpoint: str | Path, calibration: MarginCalibration) -> Path:
    """Record ``b0`` and the floor in the idbf checkpoint's ``config.json`` (``filter_margin``,
    ``filter_barrier_floor``; written atomically); returns the file."""
    path = Path(checkpoint) / "config.json"
    config = json.loads(path.read_text())
    if config.get("type") != "idbf":
        raise ValueError(f"{checkpoint} holds a '{config.get('type')}' policy: only an idbf has a margin")
    config["filter_margin"] = round(calibration.b0, 4)
    config["filter_barrier_floor"] = round(calibration.barrier_floor, 4)
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(config, indent=4) + "\n")
    tmp.replace(path)
    return path
