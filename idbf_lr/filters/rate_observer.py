"""How much slower B rises than the world model predicts, per env: the filter's answer to a persistent disturbance.

Data flow: the filter step's ``B``, ``dB/dx f`` and ``dB/dx g`` at each observation and the action it applied
-> **the observer** -> a tightening of the next step's constraint.

The iDBF-QP asks ``dB/dx (f + g u) >= -alpha (B - b0)`` of the world model's prediction. An actuator that pulls
to one side, a slope or a worn wheel moves the system as the model does not: the constraint holds on paper,
B does not rise, and the filter settles just outside what it should keep (its margin asks for a rise that never
comes). With a gain ``lambda`` in (0, 1] the observer keeps, per env, an exponential average of the miss

    r_k = (B_k - B_{k-1}) / dt - (dB/dx f + dB/dx g u)_{k-1}        (1/s)
    d_k = (1 - lambda) d_{k-1} + lambda r_k,

and the constraint asks ``max(0, -d_k)`` more of the model: ``dB/dx (f + g u) >= -alpha (B - b0) + max(0, -d)``.
Only a shortfall tightens (a system that does better than its model is not given more room), so with no
disturbance the average learns only the model's own error (its prediction error, the noise of B, the second-order
part of a step that a rate misses): a little more conservative than the paper's filter, never less. This is the integral action of a
disturbance observer on the barrier's rate (e.g. Alan et al., "Disturbance observers for robust safety-critical
control with control barrier functions", 2022), applied to the learned latent B. A step whose prediction is not
finite (a fallback that holds an action dimension, an unusable frame) records nothing; the next step's residual
then waits for a finite one. ``reset`` clears the envs that start a new episode.
"""

from __future__ import annotations

import numpy as np


class BarrierRateObserver:
    """Per-env average ``d (B,)`` of the observed minus the predicted rate of B (1/s) and the tightening it gives.

    Args:
        gain: ``lambda`` in (0, 1], the weight of the newest residual.
        dt: seconds between two filter steps (the barrier model's ``dt``).
    """

    def __init__(self, gain: float, dt: float) -> None:
        if not 0.0 < gain <= 1.0:
            raise ValueError(f"disturbance_gain must be in (0, 1] (0 turns the observer off), got {gain}")
        if not dt > 0:
            raise ValueError(f"the barrier model's dt must be positive seconds, got {dt}")
        self.gain, self.dt = float(gain), float(dt)
        self.average: np.ndarray | None = None  # (B,) d, 1/s
        self._barrier: np.ndarray | None = None  # (B,) B at the last recorded step, NaN: none
        self._predicted_rate: np.ndarray | None = None  # (B,) dB/dx (f + g u) there, NaN: none

    def tightening(self, barrier: np.ndarray) -> np.ndarray:
        """``(B,)`` float64 ``max(0, -d)`` (1/s, >= 0) to add to the constraint's offset at this step, after
        folding in the residual from the last recorded step to ``barrier (B,)`` (B at this observation)."""
        barrier = np.asarray(barrier, dtype=np.float64)
        if self.average is None or len(self.average) != len(barrier):
            self.average = np.zeros(len(barrier))
            self._barrier = np.full(len(barrier), np.nan)
            self._predicted_rate = np.full(len(barrier), np.nan)
        residual = (barrier - self._barrier) / self.dt - self._predicted_rate
        seen = np.isfinite(residual)
        self.average[seen] += self.gain * (residual[seen] - self.average[seen])
        return np.maximum(0.0, -self.average)

    def current(self, n: int) -> np.ndarray:
        """``(n,)`` float64 ``max(0, -d)`` as it stands (zeros before the first step), without folding in a
        new residual: the tightening a chunk's imagined steps keep (the world model imagines no disturbance,
        so nothing along the chunk can be observed; the one seen so far is assumed to persist)."""
        if self.average is None or len(self.average) != n:
            return np.zeros(n)
        return np.maximum(0.0, -self.average)

    def record(self, barrier: np.ndarray, lie_f: np.ndarray, lie_g: np.ndarray, u: np.ndarray) -> None:
        """Keep this step's ``B (B,)`` and predicted rate ``lie_f (B,) + lie_g (B, m) . u (B, m)`` (the applied
        action, env units) for the next step's residual; non-finite entries record nothing."""
        if self.average is None:
            return
        with np.errstate(invalid="ignore"):
            self._barrier = np.asarray(barrier, dtype=np.float64).copy()
            self._predicted_rate = np.asarray(lie_f, dtype=np.float64) + np.einsum(
                "bm,bm->b", np.asarray(lie_g, dtype=np.float64), np.asarray(u, dtype=np.float64)
            )

    def reset(self, env_ids: list[int] | None = None) -> None:
        """Forget the listed envs' history (all: ``None``), as at their episode start."""
        if self.average is None:
            return
        if env_ids is None:
            self.average = self._barrier = self._predicted_rate = None
            return
        self.average[env_ids] = 0.0
        self._barrier[env_ids] = np.nan
        self._predicted_rate[env_ids] = np.nan
