"""The barrier network B(x) on the latent state, with its closed-form gradient and optional envelope.

Where this sits: trainer -> checkpoint -> filter. Held by the ``idbf`` policy as ``barrier_net`` (its
state dict keys are part of every saved ``idbf`` checkpoint); the filter reaches it only through the
policy's ``barrier`` / ``barrier_with_gradient``.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor, nn

from idbf_lr.policies.networks import mlp, scalar_mlp_value_and_gradient

# Buffers of an input standardisation that older checkpoints saved (the identity unless its removed config
# flag `normalize_barrier_input` was on).
REMOVED_BUFFERS = ("input_mean", "input_std", "input_normalization_fitted")


class Barrier(nn.Module):
    """B(x) = MLP(x) - envelope_weight * q(x) / d: x (..., d) -> B (...), MLP d -> hidden -> 1, linear output.

    The envelope (`envelope_weight` > 0) is q(x) = (x - mu)^T Sigma^-1 (x - mu), the squared
    Mahalanobis distance to the training latents (running mean mu and covariance Sigma, updated by
    `observe` in training, saved with the weights), divided by d so it averages 1 on the data. An MLP with
    bounded slope grows at most linearly, so the quadratic makes {B >= 0} bounded: B is negative far from
    the data in every direction, also those the contrastive samples never reach.
    """

    def __init__(
        self,
        latent_dim: int,
        hidden_dims: tuple[int, ...],
        activation: str,
        envelope_weight: float = 0.0,
        envelope_momentum: float = 0.01,
    ) -> None:
        super().__init__()
        self.net = mlp(latent_dim, hidden_dims, 1, activation)
        self.envelope_weight, self.envelope_momentum = envelope_weight, envelope_momentum
        if envelope_weight > 0:  # only then, so checkpoints without the envelope keep their state dict
            self.register_buffer("envelope_mean", torch.zeros(latent_dim))
            self.register_buffer("envelope_covariance", torch.eye(latent_dim))
            self.register_buffer("envelope_precision", torch.eye(latent_dim))
            self.register_buffer("envelope_fitted", torch.zeros((), dtype=torch.bool))

    @torch.no_grad()
    def observe(self, x: Tensor) -> None:
        """Update the envelope's running mean and covariance with training latents x (N, d), N > d.

        The first call sets them; later calls move them by `envelope_momentum`. No-op without an envelope.
        """
        if self.envelope_weight <= 0:
            return
        x = x.detach()
        x = x[torch.isfinite(x).all(dim=1)]  # one bad batch must not poison the running statistics
        if x.shape[0] <= x.shape[1]:
            return
        x = x.to(torch.float64)
        mean, covariance = x.mean(dim=0), torch.cov(x.T)
        if self.envelope_fitted:
            m = self.envelope_momentum
            mean = (1 - m) * self.envelope_mean.to(torch.float64) + m * mean
            covariance = (1 - m) * self.envelope_covariance.to(torch.float64) + m * covariance
        # Ridge relative to the mean variance (absolute floor for constant latents), symmetric inverse.
        ridge = 1e-5 * covariance.diagonal().mean() + 1e-12
        eye = torch.eye(x.shape[1], dtype=torch.float64, device=x.device)
        factor, info = torch.linalg.cholesky_ex(covariance + ridge * eye)
        precision = torch.cholesky_inverse(factor) if int(info) == 0 else torch.linalg.pinv(covariance)
        precision = 0.5 * (precision + precision.T)
        self.envelope_mean.copy_(mean)
        self.envelope_covariance.copy_(covariance)
        self.envelope_precision.copy_(precision)
        self.envelope_fitted.fill_(True)

    def envelope(self, x: Tensor) -> tuple[Tensor, Tensor]:
        """Weighted envelope w q(x) / d (...) and its gradient (..., d) at x (..., d)."""
        centred = x - self.envelope_mean
        scaled = centred @ self.envelope_precision  # precision is symmetric
        scale = self.envelope_weight / x.shape[-1]
        return scale * (scaled * centred).sum(-1), 2.0 * scale * scaled

    def forward(self, x: Tensor) -> Tensor:
        """x (..., d) -> B (...)."""
        value = self.net(x).squeeze(-1)
        if self.envelope_weight > 0:
            value = value - self.envelope(x)[0]
        return value

    def value_and_gradient(self, x: Tensor, create_graph: bool = False) -> tuple[Tensor, Tensor]:
        """B (N,) and dB/dx (N, d) at x (N, d).

        `create_graph=True` (training: the ascent term differentiates through dB/dx) uses autograd and
        x may be part of a larger graph; otherwise the chain rule is applied by hand (no graph).
        """
        if not create_graph:
            x = x.detach()
            value, grad = scalar_mlp_value_and_gradient(self.net, x)
            if self.envelope_weight > 0:
                penalty, penalty_grad = self.envelope(x)
                value, grad = value - penalty, grad - penalty_grad
            return value, grad
        with torch.enable_grad():
            if not x.requires_grad:
                x = x.detach().requires_grad_(True)
            value = self(x)
            (grad,) = torch.autograd.grad(value.sum(), x, create_graph=create_graph)
        return value, grad

    def _load_from_state_dict(
        self, state_dict: dict[str, Any], prefix: str, *args: Any, **kwargs: Any
    ) -> None:
        """Drop `REMOVED_BUFFERS` of an older checkpoint when they are the identity (mean 0, std 1); raise a
        one-line ValueError otherwise (its B depends on them)."""
        old = {name: state_dict.pop(prefix + name, None) for name in REMOVED_BUFFERS}
        mean, std = old["input_mean"], old["input_std"]
        if (mean is not None and bool(mean.any())) or (std is not None and not bool((std == 1).all())):
            raise ValueError(
                f"weights '{prefix}input_mean' / 'input_std' standardise the barrier's input "
                "(normalize_barrier_input): that idbf variant was removed (see docs/journal for its results)."
            )
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)
