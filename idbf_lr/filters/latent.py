"""The recursive latent state ``x_{k-1}, u_{k-1}`` a filter keeps for each env of a batch.

Data flow: env -> dataset -> trainer -> checkpoint -> **filter** -> env. The encoder is seen through the
``LatentEncoder`` protocol (``idbf_lr.certificate.protocol``), never as a checkpoint or a trainer.

Units and the first-step convention (``x_{-1} = 0``, ``u_{-1} = 0``) are the protocol's.
"""

from __future__ import annotations

import torch

from idbf_lr.certificate.protocol import LatentEncoder


class LatentTracker:
    """Recursive latent state ``x_{k-1}, u_{k-1}`` of a batch of ``B`` envs, for one encoder.

    Call ``encode(image)`` to get ``x_k``, then ``commit(x_k, u_k, valid)`` with the action that was
    actually applied. Envs whose step was not finite keep their last finite latent.
    """

    def __init__(self, encoder: LatentEncoder, state_key: str | None = None) -> None:
        self.encoder = encoder
        # Where an encoder with proprioception finds the state: its config's ``state_key`` by default.
        self.state_key = state_key or getattr(
            getattr(encoder, "config", None), "state_key", "observation.state"
        )
        self.x_prev: torch.Tensor | None = None  # (B, d)
        self.u_prev: torch.Tensor | None = None  # (B, m)
        # I_{k-1} (B, C, H, W) for encoders that read it (``uses_previous_image``); None: no previous frame.
        self.uses_previous_image = bool(getattr(encoder, "uses_previous_image", False))
        self.image_prev: torch.Tensor | None = None
        self._image: torch.Tensor | None = None  # the frame of the step being filtered
        # Encoders with proprioception (``uses_proprio``) also read the raw state s_k of the step.
        self.uses_proprio = bool(getattr(encoder, "uses_proprio", False))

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
            self.x_prev = self.u_prev = self.image_prev = None
            return
        self.x_prev[env_ids] = 0.0
        self.u_prev[env_ids] = 0.0
        if self.image_prev is not None:
            self.image_prev[env_ids] = float("nan")  # no previous frame: the next step has no motion

    def encode(self, image: torch.Tensor, state: torch.Tensor | None = None) -> torch.Tensor:
        """``x_k (B, d)`` from ``image (B, 3, H, W)`` and the stored state (zeros at the first step).

        The image is moved to the encoder's device. A change of batch size starts every env afresh
        (LeRobot's vector envs keep it constant). ``state (B, s)``: the raw observed state, passed on to
        an encoder with proprioception (``uses_proprio``).
        """
        image, x_prev, u_prev = self.inputs(image)
        extra = {}
        if self.uses_proprio:
            extra["state"] = None if state is None else state.to(device=image.device, dtype=image.dtype)
        with torch.no_grad():
            if self.uses_previous_image:
                self._image = image
                previous = self.image_prev if self.image_prev is not None else image
                # A NaN previous frame marks an env that just started: it has no motion yet.
                fresh = torch.isnan(previous.flatten(1)[:, 0]).reshape(-1, 1, 1, 1)
                x = self.encoder.encode(image, x_prev, u_prev, torch.where(fresh, image, previous), **extra)
            else:
                x = self.encoder.encode(image, x_prev, u_prev, **extra)
        self.check_latent(x, image.shape[0])
        return x

    def observed_state(self, batch: dict) -> torch.Tensor | None:
        """``batch[state_key] (B, s)`` for an encoder with proprioception, else None; a one-line error when
        such an encoder's observation has no state."""
        if not self.uses_proprio:
            return None
        if self.state_key not in batch:
            raise ValueError(
                f"this world model's encoder reads '{self.state_key}' (proprio_state_indices), which the "
                f"observation lacks (keys: {sorted(batch)})"
            )
        state = torch.as_tensor(batch[self.state_key])
        return state.unsqueeze(0) if state.ndim == 1 else state

    def inputs(self, image: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The encoder's inputs: ``image`` on its device, ``x_{k-1} (B, d)``, ``u_{k-1} (B, m)``."""
        n = image.shape[0]
        if self.x_prev is not None and self.u_prev is not None and self.x_prev.shape[0] == n:
            return image.to(self.x_prev.device), self.x_prev, self.u_prev
        image = image.to(self.device)  # first step (or a new batch size): start from zeros
        self.image_prev = None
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
            if self.uses_previous_image and self._image is not None:
                image = self._image.detach().clone()
                if valid is not None and self.image_prev is not None:
                    keep = valid.to(device=image.device).reshape(-1, 1, 1, 1)
                    image = torch.where(keep, image, self.image_prev)
                self.image_prev = image
