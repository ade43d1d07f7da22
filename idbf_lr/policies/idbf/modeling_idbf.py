"""The iDBF: barrier B(x) on the latent state, trained jointly with the latent world model.

Where this sits: dataset -> trainer -> **checkpoint** -> filter. Training needs a frozen
`bc_density` checkpoint for the contrastive samples; the filter needs only `encode`,
`barrier_with_gradient` (or `barrier`), `dynamics`, `alpha` and `filter_margin`. This module must not
import filters, envs or evaluation code.
"""

from __future__ import annotations

import logging
import math
from pathlib import Path
from typing import Any

import torch
from lerobot.policies.pretrained import PreTrainedPolicy
from lerobot.utils.constants import ACTION
from torch import Tensor, nn

from idbf_lr.policies.common import as_float, check_checkpoint_type, mlp, scalar_mlp_value_and_gradient
from idbf_lr.policies.idbf.configuration_idbf import WORLD_MODEL_ARCHITECTURE_FIELDS, IDBFConfig
from idbf_lr.policies.latent_world_model.modeling_latent_world_model import LatentWorldModel


def hinge(x: Tensor) -> Tensor:
    """[x]+ = max(0, x), elementwise."""
    return torch.clamp(x, min=0.0)


def idbf_loss_terms(
    b_safe: Tensor,
    b_unsafe: Tensor,
    lie_derivative: Tensor,
    eps_safe: float,
    eps_unsafe: float | Tensor,
    eps_ascent: float,
    alpha: float,
) -> dict[str, Tensor]:
    """The three unweighted hinge terms of the paper's L_iDBF (each a mean over its samples).

    Args:
        b_safe: (N_safe,) B(x_safe).
        b_unsafe: (N_unsafe,) B(x_unsafe); empty gives a zero term.
        lie_derivative: (N_safe,) dB/dx (f(x_safe) + g(x_safe) u_safe).
        eps_unsafe: a float, or (N_unsafe,) per-sample margins (`contrastive_target="graded"`).
    """
    unsafe = hinge(eps_unsafe + b_unsafe).mean() if b_unsafe.numel() else b_safe.new_zeros(())
    return {
        "safe": hinge(eps_safe - b_safe).mean(),
        "unsafe": unsafe,
        "ascent": hinge(eps_ascent - (lie_derivative + alpha * b_safe)).mean(),
    }


class Barrier(nn.Module):
    """B(x) = MLP((x - mean) / std) - envelope_weight * q(x) / d: d -> hidden -> 1, linear output.

    `mean`, `std` (d,) are buffers saved with the weights: identity unless `fit_input_normalization` sets
    them (`normalize_barrier_input`: from the first training batch). Latents can be tiny (a std of 0.05
    per dimension in driving), so an MLP fed raw latents is nearly linear over the data.

    The envelope (variant, `envelope_weight` > 0) is q(x) = (x - mu)^T Sigma^-1 (x - mu), the squared
    Mahalanobis distance to the training latents (running mean mu and covariance Sigma, updated by
    `observe` in training, saved with the weights), divided by d so it averages 1 on the data. An MLP with
    bounded slope grows at most linearly, so the quadratic makes {B >= 0} bounded: B is negative far from
    the data in every direction, also those the contrastive samples never reach.
    """

    def __init__(
        self,
        latent_dim: int,
        hidden_dims: tuple[int, ...],
        activation: str,
        envelope_weight: float = 0.0,
        envelope_momentum: float = 0.01,
    ) -> None:
        super().__init__()
        self.net = mlp(latent_dim, hidden_dims, 1, activation)
        self.register_buffer("input_mean", torch.zeros(latent_dim))
        self.register_buffer("input_std", torch.ones(latent_dim))
        self.register_buffer("input_normalization_fitted", torch.zeros((), dtype=torch.bool))
        self.envelope_weight, self.envelope_momentum = envelope_weight, envelope_momentum
        if envelope_weight > 0:  # only then, so checkpoints without the envelope keep their state dict
            self.register_buffer("envelope_mean", torch.zeros(latent_dim))
            self.register_buffer("envelope_covariance", torch.eye(latent_dim))
            self.register_buffer("envelope_precision", torch.eye(latent_dim))
            self.register_buffer("envelope_fitted", torch.zeros((), dtype=torch.bool))

    @torch.no_grad()
    def fit_input_normalization(self, x: Tensor) -> None:
        """Set mean and std (clamped to >= 1e-6) from latents x (N, d), N >= 2."""
        self.input_mean.copy_(x.mean(dim=0))
        self.input_std.copy_(x.std(dim=0).clamp_min(1e-6))
        self.input_normalization_fitted.fill_(True)

    @torch.no_grad()
    def observe(self, x: Tensor) -> None:
        """Update the envelope's running mean and covariance with training latents x (N, d), N > d.

        The first call sets them; later calls move them by `envelope_momentum`. No-op without an envelope.
        """
        if self.envelope_weight <= 0:
            return
        x = x.detach()
        x = x[torch.isfinite(x).all(dim=1)]  # one bad batch must not poison the running statistics
        if x.shape[0] <= x.shape[1]:
            return
        x = x.to(torch.float64)
        mean, covariance = x.mean(dim=0), torch.cov(x.T)
        if self.envelope_fitted:
            m = self.envelope_momentum
            mean = (1 - m) * self.envelope_mean.to(torch.float64) + m * mean
            covariance = (1 - m) * self.envelope_covariance.to(torch.float64) + m * covariance
        # Ridge relative to the mean variance (absolute floor for constant latents), symmetric inverse.
        ridge = 1e-5 * covariance.diagonal().mean() + 1e-12
        eye = torch.eye(x.shape[1], dtype=torch.float64, device=x.device)
        factor, info = torch.linalg.cholesky_ex(covariance + ridge * eye)
        precision = torch.cholesky_inverse(factor) if int(info) == 0 else torch.linalg.pinv(covariance)
        precision = 0.5 * (precision + precision.T)
        self.envelope_mean.copy_(mean)
        self.envelope_covariance.copy_(covariance)
        self.envelope_precision.copy_(precision)
        self.envelope_fitted.fill_(True)

    def envelope(self, x: Tensor) -> tuple[Tensor, Tensor]:
        """Weighted envelope w q(x) / d (...) and its gradient (..., d) at x (..., d)."""
        centred = x - self.envelope_mean
        scaled = centred @ self.envelope_precision  # precision is symmetric
        scale = self.envelope_weight / x.shape[-1]
        return scale * (scaled * centred).sum(-1), 2.0 * scale * scaled

    def _normalise(self, x: Tensor) -> Tensor:
        return (x - self.input_mean) / self.input_std

    def forward(self, x: Tensor) -> Tensor:
        """x (..., d) -> B (...)."""
        value = self.net(self._normalise(x)).squeeze(-1)
        if self.envelope_weight > 0:
            value = value - self.envelope(x)[0]
        return value

    def value_and_gradient(self, x: Tensor, create_graph: bool = False) -> tuple[Tensor, Tensor]:
        """B (N,) and dB/dx (N, d) at x (N, d).

        `create_graph=True` (training: the ascent term differentiates through dB/dx) uses autograd and
        x may be part of a larger graph; otherwise the chain rule is applied by hand (no graph).
        """
        if not create_graph:
            x = x.detach()
            value, grad = scalar_mlp_value_and_gradient(self.net, self._normalise(x))
            grad = grad / self.input_std
            if self.envelope_weight > 0:
                penalty, penalty_grad = self.envelope(x)
                value, grad = value - penalty, grad - penalty_grad
            return value, grad
        with torch.enable_grad():
            if not x.requires_grad:
                x = x.detach().requires_grad_(True)
            value = self(x)
            (grad,) = torch.autograd.grad(value.sum(), x, create_graph=create_graph)
        return value, grad


class IDBFPolicy(PreTrainedPolicy):
    """LeRobot wrapper: `forward(batch)` returns L_iDBF + w_dyn L_dyn; the filter uses the methods below.

    Batches are LeRobot sequences: batch[image_key] (B, L, C, H, W) in [0, 1], batch["action"] (B, L, m),
    batch[state_key] (B, L, s) raw privileged state (only when the BC density is state-conditioned).
    """

    config_class = IDBFConfig
    name = "idbf"

    def __init__(
        self, config: IDBFConfig, dataset_stats: Any = None, dataset_meta: Any = None, **kwargs: Any
    ):
        if not isinstance(config, IDBFConfig):
            raise ValueError(
                f"IDBFPolicy needs an 'idbf' config, got '{getattr(config, 'type', type(config).__name__)}'."
            )
        super().__init__(config)
        config.validate_features()
        if dataset_meta is not None and config.dt is None:
            config.dt = 1.0 / float(dataset_meta.fps)
        self.config: IDBFConfig = config
        warm_start = self._adopt_world_model_architecture(config) if config.world_model_path else None
        self.model = LatentWorldModel(config)
        self.barrier_net = Barrier(
            config.latent_dim,
            config.barrier_hidden_dims,
            config.barrier_activation,
            envelope_weight=config.barrier_envelope_weight,
            envelope_momentum=config.barrier_envelope_momentum,
        )
        if warm_start is not None:
            self.model.load_state_dict(warm_start)
        if config.freeze_world_model:
            self.model.requires_grad_(False)
        self._bc = None  # (policy, preprocessor), loaded lazily; never saved with this checkpoint
        self._training_batches = 0  # for `log_terms_freq`

    # --- construction helpers ----------------------------------------------------------------------

    @staticmethod
    def _adopt_world_model_architecture(config: IDBFConfig) -> dict[str, Tensor]:
        """Copy the warm-start checkpoint's architecture into `config`; return its world-model weights.

        The checkpoint may be a `latent_world_model` or another `idbf` (then only its world model is
        taken, so a barrier can be retrained with other L_iDBF settings on the same latent space).
        """
        from idbf_lr.policies.common import _read_local_config
        from idbf_lr.policies.latent_world_model.modeling_latent_world_model import LatentWorldModelPolicy

        path = Path(config.world_model_path)
        raw = _read_local_config(path)
        if raw is None:
            raise FileNotFoundError(f"world_model_path {path} has no config.json")
        if raw.get("type") == "idbf":
            source = IDBFPolicy.from_pretrained(path)
        else:
            check_checkpoint_type(path, "latent_world_model")
            source = LatentWorldModelPolicy.from_pretrained(path)
        for name in WORLD_MODEL_ARCHITECTURE_FIELDS:
            theirs = getattr(source.config, name)
            if getattr(config, name) != theirs:
                logging.info("idbf: %s = %r taken from the world model checkpoint %s", name, theirs, path)
                setattr(config, name, theirs)
        if (
            config.dt is not None
            and source.config.dt is not None
            and abs(config.dt - source.config.dt) > 1e-9
        ):
            raise ValueError(
                f"`dt` {config.dt} s differs from the world model checkpoint's {source.config.dt} s."
            )
        config.dt = config.dt or source.config.dt
        return source.model.state_dict()

    def bc_density(self):
        """The frozen BC density and its preprocessor, loaded from `config.bc_density_path` on first use."""
        if self._bc is None:
            from lerobot.processor import PolicyProcessorPipeline

            from idbf_lr.policies.bc_density.modeling_bc_density import BCDensityPolicy

            if not self.config.bc_density_path:
                raise ValueError("idbf training needs --policy.bc_density_path=<bc_density checkpoint>.")
            path = Path(self.config.bc_density_path)
            if not path.exists():
                raise FileNotFoundError(f"bc_density checkpoint not found: {path}")
            policy = BCDensityPolicy.from_pretrained(path).to(self.config.device or "cpu").eval()
            for p in policy.parameters():
                p.requires_grad_(False)
            preprocessor = PolicyProcessorPipeline.from_pretrained(
                path, config_filename="policy_preprocessor.json"
            )
            object.__setattr__(self, "_bc", (policy, preprocessor))  # not a submodule: not in our state dict
        return self._bc

    def get_optim_params(self) -> Any:
        return self.barrier_net.parameters() if self.config.freeze_world_model else self.parameters()

    def train(self, mode: bool = True) -> IDBFPolicy:
        """As nn.Module.train, but a frozen world model stays in eval mode."""
        super().train(mode)
        if self.config.freeze_world_model:
            self.model.eval()
        return self

    def reset(self) -> None:
        """Nothing to clear: a filter keeps the recursive latent (x_prev, u_prev) itself."""

    # --- what the filter uses ----------------------------------------------------------------------

    @property
    def latent_dim(self) -> int:
        return self.config.latent_dim

    @property
    def action_dim(self) -> int:
        return self.config.action_dim

    @property
    def alpha(self) -> float:
        return self.config.alpha

    @property
    def filter_margin(self) -> float:
        """The run-time margin b0 recommended with this checkpoint (0: the paper)."""
        return self.config.filter_margin

    def encode(self, image: Tensor, x_prev: Tensor, u_prev: Tensor) -> Tensor:
        """image (B, C, H, W) in [0, 1], x_prev (B, d), u_prev (B, m) -> x (B, d)."""
        return self.model.encode(image, x_prev, u_prev)

    def encode_still(self, image: Tensor, iterations: int = 5) -> Tensor:
        """Latent of a robot at rest: iterate x <- E(I, x, 0) from x = 0; image (B, C, H, W) -> (B, d)."""
        x = image.new_zeros(image.shape[0], self.latent_dim)
        u = image.new_zeros(image.shape[0], self.action_dim)
        features = self.model.image_features(image)
        for _ in range(iterations):
            x = self.model._encode_from_features(features, x, u)
        return x

    def barrier(self, x: Tensor) -> Tensor:
        """B(x): (..., d) -> (...)."""
        return self.barrier_net(x)

    def barrier_with_gradient(self, x: Tensor) -> tuple[Tensor, Tensor]:
        """B (N,) and dB/dx (N, d) at x (N, d) in closed form (the filter's fast path; no autograd)."""
        return self.barrier_net.value_and_gradient(x)

    def mean_dynamics(self, x: Tensor) -> tuple[Tensor, Tensor]:
        """f (B, d), g (B, d, m) averaged over the ensemble heads (latent units per second)."""
        return self.model.mean_dynamics(x)

    def dynamics(self, x: Tensor) -> tuple[Tensor, Tensor]:
        """Head-averaged f (B, d), g (B, d, m): the control-affine model the QP uses."""
        return self.model.mean_dynamics(x)

    def ensemble_velocity(self, x: Tensor, u: Tensor) -> tuple[Tensor, Tensor]:
        """x (B, d), u (B, N, m) -> mean (B, N, d), var (B, N) over the dynamics heads."""
        return self.model.ensemble_velocity(x, u)

    # --- training ----------------------------------------------------------------------------------

    @torch.no_grad()
    def candidate_log_density(self, condition: Tensor, candidates: Tensor) -> Tensor:
        """log pi_BC(u | s) (or log of the ratio to the batch's action marginal) for candidates (N, n, m).

        `condition` is (N, s) raw state or (N, C, H, W) image, matching the BC checkpoint.
        """
        policy, preprocessor = self.bc_density()
        key = policy.config.condition_key
        batch = preprocessor({key: condition})
        log_p = policy.log_prob(batch, candidates)  # (N, n)
        if self.config.threshold_mode == "ratio":
            rows = torch.randperm(condition.shape[0], device=condition.device)[:128]  # any order of frames
            mixture = policy.mixture({key: batch[key][rows]})
            flat = candidates.reshape(1, -1, candidates.shape[-1]).expand(mixture.logits.shape[0], -1, -1)
            per_state = mixture.log_prob(flat)  # (S, N * n): pi(u | s_j) for every candidate
            log_marginal = torch.logsumexp(per_state, dim=0) - math.log(per_state.shape[0])
            log_p = log_p - log_marginal.reshape(log_p.shape)
        return log_p

    def draw_candidates(self, n: int, u_safe: Tensor | None = None, device: Any = None) -> Tensor:
        """(n, num_candidates, m) candidate actions in the [-1, 1] box, as `candidate_sampling` says.

        u_safe (n, m): the demonstrated actions, needed by `candidate_sampling="perturbed"`.
        """
        cfg = self.config
        m = self.action_dim
        if cfg.candidate_sampling == "perturbed":
            if u_safe is None:
                raise ValueError('candidate_sampling="perturbed" needs the demonstrated actions u_safe')
            noise = cfg.candidate_noise_std * torch.randn(n, cfg.num_candidates, m, device=u_safe.device)
            return (u_safe.detach().unsqueeze(1) + noise).clamp(-1.0, 1.0)
        return torch.rand(n, cfg.num_candidates, m, device=device) * 2.0 - 1.0

    def contrastive_samples(
        self, x_safe: Tensor, condition: Tensor, u_safe: Tensor | None = None
    ) -> tuple[Tensor, Tensor]:
        """x_unsafe (N_kept, d) from kept low-density candidates, and the kept fraction (scalar).

        x_safe (N, d); condition (N, ...) the BC density's input at the same frames; u_safe (N, m) the
        demonstrated actions (needed by `candidate_sampling="perturbed"`). With `latent_negatives` on,
        the off-manifold samples of `latent_negatives(x_safe)` follow the propagated candidates.
        """
        x_unsafe, _, kept_fraction = self.contrastive_samples_with_margins(x_safe, condition, u_safe)
        return x_unsafe, kept_fraction

    def contrastive_samples_with_margins(
        self, x_safe: Tensor, condition: Tensor, u_safe: Tensor | None = None
    ) -> tuple[Tensor, Tensor, Tensor]:
        """`contrastive_samples` plus each sample's unsafe margin (N_kept,): the hinge asks B <= -margin.

        The margin is `eps_unsafe` except with `contrastive_target="graded"`, where a candidate propagated
        k of K = `contrastive_steps` steps gets (eps_safe + eps_unsafe) k / K - eps_safe: B is asked to
        fall linearly from eps_safe at the data to -eps_unsafe after K steps off it.
        """
        cfg = self.config
        candidates = self.draw_candidates(x_safe.shape[0], u_safe, x_safe.device)
        keep = self.candidate_log_density(condition, candidates) < math.log(cfg.density_threshold)
        start = x_safe.detach() if cfg.detach_contrastive else x_safe
        off_manifold = self.latent_negatives(x_safe)  # empty unless that variant is on
        off_margins = off_manifold.new_full((off_manifold.shape[0],), cfg.eps_unsafe)
        rows, cols = keep.nonzero(as_tuple=True)
        if rows.numel() == 0:
            return off_manifold, off_margins, keep.float().mean()
        u = candidates[rows, cols]  # (N_kept, m)
        u_seq = u.unsqueeze(1).expand(-1, cfg.contrastive_steps, -1)
        trajectory = self.model.predict(start[rows], u_seq)  # (N_kept, steps + 1, d)
        if cfg.contrastive_horizon == "uniform":
            horizon = torch.randint(1, cfg.contrastive_steps + 1, (rows.numel(),), device=x_safe.device)
        else:
            horizon = torch.full((rows.numel(),), cfg.contrastive_steps, device=x_safe.device)
        x_unsafe = trajectory[torch.arange(rows.numel(), device=x_safe.device), horizon]
        if cfg.contrastive_target == "graded":
            fraction = horizon.to(x_unsafe.dtype) / cfg.contrastive_steps
            margins = (cfg.eps_safe + cfg.eps_unsafe) * fraction - cfg.eps_safe
        else:
            margins = x_unsafe.new_full((rows.numel(),), cfg.eps_unsafe)
        if cfg.detach_contrastive:
            x_unsafe = x_unsafe.detach()
        if off_manifold.numel():
            x_unsafe = torch.cat([x_unsafe, off_manifold])
            margins = torch.cat([margins, off_margins.to(margins.dtype)])
        return x_unsafe, margins, keep.float().mean()

    @torch.no_grad()
    def latent_negatives(self, x_safe: Tensor) -> Tensor:
        """Off-manifold x_unsafe (N_kept, d): noisy copies of x_safe (N, d) far from every x_safe.

        Coordinates are scaled by the batch's per-dimension std, so `latent_negative_scale` and
        `latent_negative_margin` are in units of the data's own spread.
        """
        cfg = self.config
        if cfg.latent_negatives == 0 or x_safe.shape[0] < 2:
            return x_safe.new_zeros(0, self.latent_dim)
        x_safe = x_safe.detach()
        mean, std = x_safe.mean(dim=0), x_safe.std(dim=0).clamp_min(1e-6)
        z = (x_safe - mean) / std
        noisy = z.repeat(cfg.latent_negatives, 1)
        noisy = noisy + cfg.latent_negative_scale * torch.randn_like(noisy)
        nearest = torch.cdist(noisy, z).min(dim=1).values  # (N * latent_negatives,)
        return noisy[nearest > cfg.latent_negative_margin] * std + mean

    def forward(self, batch: dict[str, Tensor]) -> tuple[Tensor, dict[str, float]]:
        """Joint loss w_dyn L_dyn + L_iDBF on a batch of sequences -> (loss, logs of floats)."""
        cfg = self.config
        images, actions = batch[cfg.image_key], batch[ACTION]
        valid = None
        pads = [batch[k] for k in (f"{cfg.image_key}_is_pad", f"{ACTION}_is_pad") if k in batch]
        if pads:
            valid = ~torch.stack(pads).any(dim=0)
        if cfg.freeze_world_model:
            with torch.no_grad():
                latents = self.model.encode_sequence(images, actions)  # (B, L, d)
            dyn_loss, dyn_terms = images.new_zeros(()), {}
        else:
            errors = self.model.multiple_shooting_errors(images, actions, valid)
            dyn_loss, dyn_terms = self.model.loss(images, actions, valid, errors=errors)
            latents = errors["latents"]  # (B, L, d), the same encoding L_dyn used
        keep_rows = valid.flatten() if valid is not None else slice(None)
        x_safe = latents.flatten(0, 1)[keep_rows]
        u_safe = actions.flatten(0, 1)[keep_rows]
        policy, _ = self.bc_density()
        condition = batch[cfg.state_key] if policy.config.condition_on == "state" else images
        condition = condition.flatten(0, 1)[keep_rows]
        if cfg.normalize_barrier_input and self.training and not self.barrier_net.input_normalization_fitted:
            self.barrier_net.fit_input_normalization(x_safe.detach())
        if self.training:
            self.barrier_net.observe(x_safe)
        x_unsafe, unsafe_margins, kept_fraction = self.contrastive_samples_with_margins(
            x_safe, condition, u_safe
        )

        b_safe, grad = self.barrier_net.value_and_gradient(x_safe, create_graph=True)
        f, g = self.model.mean_dynamics(x_safe)
        velocity = f + torch.einsum("ndm,nm->nd", g, u_safe)
        lie = (grad * velocity).sum(-1)
        b_unsafe = self.barrier_net(x_unsafe)
        terms = idbf_loss_terms(
            b_safe, b_unsafe, lie, cfg.eps_safe, unsafe_margins, cfg.eps_ascent, cfg.alpha
        )
        idbf_loss = (
            cfg.w_safe * terms["safe"] + cfg.w_unsafe * terms["unsafe"] + cfg.w_ascent * terms["ascent"]
        )
        loss = idbf_loss + cfg.w_dyn * dyn_loss  # dyn_loss is 0 with a frozen world model
        logs = {
            "loss_dyn": as_float(dyn_loss),
            "loss_idbf": as_float(idbf_loss),
            **{f"loss_{k}": as_float(v) for k, v in terms.items()},
            **{f"dyn_{k}": as_float(v) for k, v in dyn_terms.items()},
            "kept_fraction": as_float(kept_fraction),
            "b_safe_mean": as_float(b_safe.mean()),
            "b_unsafe_mean": as_float(b_unsafe.mean()) if b_unsafe.numel() else float("nan"),
        }
        if self.training and cfg.log_terms_freq > 0:
            self._training_batches += 1
            if self._training_batches % cfg.log_terms_freq == 0:
                logging.info(
                    "idbf batch %d: %s",
                    self._training_batches,
                    " ".join(f"{k}:{v:.4g}" for k, v in logs.items() if k != "loss_dyn" or v),
                )
        return loss, logs

    # --- not an action policy ----------------------------------------------------------------------

    def predict_action_chunk(self, batch: dict[str, Tensor], **kwargs: Any) -> Tensor:
        raise NotImplementedError(
            "idbf is a barrier function, not an action policy: wrap a policy with SafetyFilteredPolicy."
        )

    def select_action(self, batch: dict[str, Tensor], **kwargs: Any) -> Tensor:
        raise NotImplementedError(
            "idbf is a barrier function, not an action policy: wrap a policy with SafetyFilteredPolicy."
        )

    @classmethod
    def from_pretrained(cls, pretrained_name_or_path: str | Path, *, config: Any = None, **kwargs: Any):  # type: ignore[override]
        """LeRobot's loader, with a one-line error for a checkpoint of another policy type."""
        check_checkpoint_type(pretrained_name_or_path, cls.name)
        if config is None:
            from lerobot.configs.policies import PreTrainedConfig

            config = PreTrainedConfig.from_pretrained(pretrained_name_or_path)
        config.world_model_path = None  # the checkpoint's own weights replace any warm start
        policy = super().from_pretrained(pretrained_name_or_path, config=config, **kwargs)
        barrier = policy.barrier_net
        if barrier.envelope_weight > 0 and not bool(barrier.envelope_fitted):
            # LeRobot loads non-strictly: a checkpoint saved without the envelope leaves it at identity.
            logging.warning(
                "%s: barrier_envelope_weight=%s but the checkpoint holds no fitted envelope statistics; "
                "B uses an identity envelope",
                pretrained_name_or_path,
                barrier.envelope_weight,
            )
        return policy
