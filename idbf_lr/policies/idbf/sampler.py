"""The contrastive sampler: latent states x_unsafe just off the demonstrations, where B must be negative.

Where this sits: the trainer's side of dataset -> trainer -> checkpoint. Per safe latent x_safe it draws
candidate actions, keeps those the frozen BC density finds unlikely at that state (pi_BC(u | s) below a
threshold, or its ratio to the action marginal; optionally at least a share of each batch, the least likely
first), and propagates each kept one through the world model's learned f + g u (paper: one dt; here
optionally longer, fixed or random horizons, and a support test that drops samples landing back on the
data).
The BC density is a separate ``bc_density`` checkpoint, loaded on first use and never saved with the
iDBF.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple

import torch
from torch import Tensor

if TYPE_CHECKING:
    from idbf_lr.policies.latent_world_model.modeling_latent_world_model import LatentWorldModel

THRESHOLD_MODES = ("density", "ratio")
HORIZON_MODES = ("fixed", "uniform")
# A candidate kept by its rank alone (`density_quantile`) stays an x_unsafe only where it lands farther from
# the recent safe latents than this share of a fresh batch's own safe latents do.
FRESH_DATA_QUANTILE = 0.95


@dataclass(frozen=True)
class ContrastiveSamplerConfig:
    """How x_unsafe is made: the fields of the same names on ``IDBFConfig`` (defaults and docs there and in
    docs/training.md), read off it by ``from_config``.
    """

    num_candidates: int
    density_threshold: float
    threshold_mode: str
    density_quantile: float
    contrastive_steps: int
    contrastive_horizon: str
    support_margin: float
    support_bank_size: int

    def __post_init__(self) -> None:
        if self.support_margin < 0 or self.support_bank_size < 1:
            raise ValueError(
                "`support_margin` must be >= 0 and `support_bank_size` >= 1, "
                f"got {self.support_margin}, {self.support_bank_size}."
            )
        if self.num_candidates < 1 or self.contrastive_steps < 1:
            raise ValueError(
                f"`num_candidates` and `contrastive_steps` must be >= 1, got {self.num_candidates}, {self.contrastive_steps}."
            )
        if not self.density_threshold > 0:
            raise ValueError(f"`density_threshold` must be > 0, got {self.density_threshold}.")
        if not 0 <= self.density_quantile < 1:
            raise ValueError(f"`density_quantile` must be in [0, 1), got {self.density_quantile}.")
        for name, allowed in (
            ("contrastive_horizon", HORIZON_MODES),
            ("threshold_mode", THRESHOLD_MODES),
        ):
            if getattr(self, name) not in allowed:
                raise ValueError(f"`{name}` must be one of {allowed}, got '{getattr(self, name)}'.")

    @classmethod
    def from_config(cls, config: Any) -> ContrastiveSamplerConfig:
        """The sampler's fields read off a config that has them (an ``IDBFConfig``)."""
        return cls(**{f.name: getattr(config, f.name) for f in fields(cls)})


class ContrastiveSamples(NamedTuple):
    """``x_unsafe (N_kept, d)`` (without gradient: data for B, not a path into f, g or E), the fraction of
    candidates the density threshold kept, the fraction of those the support test kept (1 when
    ``support_margin`` is 0) and the fraction of all candidates that became an x_unsafe by their rank alone
    (``density_quantile``; 0 when it is off or the threshold kept enough); scalar tensors."""

    x_unsafe: Tensor
    kept_fraction: Tensor
    support_fraction: Tensor
    rank_fraction: Tensor


class ContrastiveSampler:
    """Makes x_unsafe for L_iDBF from safe latents, a frozen BC density and the world model's dynamics.

    Args:
        config: ``ContrastiveSamplerConfig``.
        world_model: the ``LatentWorldModel`` whose ``predict`` propagates the kept candidates.
        action_dim: ``m``.
        bc_density_path: the frozen ``bc_density`` checkpoint, loaded on first use.
        device: where the BC density runs.
        action_box: (low, high), each (m,), the box candidates live in; ``None``: ``[-1, 1]^m``.
    """

    def __init__(
        self,
        config: ContrastiveSamplerConfig,
        world_model: LatentWorldModel,
        action_dim: int,
        bc_density_path: str | Path | None,
        device: str = "cpu",
        action_box: tuple[list[float], list[float]] | None = None,
    ) -> None:
        self.config = config
        self.world_model = world_model
        self.action_dim = action_dim
        self.action_box = (
            None if action_box is None else tuple(torch.tensor(b, dtype=torch.float32) for b in action_box)
        )
        self.bc_density_path = bc_density_path
        self.device = device
        self._bc = None
        self.support_bank = LatentSupportBank(config.support_bank_size)

    def bc_density(self):
        """``LoadedPolicy`` of the frozen BC density (weights without gradients)."""
        if self._bc is None:
            from idbf_lr.policies.loading import load_policy

            if not self.bc_density_path:
                raise ValueError("idbf training needs --policy.bc_density_path=<bc_density checkpoint>.")
            if not Path(self.bc_density_path).exists():
                raise FileNotFoundError(f"bc_density checkpoint not found: {self.bc_density_path}")
            loaded = load_policy(self.bc_density_path, "bc_density", device=self.device)
            loaded.policy.requires_grad_(False)
            self._bc = loaded
        return self._bc

    def condition(self, state: Tensor | None, image: Tensor) -> Tensor:
        """The BC density's input: the privileged ``state`` or the ``image``, as its checkpoint says."""
        if self.bc_density().policy.config.condition_on != "state":
            return image
        if state is None:
            raise ValueError(
                f"the BC density at {self.bc_density_path} is state-conditioned: the batch needs the state"
            )
        return state

    @torch.no_grad()
    def candidate_log_density(self, condition: Tensor, candidates: Tensor) -> Tensor:
        """log pi_BC(u | s) (or log of the ratio to the batch's action marginal) for candidates (N, n, m).

        `condition` is (N, s) raw state or (N, C, H, W) image, matching the BC checkpoint.
        """
        policy, preprocessor, _ = self.bc_density()
        key = policy.config.condition_key
        batch = preprocessor({key: condition})
        log_p = policy.log_prob(batch, candidates)  # (N, n)
        if self.config.threshold_mode == "ratio":
            rows = torch.randperm(condition.shape[0], device=condition.device)[:128]  # any order of frames
            mixture = policy.mixture({key: batch[key][rows]})
            flat = candidates.reshape(1, -1, candidates.shape[-1]).expand(mixture.logits.shape[0], -1, -1)
            per_state = mixture.log_prob(flat)  # (S, N * n): pi(u | s_j) for every candidate
            log_marginal = torch.logsumexp(per_state, dim=0) - math.log(per_state.shape[0])
            log_p = log_p - log_marginal.reshape(log_p.shape)
        return log_p

    def keep(self, condition: Tensor, candidates: Tensor) -> Tensor:
        """(N, n) bool: the candidates the density threshold keeps as unlikely."""
        return self.candidate_log_density(condition, candidates) < math.log(self.config.density_threshold)

    def rank_keep(self, log_density: Tensor, by_threshold: Tensor) -> Tensor:
        """(N, n) bool: the candidates kept by their rank alone. Where the threshold keeps fewer than
        ``density_quantile`` of the batch's candidates (a BC density nearly as flat as the action marginal),
        the batch's least likely ``density_quantile`` of them, less those the threshold kept; else none.
        ``log_density`` and ``by_threshold``: (N, n), as ``candidate_log_density`` and ``keep``."""
        q = self.config.density_quantile
        if q == 0 or by_threshold.float().mean() >= q:
            return torch.zeros_like(by_threshold)
        k = max(1, int(q * log_density.numel()))
        cutoff = log_density.flatten().kthvalue(k).values
        return (log_density <= cutoff) & ~by_threshold

    def draw_candidates(self, n: int, u_safe: Tensor | None = None, device: Any = None) -> Tensor:
        """(n, num_candidates, m) candidate actions, uniform in the action box.

        ``u_safe`` (n, m), the demonstrated actions, does not enter the draw; it is accepted so that callers
        which pass it keep working.
        """
        cfg, m = self.config, self.action_dim
        if self.action_box is None:
            return torch.rand(n, cfg.num_candidates, m, device=device) * 2.0 - 1.0
        low, high = (b.to(device) for b in self.action_box)
        return low + torch.rand(n, cfg.num_candidates, m, device=device) * (high - low)

    def sample(self, x_safe: Tensor, condition: Tensor, u_safe: Tensor | None = None) -> ContrastiveSamples:
        """Contrastive samples for safe latents x_safe (N, d); condition (N, ...) is the BC density's input
        at the same frames (``u_safe`` as in ``draw_candidates``). Every x_unsafe gets the hinge target
        B <= -eps_unsafe."""
        cfg = self.config
        candidates = self.draw_candidates(x_safe.shape[0], device=x_safe.device)
        log_density = self.candidate_log_density(condition, candidates)
        by_threshold = log_density < math.log(cfg.density_threshold)
        by_rank = self.rank_keep(log_density, by_threshold)
        fresh = None  # (N,) distance of this batch's safe latents to the bank, before they join it
        if cfg.support_margin > 0 or cfg.density_quantile > 0:
            if by_rank.any() and self.support_bank.latents is not None:
                fresh = self.support_bank.distance(x_safe)
            self.support_bank.add(x_safe)
        if fresh is None:  # nothing to test rank-kept candidates against yet
            by_rank = torch.zeros_like(by_rank)
        keep = by_threshold | by_rank
        rows, cols = keep.nonzero(as_tuple=True)
        one = keep.new_ones((), dtype=torch.float32)
        kept_fraction = by_threshold.float().mean()
        if rows.numel() == 0:
            return ContrastiveSamples(x_safe.new_zeros(0, x_safe.shape[1]), kept_fraction, one, 0 * one)
        u = candidates[rows, cols]  # (N_kept, m)
        u_seq = u.unsqueeze(1).expand(-1, cfg.contrastive_steps, -1)
        with torch.no_grad():  # x_unsafe is data for B, not a path into f, g or E
            trajectory = self.world_model.predict(x_safe[rows], u_seq)  # (N_kept, steps + 1, d)
        if cfg.contrastive_horizon == "uniform":
            horizon = torch.randint(1, cfg.contrastive_steps + 1, (rows.numel(),), device=x_safe.device)
        else:
            horizon = torch.full((rows.numel(),), cfg.contrastive_steps, device=x_safe.device)
        x_unsafe = trajectory[torch.arange(rows.numel(), device=x_safe.device), horizon]
        support_fraction, stays = one, torch.ones(rows.numel(), dtype=torch.bool, device=x_safe.device)
        ranked = by_rank[rows, cols]  # (N_kept,)
        if cfg.support_margin > 0 or ranked.any():
            distance = self.support_bank.distance(x_unsafe)
            if cfg.support_margin > 0:
                outside = distance > cfg.support_margin
                support_fraction = outside[~ranked].float().mean() if (~ranked).any() else one
                stays = outside | ranked
            if ranked.any():
                off_data = distance > torch.quantile(fresh, FRESH_DATA_QUANTILE)
                stays = torch.where(ranked, off_data, stays)
        rank_fraction = (ranked & stays).sum() / keep.numel()
        return ContrastiveSamples(x_unsafe[stays], kept_fraction, support_fraction, rank_fraction.float())


class LatentSupportBank:
    """The data's support in latent space: the most recent ``size`` safe latents (FIFO, detached).

    ``distance(x)`` is the distance from each x (N, d) to its nearest bank latent, with coordinates
    scaled by the bank's per-dimension std, so a margin is in units of the data's own spread. Not saved
    with the weights: it refills from the first batches of every run.
    """

    def __init__(self, size: int) -> None:
        self.size = size
        self.latents: Tensor | None = None

    @torch.no_grad()
    def add(self, x_safe: Tensor) -> None:
        """Append x_safe (N, d), dropping the oldest latents beyond ``size``."""
        x_safe = x_safe.detach()
        bank = x_safe if self.latents is None else torch.cat([self.latents.to(x_safe.device), x_safe])
        self.latents = bank[-self.size :]

    @torch.no_grad()
    def distance(self, x: Tensor, chunk: int = 4096) -> Tensor:
        """(N,) std-scaled distance from each row of x (N, d) to the nearest bank latent."""
        if self.latents is None:
            raise RuntimeError("LatentSupportBank.distance before any latent was added")
        bank = self.latents.to(x.device)
        mean = bank.mean(dim=0)
        std = bank.std(dim=0).clamp_min(1e-6) if bank.shape[0] > 1 else torch.ones_like(mean)
        bank_z = (bank - mean) / std
        x_z = (x.detach() - mean) / std
        if x_z.shape[0] == 0:
            return x_z.new_zeros(0)
        return torch.cat([torch.cdist(part, bank_z).min(dim=1).values for part in x_z.split(chunk)])
