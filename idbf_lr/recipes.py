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
