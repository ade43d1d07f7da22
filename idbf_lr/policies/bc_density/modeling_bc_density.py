"""Mixture-density BC model pi_BC(u | s) (paper Section 4) as a LeRobot policy.

Where this sits: dataset -> trainer -> checkpoint -> filter. `MixtureDensityNetwork` is the plain
`nn.Module` (condition encoder + MLP trunk -> mixture of diagonal Gaussians); `BCDensityPolicy` is
the LeRobot wrapper: `forward` is the mean negative log-likelihood, `select_action` the mean of the
most likely component, `log_prob` / `density` score many candidate actions per state at once (the
BC-filter baseline and the iDBF's contrastive sampling). Log-densities are in raw action units.
Nothing here reaches into filters, environments or the CLI.

Notation: B batch, N candidates per state, M components, m action dim.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import torch
import torch.nn.functional as F
from lerobot.policies.pretrained import PreTrainedPolicy
from lerobot.utils.constants import ACTION
from torch import Tensor, nn

from idbf_lr.policies.bc_density.configuration_bc_density import BCDensityConfig
from idbf_lr.policies.checks import CheckedLoadingMixin, check_dataset_features
from idbf_lr.policies.loading import checkpoint_config
from idbf_lr.policies.networks import ConvImageEncoder, as_float, mlp

LOG_2PI = math.log(2.0 * math.pi)


class MixtureParams:
    """Parameters of B mixtures: logits (B, M), means (B, M, m), stds (B, M, m) in action units."""

    def __init__(self, logits: Tensor, means: Tensor, stds: Tensor) -> None:
        self.logits, self.means, self.stds = logits, means, stds

    def log_prob(self, u: Tensor) -> Tensor:
        """log pi(u) for u (B, N, m) -> (B, N): logsumexp_c [log w_c + sum_i log N(u_i; mu_ci, s_ci)]."""
        z = (u.unsqueeze(2) - self.means.unsqueeze(1)) / self.stds.unsqueeze(1)  # (B, N, M, m)
        comp = -0.5 * (z**2).sum(-1) - self.stds.log().sum(-1).unsqueeze(1) - 0.5 * u.shape[-1] * LOG_2PI
        return torch.logsumexp(F.log_softmax(self.logits, dim=-1).unsqueeze(1) + comp, dim=-1)

    def mode_of_best_component(self) -> Tensor:
        """Mean of the highest-weight component: (B, m)."""
        best = self.logits.argmax(dim=-1)
        return self.means[torch.arange(self.means.shape[0], device=best.device), best]


class MixtureDensityNetwork(nn.Module):
    """Condition s ((B, state_dim) normalised state or (B, C, H, W) image) -> `MixtureParams`."""

    def __init__(self, config: BCDensityConfig) -> None:
        super().__init__()
        self.num_components = config.num_components
        self.action_dim = config.action_dim
        self.min_std = config.min_std
        shape = config.condition_shape
        if config.condition_on == "image":
            self.condition_encoder: nn.Module = ConvImageEncoder(
                shape, config.conv_channels, config.image_feature_dim, config.activation
            )
            in_dim = config.image_feature_dim
        else:
            self.condition_encoder = nn.Identity()
            in_dim = shape[0]
        m, k = self.action_dim, self.num_components
        self.trunk = mlp(in_dim, config.hidden_dims, k * (1 + 2 * m), config.activation)

    def forward(self, condition: Tensor) -> MixtureParams:
        out = self.trunk(self.condition_encoder(condition))
        k, m = self.num_components, self.action_dim
        logits, means, raw_std = out.split([k, k * m, k * m], dim=-1)
        stds = self.min_std + F.softplus(raw_std)
        return MixtureParams(logits, means.unflatten(-1, (k, m)), stds.unflatten(-1, (k, m)))


class BCDensityPolicy(CheckedLoadingMixin, PreTrainedPolicy):
    """LeRobot wrapper around `MixtureDensityNetwork`; batches come from the preprocessor.

    batch[condition_key]: (B, state_dim) MEAN_STD-normalised state or (B, C, H, W) image in [0, 1];
    batch["action"]: (B, m) in raw action units.
    """

    config_class = BCDensityConfig
    name = "bc_density"

    def __init__(
        self,
        config: BCDensityConfig,
        dataset_stats: dict[str, dict[str, Tensor]] | None = None,
        dataset_meta: Any | None = None,
        **kwargs: Any,
    ) -> None:
        if not isinstance(config, BCDensityConfig):
            raise ValueError(
                f"BCDensityPolicy needs a 'bc_density' config, got '{getattr(config, 'type', type(config).__name__)}' (policy type mismatch)."
            )
        super().__init__(config)
        config.validate_features()
        if dataset_meta is not None:
            features = {**config.input_features, **config.output_features}
            check_dataset_features(features, dataset_meta, config.used_feature_keys, self.name)
        self.config: BCDensityConfig = config
        self.model = MixtureDensityNetwork(config)
        self.reset()

    @classmethod
    def from_pretrained(cls, pretrained_name_or_path: str | Path, *, config: Any = None, **kwargs: Any):  # type: ignore[override]
        """The checked loader; a checkpoint's own config is read by ``read_config`` (older configs)."""
        config = checkpoint_config(pretrained_name_or_path, cls.name, config)
        return super().from_pretrained(pretrained_name_or_path, config=config, **kwargs)

    def get_optim_params(self) -> Any:
        return self.parameters()

    def reset(self) -> None:
        """Nothing to clear: the density is memoryless."""

    def mixture(self, batch: dict[str, Tensor]) -> MixtureParams:
        """The mixture pi_BC(. | s) for each state in the batch (B mixtures)."""
        return self.model(batch[self.config.condition_key])

    def forward(self, batch: dict[str, Tensor]) -> tuple[Tensor, dict[str, float]]:
        """Mean negative log-likelihood of the batch's actions (nats, raw action units) -> (loss, logs)."""
        params = self.mixture(batch)
        log_p = params.log_prob(batch[ACTION].unsqueeze(1)).squeeze(1)  # (B,)
        nll = -log_p.mean()
        weights = params.logits.softmax(-1)
        logs = {
            "nll": as_float(nll),
            "max_component_weight": as_float(weights.max(-1).values.mean()),
            "mean_std": as_float(params.stds.mean()),
        }
        return nll, logs

    def log_prob(self, batch: dict[str, Tensor], candidates: Tensor) -> Tensor:
        """log pi_BC(u | s) for candidates (B, N, m) in raw action units -> (B, N), one vectorised call."""
        return self.mixture(batch).log_prob(candidates)

    def density(self, batch: dict[str, Tensor], candidates: Tensor) -> Tensor:
        """pi_BC(u | s) = exp(log_prob): candidates (B, N, m) -> (B, N), per unit action volume."""
        return self.log_prob(batch, candidates).exp()

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict[str, Tensor], **kwargs: Any) -> Tensor:
        """(B, 1, m): the mean of the most likely component."""
        return self.select_action(batch).unsqueeze(1)

    @torch.no_grad()
    def select_action(self, batch: dict[str, Tensor], **kwargs: Any) -> Tensor:
        """(B, m): the mean of the most likely component of pi_BC(. | s) (not clipped)."""
        self.eval()
        return self.mixture(batch).mode_of_best_component()
