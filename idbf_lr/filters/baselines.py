"""The paper's two sampling baselines, with the same ``ActionFilter`` interface as the iDBF-QP filter.

Data flow: env -> dataset -> trainer -> checkpoint -> **filter** -> env. The scores come from trained
models through callables supplied by the caller; this module never trains or loads them.

Each step, per env: draw ``n_candidates`` (paper: 200) actions uniformly in the action box, score them,
and apply the admissible candidate closest to ``u_ref`` (distance with each action dimension normalised
to ``[-1, 1]`` by the box, like the intervention metric). If no candidate is admissible, ``u_ref`` is
applied unfiltered (``FilterStatus.NO_ADMISSIBLE``), as in the paper.

- ``BCDensityFilter``: admissible where ``pi_BC(u | s) >= p`` (``density(batch, candidates)``, typically a
  mixture-Gaussian BC model on the privileged state ``"observation.state"``).
- ``EnsembleVarianceFilter``: admissible where the ensemble variance of ``f(x) + g(x) u`` is ``<= delta``
  (``variance(x, candidates)`` on the recursive latent ``x_k = E(I_k, x_{k-1}, u_{k-1})``; see
  ``ensemble_dynamics_variance``).

Everything is vectorised over envs ``B`` and candidates ``N``; candidates come from a seeded generator.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from idbf_lr.certificate.protocol import LatentEncoder
from idbf_lr.filters.latent import LatentTracker
from idbf_lr.filters.outcome import (
    FallbackConfig,
    FilterDiagnostics,
    FilterStatus,
    fallback_action,
    normalised_intervention,
)

Batch = dict[str, Any]


@dataclass(frozen=True)
class SamplingConfig:
    """Settings of a sampling baseline.

    Attributes:
        threshold: ``p`` (BC density; paper nav 0.32/0.35/0.38, driving 0.2/0.5/0.8) or ``delta``
            (ensemble variance; paper 0.0005/0.001/0.002).
        n_candidates: random actions per env and step (paper: 200).
        include_reference: also offer ``u_ref`` itself as a candidate (then an admissible ``u_ref`` is kept
            unchanged). Off by default: the paper samples only random actions.
        seed: seed of the candidate generator.
        fallback: action applied when ``u_ref`` is not finite.
    """

    threshold: float
    n_candidates: int = 200
    include_reference: bool = False
    seed: int = 0
    fallback: FallbackConfig = field(default_factory=FallbackConfig)

    def __post_init__(self) -> None:
        if self.n_candidates < 1:
            raise ValueError(f"SamplingConfig.n_candidates must be >= 1, got {self.n_candidates}")
        if not np.isfinite(self.threshold):
            raise ValueError(f"SamplingConfig.threshold must be finite, got {self.threshold}")


def closest_admissible(
    u_ref: torch.Tensor, candidates: torch.Tensor, admissible: torch.Tensor, scale: torch.Tensor | None = None
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Pick, per env, the admissible candidate closest to ``u_ref``.

    Args:
        u_ref: ``(B, m)``.
        candidates: ``(B, N, m)``.
        admissible: ``(B, N)`` bool.
        scale: optional ``(m,)``; distances are measured on ``(u - u_ref) / scale``.

    Returns:
        ``index (B,)`` of the chosen candidate (0 where none), ``found (B,)`` bool,
        ``n_admissible (B,)`` int64.
    """
    diff = candidates - u_ref.unsqueeze(1)
    if scale is not None:
        diff = diff / scale
    dist = (diff**2).sum(dim=-1).masked_fill(~admissible, float("inf"))
    index = dist.argmin(dim=1)
    found = admissible.any(dim=1)
    return torch.where(found, index, 0), found, admissible.sum(dim=1)


class SamplingFilter:
    """Shared machinery of the sampling baselines; subclasses score candidates and say which pass.

    Args:
        action_low, action_high: ``(m,)`` action box, env action units.
        config: ``SamplingConfig``.
    """

    networks: tuple[torch.nn.Module, ...] = ()

    def __init__(
        self,
        action_low: np.ndarray | list[float],
        action_high: np.ndarray | list[float],
        config: SamplingConfig,
    ) -> None:
        self.low = torch.as_tensor(np.asarray(action_low, dtype=np.float64))
        self.high = torch.as_tensor(np.asarray(action_high, dtype=np.float64))
        if self.low.shape != self.high.shape or self.low.ndim != 1 or not bool((self.low < self.high).all()):
            raise ValueError(f"action box needs low < high of shape (m,), got {self.low} and {self.high}")
        self.config = config
        self.generator = torch.Generator().manual_seed(config.seed)

    def reset(self, env_ids: torch.Tensor | list[int] | None = None) -> None:
        """Start new episodes (the candidate generator is not reseeded)."""

    def score(
        self, batch: Batch, candidates: torch.Tensor, dtype: torch.dtype
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Scores ``(B, N)`` of ``candidates (B, N, m)`` (float64; hand them to models as ``dtype``) and
        a ``(B,)`` bool of envs whose inputs were finite."""
        raise NotImplementedError

    def passes(self, score: torch.Tensor) -> torch.Tensor:
        """``(B, N)`` bool: which scores make a candidate admissible."""
        raise NotImplementedError

    def sample_candidates(self, n_envs: int) -> torch.Tensor:
        """``(B, N, m)`` float64 actions, uniform in the box."""
        m = self.low.shape[0]
        unit = torch.rand(n_envs, self.config.n_candidates, m, generator=self.generator, dtype=torch.float64)
        return self.low + unit * (self.high - self.low)

    def filter(self, batch: Batch, u_ref: torch.Tensor) -> tuple[torch.Tensor, FilterDiagnostics]:
        """``u_ref (B, m)`` -> ``u (B, m)`` (dtype and device of ``u_ref``) and diagnostics.

        Non-finite ``u_ref``, observation or scores give the fallback action (``FilterStatus.NONFINITE``).
        """
        start = time.perf_counter()
        ref = u_ref.detach().to("cpu", torch.float64)
        n = ref.shape[0]
        safe_ref = torch.nan_to_num(ref, nan=0.0, posinf=0.0, neginf=0.0)
        candidates = self.sample_candidates(n)
        if self.config.include_reference:
            candidates = torch.cat([safe_ref.unsqueeze(1), candidates], dim=1)  # candidate 0 is u_ref

        select_start = time.perf_counter()
        score, finite_inputs = self.score(batch, candidates, u_ref.dtype)
        score = torch.as_tensor(score).detach().to("cpu", torch.float64)
        if score.shape != candidates.shape[:2]:
            raise ValueError(
                f"scores have shape {tuple(score.shape)}, expected {tuple(candidates.shape[:2])}"
            )
        finite = torch.isfinite(ref).all(dim=1) & finite_inputs.cpu() & torch.isfinite(score).all(dim=1)
        admissible = self.passes(score) & finite.unsqueeze(1)
        index, found, n_admissible = closest_admissible(
            safe_ref, candidates, admissible, 0.5 * (self.high - self.low)
        )
        chosen = candidates[torch.arange(n), index]
        solve_time = time.perf_counter() - select_start

        u = torch.where(found.unsqueeze(1), chosen, ref)
        status = torch.full((n,), int(FilterStatus.NO_ADMISSIBLE), dtype=torch.int64)
        status[found] = int(FilterStatus.SAMPLED)
        if self.config.include_reference:
            status[found & (index == 0)] = int(FilterStatus.UNCHANGED)
        bad = ~finite
        if bool(bad.any()):
            fb = fallback_action(ref[bad].numpy(), self.low.numpy(), self.high.numpy(), self.config.fallback)
            u[bad] = torch.from_numpy(fb)
            status[bad] = int(FilterStatus.NONFINITE)
        self._commit(u)

        diagnostics = FilterDiagnostics(
            u_ref=ref,
            u=u,
            intervention=normalised_intervention(u, ref, self.low, self.high),
            status=status,
            step_time_s=time.perf_counter() - start,
            solve_time_s=solve_time,
            n_admissible=n_admissible,
        )
        return u.to(dtype=u_ref.dtype, device=u_ref.device), diagnostics

    def _commit(self, u: torch.Tensor) -> None:
        """Hook for filters with recursive state; called with the applied ``u (B, m)``."""


class BCDensityFilter(SamplingFilter):
    """Admissible where ``pi_BC(u | s) >= p``.

    Args:
        density: ``density(batch, candidates (B, N, m)) -> (B, N)`` density values (not log-densities).
        action_low, action_high, config: see ``SamplingFilter``; ``config.threshold`` is ``p``.
        networks: the nn.Modules behind ``density`` (so the wrapper's ``.eval()`` reaches them).
    """

    def __init__(
        self,
        density: Callable[[Batch, torch.Tensor], torch.Tensor],
        action_low: np.ndarray | list[float],
        action_high: np.ndarray | list[float],
        config: SamplingConfig,
        networks: tuple[torch.nn.Module, ...] = (),
    ) -> None:
        super().__init__(action_low, action_high, config)
        self.density = density
        self.networks = networks

    def score(
        self, batch: Batch, candidates: torch.Tensor, dtype: torch.dtype
    ) -> tuple[torch.Tensor, torch.Tensor]:
        with torch.no_grad():
            density = torch.as_tensor(self.density(batch, candidates.to(dtype)))
        return density, torch.ones(candidates.shape[0], dtype=torch.bool)

    def passes(self, score: torch.Tensor) -> torch.Tensor:
        return score >= self.config.threshold


class EnsembleVarianceFilter(SamplingFilter):
    """Admissible where the ensemble variance of the latent dynamics ``f + g u`` is ``<= delta``.

    Keeps the recursive latent state like the iDBF-QP filter (``LatentTracker``, committed with the
    applied action).

    Args:
        encoder: the recursive encoder (``LatentEncoder``).
        variance: ``variance(x (B, d), candidates (B, N, m)) -> (B, N)``, e.g.
            ``lambda x, c: world_model.ensemble_velocity(x, c)[1]``.
        action_low, action_high, config: see ``SamplingFilter``; ``config.threshold`` is ``delta``.
        image_key: observation key of the ``(B, 3, H, W)`` image in ``[0, 1]``.
        networks: the nn.Modules behind ``encoder`` and ``variance``.
    """

    def __init__(
        self,
        encoder: LatentEncoder,
        variance: Callable[[torch.Tensor, torch.Tensor], torch.Tensor],
        action_low: np.ndarray | list[float],
        action_high: np.ndarray | list[float],
        config: SamplingConfig,
        image_key: str = "observation.image",
        networks: tuple[torch.nn.Module, ...] = (),
    ) -> None:
        super().__init__(action_low, action_high, config)
        self.variance = variance
        self.image_key = image_key
        self.latent = LatentTracker(encoder)
        self.networks = networks
        self._x: torch.Tensor | None = None
        self._x_valid: torch.Tensor | None = None

    def reset(self, env_ids: torch.Tensor | list[int] | None = None) -> None:
        self.latent.reset(env_ids)

    def score(
        self, batch: Batch, candidates: torch.Tensor, dtype: torch.dtype
    ) -> tuple[torch.Tensor, torch.Tensor]:
        image = batch[self.image_key]
        if image.ndim == 3:
            image = image.unsqueeze(0)
        finite_obs = torch.isfinite(image).flatten(1).all(dim=1)
        if not bool(finite_obs.all()):
            image = torch.nan_to_num(image, nan=0.0, posinf=1.0, neginf=0.0)
        x = self.latent.encode(image, self.latent.observed_state(batch))
        self._x, self._x_valid = x, (finite_obs & torch.isfinite(x).all(dim=1)).cpu()
        with torch.no_grad():
            variance = torch.as_tensor(self.variance(x, candidates.to(dtype=x.dtype, device=x.device)))
        return variance, self._x_valid

    def passes(self, score: torch.Tensor) -> torch.Tensor:
        return score <= self.config.threshold

    def _commit(self, u: torch.Tensor) -> None:
        assert self._x is not None and self._x_valid is not None
        self.latent.commit(self._x, u.to(self._x.device), valid=self._x_valid)
