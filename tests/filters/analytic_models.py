"""Analytic stand-ins for the trained models, so the filters' behaviour can be checked exactly.

``DiscBarrierModel``: the latent is the true 2-D position, written into the image's first pixel row as
``(x + 2) / 4`` (so it stays in ``[0, 1]`` for ``|x| < 2``); ``B(x) = 1 - ||x||^2`` (the unit disc is
safe), ``f = 0``, ``g = I``. With ``gamma(B) = alpha (B - b0)`` the QP constraint is
``-2 x^T u + alpha (1 - ||x||^2 - b0) >= 0``.
"""

from __future__ import annotations

import torch

IMAGE_SHAPE = (3, 8, 8)


def position_image(positions: torch.Tensor) -> torch.Tensor:
    """``(B, 2)`` positions -> ``(B, 3, 8, 8)`` images in ``[0, 1]`` that encode them."""
    positions = torch.as_tensor(positions, dtype=torch.float32).reshape(-1, 2)
    # A fixed texture, so the image looks like a camera's (not constant) to the out-of-distribution check.
    texture = torch.linspace(0.2, 0.8, IMAGE_SHAPE[0] * IMAGE_SHAPE[1] * IMAGE_SHAPE[2]).reshape(IMAGE_SHAPE)
    image = texture.expand(positions.shape[0], *IMAGE_SHAPE).clone()
    image[:, 0, 0, :2] = (positions + 2.0) / 4.0
    return image


class DiscBarrierModel(torch.nn.Module):
    """``LatentBarrierModel`` with latent = position, ``B = 1 - ||x||^2``, ``f = 0``, ``g = I``.

    Records the ``(x_prev, u_prev)`` each ``encode`` call received, to check the recursion.
    """

    latent_dim = 2
    action_dim = 2
    # The run-time settings a checkpoint recommends (``LatentBarrierModel``): the paper's.
    filter_margin = 0.0
    filter_memory_frames = 0
    filter_settle_steps = 0
    filter_barrier_floor = 0.0
    action_box = ([-1.0, -1.0], [1.0, 1.0])

    def __init__(self, alpha: float = 1.0) -> None:
        super().__init__()
        self.alpha = alpha
        self.calls: list[tuple[torch.Tensor, torch.Tensor]] = []

    def encode(self, image: torch.Tensor, x_prev: torch.Tensor, u_prev: torch.Tensor) -> torch.Tensor:
        self.calls.append((x_prev.clone(), u_prev.clone()))
        return 4.0 * image[:, 0, 0, :2] - 2.0

    def barrier(self, x: torch.Tensor) -> torch.Tensor:
        return 1.0 - (x**2).sum(dim=-1)

    def dynamics(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        n = x.shape[0]
        return torch.zeros_like(x), torch.eye(2, dtype=x.dtype).expand(n, 2, 2).clone()


def disc_projection(x: torch.Tensor, u_ref: torch.Tensor, alpha: float = 1.0) -> torch.Tensor:
    """The exact filtered action for ``DiscBarrierModel`` without an active box: project ``u_ref`` onto
    ``{u : -2 x^T u >= -alpha (1 - ||x||^2)}``."""
    a = -2.0 * x
    b = -alpha * (1.0 - (x**2).sum(-1))
    violation = torch.clamp(b - (a * u_ref).sum(-1), min=0.0)
    step = torch.where(violation > 0, violation / (a**2).sum(-1).clamp_min(1e-300), 0.0)
    return u_ref + step.unsqueeze(-1) * a
