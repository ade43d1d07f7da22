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
        self.steps: torch.Tensor | None = None  # (B,) int64: steps committed since each env's reset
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
            self.x_prev = self.u_prev = self.image_prev = self.steps = None
            return
        self.x_prev[env_ids] = 0.0
        self.u_prev[env_ids] = 0.0
        self.steps[env_ids] = 0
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
        self.steps = torch.zeros(n, dtype=torch.long)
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
            self.steps = self.steps + 1
            if self.uses_previous_image and self._image is not None:
                image = self._image.detach().clone()
                if valid is not None and self.image_prev is not None:
                    keep = valid.to(device=image.device).reshape(-1, 1, 1, 1)
                    image = torch.where(keep, image, self.image_prev)
                self.image_prev = image


class FiniteMemoryTracker:
    """A recursive latent that remembers at most ``memory_frames`` frames: staggered restarts from zeros.

    A recursive encoder is trained on sequences of a few dozen frames from ``x = 0``; run unbounded over a
    1000-step episode its latent can wander off everything it was trained on while the robot does nothing
    unusual (docs/RESULTS.md, "A tracker with finite memory"). This tracker runs ``trackers`` copies of
    ``LatentTracker`` on the same frames and actions, restarts one of them from zeros every
    ``memory_frames / trackers`` steps, and reports the oldest: once the episode is older than
    ``memory_frames``, every latent it returns is encoded from the last ``memory_frames - memory_frames /
    trackers + 1`` to ``memory_frames`` frames (the current one included), as the training sequences were.
    Before that it equals ``LatentTracker``.

    Same interface as ``LatentTracker`` (``inputs`` is not offered: it has no single recursive state to
    hand to a traced step); ``steps (B,)`` counts the steps committed since each env's reset, as there.
    Costs ``trackers`` recursion steps per step, batched with one CNN pass when the encoder offers
    ``encode_histories`` (the world models do), else ``trackers`` encoder calls.
    """

    def __init__(
        self,
        encoder: LatentEncoder,
        memory_frames: int,
        trackers: int = 4,
        state_key: str | None = None,
    ) -> None:
        if trackers < 2:
            raise ValueError(f"FiniteMemoryTracker needs at least 2 trackers, got {trackers}")
        if memory_frames < trackers:
            raise ValueError(
                f"memory_frames ({memory_frames}) must be at least the number of trackers ({trackers})"
            )
        self.encoder = encoder
        self.memory_frames = memory_frames
        self.stride = -(-memory_frames // trackers)  # steps between two restarts
        self.cycle = self.stride * trackers  # each tracker restarts once per cycle
        self.trackers = [LatentTracker(encoder, state_key) for _ in range(trackers)]
        self.state_key = self.trackers[0].state_key
        self.uses_proprio = self.trackers[0].uses_proprio
        self.steps: torch.Tensor | None = None  # (B,) int64
        self._latents: list[torch.Tensor] = []  # each tracker's x_k (B, d) of the step being filtered
        self._x: torch.Tensor | None = None  # the reported x_k, kept for x_prev

    @property
    def device(self) -> torch.device:
        return self.trackers[0].device

    @property
    def x_prev(self) -> torch.Tensor | None:
        """``(B, d)`` the reported latent of the last committed step (``None`` before the first step)."""
        return self._x

    @property
    def u_prev(self) -> torch.Tensor | None:
        return self.trackers[0].u_prev

    def ages(self) -> torch.Tensor:
        """``(trackers, B)`` frames each tracker has seen before the step being filtered."""
        assert self.steps is not None
        t = self.steps[None, :]
        offsets = torch.arange(len(self.trackers))[:, None] * self.stride
        restarted = (t - offsets) % self.cycle
        return torch.where(t < offsets, t, restarted)

    def reset(self, env_ids: torch.Tensor | list[int] | None = None) -> None:
        """Forget the state: of all envs (``env_ids=None``) or of the listed ones."""
        for tracker in self.trackers:
            tracker.reset(env_ids)
        if env_ids is None or self.steps is None:
            self.steps = self._x = None
        else:
            self.steps[env_ids] = 0
            if self._x is not None:
                self._x[env_ids] = 0.0

    def observed_state(self, batch: dict) -> torch.Tensor | None:
        return self.trackers[0].observed_state(batch)

    def encode(self, image: torch.Tensor, state: torch.Tensor | None = None) -> torch.Tensor:
        """``x_k (B, d)``: the latent of the oldest tracker of each env (see the class docstring)."""
        n = image.shape[0]
        if self.steps is None or self.steps.shape[0] != n:
            for tracker in self.trackers:
                tracker.reset()
            self.steps = torch.zeros(n, dtype=torch.long)
        if (
            callable(getattr(self.encoder, "encode_histories", None))
            and not self.trackers[0].uses_previous_image
        ):
            # One CNN pass for all copies (the recursion, batched, is most of an encoder call).
            inputs = [tracker.inputs(image) for tracker in self.trackers]
            image = inputs[0][0]
            x_prevs = torch.stack([x_prev for _, x_prev, _ in inputs])
            u_prevs = torch.stack([u_prev for _, _, u_prev in inputs])
            if state is not None:
                state = state.to(device=image.device, dtype=image.dtype)
            with torch.no_grad():
                latents = self.encoder.encode_histories(
                    image, x_prevs, u_prevs, state=state if self.uses_proprio else None
                )
            for latent in latents:
                self.check_latent(latent, n)
            self._latents = list(latents)
        else:
            self._latents = [tracker.encode(image, state) for tracker in self.trackers]
        oldest = self.ages().argmax(dim=0)  # (B,)
        return torch.stack(self._latents)[oldest, torch.arange(n)]

    def check_latent(self, x: torch.Tensor, n: int) -> None:
        self.trackers[0].check_latent(x, n)

    def commit(self, x: torch.Tensor, u_applied: torch.Tensor, valid: torch.Tensor | None = None) -> None:
        """Advance every tracker with the applied ``u_k (B, m)`` (``x``: the reported latent, as from
        ``encode``); then restart the trackers whose turn it is."""
        assert self.steps is not None and self._latents
        for tracker, latent in zip(self.trackers, self._latents, strict=True):
            tracker.commit(latent, u_applied, valid)
        keep = torch.ones_like(self.steps, dtype=torch.bool) if valid is None else valid.cpu().bool()
        previous = self._x
        x = x.detach().clone()
        if previous is not None and previous.shape == x.shape:
            x = torch.where(keep.to(x.device).reshape(-1, 1), x, previous)
        self._x = x
        self.steps = self.steps + 1
        due = self.ages() == 0  # (trackers, B): at the start of its next window
        for index, tracker in enumerate(self.trackers):
            envs = torch.nonzero(due[index]).flatten()
            if envs.numel():
                tracker.reset(envs)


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
        memory_frames: 0: the unbounded recursion (``LatentTracker``, equal to ``encode_sequence``);
            else a ``FiniteMemoryTracker`` of that memory.

    Returns:
        ``(L, d)`` latents ``x_0 .. x_{L-1}``.
    """
    tracker = FiniteMemoryTracker(encoder, memory_frames) if memory_frames else LatentTracker(encoder)
    latents = []
    with torch.no_grad():
        for k in range(images.shape[0]):
            state = None if states is None or not tracker.uses_proprio else states[k : k + 1]
            x = tracker.encode(images[k : k + 1], state)
            tracker.commit(x, actions[k : k + 1].to(x.dtype))
            latents.append(x[0])
    return torch.stack(latents)
