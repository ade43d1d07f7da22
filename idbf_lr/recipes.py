"""The shipped training recipes: per env and policy type, the trainer settings and config overrides.

Data flow: read by ``idbf-lr train`` (turned into ``lerobot-train`` flags), ``idbf-lr bench train`` and
the README; docs/RESULTS.md reports what each recipe reaches. A recipe's ``policy`` entries are fields
of the policy type's config class (tests check every one), its ``trainer`` entries ``lerobot-train``'s
top-level options. The config classes themselves keep the paper's defaults; these are the variants
that made our barriers separate on the 2-core CPU.

Stages (docs/RESULTS.md has the measured outcome):
1. ``latent_world_model``: autoencoder + one-step dynamics on 2-frame sequences (``T_pred=1``);
2. the same type ``--init-from`` stage 1 with ``--batch_size=16 --policy.T_pred=4 --policy.N_dyn=2
   --steps=1500``: multi-step dynamics;
3. ``idbf`` on the frozen stage-2 world model (``world_model_path``) and a ``bc_density``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from idbf_lr.envs.spec import get_env_spec

# World model architecture per env: images pooled to 32 x 32 (`image_downsample=2`) are what let a CPU
# learn a latent that encodes the robot (nav: a spatial-softmax keypoint encoder).
ARCHITECTURE: dict[str, dict[str, object]] = {
    "nav": {
        "latent_dim": 3,
        "image_downsample": 2,
        "encoder_type": "spatial_softmax",
        "conv_channels": (16, 32),
        "decoder_channels": (32, 16, 8),
        "ensemble_size": 2,
    },
    "driving": {
        "latent_dim": 8,
        "image_downsample": 2,
        "conv_channels": (16, 32, 32),
        "decoder_channels": (32, 16, 8),
        "ensemble_size": 2,
    },
}

# The iDBF on the frozen world model: density-ratio threshold, candidates propagated many steps, alpha 5.
_IDBF = {
    "T_pred": 4,
    "N_dyn": 2,
    "freeze_world_model": True,
    "alpha": 5.0,
    "threshold_mode": "ratio",
    "density_threshold": 0.3,
}
_IDBF_ENV: dict[str, dict[str, object]] = {
    "nav": {"num_candidates": 16, "contrastive_steps": 25},
    # The Mahalanobis envelope and a deeper unsafe hinge (AUC 0.954 vs 0.860 since commit 7919304).
    "driving": {
        "num_candidates": 8,
        "contrastive_steps": 20,
        "barrier_envelope_weight": 0.03,
        "eps_unsafe": 0.3,
    },
}
_BC = {"num_components": 8, "condition_on": "state"}


@dataclass(frozen=True)
class Recipe:
    """How ``idbf-lr train`` trains one policy type on one env.

    Attributes:
        policy_type: ``bc_density``, ``latent_world_model`` or ``idbf``.
        env: ``nav`` or ``driving``.
        trainer: ``lerobot-train`` options (``steps``, ``batch_size``).
        policy: config field -> value overrides of the policy type's config class.
    """

    policy_type: str
    env: str
    trainer: dict[str, object] = field(default_factory=dict)
    policy: dict[str, object] = field(default_factory=dict)

    def flags(self, include_policy: bool = True) -> list[str]:
        """As draccus flags for ``lerobot-train`` (tuples as ``[a,b]``); ``include_policy=False`` keeps
        only the trainer's (fine-tuning from a checkpoint keeps its own config)."""
        out = [f"--{k}={_flag_value(v)}" for k, v in self.trainer.items()]
        if include_policy:
            out += [f"--policy.{k}={_flag_value(v)}" for k, v in self.policy.items()]
        return out


def _flag_value(value: object) -> str:
    if isinstance(value, bool):
        return str(value).lower()
    return "[" + ",".join(map(str, value)) + "]" if isinstance(value, tuple) else str(value)


def _recipes() -> dict[tuple[str, str], Recipe]:
    out = {}
    for env, architecture in ARCHITECTURE.items():
        out["bc_density", env] = Recipe(
            "bc_density", env, {"steps": 1500 if env == "nav" else 800, "batch_size": 256}, dict(_BC)
        )
        out["latent_world_model", env] = Recipe(
            "latent_world_model",
            env,
            {"steps": 2500, "batch_size": 64},
            {"T_pred": 1, "N_dyn": 1, **architecture},
        )
        out["idbf", env] = Recipe(
            "idbf",
            env,
            {"steps": 2500 if env == "nav" else 1200, "batch_size": 32},
            {**_IDBF, **_IDBF_ENV[env], **architecture},
        )
    return out


RECIPES: dict[tuple[str, str], Recipe] = _recipes()
POLICY_TYPES = ("bc_density", "latent_world_model", "idbf")


def recipe(policy_type: str, env: str) -> Recipe:
    """The shipped recipe; one-line ValueErrors for an unknown policy type or env."""
    if policy_type not in POLICY_TYPES:
        raise ValueError(f"unknown policy type {policy_type!r}: choose one of {sorted(POLICY_TYPES)}")
    get_env_spec(env)
    return RECIPES[policy_type, env]


def dataset_recipe(policy_type: str, spec) -> Recipe:
    """The recipe for a dataset of the user's own (``idbf-lr train`` without ``--env``).

    ``spec``: a ``idbf_lr.data.dataset_spec.DatasetSpec`` (image key and ``(C, H, W)``, action box, state
    key). The networks are the driving recipe's (a conv encoder, an 8-D latent), the image pooled to at
    most 48 px; the iDBF records the dataset's action box; the BC density conditions on the state when the
    dataset has one, else on the image.
    """
    if policy_type not in POLICY_TYPES:
        raise ValueError(f"unknown policy type {policy_type!r}: choose one of {sorted(POLICY_TYPES)}")
    _, h, w = spec.image_shape
    architecture = dict(ARCHITECTURE["driving"])
    halvings = len(architecture["decoder_channels"])
    fits = [k for k in (1, 2, 4, 8) if h % (k * 2**halvings) == 0 and w % (k * 2**halvings) == 0]
    if not fits:
        raise ValueError(
            f"camera {spec.image_key} is {h} x {w}: H and W must be multiples of {2**halvings} for the networks"
        )
    small = [k for k in fits if max(h, w) // k <= 48]
    architecture["image_downsample"] = small[0] if small else fits[-1]
    architecture["image_key"] = spec.image_key
    box = {"action_low": tuple(spec.action_low), "action_high": tuple(spec.action_high)}
    driving = RECIPES[policy_type, "driving"]
    if policy_type == "bc_density":
        condition = {"condition_on": "state"} if spec.state_key else {"condition_on": "image"}
        policy = {**driving.policy, **condition, "image_key": spec.image_key}
    elif policy_type == "latent_world_model":
        policy = {**driving.policy, **architecture}
    else:
        policy = {**driving.policy, **architecture, **box}
    return Recipe(policy_type, "dataset", dict(driving.trainer), policy)
