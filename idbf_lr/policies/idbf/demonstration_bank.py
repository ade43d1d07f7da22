"""The demonstrations' actions at their latents: what the ``"data"`` fallback applies off the data.

An ``idbf`` checkpoint may carry a bank of ``K`` pairs (latent, demonstrated action) taken from held-out
demonstrations, with the length of each latent coordinate in the nearest-neighbour metric (its spread over
the bank). ``idbf-lr check --calibrate`` writes it
(``idbf_lr.eval.demonstration_bank``); the filter's ``FallbackConfig(mode="data")`` then applies, where it
stops trusting B, the action the demonstrator took at the nearest data latent. A vehicle that a zero
fallback would leave parked off the data (at rest, where the demonstrations never stood) drives back into it
the way the demonstrations drove.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

# The bank's tensors in an idbf checkpoint's weights, in the order of ``DemonstrationBank``'s fields.
BANK_TENSORS = ("bank_latents", "bank_actions", "bank_scale")


@dataclass(frozen=True)
class DemonstrationBank:
    """``K`` data latents and the actions demonstrated there.

    Attributes:
        latents: ``(K, d)`` float64 latents of settled demonstration frames.
        actions: ``(K, m)`` float64 the action applied at each, dataset (env) action units.
        scale: ``(d,)`` float64 > 0, the length of each latent coordinate in the nearest-neighbour metric.
    """

    latents: np.ndarray
    actions: np.ndarray
    scale: np.ndarray

    def __post_init__(self) -> None:
        k, d = np.shape(self.latents) if np.ndim(self.latents) == 2 else (0, -1)
        if d < 0 or k == 0:
            raise ValueError(
                f"DemonstrationBank.latents must be (K, d) with K >= 1, got {np.shape(self.latents)}"
            )
        if np.ndim(self.actions) != 2 or np.shape(self.actions)[0] != k:
            raise ValueError(
                f"DemonstrationBank.actions must be (K, m) = ({k}, m), got {np.shape(self.actions)}"
            )
        if np.shape(self.scale) != (d,) or not np.all(np.asarray(self.scale) > 0):
            raise ValueError(
                f"DemonstrationBank.scale must be ({d},) and > 0, got shape {np.shape(self.scale)}"
            )
        if not (np.isfinite(self.latents).all() and np.isfinite(self.actions).all()):
            raise ValueError("DemonstrationBank holds non-finite latents or actions")
        scaled = np.asarray(self.latents, dtype=np.float64) / np.asarray(self.scale, dtype=np.float64)
        object.__setattr__(self, "_scaled", scaled)
        object.__setattr__(self, "_squared_norms", np.einsum("kd,kd->k", scaled, scaled))

    @property
    def size(self) -> int:
        return int(np.shape(self.latents)[0])

    @property
    def action_dim(self) -> int:
        return int(np.shape(self.actions)[1])

    def nearest(self, x: np.ndarray) -> np.ndarray:
        """``(N,)`` int64 the index of the nearest bank latent to each row of ``x (N, d)`` (scaled Euclidean);
        ``-1`` for a non-finite row."""
        return self.nearest_k(x, 1)[:, 0]

    def nearest_k(self, x: np.ndarray, k: int) -> np.ndarray:
        """``(N, min(k, K))`` int64 the indices of the ``k`` nearest bank latents to each row of ``x (N, d)``
        (unordered); rows of ``-1`` where ``x`` is not finite."""
        x = np.asarray(x, dtype=np.float64)
        k = max(1, min(int(k), self.size))
        index = np.full((x.shape[0], k), -1, dtype=np.int64)
        finite = np.isfinite(x).all(axis=1)
        if finite.any():
            # ||q - l||^2 = ||q||^2 - 2 q.l + ||l||^2; ||q||^2 does not change which l are nearest
            scores = self._squared_norms[None, :] - 2.0 * (x[finite] / self.scale) @ self._scaled.T
            index[finite] = np.argpartition(scores, k - 1, axis=1)[:, :k]
        return index

    def actions_at(self, x: np.ndarray, neighbours: int = 1) -> np.ndarray:
        """``(N, m)`` float64 the mean demonstrated action of the ``neighbours`` nearest bank latents of each
        row of ``x (N, d)``; NaN rows where ``x`` is not finite."""
        index = self.nearest_k(x, neighbours)
        out = np.full((index.shape[0], self.action_dim), np.nan)
        found = index[:, 0] >= 0
        out[found] = self.actions[index[found]].mean(axis=1)
        return out

    def tensors(self) -> dict[str, torch.Tensor]:
        """``BANK_TENSORS`` name -> float32 tensor, as an idbf checkpoint stores them."""
        fields = (self.latents, self.actions, self.scale)
        return {
            name: torch.from_numpy(np.asarray(v)).float().contiguous()
            for name, v in zip(BANK_TENSORS, fields, strict=True)
        }

    @classmethod
    def from_tensors(cls, tensors: dict[str, torch.Tensor]) -> DemonstrationBank:
        """The bank of an idbf checkpoint's ``BANK_TENSORS``."""
        return cls(*(tensors[name].detach().double().cpu().numpy() for name in BANK_TENSORS))
