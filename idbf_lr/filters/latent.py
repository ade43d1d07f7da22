"""The recursive latent state a filter keeps for each env of a batch: ``x_{k-1}``, ``u_{k-1}``, steps since reset.

Data flow: env -> dataset -> trainer -> checkpoint -> **filter** -> env. The encoder is seen through the
``LatentEncoder`` protocol (``idbf_lr.certificate.protocol``), never as a checkpoint or a trainer.

Units and the first-step convention (``x_{-1} = 0``, ``u_{-1} = 0``) are the protocol's.
"""

from __future__ import annotations

import contextlib

import numpy as np
import torch

from idbf_lr.certificate.protocol import LatentEncoder
from idbf_lr.filters.conversions import tensor_of_floats


class LatentTracker:
    """Recursive latent ``x_k = E(I_k, x_{k-1}, u_{k-1})`` of a batch of ``B`` envs, unbounded or with a
    finite memory.

    Call ``encode(image)`` to get ``x_k``, then ``commit(x_k, u_k, valid)`` with the action that was
    actually applied. Envs whose step was not valid keep their last latent.

    ``memory_frames = 0`` is the paper's recursion, run from ``x = 0`` at each reset for the whole episode.
    A recursive encoder is trained on sequences of a few dozen frames from ``x = 0``; run unbounded over a
    long episode its latent can wander off everything it was trained on while the robot does nothing
    unusual. With ``memory_frames > 0`` the tracker runs ``copies`` recursions on the same frames and
    actions, restarts one of them from zeros every ``memory_frames / copies`` steps and reports the oldest:
    once the episode is older than ``memory_frames``, every latent it returns is encoded from the last
    ``memory_frames - memory_frames / copies + 1`` to ``memory_frames`` frames (the current one included), as
    the training sequences were; before that it equals the unbounded recursion. The copies run as one
    batched recursion with one CNN pass when the encoder offers ``encode_histories`` (the world models do).

    A traced filter step runs the copies and the networks as one graph: ``histories(image)`` gives its
    inputs (every copy's ``x_{k-1}``, ``u_{k-1}`` and which copy to report), and ``commit(x, u, latents=...)``
    takes every copy's new latent back.

    State (all of it; ``None`` before the first step): ``x_prevs (K, B, d)`` and ``u_prevs (K, B, m)`` of the
    ``K`` copies (``K = 1`` unbounded), ``steps (B,)`` committed since each env's reset (an int64 tensor
    sharing memory with a NumPy array, so the per-step bookkeeping stays in NumPy) and ``x_prev (B, d)`` the
    latent reported at the last step. ``x_prev`` may share memory with ``x_prevs[0]`` (a traced step's outputs
    with ``K = 1``): write both or neither in place, as ``reset`` does. None of it is an inference tensor.
    """

    def __init__(
        self,
        encoder: LatentEncoder,
        memory_frames: int = 0,
        copies: int = 4,
        state_key: str | None = None,
    ) -> None:
        if memory_frames < 0:
            raise ValueError(f"memory_frames must be >= 0 (0: unbounded), got {memory_frames}")
        if memory_frames and copies < 2:
            raise ValueError(f"a finite memory needs at least 2 copies of the recursion, got {copies}")
        if memory_frames and memory_frames < copies:
            raise ValueError(
                f"memory_frames ({memory_frames}) must be at least the number of copies ({copies})"
            )
        self.encoder = encoder
        self.memory_frames = memory_frames
        self.copies = copies if memory_frames else 1
        self.stride = -(-memory_frames // copies) if memory_frames else 0  # steps between two restarts
        self.cycle = self.stride * self.copies  # each copy restarts once per cycle
        # Where an encoder with proprioception finds the state: its config's ``state_key`` by default.
        self.state_key = state_key or getattr(
            getattr(encoder, "config", None), "state_key", "observation.state"
        )
        self.uses_proprio = bool(getattr(encoder, "uses_proprio", False))  # encode also reads s_k
        self.x_prevs: torch.Tensor | None = None
        self.u_prevs: torch.Tensor | None = None
        self.steps: torch.Tensor | None = None
        self.x_prev: torch.Tensor | None = None
        self._steps: np.ndarray | None = None  # (B,) int64, the memory behind ``steps``
        self._latents: torch.Tensor | None = None  # (K, B, d) of the step being filtered
        self._offsets = np.arange(self.copies)[:, None] * self.stride  # (K, 1) each copy's first restart
        self._offset_list = self._offsets[:, 0].tolist()
        self._copy_index: list[torch.Tensor] = []  # (1,) int64 tensors 0 .. K - 1, for one env
        self._envs: torch.Tensor | None = None  # (B,) arange, for picking the reported copy
        self._first_copy: torch.Tensor | None = None  # (B,) zeros: the reported copy when K = 1

    @property
    def device(self) -> torch.device:
        """Where the encoder's parameters live (CPU for a parameter-free encoder)."""
        if isinstance(self.encoder, torch.nn.Module):
            for parameter in self.encoder.parameters():
                return parameter.device
        return torch.device("cpu")

    @property
    def u_prev(self) -> torch.Tensor | None:
        """``(B, m)`` the action applied at the last step (zeros after a reset)."""
        return None if self.u_prevs is None else self.u_prevs[0]

    def reset(self, env_ids: torch.Tensor | list[int] | None = None) -> None:
        """Forget the state: of all envs (``env_ids=None``) or of the listed ones (zeros again)."""
        if env_ids is None or self.steps is None:
            self.x_prevs = self.u_prevs = self.steps = self.x_prev = self._steps = None
            return
        with _state_mode():
            self.x_prevs[:, env_ids] = 0.0
            self.u_prevs[:, env_ids] = 0.0
            self.x_prev[env_ids] = 0.0
        self._steps[np.asarray(env_ids.cpu() if isinstance(env_ids, torch.Tensor) else env_ids)] = 0

    def ages(self) -> torch.Tensor:
        """``(K, B)`` frames each copy has seen before the step being filtered."""
        return torch.from_numpy(self._ages())

    def _ages(self) -> np.ndarray:
        """``ages()`` as a ``(K, B)`` int64 NumPy array."""
        assert self._steps is not None
        t = self._steps[None, :]
        if not self.memory_frames:
            return t
        return np.where(t < self._offsets, t, (t - self._offsets) % self.cycle)

    def oldest(self) -> np.ndarray:
        """``(B,)`` int64: the copy each env reports (the one that has seen the most frames)."""
        if self.copies == 1:
            return np.zeros(self._steps.shape[0], dtype=np.int64)
        return self._ages().argmax(axis=0)

    def _ages_of_one_env(self) -> list[int]:
        """``ages()[:, 0]`` of a one-env batch in Python ints (a NumPy call costs more than this)."""
        t, cycle = int(self._steps[0]), self.cycle
        return [t if t < offset else (t - offset) % cycle for offset in self._offset_list]

    def _oldest_tensor(self) -> torch.Tensor:
        """``oldest()`` as a ``(B,)`` int64 tensor on the state's device; one env: a kept tensor per copy."""
        if self.copies == 1:
            return self._first_copy
        if self._steps.shape[0] == 1:
            ages = self._ages_of_one_env()
            return self._copy_index[ages.index(max(ages))]  # the first oldest, as argmax
        return torch.from_numpy(self.oldest()).to(self.x_prevs.device)

    def inputs(self, image: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The unbounded recursion's inputs: ``image`` on the encoder's device, ``x_{k-1} (B, d)``,
        ``u_{k-1} (B, m)``; zeros at an episode's first step or after a change of batch size (LeRobot's
        vector envs keep it constant)."""
        if self.memory_frames:
            raise ValueError("a tracker with finite memory has several recursions: call histories")
        self._start(image)
        return image.to(self.x_prevs.device), self.x_prevs[0], self.u_prevs[0]

    def histories(self, image: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """Every copy's inputs, for a step that runs the copies itself (``TracedFilterStep.packed_histories``):
        ``image`` on the encoder's device, ``x_prevs (K, B, d)``, ``u_prevs (K, B, m)`` and ``oldest (B,)``
        int64, the copy to report; the step's latents go back through ``commit(..., latents=...)``."""
        self._start(image)
        return image.to(self.x_prevs.device), self.x_prevs, self.u_prevs, self._oldest_tensor()

    def encode(self, image: torch.Tensor, state: torch.Tensor | None = None) -> torch.Tensor:
        """``x_k (B, d)`` from ``image (B, C, H, W)`` and the stored state; ``state (B, s)``: the raw
        observed state, for an encoder with proprioception (``uses_proprio``)."""
        self._start(image)
        image = image.to(self.x_prevs.device)
        n = image.shape[0]
        extra = {}
        if self.uses_proprio:
            extra["state"] = None if state is None else state.to(device=image.device, dtype=image.dtype)
        with torch.no_grad():
            if self.copies > 1 and callable(getattr(self.encoder, "encode_histories", None)):
                latents = self.encoder.encode_histories(image, self.x_prevs, self.u_prevs, **extra)
            else:
                latents = torch.stack(
                    [
                        self.encoder.encode(image, self.x_prevs[copy], self.u_prevs[copy], **extra)
                        for copy in range(self.copies)
                    ]
                )
        for latent in latents:
            self.check_latent(latent, n)
        self._latents = latents
        if self.copies == 1:
            return latents[0]
        return latents[torch.from_numpy(self.oldest()).to(latents.device), self._envs]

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

    def check_latent(self, x: torch.Tensor, n: int) -> None:
        """One-line error when an encoder returns a latent of the wrong shape."""
        if x.shape != (n, self.encoder.latent_dim):
            raise ValueError(
                f"encode returned shape {tuple(x.shape)}, expected ({n}, {self.encoder.latent_dim})"
            )

    def commit(
        self,
        x: torch.Tensor,
        u_applied: torch.Tensor,
        valid: torch.Tensor | None = None,
        latents: torch.Tensor | None = None,
    ) -> None:
        """Store the step: ``x_k (B, d)`` (as reported by ``encode``, or by a traced step) where ``valid (B,)``
        (else keep ``x_{k-1}``; ``None``: all valid) and the applied ``u_k (B, m)``; then restart the copies
        whose turn it is. ``latents (K, B, d)``: every copy's ``x_k`` from a step that ran them itself
        (``histories``), kept as they are with ``x`` (a traced step's own outputs, which nothing else
        holds); ``None``: copies of those of the last ``encode`` (with ``K = 1``: of ``x``)."""
        assert self.x_prevs is not None
        with _state_mode():
            self._commit(x, u_applied, valid, latents)

    def commit_floats(self, latents: torch.Tensor, x: torch.Tensor, u_applied: list[list[float]]) -> None:
        """``commit(x, u, latents=latents)`` for a traced step's own outputs, ``latents (K, B, d)`` and ``x (B, d)``
        on the tracker's device and dtype (nothing else holds them), every env valid, and the applied ``u`` as
        ``B`` rows of ``m`` Python floats: the same state in one tensor construction (each torch call right
        after the networks costs 5-20 us)."""
        assert self.x_prevs is not None
        with _state_mode():
            u_prevs = tensor_of_floats([u_applied] * self.copies, self.x_prevs.dtype, self.x_prevs.device)
        self.x_prevs, self.x_prev, self.u_prevs = latents, x, u_prevs
        self._count_step()
        self._latents = None
        self._restart_due_copies()

    def _commit(
        self,
        x: torch.Tensor,
        u_applied: torch.Tensor,
        valid: torch.Tensor | None,
        latents: torch.Tensor | None,
    ) -> None:
        dtype, device = self.x_prevs.dtype, self.x_prevs.device
        if latents is None:
            latents = x[None] if self.copies == 1 else self._latents
            latents = latents.detach().to(device=device, dtype=dtype, copy=True)
            x = x.detach().to(device=device, dtype=dtype, copy=True)
        else:
            latents = latents.detach().to(device=device, dtype=dtype)
            x = x.detach().to(device=device, dtype=dtype)
        if valid is not None:
            keep = valid.to(device=device).reshape(-1, 1)
            latents = torch.where(keep, latents, self.x_prevs)
            x = torch.where(keep, x, self.x_prev)
        self.x_prevs, self.x_prev = latents, x
        u = u_applied.detach().to(dtype=dtype, device=device)
        self.u_prevs = u.clone()[None] if self.copies == 1 else u.expand(self.copies, *u.shape).clone()
        self._count_step()
        self._latents = None
        self._restart_due_copies()

    def _count_step(self) -> None:
        """One more committed step for every env, in place (``steps`` shares this memory)."""
        if self._steps.shape[0] == 1:  # ``+=`` on a one-element array costs 3x this right after the networks
            self._steps[0] = self._steps.item() + 1
        else:
            self._steps += 1

    def _restart_due_copies(self) -> None:
        """With a finite memory, restart (zero) the copies whose new window starts at the next step."""
        if not self.memory_frames:
            return
        if self._steps.shape[0] == 1:
            due = [copy for copy, age in enumerate(self._ages_of_one_env()) if age == 0]
            if due:
                self.x_prevs[due] = 0.0
                self.u_prevs[due] = 0.0
            return
        due = self._ages() == 0  # (K, B): at the start of a new window
        if due.any():
            mask = torch.from_numpy(due).to(self.x_prevs.device)
            self.x_prevs[mask] = 0.0
            self.u_prevs[mask] = 0.0

    def _start(self, image: torch.Tensor) -> None:
        """Zero state for a new batch (the first step, or a change of batch size)."""
        n = image.shape[0]
        if self.steps is not None and self.steps.shape[0] == n:
            return
        device, dtype = self.device, image.dtype
        with _state_mode():
            self.x_prevs = torch.zeros(self.copies, n, self.encoder.latent_dim, dtype=dtype, device=device)
            self.u_prevs = torch.zeros(self.copies, n, self.encoder.action_dim, dtype=dtype, device=device)
            self.x_prev = torch.zeros(n, self.encoder.latent_dim, dtype=dtype, device=device)
            self._steps = np.zeros(n, dtype=np.int64)
            self.steps = torch.from_numpy(self._steps)
            self._envs = torch.arange(n, device=device)
            self._first_copy = torch.zeros(n, dtype=torch.long, device=device)
            self._copy_index = [
                torch.full((1,), copy, dtype=torch.long, device=device) for copy in range(self.copies)
            ]


def _state_mode() -> contextlib.AbstractContextManager:
    """``torch.inference_mode(False)`` under inference mode, else nothing: the tracker's state is updated in
    place later, so it is never made of inference tensors (LeRobot filters under ``inference_mode``)."""
    return torch.inference_mode(False) if torch.is_inference_mode_enabled() else contextlib.nullcontext()


def track_sequence(
    encoder: LatentEncoder,
    images: torch.Tensor,
    actions: torch.Tensor,
    states: torch.Tensor | None = None,
    memory_frames: int = 0,
) -> torch.Tensor:
    """The latents a filter's tracker would hold along one recorded sequence.

    Args:
        encoder: a ``LatentEncoder`` (a world model, an idbf policy).
        images: ``(L, C, H, W)`` frames in [0, 1].
        actions: ``(L, m)``, ``actions[k]`` applied after frame ``k`` (the dataset's convention).
        states: ``(L, s)`` raw states, for an encoder with proprioception.
        memory_frames: 0: the unbounded recursion (equal to ``encode_sequence``); else a finite memory.

    Returns:
        ``(L, d)`` latents ``x_0 .. x_{L-1}``.
    """
    tracker = LatentTracker(encoder, memory_frames)
    latents = []
    with torch.no_grad():
        for k in range(images.shape[0]):
            state = None if states is None or not tracker.uses_proprio else states[k : k + 1]
            x = tracker.encode(images[k : k + 1], state)
            tracker.commit(x, actions[k : k + 1].to(x.dtype))
            latents.append(x[0])
    return torch.stack(latents)
