"""Control-affine latent dynamics ``dx/dt = f(x) + g(x) u``: the velocity and its spread over an ensemble.

One home for this arithmetic: the world model's multiple-shooting loss, the iDBF's contrastive
propagation and the ensemble-variance baseline all call it.
"""

from __future__ import annotations

import torch


def control_affine_velocity(f: torch.Tensor, g: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
    """``f + g u``: ``f (..., d)``, ``g (..., d, m)``, ``u (..., m)`` -> ``(..., d)`` latent units per s."""
    return f + (g @ u.unsqueeze(-1)).squeeze(-1)


def ensemble_velocity(
    f: torch.Tensor, g: torch.Tensor, candidates: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Mean and total variance over ``K`` ensemble heads of ``f_k(x) + g_k(x) u`` for many actions at once.

    Args:
        f: ``(B, K, d)`` drift of every head at each latent.
        g: ``(B, K, d, m)`` input matrices.
        candidates: ``(B, N, m)`` actions per latent.

    Returns:
        ``mean (B, N, d)``, the head-averaged velocity, and ``var (B, N)``: the sum over latent dims of
        the population variance over heads (divided by ``K``; zero for ``K = 1``), (latent units / s)^2.
    """
    velocity = f.unsqueeze(1) + torch.einsum("bkdm,bnm->bnkd", g, candidates)  # (B, N, K, d)
    return velocity.mean(dim=2), velocity.var(dim=2, unbiased=False).sum(dim=-1)
