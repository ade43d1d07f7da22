"""The iDBF policy: barrier B(x) on the latent state of a latent world model, a LeRobot policy plugin.

Where this sits: dataset -> trainer -> **checkpoint** -> filter. An ``idbf`` checkpoint holds the whole
latent world model (``model``: encoder, decoder, control-affine dynamics) and the barrier network
(``barrier_net``, ``barrier.py``). ``forward`` is the training loss: L_iDBF (``loss.py``) on contrastive
samples (``sampler.py``, which owns the frozen BC density) plus w_dyn L_dyn. The filter needs only
``encode``, ``barrier_with_gradient`` (or ``barrier``), ``dynamics``, ``alpha`` and ``filter_margin``
(the ``LatentBarrierModel`` protocol). This module must not import filters, envs or evaluation code.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import torch
from lerobot.policies.pretrained import PreTrainedPolicy
from lerobot.utils.constants import ACTION
from torch import Tensor

from idbf_lr.certificate.lie import ClassK, barrier_derivative, lie_derivatives
from idbf_lr.policies.checks import safetensors_shapes
from idbf_lr.policies.idbf.barrier import Barrier
from idbf_lr.policies.idbf.configuration_idbf import WORLD_MODEL_ARCHITECTURE_FIELDS, IDBFConfig
from idbf_lr.policies.idbf.demonstration_bank import BANK_TENSORS, DemonstrationBank
from idbf_lr.policies.idbf.loss import idbf_loss_terms
from idbf_lr.policies.idbf.sampler import ContrastiveSampler, ContrastiveSamplerConfig
from idbf_lr.policies.latent_world_model.modeling_latent_world_model import (
    LatentWorldModel,
    WorldModelSurface,
)
from idbf_lr.policies.loading import checkpoint_config
from idbf_lr.policies.networks import as_float

# Logged once, at the first logged training batch that made no off-data sample (the density threshold kept no
# candidate action and `density_quantile` none that landed off the data).
NO_CANDIDATES_WARNING = (
    "idbf batch %d: the density threshold kept no candidate action (kept_fraction 0, rank_fraction 0), so the "
    "barrier got no off-data samples; if that lasts it learns nothing of what lies off the data (a BC density "
    "that is the same at every frame does this; --policy.density_quantile keeps the least likely candidates "
    "anyway: docs/own-dataset.md)"
)


class IDBFPolicy(WorldModelSurface, PreTrainedPolicy):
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
        self._register_demonstration_bank(int(config.demonstration_bank_size))
        if config.freeze_world_model:
            self.model.requires_grad_(False)
        self._sampler: ContrastiveSampler | None = None  # built on first use; never saved with the weights
        self._training_batches = 0  # for `log_terms_freq`
        # Training batches so far with an x_unsafe kept by its rank (`density_quantile`); 0 at the end: the
        # barrier is the one the threshold alone trains.
        self._rank_batches = 0
        self._warned_no_candidates = False

    # --- construction helpers ----------------------------------------------------------------------

    @staticmethod
    def _adopt_world_model_architecture(config: IDBFConfig) -> dict[str, Tensor]:
        """Copy the warm-start checkpoint's architecture into `config`; return its world-model weights.

        The checkpoint may be a `latent_world_model` or another `idbf` (then only its world model is
        taken, so a barrier can be retrained with other L_iDBF settings on the same latent space).
        """
        from idbf_lr.policies.loading import load_policy

        path = Path(config.world_model_path)
        if not (path / "config.json").is_file():
            raise FileNotFoundError(f"world_model_path {path} has no config.json")
        source = load_policy(path, ("latent_world_model", "idbf"), processors=False).policy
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

    def _register_demonstration_bank(self, size: int, device: torch.device | None = None) -> None:
        """Buffers ``bank_latents (K, d)``, ``bank_actions (K, m)``, ``bank_scale (d,)`` (``BANK_TENSORS``);
        saved with the weights only when ``K > 0`` (a checkpoint without a bank keeps its file as it was)."""
        d, m, keep = self.config.latent_dim, self.config.action_dim, size > 0
        shapes = ((size, d), (size, m), (d,))
        for name, shape in zip(BANK_TENSORS, shapes, strict=True):
            self.register_buffer(name, torch.ones(shape, device=device), persistent=keep)

    def set_demonstration_bank(self, bank: DemonstrationBank) -> None:
        """Hold ``bank`` (saved with the weights from now on; ``config.demonstration_bank_size`` follows)."""
        if bank.latents.shape[1] != self.config.latent_dim or bank.action_dim != self.config.action_dim:
            raise ValueError(
                f"a bank of {bank.latents.shape[1]}-D latents and {bank.action_dim}-D actions does not fit this "
                f"idbf ({self.config.latent_dim}-D, {self.config.action_dim}-D)"
            )
        self.config.demonstration_bank_size = bank.size
        self._register_demonstration_bank(bank.size, self.bank_scale.device)
        for name, tensor in bank.tensors().items():
            getattr(self, name).copy_(tensor)

    def demonstration_bank(self) -> DemonstrationBank | None:
        """The checkpoint's ``DemonstrationBank`` (the ``"data"`` fallback's), ``None`` without one."""
        if self.bank_latents.shape[0] == 0:
            return None
        return DemonstrationBank.from_tensors({name: getattr(self, name) for name in BANK_TENSORS})

    @property
    def sampler(self) -> ContrastiveSampler:
        """The contrastive sampler of L_iDBF, built from the config on first use (it loads the BC density
        from ``bc_density_path`` when it first needs it)."""
        if self._sampler is None:
            cfg = self.config
            self._sampler = ContrastiveSampler(
                ContrastiveSamplerConfig.from_config(cfg),
                self.model,
                cfg.action_dim,
                cfg.bc_density_path,
                device=cfg.device or "cpu",
                action_box=None
                if cfg.action_low is None and cfg.candidate_box_scale == 1
                else cfg.candidate_box,
            )
        return self._sampler

    @property
    def gamma(self) -> ClassK:
        """The class-K function of the ascent term: ``alpha B`` (the filter adds its margin b0)."""
        return ClassK(alpha=self.config.alpha)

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
    def image_shape(self) -> tuple[int, int, int]:
        """(C, H, W) of the images ``encode`` takes: the filter checks observations against it."""
        return self.config.image_shape

    @property
    def alpha(self) -> float:
        return self.config.alpha

    @property
    def dt(self) -> float:
        """Seconds per world-model step (one dataset frame)."""
        return self.model.dt

    @property
    def filter_margin(self) -> float:
        """The run-time margin b0 recommended with this checkpoint (0: the paper)."""
        return self.config.filter_margin

    @property
    def filter_memory_frames(self) -> int:
        """Frames the filter's latent remembers by default (0: unbounded, the paper)."""
        return self.config.filter_memory_frames

    @property
    def filter_settle_steps(self) -> int:
        """Steps after a reset the filter does not fall back on B by default."""
        return self.config.filter_settle_steps

    @property
    def filter_barrier_floor(self) -> float:
        """B below which the filter applies its fallback by default (units of B)."""
        return self.config.filter_barrier_floor

    @property
    def action_box(self) -> tuple[list[float], list[float]]:
        """``(low (m,), high (m,))``: the action box the barrier was trained in, env units."""
        return self.config.action_box

    def encode_still(self, image: Tensor, iterations: int = 5, state: Tensor | None = None) -> Tensor:
        """Latent of a robot at rest: iterate x <- E(I, x, 0) from x = 0; image (B, C, H, W) -> (B, d).

        ``state`` (B, s): the raw state at rest, for a world model with ``proprio_state_indices``."""
        x = image.new_zeros(image.shape[0], self.latent_dim)
        u = image.new_zeros(image.shape[0], self.action_dim)
        features = self.model.image_features(image)
        proprio = self.model.proprio(state, image.shape[0])
        for _ in range(iterations):
            x = self.model.encode_from_features(features, x, u, proprio)
        return x

    def barrier(self, x: Tensor) -> Tensor:
        """B(x): (..., d) -> (...)."""
        return self.barrier_net(x)

    def barrier_with_gradient(self, x: Tensor) -> tuple[Tensor, Tensor]:
        """B (N,) and dB/dx (N, d) at x (N, d) in closed form (the filter's fast path; no autograd)."""
        return self.barrier_net.value_and_gradient(x)

    # --- training ----------------------------------------------------------------------------------

    def forward(self, batch: dict[str, Tensor]) -> tuple[Tensor, dict[str, float]]:
        """Joint loss w_dyn L_dyn + L_iDBF on a batch of sequences -> (loss, logs of floats)."""
        cfg = self.config
        images, actions, states = batch[cfg.image_key], batch[ACTION], batch.get(cfg.state_key)
        valid = None
        pads = [batch[k] for k in (f"{cfg.image_key}_is_pad", f"{ACTION}_is_pad") if k in batch]
        if pads:
            valid = ~torch.stack(pads).any(dim=0)
        if cfg.freeze_world_model:
            with torch.no_grad():
                latents = self.model.encode_sequence(images, actions, states)  # (B, L, d)
            dyn_loss, dyn_terms = images.new_zeros(()), {}
        else:
            errors = self.model.multiple_shooting_errors(images, actions, valid, states=states)
            dyn_loss, dyn_terms = self.model.loss(images, actions, valid, errors=errors)
            latents = errors["latents"]  # (B, L, d), the same encoding L_dyn used
        keep_rows = valid.flatten() if valid is not None else slice(None)
        x_safe = latents.flatten(0, 1)[keep_rows]
        u_safe = actions.flatten(0, 1)[keep_rows]
        condition = self.sampler.condition(batch.get(cfg.state_key), images).flatten(0, 1)[keep_rows]
        if self.training:
            self.barrier_net.observe(x_safe)
        samples = self.sampler.sample(x_safe, condition)

        b_safe, grad = self.barrier_net.value_and_gradient(x_safe, create_graph=True)
        lie_f, lie_g = lie_derivatives(grad, *self.model.dynamics(x_safe))
        b_unsafe = self.barrier_net(samples.x_unsafe)
        terms = idbf_loss_terms(
            b_safe,
            b_unsafe,
            barrier_derivative(lie_f, lie_g, u_safe),
            cfg.eps_safe,
            cfg.eps_unsafe,
            cfg.eps_ascent,
            self.gamma,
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
            "kept_fraction": as_float(samples.kept_fraction),
            "support_fraction": as_float(samples.support_fraction),
            "rank_fraction": as_float(samples.rank_fraction),
            "b_safe_mean": as_float(b_safe.mean()),
            "b_unsafe_mean": as_float(b_unsafe.mean()) if b_unsafe.numel() else float("nan"),
        }
        if self.training and cfg.log_terms_freq > 0:
            self._training_batches += 1
            self._rank_batches += int(logs["rank_fraction"] > 0)
            if self._training_batches % cfg.log_terms_freq == 0:
                logging.info(
                    "idbf batch %d: %s rank_batches:%d",
                    self._training_batches,
                    " ".join(f"{k}:{v:.4g}" for k, v in logs.items() if k != "loss_dyn" or v),
                    self._rank_batches,
                )
                no_samples = logs["kept_fraction"] == 0.0 and logs["rank_fraction"] == 0.0
                if no_samples and not self._warned_no_candidates:
                    self._warned_no_candidates = True
                    logging.warning(NO_CANDIDATES_WARNING, self._training_batches)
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
        """LeRobot's loader, with one-line errors for a missing folder, another policy type or bad weights."""
        config = checkpoint_config(pretrained_name_or_path, cls.name, config)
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

    @classmethod
    def _load_as_safetensor(cls, model, model_file: str, map_location: str, strict: bool):
        safetensors_shapes(model_file)  # a truncated or foreign file: one line (loading stays non-strict)
        return super()._load_as_safetensor(model, model_file, map_location, strict)
