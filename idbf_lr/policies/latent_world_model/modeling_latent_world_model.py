"""Latent world model (paper Section 5): recursive encoder, decoder, control-affine latent ODE.

Where this sits: dataset -> trainer -> checkpoint -> filter. `LatentWorldModel` is the plain
`nn.Module` holding the maths (encoder E, decoder D, K dynamics heads (f_k, g_k), the multiple-
shooting loss); `LatentWorldModelPolicy` is the thin LeRobot wrapper that `lerobot-train` trains
and `from_pretrained` loads. Filters use `encode`, `dynamics`, `predict`, `decode` and
`ensemble_velocity`; nothing here reaches into filters, environments or the CLI.

Notation and units: B batch, L = warmup_frames + N_dyn * T_pred + 1 frames per sequence, K ensemble heads,
d latent_dim, m action dim; images (C, H, W) in [0, 1]; `dt` in seconds. Actions and states are in the
data's units at every public method; the networks see them normalised by the config's `action_offset` /
`action_scale` and `state_offset` / `state_scale` (`AffineUnits`).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import torch
from lerobot.policies.pretrained import PreTrainedPolicy
from lerobot.utils.constants import ACTION
from torch import Tensor, nn
from torchdiffeq import odeint

from idbf_lr.certificate.dynamics import control_affine_velocity, ensemble_velocity
from idbf_lr.policies.checks import CheckedLoadingMixin, check_dataset_features
from idbf_lr.policies.latent_world_model.configuration_latent_world_model import (
    FIXED_STEP_METHODS,
    LatentWorldModelConfig,
)
from idbf_lr.policies.loading import checkpoint_config
from idbf_lr.policies.networks import (
    ConvImageDecoder,
    as_float,
    make_activation,
    make_image_encoder,
    masked_mean,
    mlp,
)

# --- ensemble dynamics ----------------------------------------------------------------------------


class EnsembleLinear(nn.Module):
    """K independent linear layers applied in one batched matmul: (..., K, in) -> (..., K, out)."""

    def __init__(self, ensemble_size: int, in_features: int, out_features: int) -> None:
        super().__init__()
        bound = 1.0 / math.sqrt(in_features)  # nn.Linear's default init, per head
        self.weight = nn.Parameter(
            torch.empty(ensemble_size, in_features, out_features).uniform_(-bound, bound)
        )
        self.bias = nn.Parameter(torch.empty(ensemble_size, out_features).uniform_(-bound, bound))

    def forward(self, x: Tensor) -> Tensor:
        # One (N, in) @ (in, out) product per head: a broadcasting matmul over (..., K, 1, in) would copy
        # the weights once per sample, and einsum is slower than this.
        k, d_in = x.shape[-2:]
        per_head = x.reshape(-1, k, d_in).transpose(0, 1)  # (K, N, in)
        out = torch.baddbmm(self.bias.unsqueeze(1), per_head, self.weight)  # (K, N, out)
        return out.transpose(0, 1).reshape(*x.shape[:-1], out.shape[-1])


def ensemble_mlp(
    ensemble_size: int, in_dim: int, hidden_dims: tuple[int, ...], out_dim: int, activation: str
) -> nn.Sequential:
    """K independent MLPs (..., K, in_dim) -> (..., K, out_dim); NO activation on the last layer."""
    dims = [in_dim, *hidden_dims, out_dim]
    layers: list[nn.Module] = []
    for i, (d_in, d_out) in enumerate(zip(dims[:-1], dims[1:], strict=True)):
        layers.append(EnsembleLinear(ensemble_size, d_in, d_out))
        if i < len(dims) - 2:
            layers.append(make_activation(activation))
    return nn.Sequential(*layers)


class AffineUnits(nn.Module):
    """The data's units -> the networks' units: ``(v - offset) / scale`` per entry (..., n) -> (..., n).

    ``offset``, ``scale``: ``(n,)`` each, or both empty (the identity). Buffers that are not saved: they come
    from the config, so a checkpoint's weights are the same whatever units its data had."""

    def __init__(self, offset: tuple[float, ...], scale: tuple[float, ...]) -> None:
        super().__init__()
        self.identity = len(scale) == 0
        self.register_buffer("offset", torch.tensor(tuple(offset), dtype=torch.float32), persistent=False)
        self.register_buffer("scale", torch.tensor(tuple(scale), dtype=torch.float32), persistent=False)

    def forward(self, value: Tensor) -> Tensor:
        return value if self.identity else (value - self.offset) / self.scale

    def inverse(self, normalised: Tensor) -> Tensor:
        """The networks' units -> the data's: ``offset + scale * v``."""
        return normalised if self.identity else self.offset + self.scale * normalised


class ControlAffineDynamics(nn.Module):
    """K heads of dx/dt = f_k(x) + g_k(x) u.

    `forward(x)` takes x (..., K, d) (head k sees x[..., k, :]) and returns f (..., K, d) and
    g (..., K, d, m), both in latent units per second, for u (m,) in the data's action units: the networks
    act on ``v = (u - offset) / scale`` (``action_units``), so f = f_v - g_v (offset / scale) and
    g = g_v / scale, still control-affine and exact.
    """

    def __init__(
        self,
        latent_dim: int,
        action_dim: int,
        ensemble_size: int,
        hidden_dims: tuple[int, ...],
        activation: str,
        action_units: AffineUnits | None = None,
    ) -> None:
        super().__init__()
        self.latent_dim, self.action_dim, self.ensemble_size = latent_dim, action_dim, ensemble_size
        self.f = ensemble_mlp(ensemble_size, latent_dim, hidden_dims, latent_dim, activation)
        self.g = ensemble_mlp(ensemble_size, latent_dim, hidden_dims, latent_dim * action_dim, activation)
        self.action_units = action_units if action_units is not None else AffineUnits((), ())

    def forward(self, x: Tensor) -> tuple[Tensor, Tensor]:
        f = self.f(x)
        g = self.g(x).unflatten(-1, (self.latent_dim, self.action_dim))
        units = self.action_units
        if units.identity:
            return f, g
        return f - g @ (units.offset / units.scale), g / units.scale

    def velocity(self, x: Tensor, u: Tensor) -> Tensor:
        """dx/dt = f(x) + g(x) u for x (..., K, d) and u (..., m) shared by all heads -> (..., K, d)."""
        f, g = self(x)
        return control_affine_velocity(f, g, u.unsqueeze(-2))


class ZeroOrderHoldField(nn.Module):
    """The vector field `forward(t, x) = f(x) + g(x) u` with u held constant (torchdiffeq's `func`)."""

    def __init__(self, dynamics: ControlAffineDynamics, u: Tensor) -> None:
        super().__init__()
        self.dynamics = dynamics
        self.u = u

    def forward(self, t: Tensor, x: Tensor) -> Tensor:
        return self.dynamics.velocity(x, self.u)


def zoh_step(
    dynamics: ControlAffineDynamics,
    x: Tensor,
    u: Tensor,
    dt: float,
    method: str = "rk4",
    substeps: int = 1,
    rtol: float = 1e-5,
    atol: float = 1e-6,
) -> Tensor:
    """Integrate dx/dt = f(x) + g(x) u over one interval of `dt` seconds with u held constant.

    Args:
        x: (N, K, d) latent states, one per head.
        u: (N, m) actions, constant over [0, dt] (zero-order hold).
    Returns:
        (N, K, d) latent states after `dt` seconds.
    """
    t = torch.tensor([0.0, dt], dtype=x.dtype, device=x.device)
    if method in FIXED_STEP_METHODS:
        options: dict[str, Any] | None = {"step_size": dt / substeps}
        return odeint(ZeroOrderHoldField(dynamics, u), x, t, method=method, options=options)[-1]
    return odeint(ZeroOrderHoldField(dynamics, u), x, t, method=method, rtol=rtol, atol=atol)[-1]


# --- the world model ------------------------------------------------------------------------------


class LatentWorldModel(nn.Module):
    """Encoder E, decoder D and K control-affine dynamics heads, with the paper's L_dyn.

    Public surface (what a filter needs):
        encode(image (B, C, H, W), x_prev (B, d), u_prev (B, m)) -> x (B, d)
        decode(x (..., d)) -> image (..., C, H, W) in [0, 1]
        head_dynamics(x (B, d)) -> f (B, K, d), g (B, K, d, m)  [latent units / s], every head
        dynamics(x (B, d)) -> f (B, d), g (B, d, m)             (average over heads: what a QP uses)
        predict(x0 (B, d), u_seq (B, T, m)) -> (B, T + 1, d)   (per_head=True: (B, T + 1, K, d))
        ensemble_velocity(x (B, d), u (B, N, m)) -> mean (B, N, d), var (B, N)
    """

    def __init__(self, config: LatentWorldModelConfig) -> None:
        super().__init__()
        if config.dt is None:
            raise ValueError(
                "LatentWorldModel needs `dt` (seconds per frame); pass --policy.dt or a dataset."
            )
        self.config = config
        self.dt = float(config.dt)
        self.latent_dim = config.latent_dim
        self.action_dim = config.action_dim
        self.ensemble_size = config.ensemble_size
        image_shape = config.model_image_shape
        k = config.image_downsample
        self.downsample = nn.AvgPool2d(k) if k > 1 else nn.Identity()
        self.proprio_indices = tuple(config.proprio_state_indices)
        self.proprio_dim = config.proprio_dim
        self.image_encoder = make_image_encoder(
            config.encoder_type,
            image_shape,
            config.conv_channels,
            config.image_feature_dim,
            config.num_keypoints,
            config.activation,
        )
        # With proprio_in_latent the first proprio_dim coordinates are the measured state; E outputs the rest.
        self.measured_dim = self.proprio_dim if config.proprio_in_latent else 0
        self.encoder_head = mlp(
            config.image_feature_dim + self.proprio_dim + config.latent_dim + self.action_dim,
            config.encoder_hidden_dims,
            config.latent_dim - self.measured_dim,
            config.activation,
        )
        self.decoder = ConvImageDecoder(
            config.latent_dim,
            image_shape,
            config.decoder_channels,
            config.decoder_hidden_dim,
            config.activation,
        )
        self.action_units = AffineUnits(config.action_offset, config.action_scale)
        self.state_units = AffineUnits(config.state_offset, config.state_scale)
        self.dynamics_net = ControlAffineDynamics(
            config.latent_dim,
            self.action_dim,
            config.ensemble_size,
            config.dynamics_hidden_dims,
            config.dynamics_activation,
            self.action_units,
        )

    # --- encoder / decoder -------------------------------------------------------------------------

    def encode(self, image: Tensor, x_prev: Tensor, u_prev: Tensor, state: Tensor | None = None) -> Tensor:
        """x_k = E(I_k, x_{k-1}, u_{k-1}): image (B, C, H, W), x_prev (B, d), u_prev (B, m) -> (B, d).

        At the first frame of an episode pass zeros for x_prev and u_prev (as in training). ``state``
        (B, s): the raw state s_k, read (its ``proprio_state_indices``) when ``uses_proprio``.
        """
        features = self.image_features(image)
        return self.encode_from_features(features, x_prev, u_prev, self.proprio(state, features.shape[0]))

    @property
    def uses_proprio(self) -> bool:
        """True when the encoder also reads entries of the state (``proprio_state_indices``)."""
        return self.proprio_dim > 0

    def proprio(self, state: Tensor | None, batch: int | None = None, lead_dims: int = 1) -> Tensor | None:
        """The encoder's proprioceptive input: state (..., s) in the data's units -> (..., p), the entries
        ``proprio_state_indices`` in the networks' units (``state_units``), or None without proprioception.

        ``lead_dims``: the dimensions before s (1 for (B, s), 2 for (B, L, s)); a state with only those (a
        one-entry state whose entry dimension was squeezed, as LeRobot returns a shape-(1,) feature) is read
        as s = 1. A one-line ValueError when the model needs the state and gets none or one too short."""
        if not self.uses_proprio:
            return None
        key = self.config.state_key
        if state is None:
            raise ValueError(
                f"this world model's encoder reads '{key}' entries {self.proprio_indices} (proprio_state_indices): "
                "pass the state"
            )
        if state.dim() == lead_dims:
            state = state.unsqueeze(-1)
        if state.shape[-1] <= max(self.proprio_indices) or (batch is not None and state.shape[0] != batch):
            raise ValueError(
                f"'{key}' must have shape (B={batch}, s > {max(self.proprio_indices)}) for proprio_state_indices "
                f"{self.proprio_indices}, got {tuple(state.shape)}"
            )
        return self.state_units(state[..., list(self.proprio_indices)])

    def measured_state(self, x: Tensor) -> Tensor:
        """With ``proprio_in_latent``: the measured coordinates of latents x (..., d) in the data's state
        units, (..., p) (the entries ``proprio_state_indices`` of the state)."""
        return self.state_units.inverse(x[..., : self.measured_dim])

    def image_features(self, image: Tensor) -> Tensor:
        """The CNN part of E: image (N, C, H, W) in [0, 1] -> features (N, image_feature_dim)."""
        return self.image_encoder(self.downsample(image))

    def reconstruction_target(self, images: Tensor) -> Tensor:
        """What the decoder is trained to draw: images (..., C, H, W) average-pooled by `image_downsample`."""
        if self.config.image_downsample == 1:
            return images
        pooled = self.downsample(images.reshape(-1, *images.shape[-3:]))
        return pooled.reshape(*images.shape[:-2], *pooled.shape[-2:])

    @property
    def uses_dynamics_prior(self) -> bool:
        """True when E predicts with the latent ODE and corrects (``encoder_prior`` "dynamics")."""
        return self.config.encoder_prior == "dynamics"

    def one_step(self, x: Tensor, u: Tensor) -> Tensor:
        """Phi(x, u): one zero-order-hold step of ``dt`` seconds, averaged over the heads: x (B, d), u (B, m) -> (B, d)."""
        cfg = self.config
        heads = x.unsqueeze(-2).expand(*x.shape[:-1], self.ensemble_size, self.latent_dim)
        step = zoh_step(
            self.dynamics_net, heads, u, self.dt, cfg.ode_method, cfg.ode_substeps, cfg.ode_rtol, cfg.ode_atol
        )
        return step.mean(dim=-2)

    def encode_from_features(
        self, features: Tensor, x_prev: Tensor, u_prev: Tensor, proprio: Tensor | None = None
    ) -> Tensor:
        """The MLP part of E: features (B, F), [proprio (B, p)], x_prev (B, d), u_prev (B, m) -> x (B, d)."""
        return self._encode_step(features, x_prev, u_prev, proprio)[0]

    def _encode_step(
        self, features: Tensor, x_prev: Tensor, u_prev: Tensor, proprio: Tensor | None
    ) -> tuple[Tensor, Tensor | None]:
        """(x_k (B, d), prior x~_k (B, d) or None without a dynamics prior); with ``proprio_in_latent``
        x_k[:, :p] is ``proprio`` itself and only x_k[:, p:] is encoded (and corrected)."""
        prior = self.one_step(x_prev, u_prev) if self.uses_dynamics_prior else None
        base = x_prev if prior is None else prior
        v_prev = self.action_units(u_prev)
        parts = [features, base, v_prev] if proprio is None else [features, proprio, base, v_prev]
        out = self.encoder_head(torch.cat(parts, dim=-1))
        if prior is not None:
            out = prior[..., self.measured_dim :] + out
        x = torch.cat([proprio, out], dim=-1) if self.measured_dim else out
        return x, prior

    def encode_histories(
        self, image: Tensor, x_prevs: Tensor, u_prevs: Tensor, state: Tensor | None = None
    ) -> Tensor:
        """One frame, several recursive histories (a ``LatentTracker`` with ``memory_frames``'s copies): the CNN runs once.

        image (B, C, H, W), x_prevs (K, B, d), u_prevs (K, B, m), state (B, s) -> x (K, B, d); equal to K
        ``encode`` calls.
        """
        k, b = x_prevs.shape[:2]

        def repeat(t: Tensor | None) -> Tensor | None:
            return None if t is None else t.unsqueeze(0).expand(k, *t.shape).reshape(k * b, *t.shape[1:])

        features, proprio = self.image_features(image), self.proprio(state, b)
        x = self.encode_from_features(
            repeat(features), x_prevs.reshape(k * b, -1), u_prevs.reshape(k * b, -1), repeat(proprio)
        )
        return x.reshape(k, b, -1)

    def encode_sequence(self, images: Tensor, actions: Tensor, states: Tensor | None = None) -> Tensor:
        """Recursively encode a sequence from zeros: images (B, L, C, H, W), actions (B, L, m) -> (B, L, d).

        x_0 = E(I_0, 0, 0) and x_k = E(I_k, x_{k-1}, u_{k-1}); the CNN runs once on all B * L images,
        only the small MLP recursion loops over time. ``states`` (B, L, s): the raw states, read when
        ``uses_proprio``.
        """
        return self.encode_sequence_and_priors(images, actions, states)[0]

    def encode_sequence_and_priors(
        self, images: Tensor, actions: Tensor, states: Tensor | None = None
    ) -> tuple[Tensor, Tensor | None]:
        """`encode_sequence` and, with a dynamics prior, the priors x~_k = Phi(x_{k-1}, u_{k-1}) (B, L, d)
        it corrected (index 0: Phi(0, 0)); None without one."""
        b, length = images.shape[:2]
        features = self.image_features(images.flatten(0, 1)).unflatten(0, (b, length))
        proprio = self.proprio(states, b, lead_dims=2)
        x = images.new_zeros(b, self.latent_dim)
        u = images.new_zeros(b, self.action_dim)
        latents, priors = [], []
        for k in range(length):
            x, prior = self._encode_step(features[:, k], x, u, None if proprio is None else proprio[:, k])
            u = actions[:, k]
            latents.append(x)
            priors.append(prior)
        return torch.stack(latents, dim=1), (None if priors[0] is None else torch.stack(priors, dim=1))

    def decode(self, x: Tensor) -> Tensor:
        """D(x): latents (..., d) -> images (..., C, H', W') in [0, 1], H' = H / image_downsample."""
        lead = x.shape[:-1]
        return self.decoder(x.reshape(-1, self.latent_dim)).unflatten(0, lead)

    # --- dynamics ----------------------------------------------------------------------------------

    def head_dynamics(self, x: Tensor) -> tuple[Tensor, Tensor]:
        """All heads at one latent: x (B, d) -> f (B, K, d), g (B, K, d, m), latent units per second."""
        return self.dynamics_net(x.unsqueeze(-2).expand(*x.shape[:-1], self.ensemble_size, self.latent_dim))

    def dynamics(self, x: Tensor) -> tuple[Tensor, Tensor]:
        """Head-averaged control-affine model: x (B, d) -> f (B, d), g (B, d, m) (a QP stays a QP)."""
        f, g = self.head_dynamics(x)
        return f.mean(dim=-2), g.mean(dim=-3)

    def ensemble_velocity(self, x: Tensor, u: Tensor) -> tuple[Tensor, Tensor]:
        """x (B, d), u (B, N, m) -> mean (B, N, d), var (B, N) over the heads (`certificate.ensemble_velocity`)."""
        return ensemble_velocity(*self.head_dynamics(x), u)

    def rollout(self, x0: Tensor, u_seq: Tensor) -> Tensor:
        """Zero-order-hold rollout of every head: x0 (N, K, d) or (N, d), u_seq (N, T, m) -> (N, T + 1, K, d).

        Step k integrates over [k dt, (k+1) dt] with u_seq[:, k] held constant; index 0 is x0 itself.
        """
        if x0.dim() == 2:
            x0 = x0.unsqueeze(-2).expand(-1, self.ensemble_size, -1)
        cfg = self.config
        states = [x0]
        x = x0
        for k in range(u_seq.shape[1]):
            x = zoh_step(
                self.dynamics_net,
                x,
                u_seq[:, k],
                self.dt,
                cfg.ode_method,
                cfg.ode_substeps,
                cfg.ode_rtol,
                cfg.ode_atol,
            )
            states.append(x)
        return torch.stack(states, dim=1)

    def predict(self, x0: Tensor, u_seq: Tensor, per_head: bool = False) -> Tensor:
        """Predict latents under zero-order hold: x0 (B, d), u_seq (B, T, m) -> (B, T + 1, d).

        Returns the mean over heads of each head's trajectory, or all heads (B, T + 1, K, d) when
        `per_head`. Index 0 is x0; index k is the prediction k * dt seconds later.
        """
        traj = self.rollout(x0, u_seq)
        return traj if per_head else traj.mean(dim=2)

    # --- loss --------------------------------------------------------------------------------------

    def window_index(self, device: torch.device | None = None) -> Tensor:
        """Frame index of window j, step k: (N_dyn, T_pred + 1), t_j = warmup_frames + j * T_pred (windows
        share ends)."""
        cfg = self.config
        starts = cfg.warmup_frames + torch.arange(cfg.N_dyn, device=device) * cfg.T_pred
        return starts[:, None] + torch.arange(cfg.T_pred + 1, device=device)[None, :]

    def multiple_shooting_errors(
        self,
        images: Tensor,
        actions: Tensor,
        valid: Tensor | None = None,
        image_error: str = "mean",
        states: Tensor | None = None,
    ) -> dict[str, Tensor]:
        """Per-term errors of the paper's L_dyn, before weighting and averaging.

        Args:
            images: (B, L, C, H, W) in [0, 1], L = warmup_frames + N_dyn * T_pred + 1.
            actions: (B, L, m); actions[:, t] is applied from frame t to t + 1.
            valid: optional (B, L) bool, False on padded frames.
            image_error: "mean", the only reduction: image errors are per-pixel MSEs over C*H*W.
            states: (B, L, s) raw states, read when ``uses_proprio``.
        Returns (j window, k step, K heads):
            state (B, N_dyn, T_pred+1, K): ||x~_{t_j+k|t_j} - x_{t_j+k}||^2 (sum over latent dims);
            rec1 (B, N_dyn, T_pred+1, K): image error of D(x~_{t_j+k|t_j});
            rec2 (B, N_dyn, T_pred+1): image error of D(x_{t_j+k}) (plain autoencoding);
            constant (B, N_dyn, T_pred+1): ||x_{t_j} - x_{t_j+k}||^2, the "latent stays constant" baseline;
            mask (B, N_dyn, T_pred+1): True where frame t_j + k is real (all True without `valid`);
            one_step (B, L), one_step_mask (B, L): ||x_k - Phi(x_{k-1}, u_{k-1})||^2 and the frames it counts
                on (after the warm-up, both frames real); only with a dynamics prior or ``w_one_step`` > 0.
        """
        cfg = self.config
        b, length = images.shape[:2]
        if length != cfg.sequence_length:
            raise ValueError(
                f"Expected sequences of {cfg.sequence_length} frames (warmup_frames + N_dyn * T_pred + 1), "
                f"got {length}."
            )
        if image_error != "mean":
            raise ValueError(f"`image_error` must be 'mean' (per-pixel MSE), got '{image_error}'.")
        n_win, t_pred = cfg.N_dyn, cfg.T_pred
        idx = self.window_index(images.device)  # (N, T+1)

        latents, priors = self.encode_sequence_and_priors(images, actions, states)  # (B, L, d)
        if priors is None and cfg.w_one_step > 0:
            priors = torch.cat(
                [
                    latents[:, :1],
                    self.one_step(latents[:, :-1].flatten(0, 1), actions[:, :-1].flatten(0, 1)).unflatten(
                        0, (b, length - 1)
                    ),
                ],
                dim=1,
            )
        recon = self.decode(latents)  # (B, L, C, H', W')
        images = self.reconstruction_target(images)

        x0 = latents[:, idx[:, 0]].reshape(b * n_win, self.latent_dim)
        u_win = actions[:, idx[:, :-1]].reshape(b * n_win, t_pred, self.action_dim)
        pred = self.rollout(x0, u_win).unflatten(0, (b, n_win))  # (B, N, T+1, K, d)
        target = latents[:, idx]  # (B, N, T+1, d)
        frames = images[:, idx]  # (B, N, T+1, C, H, W)

        # D(x~_{t_j|t_j}) = D(x_{t_j}) exactly, so only steps k >= 1 need decoding.
        pred_images = torch.cat(
            [
                recon[:, idx[:, :1]].unsqueeze(3).expand(-1, -1, -1, self.ensemble_size, -1, -1, -1),
                self.decode(pred[:, :, 1:]),
            ],
            dim=2,
        )  # (B, N, T+1, K, C, H, W)

        def img_err(a: Tensor, ref: Tensor) -> Tensor:
            return ((a - ref) ** 2).flatten(-3).mean(-1)

        mask = (
            torch.ones(b, n_win, t_pred + 1, dtype=torch.bool, device=images.device)
            if valid is None
            else valid[:, idx]
        )
        errors = {}
        if priors is not None:
            # Frames after the warm-up whose predecessor is real: the one-step error of every such frame.
            step_mask = torch.zeros(b, length, dtype=torch.bool, device=images.device)
            step_mask[:, cfg.warmup_frames + 1 :] = True
            if valid is not None:
                step_mask[:, 1:] &= valid[:, 1:] & valid[:, :-1]
            errors = {"one_step": ((latents - priors) ** 2).sum(-1), "one_step_mask": step_mask}
        return errors | {
            "state": ((pred - target.unsqueeze(3)) ** 2).sum(-1),
            "rec1": img_err(pred_images, frames.unsqueeze(3)),
            "rec2": img_err(recon[:, idx], frames),
            "constant": ((target[:, :, :1] - target) ** 2).sum(-1),
            "mask": mask,
            "latents": latents,  # (B, L, d), for losses that build on the same encoding (the iDBF)
        }

    def loss(
        self,
        images: Tensor,
        actions: Tensor,
        valid: Tensor | None = None,
        errors: dict[str, Tensor] | None = None,
        states: Tensor | None = None,
    ) -> tuple[Tensor, dict[str, Tensor]]:
        """L_dyn = mean over batch of 1/(N_dyn (T_pred+1)) sum_j sum_k [w_state e_state + w_rec1 e_rec1 + w_rec2 e_rec2]
        (+ w_one_step times the mean one-step error, when it is computed).

        Head errors are averaged over the K heads; padded frames (valid False) are left out of the mean.
        Shapes as in `multiple_shooting_errors`. Returns (scalar loss, the three unweighted terms).
        `errors`: the output of `multiple_shooting_errors` on the same inputs, if already computed.
        """
        err = (
            errors
            if errors is not None
            else self.multiple_shooting_errors(images, actions, valid, states=states)
        )
        mask = err["mask"]
        terms = {
            "state": masked_mean(err["state"].mean(-1), mask),
            "rec1": masked_mean(err["rec1"].mean(-1), mask),
            "rec2": masked_mean(err["rec2"], mask),
            "constant_baseline": masked_mean(err["constant"], mask).detach(),
        }
        cfg = self.config
        total = cfg.w_state * terms["state"] + cfg.w_rec1 * terms["rec1"] + cfg.w_rec2 * terms["rec2"]
        if "one_step" in err:
            terms["one_step"] = masked_mean(err["one_step"], err["one_step_mask"])
            total = total + cfg.w_one_step * terms["one_step"]
        return total, terms


# --- the LeRobot wrapper --------------------------------------------------------------------------


class WorldModelSurface:
    """What a filter and the evaluations use of a policy that holds a ``LatentWorldModel`` as ``self.model``:
    the recursive encoder, the decoder and the dynamics, delegated (``LatentWorldModelPolicy``, ``IDBFPolicy``)."""

    model: LatentWorldModel

    @property
    def uses_proprio(self) -> bool:
        """True when ``encode`` also reads entries of the raw state (``proprio_state_indices``)."""
        return self.model.uses_proprio

    def encode(self, image: Tensor, x_prev: Tensor, u_prev: Tensor, state: Tensor | None = None) -> Tensor:
        """image (B, C, H, W), x_prev (B, d), u_prev (B, m) -> x (B, d). See `LatentWorldModel.encode`."""
        return self.model.encode(image, x_prev, u_prev, state)

    def encode_histories(
        self, image: Tensor, x_prevs: Tensor, u_prevs: Tensor, state: Tensor | None = None
    ) -> Tensor:
        """One frame, K histories: (K, B, d). See `LatentWorldModel.encode_histories`."""
        return self.model.encode_histories(image, x_prevs, u_prevs, state)

    def decode(self, x: Tensor) -> Tensor:
        """x (..., d) -> image (..., C, H, W) in [0, 1]."""
        return self.model.decode(x)

    def head_dynamics(self, x: Tensor) -> tuple[Tensor, Tensor]:
        """x (B, d) -> f (B, K, d), g (B, K, d, m), every head."""
        return self.model.head_dynamics(x)

    def dynamics(self, x: Tensor) -> tuple[Tensor, Tensor]:
        """x (B, d) -> head-averaged f (B, d), g (B, d, m)."""
        return self.model.dynamics(x)

    def predict(self, x0: Tensor, u_seq: Tensor, per_head: bool = False) -> Tensor:
        """x0 (B, d), u_seq (B, T, m) -> (B, T + 1, d) (per_head: (B, T + 1, K, d))."""
        return self.model.predict(x0, u_seq, per_head=per_head)

    def ensemble_velocity(self, x: Tensor, u: Tensor) -> tuple[Tensor, Tensor]:
        """x (B, d), u (B, N, m) -> mean (B, N, d), var (B, N)."""
        return self.model.ensemble_velocity(x, u)


class LatentWorldModelPolicy(CheckedLoadingMixin, WorldModelSurface, PreTrainedPolicy):
    """LeRobot wrapper around `LatentWorldModel`: trained by `lerobot-train`, not an action policy.

    `forward(batch)` expects LeRobot sequence batches: batch[image_key] (B, L, C, H, W) in [0, 1],
    batch["action"] (B, L, m), optional "<key>_is_pad" (B, L) masks.
    """

    config_class = LatentWorldModelConfig
    name = "latent_world_model"

    def __init__(
        self,
        config: LatentWorldModelConfig,
        dataset_stats: dict[str, dict[str, Tensor]] | None = None,
        dataset_meta: Any | None = None,
        **kwargs: Any,
    ) -> None:
        if not isinstance(config, LatentWorldModelConfig):
            raise ValueError(
                f"LatentWorldModelPolicy needs a 'latent_world_model' config, got '{getattr(config, 'type', type(config).__name__)}' (policy type mismatch)."
            )
        super().__init__(config)
        config.validate_features()
        if dataset_meta is not None:  # training or evaluating on a dataset: fail early on a mismatch
            features = {**config.input_features, **config.output_features}
            check_dataset_features(features, dataset_meta, config.used_feature_keys, self.name)
            _check_against_dataset(config, dataset_meta)
        self.config: LatentWorldModelConfig = config
        self.model = LatentWorldModel(config)
        self.reset()

    @classmethod
    def from_pretrained(cls, pretrained_name_or_path: str | Path, *, config: Any = None, **kwargs: Any):  # type: ignore[override]
        """The checked loader; a checkpoint's own config is read by ``read_config`` (older configs)."""
        config = checkpoint_config(pretrained_name_or_path, cls.name, config)
        return super().from_pretrained(pretrained_name_or_path, config=config, **kwargs)

    def get_optim_params(self) -> Any:
        return self.parameters()

    def reset(self) -> None:
        """Nothing to clear: the world model keeps no rollout state (a filter keeps x_prev, u_prev)."""

    def forward(self, batch: dict[str, Tensor]) -> tuple[Tensor, dict[str, float]]:
        """Multiple-shooting L_dyn on a batch of sequences -> (loss, logs of Python floats)."""
        key = self.config.image_key
        images, actions = batch[key], batch[ACTION]
        if images.dim() != 5 or actions.dim() != 3:
            raise ValueError(
                f"Expected sequence batches ({key} (B, L, C, H, W), action (B, L, m)); got {tuple(images.shape)} and "
                f"{tuple(actions.shape)}. Were the config's delta indices used to build the dataset?"
            )
        valid = None
        pads = [batch[k] for k in (f"{key}_is_pad", f"{ACTION}_is_pad") if k in batch]
        if pads:
            valid = ~torch.stack(pads).any(dim=0)
        loss, terms = self.model.loss(images, actions, valid, states=batch.get(self.config.state_key))
        logs = {
            "loss_state": as_float(terms["state"]),
            "loss_rec1": as_float(terms["rec1"]),
            "loss_rec2": as_float(terms["rec2"]),
            "state_constant_baseline": as_float(terms["constant_baseline"]),  # ||x_t - x_{t+k}||^2
        }
        if "one_step" in terms:
            logs["loss_one_step"] = as_float(terms["one_step"])
        return loss, logs

    # --- not an action policy ---------------------------------------------------------------------

    def predict_action_chunk(self, batch: dict[str, Tensor], **kwargs: Any) -> Tensor:
        raise NotImplementedError(
            "latent_world_model is a world model, not an action policy: use it inside a safety filter."
        )

    def select_action(self, batch: dict[str, Tensor], **kwargs: Any) -> Tensor:
        raise NotImplementedError(
            "latent_world_model is a world model, not an action policy: use it inside a safety filter."
        )


def _check_against_dataset(config: LatentWorldModelConfig, dataset_meta: Any) -> None:
    """Fill `dt` from the dataset's fps (or check it) and refuse episodes shorter than a sequence."""
    fps = float(dataset_meta.fps)
    if config.dt is None:
        config.dt = 1.0 / fps
    elif abs(config.dt * fps - 1.0) > 1e-6:
        raise ValueError(
            f"`dt` = {config.dt} s does not match the dataset's fps {fps:g} (dt = {1.0 / fps:g} s)."
        )
    episodes = getattr(dataset_meta, "episodes", None)
    if episodes is not None and "length" in episodes.column_names:
        shortest = min(int(n) for n in episodes["length"])
        if shortest < config.sequence_length:
            raise ValueError(
                f"Episodes as short as {shortest} frames cannot hold a sequence of {config.sequence_length} frames "
                f"(warmup_frames + N_dyn * T_pred + 1); lower --policy.warmup_frames, N_dyn or T_pred."
            )
