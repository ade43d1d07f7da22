"""``idbf-lr train``: a thin front over LeRobot's own trainer with per-env defaults and the held-out split.

Data flow: LeRobotDataset -> **lerobot-train** -> checkpoint. This module only assembles draccus flags
for ``lerobot.scripts.lerobot_train``; every hyperparameter it sets can be overridden by passing the
same ``--policy.*`` / ``--*`` flag after ``--``.

Held-out data: the recommended split is a second dataset collected with another seed
(``idbf-lr collect --seed 1 ...``), which costs nothing at training time. ``hold_out=True`` instead
leaves the last 10 % of episodes out through ``--dataset.episodes``; LeRobot 0.4.4 then decodes every
frame once to index the subset (minutes for 300k frames) and samples more slowly, so it is opt-in.

Recipe (docs/RESULTS.md has the measured outcome):
1. ``--policy latent_world_model``: stage 1, autoencoder + one-step dynamics (2-frame sequences);
2. ``--policy latent_world_model --init-from <stage 1> -- --batch_size=16 --policy.T_pred=4
   --policy.N_dyn=2 --steps=1500``: multi-step dynamics;
3. ``--policy idbf -- --policy.world_model_path=<stage 2> --policy.bc_density_path=<bc_density>``.

The iDBF defaults below are the *variant* that separated in our runs (B trained on the frozen world
model, density-ratio threshold, candidates propagated 25 nav steps / 20 driving steps, alpha 5; in
driving also the Mahalanobis envelope, ``barrier_envelope_weight`` 0.03, and ``eps_unsafe`` 0.3); the
`idbf` config class itself keeps the paper's mechanism (joint training, density threshold, one step)
as its defaults. docs/RESULTS.md reports both.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import idbf_lr.policies  # noqa: F401  (registers the policy types with LeRobot)
from idbf_lr.eval.barrier import heldout_episodes
from idbf_lr.policies.common import check_checkpoint_type

# Defaults sized for the 2-core CPU (see docs/RESULTS.md for what they reach and how long they take).
# World model architecture per env (config field -> value): images pooled to 32 x 32
# (`image_downsample=2`) are what let a CPU learn a latent that encodes the robot (nav: a spatial-softmax
# keypoint encoder). `idbf-lr bench train` builds its configs from the same table.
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


def _policy_flags(fields: dict[str, object]) -> list[str]:
    """Config fields as draccus flags: tuples as ``[a,b]`` lists."""
    fmt = {tuple: lambda v: "[" + ",".join(map(str, v)) + "]"}
    return [f"--policy.{k}={fmt.get(type(v), str)(v)}" for k, v in fields.items()]


_ARCHITECTURE = {env: _policy_flags(fields) for env, fields in ARCHITECTURE.items()}
# Stage 1 of the world model: autoencoding with one-step dynamics on 2-frame sequences at batch 64.
# Stage 2 (`--init-from` the stage-1 checkpoint, flags in the module docstring) trains multi-step dynamics.
_WORLD_MODEL = ["--batch_size=64", "--policy.T_pred=1", "--policy.N_dyn=1"]
_WORLD_MODEL_STEPS = {"nav": "--steps=2500", "driving": "--steps=2500"}
# The iDBF: B trained on the frozen stage-2 world model (two-stage variant), 9-frame sequences.
_IDBF = [
    "--batch_size=32",
    "--policy.T_pred=4",
    "--policy.N_dyn=2",
    "--policy.freeze_world_model=true",
    "--policy.alpha=5.0",
    "--policy.threshold_mode=ratio",
    "--policy.density_threshold=0.3",
]
_IDBF_ENV = {
    "nav": ["--steps=2500", "--policy.num_candidates=16", "--policy.contrastive_steps=25"],
    # Session 4: the Mahalanobis envelope and a deeper unsafe hinge (AUC 0.954 vs 0.860, docs/RESULTS.md).
    "driving": [
        "--steps=1200",
        "--policy.num_candidates=8",
        "--policy.contrastive_steps=20",
        "--policy.barrier_envelope_weight=0.03",
        "--policy.eps_unsafe=0.3",
    ],
}
_BC = ["--batch_size=256", "--policy.num_components=8", "--policy.condition_on=state"]

POLICY_DEFAULTS: dict[str, dict[str, list[str]]] = {
    "bc_density": {"nav": ["--steps=1500", *_BC], "driving": ["--steps=800", *_BC]},
    "latent_world_model": {
        env: [*_WORLD_MODEL, _WORLD_MODEL_STEPS[env], *arch] for env, arch in _ARCHITECTURE.items()
    },
    "idbf": {env: [*_IDBF, *_IDBF_ENV[env], *arch] for env, arch in _ARCHITECTURE.items()},
}


def training_episodes(root: str | Path) -> list[int]:
    """Episode indices used for training: all but the held-out last 10 %."""
    info = json.loads((Path(root) / "meta" / "info.json").read_text())
    held_out = set(heldout_episodes(info["total_episodes"]))
    return [e for e in range(info["total_episodes"]) if e not in held_out]


def _last_flag(argv: list[str], name: str) -> str | None:
    """The value of the last ``name=value`` flag in ``argv`` (the one draccus applies), or None."""
    values = [a.split("=", 1)[1] for a in argv if a.startswith(name + "=")]
    return values[-1] if values else None


def lerobot_train_argv(
    env: str,
    policy_type: str,
    repo_id: str,
    root: str | Path,
    output_dir: str | Path,
    extra: list[str] | None = None,
    hold_out: bool = False,
    init_from: str | Path | None = None,
) -> list[str]:
    """The ``lerobot-train`` flags this front would run (later flags override earlier ones).

    ``init_from``: a checkpoint of the same policy type to fine-tune from (LeRobot's ``--policy.path``):
    its config (architecture included) is kept, the per-env ``--policy.*`` defaults are not applied,
    and flags in ``extra`` still override it (for example a longer ``--policy.T_pred``).
    """
    if policy_type not in POLICY_DEFAULTS:
        raise ValueError(f"unknown policy type {policy_type!r}: choose one of {sorted(POLICY_DEFAULTS)}")
    if env not in POLICY_DEFAULTS[policy_type]:
        raise ValueError(f"unknown env {env!r}: choose one of {sorted(POLICY_DEFAULTS[policy_type])}")
    if not (Path(root) / "meta" / "info.json").exists():
        raise ValueError(f"{root} is not a LeRobotDataset (no meta/info.json)")
    user = list(extra or [])
    defaults = POLICY_DEFAULTS[policy_type][env]
    frozen = (_last_flag([*defaults, *user], "--policy.freeze_world_model") or "false").lower() == "true"
    if (
        policy_type == "idbf"
        and init_from is None
        and frozen
        and _last_flag(user, "--policy.world_model_path") is None
    ):
        raise ValueError(
            "idbf trains B on a frozen world model by default: pass --policy.world_model_path=<trained "
            "world model> (or --policy.freeze_world_model=false to train both jointly from scratch)"
        )
    if init_from is not None:
        if not (Path(init_from) / "config.json").is_file():
            raise ValueError(f"--init-from {init_from} is not a checkpoint folder (no config.json)")
        check_checkpoint_type(init_from, policy_type)
        # The plugins are imported in this process, so LeRobot resolves the checkpoint's type itself;
        # LeRobot 0.4.4 would pass --policy.discover_packages_path on to the loaded config and fail.
        head = [f"--policy.path={init_from}"]
        defaults = [a for a in defaults if not a.startswith("--policy.")]
    else:
        head = ["--policy.discover_packages_path=idbf_lr.policies", f"--policy.type={policy_type}"]
    argv = [
        *head,
        f"--dataset.repo_id={repo_id}",
        f"--dataset.root={root}",
        "--dataset.video_backend=pyav",
        "--policy.push_to_hub=false",
        "--wandb.enable=false",
        f"--output_dir={output_dir}",
        "--save_freq=500",
        "--log_freq=50",
        "--num_workers=1",
        *defaults,
    ]
    if hold_out:
        argv.append("--dataset.episodes=[" + ",".join(map(str, training_episodes(root))) + "]")
    return argv + user


def run_lerobot_train(argv: list[str]) -> None:
    """Run LeRobot's trainer in this process with ``argv`` (what the ``lerobot-train`` script does)."""
    from lerobot.scripts.lerobot_train import main

    saved = sys.argv
    sys.argv = ["lerobot-train", *argv]
    try:
        main()
    finally:
        sys.argv = saved
