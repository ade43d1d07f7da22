"""Configuration of the in-distribution barrier function (paper Sections 4-5), a LeRobot policy plugin.

Where this sits: dataset -> trainer -> checkpoint -> filter. An `idbf` checkpoint holds the whole
latent world model (encoder, decoder, control-affine dynamics) plus the barrier B(x), trained jointly
on L_iDBF + L_dyn. It extends the `latent_world_model` config with the barrier's hyperparameters;
the filter reads `alpha` (gamma(B) = alpha * B) from here, so training and run time share one gamma.
"""

from __future__ import annotations

from dataclasses import dataclass

from lerobot.configs.policies import PreTrainedConfig

from idbf_lr.policies.idbf.sampler import ContrastiveSamplerConfig
from idbf_lr.policies.latent_world_model.configuration_latent_world_model import LatentWorldModelConfig
from idbf_lr.policies.networks import ACTIVATIONS

# World-model fields that define the weights' shapes: copied from a warm-start checkpoint.
WORLD_MODEL_ARCHITECTURE_FIELDS = (
    "latent_dim",
    "image_downsample",
    "encoder_type",
    "num_keypoints",
    "conv_channels",
    "decoder_channels",
    "image_feature_dim",
    "encoder_hidden_dims",
    "decoder_hidden_dim",
    "activation",
    "ensemble_size",
    "dynamics_hidden_dims",
    "dynamics_activation",
    # What the encoder reads and how it recurses: a barrier must see the latents its world model made.
    "state_key",
    "proprio_state_indices",
    "proprio_in_latent",
    "action_offset",
    "action_scale",
    "state_offset",
    "state_scale",
    "encoder_prior",
    "ode_method",
    "ode_substeps",
    "ode_rtol",
    "ode_atol",
)


@PreTrainedConfig.register_subclass("idbf")
@dataclass
class IDBFConfig(LatentWorldModelConfig):
    """Barrier B: R^d -> R on the latent state, and the contrastive sampler that trains it.

    L_iDBF = w_safe mean[eps_safe - B(x_safe)]+ + w_unsafe mean[eps_unsafe + B(x_unsafe)]+
           + w_ascent mean[eps_ascent - (dB/dx (f + g u_safe) + alpha B(x_safe))]+
    x_safe, u_safe: every encoded frame (d,) of the sampled sequences and its action (m,). x_unsafe: for
    each x_safe, `num_candidates` actions uniform in the action box, kept where the frozen BC density
    pi_BC(u | s) < `density_threshold`, propagated `contrastive_steps` x dt through f + g u (paper: 1).
    B is unitless; dB/dx (f + g u) and alpha B are per second. Inputs and outputs are the world model's:
    the barrier reads only the latent, the BC density its own condition (the raw state or the image).
    """

    # Checkpoints this one builds on.
    bc_density_path: str | None = None  # frozen bc_density checkpoint (required for training)
    world_model_path: str | None = None  # optional latent_world_model checkpoint to warm-start from

    # Barrier architecture: B(x) = MLP(x) - barrier_envelope_weight * q(x) / d.
    barrier_hidden_dims: tuple[int, ...] = (64, 64)
    barrier_activation: str = "tanh"  # smooth, so dB/dx is continuous for the QP
    # q(x): the squared Mahalanobis distance to the training latents (running mean and covariance, updated
    # with momentum `barrier_envelope_momentum` per training batch, saved with the weights), so {B >= 0}
    # is bounded. 0: the paper's plain MLP.
    barrier_envelope_weight: float = 0.0
    barrier_envelope_momentum: float = 0.01

    # L_iDBF (paper eq. cbf-loss) and the joint loss L_iDBF + w_dyn L_dyn.
    eps_safe: float = 0.1
    eps_unsafe: float = 0.1
    eps_ascent: float = 0.1  # 1/s
    w_safe: float = 1.0
    w_unsafe: float = 1.0
    w_ascent: float = 1.0
    w_dyn: float = 1.0
    alpha: float = 1.0  # 1/s, gamma(B) = alpha * B, shared with the filter

    # Contrastive sampler.
    # The action box (m,) each, dataset action units, that candidates are drawn from and a filter built
    # from this checkpoint clips to; None: [-1, 1]^m (what the project's collectors store). `idbf-lr train`
    # on a dataset of its own (no --env) records the dataset's action min and max here.
    action_low: list[float] | None = None
    action_high: list[float] | None = None
    # Candidates are drawn from the action box scaled about its centre by this factor (`candidate_box`).
    # Above 1 they include actions the demonstrations never took, which is how x_unsafe reaches states an
    # action inside the data's range cannot (absolute targets whose data stay inside one region). 1: the box.
    candidate_box_scale: float = 1.0
    num_candidates: int = 16
    density_threshold: float = 0.05  # keep u with pi_BC(u | s) below this (action-units density)
    threshold_mode: str = "density"  # "density" (paper) or "ratio": pi_BC(u | s) / p(u) below threshold
    # Where the threshold keeps fewer than this share of a batch's candidates (a BC density nearly as flat as
    # the action marginal: camera-conditioned, on random exploration), the batch's least likely share of them
    # is kept too, each only where it lands farther from the recent safe latents than 95 % of a fresh batch's
    # own do (`sampler.FRESH_DATA_QUANTILE`). 0: the threshold alone (the paper).
    density_quantile: float = 0.0
    contrastive_steps: int = 1  # dt steps to propagate kept candidates (paper: 1)
    # "fixed": every kept candidate is propagated `contrastive_steps` (paper); "uniform": each one a
    # horizon drawn from 1..contrastive_steps, so x_unsafe covers the whole path off the data.
    contrastive_horizon: str = "fixed"
    # Support test: a propagated candidate stays an x_unsafe only if it lands farther than `support_margin`
    # (in units of the latents' per-dimension std) from every one of the last `support_bank_size` safe
    # latents, so an unlikely action that leads back onto the data does not push B down there. 0: off
    # (the paper).
    support_margin: float = 0.0
    support_bank_size: int = 8192

    # Training.
    # Keep the warm-started world model (`world_model_path`) fixed and train B alone on L_iDBF (no L_dyn).
    # False: the paper's joint training.
    freeze_world_model: bool = False
    # Every this many training batches the policy logs each L_iDBF term and the kept fraction to the
    # console (lerobot-train prints only the total loss); 0: never.
    log_terms_freq: int = 100

    # Filter run-time settings: defaults a filter built from this checkpoint uses (not used in training).
    filter_margin: float = 0.0  # b0 in gamma = alpha (B - b0); 0: the paper
    # Frames the filter's latent remembers (`LatentTracker`; 0: unbounded, the paper's recursion).
    filter_memory_frames: int = 0
    # Steps after a reset during which the filter does not fall back on B
    # (`OutOfDistributionConfig.settle_steps`).
    filter_settle_steps: int = 0
    # B below this is off the data: the filter's fallback (`OutOfDistributionConfig.barrier_floor`).
    filter_barrier_floor: float = 0.0
    # (latent, demonstrated action) pairs stored with the weights for `FallbackConfig(mode="data")`
    # (`demonstration_bank.py`; written by `idbf-lr check --calibrate`). 0: none.
    demonstration_bank_size: int = 0

    @property
    def batch_keys(self) -> tuple[str, ...]:
        """The batch keys ``forward`` reads: the world model's and the BC density's condition (the state,
        which a dataset without one leaves out: ``idbf-lr train`` serves only the keys a dataset has). Not
        the policy's features: the trainer builds the dataset before it fills them in."""
        return (self.image_key, "action", self.state_key)

    @property
    def action_box(self) -> tuple[list[float], list[float]]:
        """(low, high), each (m,): ``action_low`` / ``action_high``, or [-1, 1]^m."""
        m = self.action_dim
        if self.action_low is None:
            return [-1.0] * m, [1.0] * m
        return list(self.action_low), list(self.action_high)

    @property
    def candidate_box(self) -> tuple[list[float], list[float]]:
        """(low, high), each (m,): ``action_box`` scaled about its centre by ``candidate_box_scale``."""
        low, high = self.action_box
        half = [self.candidate_box_scale * (hi - lo) / 2 for lo, hi in zip(low, high, strict=True)]
        centre = [(lo + hi) / 2 for lo, hi in zip(low, high, strict=True)]
        return [c - h for c, h in zip(centre, half, strict=True)], [
            c + h for c, h in zip(centre, half, strict=True)
        ]

    def __post_init__(self) -> None:
        super().__post_init__()
        if not self.candidate_box_scale >= 1.0:
            raise ValueError(f"`candidate_box_scale` must be >= 1, got {self.candidate_box_scale}.")
        if self.barrier_activation not in ACTIVATIONS:
            raise ValueError(
                f"`barrier_activation` must be one of {sorted(ACTIVATIONS)}, got '{self.barrier_activation}'."
            )
        for name in (
            "eps_safe",
            "eps_unsafe",
            "eps_ascent",
            "w_safe",
            "w_unsafe",
            "w_ascent",
            "w_dyn",
            "alpha",
            "barrier_envelope_weight",
            "filter_memory_frames",
            "filter_settle_steps",
            "demonstration_bank_size",
        ):
            if getattr(self, name) < 0:
                raise ValueError(f"`{name}` must be >= 0, got {getattr(self, name)}.")
        if not 0 < self.barrier_envelope_momentum <= 1:
            raise ValueError(
                f"`barrier_envelope_momentum` must be in (0, 1], got {self.barrier_envelope_momentum}."
            )
        ContrastiveSamplerConfig.from_config(self)  # one-line errors for the sampler's fields
        low, high = self.action_low, self.action_high
        if (low is None) != (high is None) or (
            low is not None
            and (len(low) != len(high) or not all(lo < hi for lo, hi in zip(low, high, strict=True)))
        ):
            raise ValueError(
                f"`action_low` and `action_high` must both be None or of equal length with low < high, got {low} and {high}."
            )
