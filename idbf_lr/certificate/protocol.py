"""What a filter needs of a trained model: the recursive encoder and the barrier model protocols.

Units: images ``(B, 3, H, W)`` float in ``[0, 1]`` (what ``lerobot``'s ``preprocess_observation`` puts
under ``"observation.image"``); actions ``(B, m)`` in the *env's* action units, the units of the base
policy's output after its postprocessor. An adapter for a model trained on normalised actions
``u_n = (u - c) / s`` folds the map into the dynamics: ``f_env = f - g c / s`` and ``g_env = g / s``
(still control-affine), so the filter's box and intervention stay in env units.

First step of an episode: ``x_{-1} = 0`` and ``u_{-1} = 0``; the world model must be trained with the same
convention for the first frame of each window. The ``idbf`` policy implements both protocols.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import torch


@runtime_checkable
class LatentEncoder(Protocol):
    """Recursive encoder ``x_k = E(I_k, x_{k-1}, u_{k-1})`` (all the ensemble-variance baseline needs)."""

    latent_dim: int
    action_dim: int

    def encode(self, image: torch.Tensor, x_prev: torch.Tensor, u_prev: torch.Tensor) -> torch.Tensor:
        """``image (B, 3, H, W)`` in ``[0, 1]``, ``x_prev (B, d)``, ``u_prev (B, m)`` -> ``x (B, d)``."""
        ...


@runtime_checkable
class LatentBarrierModel(LatentEncoder, Protocol):
    """What the iDBF-QP filter needs from a trained model: encoder, barrier, control-affine dynamics, and the
    run-time settings the checkpoint recommends with its barrier.

    Run-time settings (the filter reads them once, in ``idbf_lr.filters.barrier_filter.resolve_settings``;
    a ``SafetyFilteredConfig`` may override each):

    - ``alpha``: the slope of ``gamma`` the barrier was trained with, 1/s;
    - ``filter_margin``: the margin ``b0`` recommended with it, units of B (0 is the paper);
    - ``filter_memory_frames``: how many frames the filter's latent remembers (0: the unbounded recursion);
    - ``filter_settle_steps``: steps after a reset before a low B triggers the fallback;
    - ``filter_barrier_floor``: B below it is off the data: the fallback, units of B;
    - ``action_box``: ``(low (m,), high (m,))`` the action box the barrier was trained in, env units (the
      filter's box when its config names none).

    ``barrier`` must treat samples independently (eval mode: no batch statistics, no dropout), because
    ``dB/dx`` is taken for the whole batch at once as ``grad(B(x).sum(), x)``. A model may also offer
    ``barrier_with_gradient(x) -> (B (B,), dB/dx (B, d))`` in closed form (the ``idbf`` policy does);
    the filter then skips autograd and can trace the whole step (``TracedFilterStep``), and
    ``image_shape`` ``(C, H, W)``, against which the filter checks every observation.
    """

    alpha: float
    filter_margin: float
    filter_memory_frames: int
    filter_settle_steps: int
    filter_barrier_floor: float
    action_box: tuple[list[float], list[float]]

    def barrier(self, x: torch.Tensor) -> torch.Tensor:
        """``x (B, d)`` -> ``B(x) (B,)`` (``(B, 1)`` is accepted); differentiable in ``x``."""
        ...

    def dynamics(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``x (B, d)`` -> ``f (B, d)``, ``g (B, d, m)`` of ``dx/dt = f(x) + g(x) u`` (latent units per s)."""
        ...
