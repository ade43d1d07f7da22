"""The training recipes: per env, the chain of stages that rebuilds each shipped policy.

Data flow: env -> dataset -> **recipe** -> trainer -> checkpoint. ``idbf-lr train --env E --policy T
[--stage S]`` turns one stage into ``lerobot-train`` flags (``idbf_lr.train``), ``scripts/reproduce.sh``
runs the chains, ``idbf-lr bench train`` times them and ``tests/test_recipes.py`` checks that each shipping
stage rebuilds the config of ``policies/<env>/<type>``. Recipes are data: field names and values of the
policy types' config classes, which this module never imports (it reads only ``idbf_lr.envs``).

A stage names the dataset it expects (a ``Collection``: what ``idbf-lr collect`` makes), the stage whose
checkpoint it starts from (``init_from``: for a stage of the same policy type a fine-tune, LeRobot's
``--policy.path``; for an ``idbf`` on a world-model stage the frozen world model, ``world_model_path``),
the ``bc_density`` stage whose checkpoint the iDBF's contrastive sampler reads, the trainer's settings and
the overrides of the config class. A fine-tune lists only what it changes: LeRobot loads the checkpoint's
config and applies them on top. The config classes keep the paper's defaults; the recipes hold the
variants the shipped policies use (docs/RESULTS.md reports what each reaches).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from idbf_lr.envs.spec import get_env_spec

POLICY_TYPES = ("bc_density", "latent_world_model", "idbf")
TRAINER_KEYS = ("steps", "batch_size", "seed")  # lerobot-train's top-level options a recipe may set


@dataclass(frozen=True)
class Collection:
    """A dataset a recipe trains on, as ``idbf-lr collect`` makes it.

    Attributes:
        name: the folder and repo name (``data/<name>``, ``local/<name>``).
        env: ``nav`` or ``driving``.
        episodes, seed: ``--episodes``, ``--seed``.
        demonstrator: ``--demonstrator-option NAME=VALUE`` overrides of the env's demonstrator config.
    """

    name: str
    env: str
    episodes: int
    seed: int = 0
    demonstrator: dict[str, object] = field(default_factory=dict)

    @property
    def repo_id(self) -> str:
        return f"local/{self.name}"

    def collect_flags(self) -> list[str]:
        """The ``idbf-lr collect`` flags that make it (besides ``--repo-id`` / ``--root``)."""
        out = ["--env", self.env, "--episodes", str(self.episodes), "--seed", str(self.seed)]
        for name, value in self.demonstrator.items():
            out += ["--demonstrator-option", f"{name}={value}"]
        return out


@dataclass(frozen=True)
class Recipe:
    """How ``idbf-lr train`` trains one stage of one policy type on one env.

    Attributes:
        policy_type: ``bc_density``, ``latent_world_model`` or ``idbf``.
        env: ``nav``, ``driving``, or ``dataset`` (a dataset of the user's own, ``dataset_recipe``).
        stage: the stage's name, unique within its env.
        dataset: the collection it trains on (None: the user's own dataset).
        trainer: ``lerobot-train`` options (``TRAINER_KEYS``).
        policy: config field -> value overrides of the policy type's config class (a fine-tune: of the
            checkpoint it starts from).
        init_from: the stage whose checkpoint it starts from (``--init-from``), or None.
        bc_density_from: for an ``idbf``, the ``bc_density`` stage its sampler reads (``--bc-density``).
        ships: this stage's checkpoint is ``policies/<env>/<policy_type>``.
        notes: what a recipe built from a dataset saw and chose, one line each (``idbf-lr train`` prints them).
    """

    policy_type: str
    env: str
    stage: str
    dataset: Collection | None
    trainer: dict[str, object] = field(default_factory=dict)
    policy: dict[str, object] = field(default_factory=dict)
    init_from: str | None = None
    bc_density_from: str | None = None
    ships: bool = False
    notes: tuple[str, ...] = ()

    @property
    def parent(self) -> Recipe | None:
        """The recipe of ``init_from`` (None for a dataset of the user's own: its stages are built on demand)."""
        if self.init_from is None or self.env not in STAGES:
            return None
        return STAGES[self.env][self.init_from]

    @property
    def fine_tunes(self) -> bool:
        """It continues a checkpoint of its own policy type (``--policy.path``)."""
        if self.init_from is None:
            return False
        start = DATASET_STAGES[self.init_from] if self.env == "dataset" else self.parent.policy_type
        return start == self.policy_type

    def trainer_flags(self) -> list[str]:
        """``trainer`` as ``lerobot-train`` flags."""
        return [f"--{k}={flag_value(v)}" for k, v in self.trainer.items()]

    def policy_flags(self) -> list[str]:
        """``policy`` as draccus flags (tuples as ``[a,b]``)."""
        return [f"--policy.{k}={flag_value(v)}" for k, v in self.policy.items()]

    def flags(self, include_policy: bool = True) -> list[str]:
        """The trainer's flags, then (``include_policy``) the policy's."""
        return self.trainer_flags() + (self.policy_flags() if include_policy else [])


def flag_value(value: object) -> str:
    """``value`` as draccus reads it on the command line."""
    if isinstance(value, bool):
        return str(value).lower()
    return "[" + ",".join(map(str, value)) + "]" if isinstance(value, tuple) else str(value)


# --- the collections -----------------------------------------------------------------------------

NAV = Collection("idbf_nav", "nav", 3400)
NAV_1000 = Collection("idbf_nav_1000", "nav", 1000)  # the same episodes as the first 1000 of NAV
DRIVING = Collection("idbf_driving", "driving", 450)
# Half the demonstrations start with the car standing, so the data show it accelerating from rest.
DRIVING_REST = Collection("idbf_driving_rest", "driving", 450, demonstrator={"rest_start_fraction": 0.5})
# The held-out test sets the evaluations read (another seed); no recipe trains on them.
HELD_OUT = {
    "nav": Collection("idbf_nav_test", "nav", 100, seed=1),
    "driving": Collection("idbf_driving_test", "driving", 45, seed=1),
}

# --- the networks --------------------------------------------------------------------------------

# World-model architecture per env: images pooled to 32 x 32 (`image_downsample=2`), two dynamics heads;
# nav a spatial-softmax keypoint encoder; driving a conv encoder whose latent holds the measured speed
# (state entry 3) as its first coordinate and predicts before it corrects.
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
        "latent_dim": 16,
        "image_downsample": 2,
        "conv_channels": (16, 32, 32),
        "decoder_channels": (32, 16, 8),
        "ensemble_size": 2,
        "proprio_state_indices": (3,),
        "proprio_in_latent": True,
        "encoder_prior": "dynamics",
    },
}
# A dataset of the user's own: two dynamics heads, and the encoder, latent size and pooling chosen from the
# dataset (`dataset_architecture`). With observation.state, the latent holds the measured state as its first
# coordinates and a conv encoder adds STATE_CAMERA_LATENT coordinates from the camera pooled to at most
# UNSURVEYED_SIDE px (push: the position of a 3 px robot, which no camera encoder found). Without it, the
# camera alone: nav's keypoint encoder where what moves is small beside the image, driving's conv encoder
# where it is not.
OWN_DATASET_ARCHITECTURE: dict[str, object] = {"decoder_channels": (32, 16, 8), "ensemble_size": 2}
OWN_DATASET_ENCODERS: dict[str, dict[str, object]] = {
    "spatial_softmax": {"encoder_type": "spatial_softmax", "conv_channels": (16, 32)},
    "conv": {"encoder_type": "conv", "conv_channels": (16, 32, 32)},
    "state": {"encoder_type": "conv", "conv_channels": (16, 32)},
}
STATE_CAMERA_LATENT = 6
# The barrier's candidate actions come from the dataset's action box widened this much about its centre
# (`IDBFConfig.candidate_box_scale`): a reference may command beyond what the demonstrations did, and an
# absolute-position action inside the data's range never leads off the data.
OWN_DATASET_CANDIDATE_BOX_SCALE = 2.0
# No Mahalanobis envelope on a dataset of the user's own: where some latent coordinates barely vary (a
# camera part that learned little beside a measured state), the envelope alone separates the propagated
# samples through their drift and the barrier's MLP learns nothing (push, docs/journal).
# A density threshold from the data as well as the ratio: where the BC density is as flat as the action marginal
# (demonstrations whose actions do not depend on what the camera shows), the batch's least likely quarter of the
# candidates that land off the data still train B; elsewhere the threshold keeps more and nothing changes.
_OWN_DATASET_BARRIER = {"barrier_envelope_weight": 0.0, "density_quantile": 0.25}
# Pooling keeps the smallest moving blob (the survey's `small_blob_px`) at least MIN_BLOB_PX wide and the
# pooled image at least MIN_POOLED_SIDE px on its shorter side (nav: a 13 px robot, 64 -> 32 px).
MIN_BLOB_PX = 3.0
MIN_POOLED_SIDE = 32
# Keypoints when the median moving blob is under this fraction of the image's shorter side (nav's robot, 2 m
# across in a 10 m room, is a fifth of it; driving's egocentric view moves as a whole).
KEYPOINT_BLOB_FRACTION = 0.25
# When nothing was seen to move: a conv encoder on the image pooled to at most this many px.
UNSURVEYED_SIDE = 48
# Latent size: the state's dimension + 1 (at least 3) when the dataset has observation.state, else this.
OWN_DATASET_LATENT = 8
# The stages of a dataset of the user's own, and per stage the batch size, the passes over the dataset's
# frames and the bounds on the steps they make (nav's and driving's step counts are the upper bounds).
DATASET_STAGES = {
    "bc": "bc_density",
    "wm_1": "latent_world_model",
    "wm_2": "latent_world_model",
    "idbf": "idbf",
}
OWN_DATASET_TRAINING: dict[str, tuple[int, float, int, int]] = {
    "bc": (256, 8.0, 200, 800),
    "wm_1": (64, 6.0, 500, 2500),
    "wm_2": (16, 1.0, 300, 1500),
    "idbf": (32, 1.5, 300, 2500),
}
# The stages whose networks are chosen from the dataset's frames (a fine-tune keeps its checkpoint's).
SURVEYED_STAGES = ("wm_1", "idbf")

# Stage 1 of a world model: autoencoder + one-step dynamics on 2-frame sequences; stage 2 the multi-step
# dynamics on 9-frame sequences.
_WM_1 = {"T_pred": 1, "N_dyn": 1}
_WM_2 = {"T_pred": 4, "N_dyn": 2}
# The iDBF: B alone on the frozen world model, density-ratio threshold, candidates propagated many steps.
_IDBF = {
    **_WM_2,
    "freeze_world_model": True,
    "alpha": 5.0,
    "threshold_mode": "ratio",
    "density_threshold": 0.3,
}
# Driving's barrier: the Mahalanobis envelope and a deeper unsafe hinge.
_IDBF_DRIVING = {
    "num_candidates": 8,
    "contrastive_steps": 20,
    "barrier_envelope_weight": 0.03,
    "eps_unsafe": 0.3,
}
_BC = {"num_components": 8, "condition_on": "state"}


def _chain(*recipes: Recipe) -> dict[str, Recipe]:
    return {r.stage: r for r in recipes}


# Per env, every stage in the order it is trained; the filter's run-time settings (`filter_margin`,
# `filter_memory_frames`, `filter_settle_steps`) are the shipping stage's, chosen on validation episodes.
STAGES: dict[str, dict[str, Recipe]] = {
    "nav": _chain(
        Recipe("bc_density", "nav", "bc", NAV, {"steps": 1500, "batch_size": 256}, dict(_BC), ships=True),
        Recipe(
            "latent_world_model",
            "nav",
            "wm_1",
            NAV,
            {"steps": 2500, "batch_size": 64},
            {**_WM_1, **ARCHITECTURE["nav"]},
        ),
        Recipe(
            "latent_world_model",
            "nav",
            "wm_2",
            NAV,
            {"steps": 1500, "batch_size": 16},
            _WM_2,
            init_from="wm_1",
        ),
        Recipe(
            "idbf",
            "nav",
            "idbf",
            NAV,
            {"steps": 2500, "batch_size": 32},
            {**_IDBF, "num_candidates": 16, "contrastive_steps": 25, **ARCHITECTURE["nav"]},
            init_from="wm_2",
            bc_density_from="bc",
        ),
        # Fine-tunes of the barrier: a ratio threshold that keeps fast candidates at every wall, then the
        # support test (a candidate landing back on the data is no negative) with horizons 1..25 steps.
        Recipe(
            "idbf",
            "nav",
            "idbf_ratio",
            NAV_1000,
            {"steps": 1000, "batch_size": 32, "seed": 0},
            {"density_threshold": 0.6},
            init_from="idbf",
            bc_density_from="bc",
        ),
        Recipe(
            "idbf",
            "nav",
            "idbf_support",
            NAV_1000,
            {"steps": 1000, "batch_size": 32, "seed": 0},
            {"support_margin": 0.025, "contrastive_horizon": "uniform", "filter_margin": 0.1},
            init_from="idbf_ratio",
            bc_density_from="bc",
            ships=True,
        ),
    ),
    "driving": _chain(
        # The BC baseline of Table 1, on the plain demonstrations.
        Recipe(
            "bc_density", "driving", "bc", DRIVING, {"steps": 800, "batch_size": 256}, dict(_BC), ships=True
        ),
        # The iDBF's sampler density and world model learn from demonstrations with standing starts.
        Recipe(
            "bc_density", "driving", "bc_rest", DRIVING_REST, {"steps": 800, "batch_size": 256}, dict(_BC)
        ),
        Recipe(
            "latent_world_model",
            "driving",
            "wm_1",
            DRIVING_REST,
            {"steps": 1500, "batch_size": 64},
            {**_WM_1, **ARCHITECTURE["driving"], "w_one_step": 1.0},
        ),
        Recipe(
            "latent_world_model",
            "driving",
            "wm_2",
            DRIVING_REST,
            {"steps": 3000, "batch_size": 16},
            {**_WM_2, "warmup_frames": 8},
            init_from="wm_1",
        ),
        # A long recursion: 80 frames encoded before the loss windows, as the filter's tracker runs.
        Recipe(
            "latent_world_model",
            "driving",
            "wm_long",
            DRIVING_REST,
            {"steps": 400, "batch_size": 16},
            {"warmup_frames": 80},
            init_from="wm_2",
        ),
        Recipe(
            "idbf",
            "driving",
            "idbf",
            DRIVING_REST,
            {"steps": 300, "batch_size": 16},
            {
                **_IDBF,
                **_IDBF_DRIVING,
                **ARCHITECTURE["driving"],
                "warmup_frames": 80,
                "filter_margin": 0.16,
                "filter_memory_frames": 40,
                "filter_settle_steps": 10,
            },
            init_from="wm_long",
            bc_density_from="bc_rest",
            ships=True,
        ),
    ),
}


def _check_policy_type(policy_type: str) -> None:
    if policy_type not in POLICY_TYPES:
        raise ValueError(f"unknown policy type {policy_type!r}: choose one of {sorted(POLICY_TYPES)}")


def stages(env: str, policy_type: str | None = None) -> list[Recipe]:
    """The stages of ``env`` (of one policy type if given), in the order they are trained."""
    get_env_spec(env)
    if env not in STAGES:
        raise ValueError(
            f"env {env} has no shipped recipe: train on its dataset without --env (the recipe adapts to the data)"
        )
    return [r for r in STAGES[env].values() if policy_type is None or r.policy_type == policy_type]


def recipe(policy_type: str, env: str, stage: str | None = None) -> Recipe:
    """One stage's recipe (default: the policy type's first, which starts from no checkpoint of its type).

    One-line ValueErrors for an unknown policy type, env or stage.
    """
    _check_policy_type(policy_type)
    own = stages(env, policy_type)
    if stage is None:
        return own[0]
    names = [r.stage for r in own]
    if stage not in names:
        raise ValueError(f"no stage {stage!r} of {policy_type} on {env}: choose one of {names}")
    return STAGES[env][stage]


def shipped_recipe(env: str, policy_type: str) -> Recipe:
    """The stage whose checkpoint is ``policies/<env>/<policy_type>``."""
    _check_policy_type(policy_type)
    return next(r for r in stages(env, policy_type) if r.ships)


def lineage(stage: Recipe) -> list[Recipe]:
    """Every stage ``stage`` needs, itself last, in an order they can be trained in."""
    out: list[Recipe] = []
    for name in (stage.bc_density_from, stage.init_from):
        if name is not None:
            out += [r for r in lineage(STAGES[stage.env][name]) if r not in out]
    return [*out, stage]


def dataset_stage(policy_type: str, stage: str | None = None) -> str:
    """The name of a stage for a dataset of the user's own (default: the policy type's first).

    One-line ValueErrors for an unknown policy type or a stage of another type.
    """
    _check_policy_type(policy_type)
    names = [name for name, kind in DATASET_STAGES.items() if kind == policy_type]
    if stage is None:
        return names[0]
    if stage not in names:
        raise ValueError(
            f"no stage {stage!r} of {policy_type} on a dataset of your own: choose one of {names}"
        )
    return stage


def dataset_architecture(spec, survey=None) -> tuple[dict[str, object], str]:
    """The world model's networks for a dataset of the user's own, and one line saying why.

    ``spec``: its ``DatasetSpec``; ``survey``: a ``idbf_lr.data.frame_survey.FrameSurvey`` of its camera.
    With a state (``spec.state_key``): every state entry is a latent coordinate (``proprio_in_latent``),
    ``STATE_CAMERA_LATENT`` more come from a two-layer conv encoder on the image pooled to at most
    ``UNSURVEYED_SIDE`` px, and the survey is not used. Without one, the camera alone, from the survey
    (None, or one that saw nothing move: a conv encoder on the image pooled to at most ``UNSURVEYED_SIDE``
    px): the encoder is keypoints (spatial softmax) when the median moving blob is under
    ``KEYPOINT_BLOB_FRACTION`` of the image's shorter side, else conv; ``image_downsample`` is the largest
    factor that leaves the smallest moving blob ``MIN_BLOB_PX`` wide and the image ``MIN_POOLED_SIDE`` px
    and a size the networks take (H and W multiples of the factor times 2 ** their halvings); the latent
    is ``OWN_DATASET_LATENT``.

    Raises:
        ValueError: (one line) H or W is no multiple of 2 ** the networks' halvings.
    """
    _, h, w = spec.image_shape
    side = min(h, w)
    with_state = bool(spec.state_key and spec.state_dim)
    moves = survey is not None and survey.moves and not with_state
    keypoints = moves and survey.median_blob_px < KEYPOINT_BLOB_FRACTION * side
    encoder = "state" if with_state else "spatial_softmax" if keypoints else "conv"
    architecture = {**OWN_DATASET_ARCHITECTURE, **OWN_DATASET_ENCODERS[encoder]}
    encoder_halvings = 1 if keypoints else len(architecture["conv_channels"])
    scale = 2 ** max(encoder_halvings, len(architecture["decoder_channels"]))
    fits = [k for k in range(1, 17) if h % (k * scale) == 0 and w % (k * scale) == 0]
    if not fits:
        raise ValueError(
            f"camera {spec.image_key} is {h} x {w}: H and W must be multiples of {scale} for the networks"
        )
    if moves:
        keep = [k for k in fits if survey.small_blob_px / k >= MIN_BLOB_PX and side // k >= MIN_POOLED_SIDE]
        pool = max(keep, default=1)
    else:
        small = [k for k in fits if max(h, w) // k <= UNSURVEYED_SIDE]
        pool = small[0] if small else fits[-1]
    latent = spec.state_dim + STATE_CAMERA_LATENT if with_state else OWN_DATASET_LATENT
    architecture.update(latent_dim=latent, image_downsample=pool, image_key=spec.image_key)
    if with_state:
        architecture.update(proprio_state_indices=tuple(range(spec.state_dim)), proprio_in_latent=True)
    architecture.update(dataset_units(spec, with_state))
    size = f"{h // pool} px" if h == w else f"{h // pool} x {w // pool} px"
    image = f"image kept at {size}" if pool == 1 else f"image pooled {pool}x to {size}"
    if with_state:
        head = f"{spec.state_dim}-D {spec.state_key} in the latent"
    elif moves:
        head = f"moving blobs ~{survey.small_blob_px:.1f} px"
        image += "" if pool == 1 else f" (blobs ~{survey.small_blob_px / pool:.1f} px)"
    else:
        head = "no frame survey" if survey is None else "nothing seen to move"
    source = (
        f"{spec.state_key} + {STATE_CAMERA_LATENT} from the camera" if with_state else "no observation.state"
    )
    encoder_name = "spatial-softmax (keypoint) encoder" if keypoints else "conv encoder"
    return architecture, f"{head}: {image}, {encoder_name}, {latent}-D latent ({source})"


def dataset_units(spec, with_state: bool) -> dict[str, tuple[float, ...]]:
    """The world model's ``action_offset`` / ``action_scale`` (the action box's centre and half-widths) and,
    with the state in the latent, ``state_offset`` / ``state_scale`` (its mean and std; a constant entry
    gets scale 1): the networks see actions in ``[-1, 1]`` and states of unit spread, whatever the data's
    units. ``spec``: a ``DatasetSpec``."""
    low, high = spec.action_low, spec.action_high
    units: dict[str, tuple[float, ...]] = {
        "action_offset": tuple((hi + lo) / 2.0 for lo, hi in zip(low, high, strict=True)),
        "action_scale": tuple((hi - lo) / 2.0 for lo, hi in zip(low, high, strict=True)),
    }
    if with_state and len(spec.state_mean) == spec.state_dim and len(spec.state_std) == spec.state_dim:
        units["state_offset"] = tuple(float(v) for v in spec.state_mean)
        # A nearly constant entry is not blown up: its spread is at least 1e-3 of its magnitude (1 if both ~0).
        units["state_scale"] = tuple(
            scale if (scale := max(float(v), 1e-3 * abs(float(m)))) > 1e-6 else 1.0
            for v, m in zip(spec.state_std, spec.state_mean, strict=True)
        )
    return units


def units_note(architecture: dict[str, object]) -> str:
    """One line on the units the networks see (``dataset_units``' entries of ``architecture``)."""

    def values(key: str) -> str:
        return ", ".join(f"{v:.4g}" for v in architecture[key])

    line = (
        f"units: action = ({values('action_offset')}) + ({values('action_scale')}) x [-1, 1] for the networks"
    )
    if "state_scale" in architecture:
        line += f"; state mean ({values('state_offset')}), std ({values('state_scale')})"
    return line


def dataset_steps(stage: str, frames: int) -> tuple[int, str]:
    """``lerobot-train --steps`` for stage ``stage`` of a dataset of ``frames`` frames, and a line saying how.

    ``OWN_DATASET_TRAINING``'s passes over the frames at its batch size, rounded up to 100 and kept within
    its bounds.
    """
    batch, passes, low, high = OWN_DATASET_TRAINING[stage]
    steps = min(high, max(low, 100 * math.ceil(passes * frames / batch / 100)))
    return (
        steps,
        f"{stage}: {steps} steps at batch {batch} for {frames} frames ({passes:g} x frames / batch, "
        f"rounded up to 100, within {low}..{high})",
    )


def dataset_recipe(policy_type: str, spec, survey=None, stage: str | None = None) -> Recipe:
    """The recipe for a dataset of the user's own (``idbf-lr train`` without ``--env``).

    ``spec``: a ``idbf_lr.data.dataset_spec.DatasetSpec`` (image key and ``(C, H, W)``, action box, state
    key and size, frame count); ``survey``: a ``FrameSurvey`` of its camera for the stages that choose
    networks (``SURVEYED_STAGES``; ``dataset_architecture``). Stages (``DATASET_STAGES``): ``bc`` (the BC
    density, on the state when the dataset has one, else on the image); ``wm_1`` (autoencoder and one-step
    dynamics) and ``wm_2`` (multi-step dynamics, fine-tuned from ``wm_1``'s checkpoint), as nav's; ``idbf``
    (B on the frozen ``wm_2``, the dataset's action box). Steps scale with the frame count
    (``dataset_steps``). The idbf stage lists the same networks as ``wm_1``; training adopts its world
    model's anyway. ``notes`` records the survey's figures and the choices.
    """
    stage = dataset_stage(policy_type, stage)
    steps, steps_note = dataset_steps(stage, spec.total_frames)
    batch = OWN_DATASET_TRAINING[stage][0]
    notes: list[str] = []
    if stage in SURVEYED_STAGES:
        architecture, choice = dataset_architecture(spec, survey)
        notes += [choice] + ([f"frame survey of {spec.image_key}: {survey.describe()}"] if survey else [])
        notes.append(units_note(architecture))
    notes.append(steps_note)
    trainer = {"steps": steps, "batch_size": batch}
    init_from = bc_density_from = None
    if stage == "bc":
        condition = "state" if spec.state_key else "image"
        policy = {**_BC, "condition_on": condition, "image_key": spec.image_key}
    elif stage == "wm_1":
        policy = {**_WM_1, **architecture}
    elif stage == "wm_2":
        policy, init_from = dict(_WM_2), "wm_1"
        notes.insert(0, "wm_2 fine-tunes wm_1's checkpoint (--init-from): its networks, T_pred 4, N_dyn 2")
    else:
        box = {
            "action_low": tuple(spec.action_low),
            "action_high": tuple(spec.action_high),
            "candidate_box_scale": OWN_DATASET_CANDIDATE_BOX_SCALE,
        }
        policy = {**_IDBF, **_IDBF_DRIVING, **architecture, **box, **_OWN_DATASET_BARRIER}
        init_from, bc_density_from = "wm_2", "bc"
        notes.insert(
            0,
            "idbf: B on the frozen wm_2 checkpoint (--init-from), whose networks it adopts; sampler density "
            "from bc's (--bc-density)",
        )
    return Recipe(
        policy_type,
        "dataset",
        stage,
        None,
        trainer,
        policy,
        init_from=init_from,
        bc_density_from=bc_density_from,
        notes=tuple(notes),
    )
