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
    "frame_difference",
    "state_key",
    "proprio_state_indices",
    "proprio_in_latent",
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
    x_safe, u_safe: every encoded frame of the sampled sequences and its action. x_unsafe: for each
    x_safe, `num_candidates` actions uniform in the action box, kept where the frozen BC density
    pi_BC(u | s) < `density_threshold`, propagated `contrastive_steps` x dt through f + g u (paper: 1).
    """

    # Inputs / outputs: the world model's (the raw state is the BC density's condition, whose checkpoint
    # normalises it itself, and the encoder's proprioception if `proprio_state_indices` is set; never the
    # barrier's input).

    # lerobot-train prints only the total loss (the per-term logs go to wandb): every this many training
    # batches the policy also logs each L_iDBF term and the kept fraction to the console (0: never).
    log_terms_freq: int = 100

    # Checkpoints this one builds on.
    bc_density_path: str | None = None  # frozen bc_density checkpoint (required for training)
    world_model_path: str | None = None  # optional latent_world_model checkpoint to warm-start from

    # Barrier architecture.
    barrier_hidden_dims: tuple[int, ...] = (64, 64)
    barrier_activation: str = "tanh"  # smooth, so dB/dx is continuous for the QP
    # Variant: B sees (x - mean) / std with the first training batch's latent statistics (saved with the
    # weights). Off: on driving it separated B on data from B on x_unsafe more but ranked the rendered
    # collision states worse (AUC 0.55-0.71 vs 0.86; docs/RESULTS.md, "Driving variants tried").
    normalize_barrier_input: bool = False
    # Variant: B = MLP(x) - w q(x) / d, q the squared Mahalanobis distance to the training latents (running
    # mean and covariance, momentum below, saved with the weights), so {B >= 0} is bounded and B falls off
    # the data in every direction. 0: the paper's plain MLP.
    barrier_envelope_weight: float = 0.0
    barrier_envelope_momentum: float = 0.01

    # L_iDBF (paper eq. cbf-loss).
    eps_safe: float = 0.1
    eps_unsafe: float = 0.1
    eps_ascent: float = 0.1
    w_safe: float = 1.0
    w_unsafe: float = 1.0
    w_ascent: float = 1.0
    w_dyn: float = 1.0  # weight of L_dyn in the joint loss
    # Two-stage variant: keep the warm-started world model (`world_model_path`) fixed and train B alone
    # on L_iDBF (no L_dyn; about 3x cheaper per step). The paper trains jointly (False).
    freeze_world_model: bool = False
    alpha: float = 1.0  # gamma(B) = alpha * B, shared with the filter
    # Run-time margin b0 the filter uses by default (gamma = alpha (B - b0)); not used in training. 0 is
    # the paper; set it after training from validation rollouts (docs/RESULTS.md says how we chose ours).
    filter_margin: float = 0.0
    # Run-time tracker settings the filter uses by default (not used in training): how many frames the
    # latent remembers (0: unbounded, the paper's recursion; `FiniteMemoryTracker`) and for how many steps
    # after a reset it does not fall back on B (`OutOfDistributionConfig.settle_steps`).
    filter_memory_frames: int = 0
    filter_settle_steps: int = 0

    # The action box (m,) each, dataset action units, that candidates are drawn from and a filter built
    # from this checkpoint clips to; None: [-1, 1]^m (what the project's collectors store). `idbf-lr train`
    # on a dataset of its own (no --env) records the dataset's action min and max here.
    action_low: list[float] | None = None
    action_high: list[float] | None = None

    # Contrastive sampler.
    num_candidates: int = 16
    density_threshold: float = 0.05  # keep u with pi_BC(u | s) below this (action-units density)
    threshold_mode: str = "density"  # "density" (paper) or "ratio": pi_BC(u | s) / p(u) below threshold
    contrastive_steps: int = 1  # dt steps to propagate kept candidates (paper: 1)
    # "uniform": candidates uniform in the action box (paper); "perturbed": the demonstrated action plus
    # Gaussian noise of std `candidate_noise_std` (action units), clipped to the box, so x_unsafe starts
    # with small deviations from the data (shallow drifts towards the boundary).
    candidate_sampling: str = "uniform"
    candidate_noise_std: float = 0.5
    # "fixed": every kept candidate is propagated `contrastive_steps` (paper); "uniform": each one a
    # horizon drawn from 1..contrastive_steps, so x_unsafe covers the whole path off the data.
    contrastive_horizon: str = "fixed"
    # "constant": every x_unsafe must reach B <= -eps_unsafe (paper); "graded": a sample k of K steps off
    # the data must reach B <= eps_safe - (eps_safe + eps_unsafe) k / K, so B declines along off-data
    # drives (use with contrastive_horizon="uniform") instead of dropping right next to the data.
    contrastive_target: str = "constant"
    detach_contrastive: bool = True  # x_unsafe as data: the unsafe term trains B only, not f, g or E
    # Latent-space negatives (variant, off in the paper): per x_safe, `latent_negatives` points
    # x_safe + scale * std * eps (std: the batch's per-dimension latent spread), kept as extra x_unsafe when
    # farther than `latent_negative_margin` (same std units) from every x_safe of the batch. They push B
    # down off the data manifold in the directions f + g u never reaches.
    latent_negatives: int = 0
    latent_negative_scale: float = 0.5
    latent_negative_margin: float = 0.2
    # Support test (variant, off in the paper: 0): a propagated candidate stays an x_unsafe only if it
    # lands farther than `support_margin` (in units of the latents' per-dimension std) from every one of
    # the last `support_bank_size` safe latents. An unlikely action that brings the state back onto the
    # data (full speed into the room's interior) is not a way out of distribution; without the test its
    # x_unsafe sits among the x_safe and drags B down inside the data.
    support_margin: float = 0.0
    support_bank_size: int = 8192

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

    def __post_init__(self) -> None:
        super().__post_init__()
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
