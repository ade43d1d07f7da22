"""The networks of one filter step and nothing else: the floor a filter step is measured against.

``BareNetworks`` runs the encoder ``E(I_k, x_{k-1}, u_{k-1})`` (one recursion, or the ``K`` copies of a
finite memory), ``B``, ``dB/dx``, ``f`` and ``g`` at the filter's batch; ``floor_call`` makes a timed callable
of it, frozen TorchScript like the filter's own graph or eager. ``idbf-lr bench filter`` and
``scripts/experiments/filter_step_profile.py`` time the filter beside it.
"""

from __future__ import annotations

import contextlib
import warnings

import torch
from torch import nn

from idbf_lr.filters.barrier_filter import encode_copies


class BareNetworks(nn.Module):
    """``(image (B, C, H, W), x_prevs (K, B, d), u_prevs (K, B, m)[, state (B, s)]) -> (latents (K, B, d),
    B (B,), dB/dx (B, d), f (B, d), g (B, d, m))``: the networks of a filter step and nothing else.

    ``K = 1`` is one recursion (``encode``); ``K > 1`` the copies of a finite memory (``encode_histories``),
    with ``B`` and the dynamics at the first copy's latent (any copy costs the same).
    """

    def __init__(self, model: nn.Module) -> None:
        super().__init__()
        self.model = model

    def forward(
        self,
        image: torch.Tensor,
        x_prevs: torch.Tensor,
        u_prevs: torch.Tensor,
        state: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, ...]:
        latents = encode_copies(self.model, image, x_prevs, u_prevs, state)
        barrier, grad = self.model.barrier_with_gradient(latents[0])
        f, g = self.model.dynamics(latents[0])
        return latents, barrier, grad, f, g


def floor_call(model: nn.Module, image: torch.Tensor, state: torch.Tensor | None, copies: int, trace: bool):
    """A callable ``(image, state) -> None`` running ``BareNetworks(model)`` on zero histories of ``copies``
    copies at ``image``'s batch size: frozen TorchScript traced at that shape (``trace``), else eager."""
    n = image.shape[0]
    x_prevs = torch.zeros(copies, n, model.latent_dim)
    u_prevs = torch.zeros(copies, n, model.action_dim)
    inputs = (image, x_prevs, u_prevs) if state is None else (image, x_prevs, u_prevs, state)
    graph = BareNetworks(model).eval()
    if trace:
        with torch.no_grad(), warnings.catch_warnings():
            warnings.simplefilter("ignore")
            graph = torch.jit.freeze(torch.jit.trace(graph, inputs, check_trace=False))

    forward = graph.forward  # as the filter calls its graph
    context = contextlib.nullcontext if trace else torch.no_grad  # a frozen graph records no autograd

    def call(image: torch.Tensor, state: torch.Tensor | None) -> None:
        with context():
            forward(image, x_prevs, u_prevs) if state is None else forward(image, x_prevs, u_prevs, state)

    call(image, state)  # warm up
    return call
