"""The barrier-model interface the filters are written against, and the recursive latent state.

Data flow: env -> dataset -> trainer -> checkpoint -> **filter** -> env. A trained checkpoint (the
``idbf`` / ``latent_world_model`` policy types) is adapted to the ``LatentBarrierModel`` protocol below;
the filters only see this protocol, never a checkpoint, a trainer or a dataset.

Units: images ``(B, 3, H, W)`` float in ``[0, 1]`` (what ``lerobot``'s ``preprocess_observation`` puts
under ``"observation.image"``); actions ``(B, m)`` in the *env's* action units, the units of the base
policy's output after its postprocessor. An adapter for a model trained on normalised actions
``u_n = (u - c) / s`` folds the map into the dynamics: ``f_env = f - g c / s`` and ``g_env = g / s``
(still control-affine), so the filter's box and intervention stay in env units.

First step of an episode: ``x_{-1} = 0`` and ``u_{-1} = 0``; the world model must be trained with the same
convention for the first frame of each window.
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
    """What the iDBF-QP filter needs from a trained model: encoder, barrier, control-affine dynamics,
    and ``alpha``, the slope of ``gamma(B) = alpha B`` the barrier was trained with (the ``idbf`` policy
    exposes all of these). The filter builds its ``ClassK`` from ``alpha`` so training and filter agree.

    ``barrier`` must treat samples independently (eval mode: no batch statistics, no dropout), because
    ``dB/dx`` is taken for the whole batch at once as ``grad(B(x).sum(), x)``.
    """

    alpha: float

    def barrier(self, x: torch.Tensor) -> torch.Tensor:
        """``x (B, d)`` -> ``B(x) (B,)`` (``(B, 1)`` is accepted); differentiable in ``x``."""
        ...

    def dynamics(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``x (B, d)`` -> ``f (B, d)``, ``g (B, d, m)`` of ``dx/dt = f(x) + g(x) u`` (latent units per s)."""
        ...


class LatentTracker:
    """Recursive latent state ``x_{k-1}, u_{k-1}`` of a batch of ``B`` envs, for one encoder.

    Call ``encode(image)`` to get ``x_k``, then ``commit(x_k, u_k, valid)`` with the action that was
    actually applied. Envs whose step was not finite keep their last finite latent.
    """

    def __init__(self, encoder: LatentEncoder) -> None:
        self.encoder = encoder
        self.x_prev: torch.Tensor | None = None  # (B, d)
        self.u_prev: torch.Tensor | None = None  # (B, m)

    @property
    def device(self) -> torch.device:
        """Where the encoder's parameters live (CPU for a parameter-free encoder)."""
        if isinstance(self.encoder, torch.nn.Module):
            for parameter in self.encoder.parameters():
                return parameter.device
        return torch.device("cpu")

    def reset(self, env_ids: torch.Tensor | list[int] | None = None) -> None:
        """Forget the state: of all envs (``env_ids=None``) or of the listed ones (zeros again)."""
        if env_ids is None or self.x_prev is None or self.u_prev is None:
            self.x_prev = self.u_prev = None
            return
        self.x_prev[env_ids] = 0.0
        self.u_prev[env_ids] = 0.0

    def encode(self, image: torch.Tensor) -> torch.Tensor:
        """``x_k (B, d)`` from ``image (B, 3, H, W)`` and the stored state (zeros at the first step).

        The image is moved to the encoder's device. A change of batch size starts every env afresh
        (LeRobot's vector envs keep it constant).
        """
        image, x_prev, u_prev = self.inputs(image)
        with torch.no_grad():
            x = self.encoder.encode(image, x_prev, u_prev)
        self.check_latent(x, image.shape[0])
        return x

    def inputs(self, image: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The encoder's inputs: ``image`` on its device, ``x_{k-1} (B, d)``, ``u_{k-1} (B, m)``."""
        n = image.shape[0]
        if self.x_prev is not None and self.u_prev is not None and self.x_prev.shape[0] == n:
            return image.to(self.x_prev.device), self.x_prev, self.u_prev
        image = image.to(self.device)  # first step (or a new batch size): start from zeros
        self.x_prev = torch.zeros(n, self.encoder.latent_dim, dtype=image.dtype, device=image.device)
        self.u_prev = torch.zeros(n, self.encoder.action_dim, dtype=image.dtype, device=image.device)
        return image, self.x_prev, self.u_prev

    def check_latent(self, x: torch.Tensor, n: int) -> None:
        """One-line error when an encoder returns a latent of the wrong shape."""
        if x.shape != (n, self.encoder.latent_dim):
            raise ValueError(
                f"encode returned shape {tuple(x.shape)}, expected ({n}, {self.encoder.latent_dim})"
            )

    def commit(self, x: torch.Tensor, u_applied: torch.Tensor, valid: torch.Tensor | None = None) -> None:
        """Store ``x_k (B, d)`` where ``valid (B,)`` (else keep ``x_{k-1}``; ``None``: all valid) and the
        applied ``u_k (B, m)``."""
        assert self.x_prev is not None
        with torch.inference_mode(False):
            x = x.detach().to(self.x_prev.dtype).clone()
            if valid is not None:
                keep = valid.to(device=x.device).reshape(-1, 1)
                x = torch.where(keep, x, self.x_prev.clone())
            self.x_prev = x
            self.u_prev = u_applied.detach().clone().to(dtype=self.x_prev.dtype, device=self.x_prev.device)
