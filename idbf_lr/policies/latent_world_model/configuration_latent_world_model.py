"""Configuration of the latent world model (paper Section 5), a LeRobot policy plugin.

Where this sits: dataset -> trainer -> checkpoint. `lerobot-train --policy.type=latent_world_model`
builds this dataclass from the CLI; its delta indices make LeRobotDataset return sequences of
`N_dyn * T_pred + 1` frames; every hyperparameter of the model and its loss lives here and nowhere
else. It must not import environments, filters or the CLI.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from lerobot.configs.policies import PreTrainedConfig
from lerobot.configs.types import FeatureType, NormalizationMode
from lerobot.optim.optimizers import AdamWConfig
from lerobot.utils.constants import ACTION

from idbf_lr.policies.checks import require_feature, require_image_feature
from idbf_lr.policies.networks import ACTIVATIONS, ENCODER_TYPES, encoder_halvings

FIXED_STEP_METHODS = ("euler", "midpoint", "heun2", "heun3", "rk4")
ENCODER_PRIORS = ("none", "dynamics")
ADAPTIVE_METHODS = ("dopri5", "dopri8", "bosh3", "fehlberg2", "adaptive_heun")


@PreTrainedConfig.register_subclass("latent_world_model")
@dataclass
class LatentWorldModelConfig(PreTrainedConfig):
    """Recursive image encoder + decoder + control-affine latent ODE dx/dt = f(x) + g(x) u.

    Shapes: images (C, H, W) in [0, 1] (64 x 64 RGB by default), latent x (latent_dim,), action
    u (m,) in the dataset's units (the project's collectors store [-1, 1]). Time: `dt` seconds per
    frame; a training sample is a sequence of `sequence_length = warmup_frames + N_dyn * T_pred + 1`
    frames: `warmup_frames` that are only encoded (the recursive encoder's history), then `N_dyn`
    windows of `T_pred` steps that share their end frames (paper eq. dynamics-loss).
    """

    # Inputs / outputs.
    image_key: str = "observation.image"  # camera, (C, H, W) in [0, 1]
    state_key: str = "observation.state"  # raw state; read only for `proprio_state_indices`
    normalization_mapping: dict[str, NormalizationMode] = field(
        default_factory=lambda: {
            "VISUAL": NormalizationMode.IDENTITY,  # images stay in [0, 1]: they are the decoder target
            "STATE": NormalizationMode.IDENTITY,  # raw, as a filter receives it from the env
            "ACTION": NormalizationMode.IDENTITY,  # actions are already in [-1, 1]
        }
    )
    # Indices of `state_key` the encoder also reads, raw, as proprioception: E(I_k, s_k, x_{k-1}, u_{k-1})
    # (the robot's own sensors, such as driving's speed, [3]; never the pose, which the latent must learn
    # from the camera). Empty: the paper's image-only encoder. A filter then needs the state too.
    proprio_state_indices: tuple[int, ...] = ()
    # The first p = len(proprio_state_indices) latent coordinates ARE those state entries, as measured
    # (x_k = [s_k[proprio_state_indices], z_k], E outputs only z_k). Off: the paper.
    proprio_in_latent: bool = False
    # Units the data brings (pixels, radians, metres, mixed scales): the networks see the action as
    # (u - action_offset) / action_scale and the state entries they read as (s - state_offset) / state_scale
    # (one value per action dim / per `proprio_state_indices` entry; empty: raw). Everything the model
    # returns stays in the data's units: f, g and predictions take u in them, and with `proprio_in_latent`
    # the measured coordinates are the normalised entries (`LatentWorldModel.measured_state` converts back).
    action_offset: tuple[float, ...] = ()
    action_scale: tuple[float, ...] = ()
    state_offset: tuple[float, ...] = ()
    state_scale: tuple[float, ...] = ()

    # Time and sequences.
    dt: float | None = None  # seconds per frame; None = 1 / fps of the training dataset
    T_pred: int = 5  # prediction horizon of each shooting window, in frames
    N_dyn: int = 4  # shooting windows per sampled sequence
    # Frames encoded before the first window and left out of the loss, so that every window starts from
    # a latent with history, as a filter's tracker has at run time (0: the paper).
    warmup_frames: int = 0

    # Architecture: encoder E(I_k, x_{k-1}, u_{k-1}) -> x_k (d,), decoder D(x) -> I.
    latent_dim: int = 3  # d
    # How E uses x_{k-1} and u_{k-1}. "none" (the paper): x_k = E(I_k, x_{k-1}, u_{k-1}), a free MLP.
    # "dynamics" (predict, then correct): the prior x~_k = Phi(x_{k-1}, u_{k-1}) is one zero-order-hold
    # step of the latent ODE and E adds a correction, x_k = x~_k + E(I_k, x~_k, u_{k-1}).
    encoder_prior: str = "none"
    # Average-pool the camera image by this factor before the encoder; the decoder draws the pooled image.
    image_downsample: int = 1
    encoder_type: str = "conv"  # "conv" (stride-2 convs, flatten) or "spatial_softmax" (keypoints)
    # conv: one stride-2 conv per entry; spatial_softmax: one stride-2 conv, then 3x3 convs.
    conv_channels: tuple[int, ...] = (16, 32, 32, 64)
    num_keypoints: int = 16  # spatial_softmax only
    image_feature_dim: int = 128
    encoder_hidden_dims: tuple[int, ...] = (128,)  # MLP on [image features, x_{k-1}, u_{k-1}]
    decoder_channels: tuple[int, ...] = (64, 32, 16, 8)  # stride-2 transposed convs, each doubles H and W
    decoder_hidden_dim: int = 128
    activation: str = "relu"  # encoder and decoder
    # Dynamics: K = `ensemble_size` independent heads (f_k, g_k) on the shared encoder and decoder.
    ensemble_size: int = 1
    dynamics_hidden_dims: tuple[int, ...] = (128, 128)
    dynamics_activation: str = "silu"  # smooth, so dB/dx (f + g u) is well behaved downstream

    # ODE solver (torchdiffeq.odeint), zero-order hold on u over each dt.
    ode_method: str = "rk4"  # fixed step: euler, midpoint, heun2, heun3, rk4; adaptive: dopri5, ...
    ode_substeps: int = 1  # fixed-step methods take step_size = dt / ode_substeps
    ode_rtol: float = 1e-5  # adaptive methods only
    ode_atol: float = 1e-6  # adaptive methods only

    # Loss (paper eq. dynamics-loss). Image errors are per-pixel means over C x H x W (the paper's summed
    # squared error is w_rec1 = w_rec2 = C H W); latent errors are sums over the d coordinates.
    w_state: float = 1.0
    w_rec1: float = 1.0
    w_rec2: float = 1.0
    # Weight of the one-step error ||x_k - Phi(x_{k-1}, u_{k-1})||^2 on every frame after the warm-up
    # (with encoder_prior "dynamics": the size of the encoder's corrections). 0: the paper.
    w_one_step: float = 0.0

    # Training presets.
    optimizer_lr: float = 1e-3
    optimizer_weight_decay: float = 1e-4
    optimizer_grad_clip_norm: float = 10.0

    def __post_init__(self) -> None:
        super().__post_init__()
        positive_ints = {
            "latent_dim": self.latent_dim,
            "ensemble_size": self.ensemble_size,
            "T_pred": self.T_pred,
            "N_dyn": self.N_dyn,
            "image_feature_dim": self.image_feature_dim,
            "decoder_hidden_dim": self.decoder_hidden_dim,
            "ode_substeps": self.ode_substeps,
            "num_keypoints": self.num_keypoints,
            "image_downsample": self.image_downsample,
        }
        for name, value in positive_ints.items():
            if not isinstance(value, int) or value < 1:
                raise ValueError(f"`{name}` must be an integer >= 1, got {value!r}.")
        if any(not isinstance(i, int) or i < 0 for i in self.proprio_state_indices) or len(
            set(self.proprio_state_indices)
        ) != len(self.proprio_state_indices):
            raise ValueError(
                f"`proprio_state_indices` must be distinct integers >= 0, got {tuple(self.proprio_state_indices)}."
            )
        if self.proprio_in_latent and not (0 < len(self.proprio_state_indices) < self.latent_dim):
            raise ValueError(
                f"`proprio_in_latent` needs 1 <= len(proprio_state_indices) < latent_dim, got "
                f"{len(self.proprio_state_indices)} entries and latent_dim {self.latent_dim}."
            )
        for offset, scale in (("action_offset", "action_scale"), ("state_offset", "state_scale")):
            offsets, scales = tuple(getattr(self, offset)), tuple(getattr(self, scale))
            if len(offsets) != len(scales):
                raise ValueError(
                    f"`{offset}` and `{scale}` need one entry each per dimension, got {len(offsets)} and {len(scales)}."
                )
            if not all(math.isfinite(v) for v in offsets) or not all(
                math.isfinite(v) and v > 0 for v in scales
            ):
                raise ValueError(
                    f"`{scale}` must be finite and > 0 and `{offset}` finite, got {scales} and {offsets}."
                )
        if self.state_scale and len(self.state_scale) != len(self.proprio_state_indices):
            raise ValueError(
                f"`state_scale` has {len(self.state_scale)} entries, `proprio_state_indices` "
                f"{tuple(self.proprio_state_indices)} reads {len(self.proprio_state_indices)}."
            )
        if not isinstance(self.warmup_frames, int) or self.warmup_frames < 0:
            raise ValueError(f"`warmup_frames` must be an integer >= 0, got {self.warmup_frames!r}.")
        for name, dims in {
            "conv_channels": self.conv_channels,
            "decoder_channels": self.decoder_channels,
            "encoder_hidden_dims": self.encoder_hidden_dims,
            "dynamics_hidden_dims": self.dynamics_hidden_dims,
        }.items():
            if any(int(d) < 1 for d in dims) or (name.endswith("channels") and len(dims) == 0):
                raise ValueError(f"`{name}` must be non-empty positive sizes, got {tuple(dims)}.")
        if self.encoder_type not in ENCODER_TYPES:
            raise ValueError(f"`encoder_type` must be one of {ENCODER_TYPES}, got '{self.encoder_type}'.")
        if self.dt is not None and not self.dt > 0:
            raise ValueError(f"`dt` must be > 0 seconds (or None to take 1/fps), got {self.dt}.")
        if self.ode_method not in FIXED_STEP_METHODS + ADAPTIVE_METHODS:
            raise ValueError(
                f"`ode_method` must be one of {FIXED_STEP_METHODS + ADAPTIVE_METHODS}, got '{self.ode_method}'."
            )
        if not (self.ode_rtol > 0 and self.ode_atol > 0):
            raise ValueError(f"`ode_rtol`/`ode_atol` must be > 0, got {self.ode_rtol}/{self.ode_atol}.")
        if self.encoder_prior not in ENCODER_PRIORS:
            raise ValueError(f"`encoder_prior` must be one of {ENCODER_PRIORS}, got '{self.encoder_prior}'.")
        for name in ("w_state", "w_rec1", "w_rec2", "w_one_step"):
            if getattr(self, name) < 0:
                raise ValueError(f"`{name}` must be >= 0, got {getattr(self, name)}.")
        for name in ("activation", "dynamics_activation"):
            if getattr(self, name) not in ACTIVATIONS:
                raise ValueError(
                    f"`{name}` must be one of {sorted(ACTIVATIONS)}, got '{getattr(self, name)}'."
                )
        visual = NormalizationMode(self.normalization_mapping.get("VISUAL", NormalizationMode.IDENTITY))
        if visual is not NormalizationMode.IDENTITY:
            raise ValueError(
                f"normalization_mapping['VISUAL'] must be IDENTITY (images are the decoder's [0, 1] target), got {visual.value}."
            )
        if self.n_obs_steps != 1:
            raise ValueError(
                f"`n_obs_steps` must be 1 (sequences come from delta indices), got {self.n_obs_steps}."
            )

    # --- sequences ---------------------------------------------------------------------------------

    @property
    def sequence_length(self) -> int:
        """Frames per training sample: warmup_frames + N_dyn * T_pred + 1."""
        return self.warmup_frames + self.N_dyn * self.T_pred + 1

    @property
    def drop_n_last_frames(self) -> int:
        """LeRobot's trainer samples only sequence starts whose whole sequence lies inside an episode."""
        return self.sequence_length - 1

    @property
    def observation_delta_indices(self) -> list[int]:
        return list(range(self.sequence_length))

    @property
    def action_delta_indices(self) -> list[int]:
        return list(range(self.sequence_length))

    @property
    def reward_delta_indices(self) -> None:
        return None

    # --- presets -----------------------------------------------------------------------------------

    def get_optimizer_preset(self) -> AdamWConfig:
        return AdamWConfig(
            lr=self.optimizer_lr,
            weight_decay=self.optimizer_weight_decay,
            grad_clip_norm=self.optimizer_grad_clip_norm,
        )

    def get_scheduler_preset(self) -> None:
        return None

    # --- features ----------------------------------------------------------------------------------

    @property
    def uses_proprio(self) -> bool:
        """True when the encoder also reads ``proprio_state_indices`` of the state."""
        return len(self.proprio_state_indices) > 0

    @property
    def used_feature_keys(self) -> tuple[str, ...]:
        """The dataset features the model consumes (compared when loading a checkpoint)."""
        return (self.image_key, self.state_key, ACTION) if self.uses_proprio else (self.image_key, ACTION)

    @property
    def batch_keys(self) -> tuple[str, ...]:
        """The batch keys ``forward`` reads besides their ``_is_pad`` masks (a training dataset may serve
        only these)."""
        return (self.image_key, self.state_key, ACTION) if self.uses_proprio else (self.image_key, ACTION)

    @property
    def image_shape(self) -> tuple[int, int, int]:
        """(C, H, W) of the camera feature: what `encode` is given."""
        c, h, w = require_image_feature(self.input_features, self.image_key, 0)
        k = self.image_downsample
        halvings = max(encoder_halvings(self.encoder_type, self.conv_channels), len(self.decoder_channels))
        scale = k * 2**halvings
        if h % scale or w % scale:
            raise ValueError(
                f"Feature '{self.image_key}' {(c, h, w)}: H and W must be divisible by {scale} "
                f"(image_downsample {k} x 2^{halvings} for the encoder/decoder convs)."
            )
        return c, h, w

    @property
    def model_image_shape(self) -> tuple[int, int, int]:
        """(C, H / image_downsample, W / image_downsample): what the networks see and the decoder draws."""
        c, h, w = self.image_shape
        return c, h // self.image_downsample, w // self.image_downsample

    @property
    def action_dim(self) -> int:
        """m, the number of control inputs."""
        return int(
            require_feature(self.output_features, ACTION, FeatureType.ACTION, "output", ndim=1).shape[0]
        )

    @property
    def proprio_dim(self) -> int:
        """p, the number of state entries the encoder reads (0 without proprioception)."""
        if not self.uses_proprio:
            return 0
        state = (self.input_features or {}).get(self.state_key)
        if state is None:
            raise ValueError(
                f"`proprio_state_indices` {tuple(self.proprio_state_indices)} needs the state feature "
                f"'{self.state_key}', which the dataset does not have."
            )
        if max(self.proprio_state_indices) >= state.shape[0]:
            raise ValueError(
                f"`proprio_state_indices` {tuple(self.proprio_state_indices)} out of range for "
                f"'{self.state_key}' of shape {tuple(state.shape)}."
            )
        return len(self.proprio_state_indices)

    def validate_features(self) -> None:
        """Raise a one-line ValueError if the image, action or proprioceptive state is missing or badly shaped."""
        _ = self.image_shape
        _ = self.proprio_dim
        if len(self.action_scale) not in (0, self.action_dim):
            raise ValueError(
                f"`action_scale` has {len(self.action_scale)} entries, the action '{ACTION}' has {self.action_dim}."
            )
