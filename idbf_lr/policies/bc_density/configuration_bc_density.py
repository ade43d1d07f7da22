"""Configuration of the BC density pi_BC(u | s) (paper Section 4), a LeRobot policy plugin.

Where this sits: dataset -> trainer -> checkpoint. A mixture-density network over actions,
conditioned on the privileged `observation.state` (the paper's BC-filter baseline) or on the image.
Every hyperparameter lives here; nothing here knows about environments, filters or the CLI.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from lerobot.configs.policies import PreTrainedConfig
from lerobot.configs.types import FeatureType, NormalizationMode
from lerobot.optim.optimizers import AdamWConfig
from lerobot.utils.constants import ACTION

from idbf_lr.policies.checks import require_feature, require_image_feature
from idbf_lr.policies.networks import ACTIVATIONS

CONDITIONS = ("state", "image")


@PreTrainedConfig.register_subclass("bc_density")
@dataclass
class BCDensityConfig(PreTrainedConfig):
    """Mixture of `num_components` diagonal Gaussians over actions u (m,), conditioned on s.

    Densities and log-probabilities are in the dataset's raw action units (the project stores
    u in [-1, 1]^m, where the uniform density is 2^-m), so they compare with the paper's thresholds.
    The state is MEAN_STD-normalised by the preprocessor; actions are never normalised.
    """

    # Inputs / outputs.
    condition_on: str = "state"  # "state" (privileged observation.state, (s,)) or "image" ((C, H, W))
    state_key: str = "observation.state"
    image_key: str = "observation.image"
    normalization_mapping: dict[str, NormalizationMode] = field(
        default_factory=lambda: {
            "VISUAL": NormalizationMode.IDENTITY,
            "STATE": NormalizationMode.MEAN_STD,
            "ACTION": NormalizationMode.IDENTITY,  # log_prob must be in raw action units
        }
    )

    # Architecture.
    num_components: int = 5  # M
    hidden_dims: tuple[int, ...] = (256, 256)  # MLP trunk on the (encoded) condition
    activation: str = "relu"
    conv_channels: tuple[int, ...] = (32, 32, 64, 64)  # image conditioning only: one stride-2 conv each
    image_feature_dim: int = 128  # image conditioning only
    min_std: float = 1e-2  # std = min_std + softplus(raw), in action units

    # Training presets.
    optimizer_lr: float = 1e-3
    optimizer_weight_decay: float = 1e-4
    optimizer_grad_clip_norm: float = 10.0

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.condition_on not in CONDITIONS:
            raise ValueError(f"`condition_on` must be one of {CONDITIONS}, got '{self.condition_on}'.")
        if not isinstance(self.num_components, int) or self.num_components < 1:
            raise ValueError(f"`num_components` must be an integer >= 1, got {self.num_components!r}.")
        if any(int(d) < 1 for d in self.hidden_dims):
            raise ValueError(f"`hidden_dims` must be positive sizes, got {tuple(self.hidden_dims)}.")
        if len(self.conv_channels) == 0 or any(int(c) < 1 for c in self.conv_channels):
            raise ValueError(
                f"`conv_channels` must be non-empty positive sizes, got {tuple(self.conv_channels)}."
            )
        if self.image_feature_dim < 1:
            raise ValueError(f"`image_feature_dim` must be >= 1, got {self.image_feature_dim}.")
        if not self.min_std > 0:
            raise ValueError(f"`min_std` must be > 0 (action units), got {self.min_std}.")
        if self.activation not in ACTIVATIONS:
            raise ValueError(f"`activation` must be one of {sorted(ACTIVATIONS)}, got '{self.activation}'.")
        action_norm = NormalizationMode(self.normalization_mapping.get("ACTION", NormalizationMode.IDENTITY))
        if action_norm is not NormalizationMode.IDENTITY:
            raise ValueError(
                f"normalization_mapping['ACTION'] must be IDENTITY (densities are in raw action units), got {action_norm.value}."
            )
        if self.n_obs_steps != 1:
            raise ValueError(f"`n_obs_steps` must be 1, got {self.n_obs_steps}.")

    # --- sequences: single frames ------------------------------------------------------------------

    @property
    def observation_delta_indices(self) -> None:
        return None

    @property
    def action_delta_indices(self) -> None:
        return None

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
    def condition_key(self) -> str:
        """The batch key the density is conditioned on."""
        return self.state_key if self.condition_on == "state" else self.image_key

    @property
    def used_feature_keys(self) -> tuple[str, ...]:
        """The dataset features the model consumes (compared when loading a checkpoint)."""
        return (self.condition_key, ACTION)

    @property
    def batch_keys(self) -> tuple[str, ...]:
        """The batch keys ``forward`` reads (a training dataset may serve only these)."""
        return (self.condition_key, ACTION)

    @property
    def condition_shape(self) -> tuple[int, ...]:
        """(state_dim,) or (C, H, W)."""
        if self.condition_on == "state":
            ft = require_feature(self.input_features, self.state_key, FeatureType.STATE, "input", ndim=1)
            return tuple(int(s) for s in ft.shape)
        return require_image_feature(self.input_features, self.image_key, len(self.conv_channels))

    @property
    def action_dim(self) -> int:
        """m, the number of control inputs."""
        return int(
            require_feature(self.output_features, ACTION, FeatureType.ACTION, "output", ndim=1).shape[0]
        )

    def validate_features(self) -> None:
        """Raise a one-line ValueError if the condition or action feature is missing or badly shaped."""
        _ = self.condition_shape
        _ = self.action_dim
