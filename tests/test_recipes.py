"""The recipes rebuild the shipped policies: configs, training settings and the reproduce script's chain.

For every shipped checkpoint (``policies/<env>/<type>``) the recipe's stages are turned into
``lerobot-train`` flags by ``idbf_lr.train.lerobot_train_argv`` and parsed into configs the way LeRobot's
trainer does (``--policy.type`` through draccus, ``--policy.path`` through ``PreTrainedConfig.from_pretrained``
with the other ``--policy.*`` flags as overrides; an ``idbf`` then takes its world model's architecture, as
``IDBFPolicy`` does on construction), without training. Each shipping stage's config must equal the shipped
``config.json`` on every model-defining field both have.
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
import shlex
from pathlib import Path

import numpy as np
import pytest

from idbf_lr.recipes import HELD_OUT, STAGES, Recipe, lineage, shipped_recipe, stages
from idbf_lr.train import lerobot_train_argv

REPO = Path(__file__).resolve().parents[1]
SHIPPED = [(env, policy_type) for env in ("nav", "driving") for policy_type in ("bc_density", "idbf")]
# Bookkeeping, not the model: where it runs, where its parts were read from, hub metadata, dataset features.
BOOKKEEPING = {
    "type",
    "device",
    "use_amp",
    "use_peft",
    "push_to_hub",
    "repo_id",
    "private",
    "tags",
    "license",
    "pretrained_path",
    "world_model_path",
    "bc_density_path",
    "input_features",
    "output_features",
}
CARD_PATH_FLAGS = {"policy.bc_density_path", "policy.world_model_path", "policy.device", "save_freq"}


def config_from_argv(argv: list[str], fps: int):
    """The config ``lerobot-train argv`` would train and save (before any weights exist)."""
    import draccus
    from lerobot.configs.policies import PreTrainedConfig

    from idbf_lr.policies.idbf.configuration_idbf import WORLD_MODEL_ARCHITECTURE_FIELDS

    flags = [a for a in argv if a.startswith("--policy.")]
    head = next(a for a in flags if a.startswith(("--policy.type=", "--policy.path=")))
    overrides = ["--" + a.removeprefix("--policy.") for a in flags if a != head]
    kind, value = head.removeprefix("--policy.").split("=", 1)
    if kind == "path":
        config = PreTrainedConfig.from_pretrained(value, cli_overrides=overrides)
    else:
        config = draccus.parse(PreTrainedConfig.get_choice_class(value), args=overrides)
    if getattr(config, "world_model_path", None):  # IDBFPolicy adopts its world model's architecture
        source = PreTrainedConfig.from_pretrained(config.world_model_path)
        for name in WORLD_MODEL_ARCHITECTURE_FIELDS:
            if hasattr(source, name):
                setattr(config, name, getattr(source, name))
        config.dt = config.dt or source.dt
    if hasattr(config, "dt") and config.dt is None:  # the trainer's 1 / fps of the dataset
        config.dt = 1.0 / fps
    return config


def train_configs(env: str, workdir: Path) -> dict[str, dict]:
    """Every stage of ``env`` "trained" in order: stage -> the config.json its checkpoint would hold."""
    from idbf_lr.envs.spec import get_env_spec

    root = workdir / "dataset"
    (root / "meta").mkdir(parents=True)
    (root / "meta" / "info.json").write_text(json.dumps({"total_episodes": 10}))
    folders: dict[str, Path] = {}
    out = {}
    for stage in stages(env):
        argv = lerobot_train_argv(
            env,
            stage.policy_type,
            stage.dataset.repo_id,
            root,
            workdir / "outputs",
            stage=stage.stage,
            init_from=folders.get(stage.init_from),
            bc_density=folders.get(stage.bc_density_from),
        )
        config = config_from_argv(argv, get_env_spec(env).fps)
        folders[stage.stage] = workdir / stage.stage
        folders[stage.stage].mkdir()
        config._save_pretrained(folders[stage.stage])
        out[stage.stage] = json.loads((folders[stage.stage] / "config.json").read_text())
    return out


@pytest.fixture(scope="module")
def trained(tmp_path_factory) -> dict[str, dict[str, dict]]:
    return {env: train_configs(env, tmp_path_factory.mktemp(env)) for env in STAGES}


def shipped_config(env: str, policy_type: str) -> dict:
    return json.loads((REPO / "policies" / env / policy_type / "config.json").read_text())


def model_fields(policy_type: str, shipped: dict) -> set[str]:
    """The fields both the config class and the shipped json have, bookkeeping left out."""
    from lerobot.configs.policies import PreTrainedConfig

    import idbf_lr.policies  # noqa: F401  (registers the types)

    names = {f.name for f in dataclasses.fields(PreTrainedConfig.get_choice_class(policy_type))}
    return (names & set(shipped)) - BOOKKEEPING


def same(a: object, b: object) -> bool:
    if isinstance(a, float) or isinstance(b, float):
        return a is not None and b is not None and math.isclose(a, b, rel_tol=1e-9, abs_tol=1e-12)
    return a == b


def diff(built: dict, shipped: dict, names: set[str]) -> list[str]:
    return [
        f"  {name}: recipe {built.get(name)!r}, shipped {shipped[name]!r}"
        for name in sorted(names)
        if not same(built.get(name), shipped[name])
    ]


@pytest.mark.parametrize(("env", "policy_type"), SHIPPED)
def test_the_shipping_stage_rebuilds_the_shipped_config(env, policy_type, trained) -> None:
    stage = shipped_recipe(env, policy_type)
    shipped = shipped_config(env, policy_type)
    names = model_fields(policy_type, shipped)
    assert len(names) > 10, names  # the comparison compares something
    problems = diff(trained[env][stage.stage], shipped, names)
    assert not problems, (
        f"{env} {policy_type}: stage {stage.stage} of idbf_lr/recipes.py does not rebuild "
        f"policies/{env}/{policy_type}/config.json:\n" + "\n".join(problems)
    )


@pytest.mark.parametrize("env", ["nav", "driving"])
def test_the_shipped_idbf_embeds_the_recipes_last_world_model(env, trained) -> None:
    from idbf_lr.policies.idbf.configuration_idbf import WORLD_MODEL_ARCHITECTURE_FIELDS

    chain = lineage(shipped_recipe(env, "idbf"))
    world_model = [r for r in chain if r.policy_type == "latent_world_model"][-1]
    shipped = shipped_config(env, "idbf")
    names = set(WORLD_MODEL_ARCHITECTURE_FIELDS) & set(shipped)
    problems = diff(trained[env][world_model.stage], shipped, names)
    assert not problems, (
        f"{env}: the world-model fields of policies/{env}/idbf/config.json differ from what stage "
        f"{world_model.stage} trains:\n" + "\n".join(problems)
    )


@pytest.mark.parametrize("env", ["nav", "driving"])
def test_every_stage_starts_from_an_earlier_stage_of_a_type_that_fits(env) -> None:
    order = list(STAGES[env])
    for position, stage in enumerate(stages(env)):
        if stage.init_from is not None:
            assert order.index(stage.init_from) < position, stage.stage
            start = STAGES[env][stage.init_from].policy_type
            assert start == stage.policy_type or (stage.policy_type, start) == ("idbf", "latent_world_model")
        if stage.bc_density_from is not None:
            assert stage.policy_type == "idbf" and order.index(stage.bc_density_from) < position
            assert STAGES[env][stage.bc_density_from].policy_type == "bc_density"
        assert (stage.policy_type == "idbf") == (stage.bc_density_from is not None), stage.stage
    for policy_type in ("bc_density", "idbf"):
        assert len([r for r in stages(env, policy_type) if r.ships]) == 1


def test_the_recipes_hold_no_dated_history() -> None:
    text = (REPO / "idbf_lr" / "recipes.py").read_text()
    assert not re.findall(r"\b20\d\d-\d\d-\d\d\b|\bcommit\b|\bAUC\b", text)


# --- what the model cards say ------------------------------------------------------------------


def split_top_level(text: str, sep: str = "; ") -> list[str]:
    """``text`` split at ``sep`` outside parentheses."""
    parts, depth, start, i = [], 0, 0, 0
    while i < len(text):
        depth += {"(": 1, ")": -1}.get(text[i], 0)
        if depth == 0 and text.startswith(sep, i):
            parts.append(text[start:i].strip())
            start = i = i + len(sep)
            continue
        i += 1
    return [*parts, text[start:].strip()]


def parse_value(text: str) -> object:
    try:
        return json.loads(text)
    except ValueError:
        return text


@dataclasses.dataclass
class TrainClaim:
    """One training command of a model card: its policy type, ``--name=value`` flags, checkpoint step."""

    policy_type: str
    flags: dict[str, str]
    step: int | None
    text: str


def card(env: str, policy_type: str) -> str:
    return (REPO / "policies" / env / policy_type / "README.md").read_text()


def train_claims(text: str) -> list[TrainClaim]:
    line = next((x for x in text.splitlines() if x.startswith("- **Training command:**")), None)
    if line is None or "`" not in line:
        return []
    command = line.split("`")[1]
    out: list[TrainClaim] = []
    for segment in split_top_level(command):
        if segment.startswith("idbf-lr train"):
            policy_type = re.search(r"--policy (\w+)", segment).group(1)
        elif not (segment.startswith("the same with") and out):
            continue
        else:
            policy_type = out[-1].policy_type
        flags = dict(re.findall(r"--([\w.]+)=(\S+)", re.sub(r"\([^()]*\)", "", segment)))
        step = re.search(r"(?:checkpoint|stopped at step) (\d+)", segment)
        out.append(TrainClaim(policy_type, flags, int(step.group(1)) if step else None, segment))
    return out


def collect_claims(text: str) -> list[dict]:
    out = []
    for command in re.findall(r"idbf-lr collect ([^;)`]*)", text):
        out.append(
            {
                "env": re.search(r"--env (\w+)", command).group(1),
                "episodes": int(re.search(r"--episodes (\d+)", command).group(1)),
                "seed": int(m.group(1)) if (m := re.search(r"--seed (\d+)", command)) else 0,
                "demonstrator": {
                    k: parse_value(v) for k, v in re.findall(r"--demonstrator-option (\w+)=(\S+)", command)
                },
            }
        )
    return out


def claim_problems(claim: TrainClaim, stage: Recipe, config: dict) -> list[str]:
    problems = []
    steps = claim.step if claim.step is not None else claim.flags.get("steps")
    if steps is not None and int(steps) != stage.trainer.get("steps"):
        problems.append(f"steps: card {steps}, recipe {stage.trainer.get('steps')}")
    for name in ("batch_size", "seed"):
        if name in claim.flags and int(claim.flags[name]) != stage.trainer.get(name):
            problems.append(f"{name}: card {claim.flags[name]}, recipe {stage.trainer.get(name)}")
    for flag, value in claim.flags.items():
        if flag.startswith("policy.") and flag not in CARD_PATH_FLAGS:
            name = flag.removeprefix("policy.")
            if not same(parse_value(value), config.get(name)):
                problems.append(f"{name}: card {value}, recipe's config {config.get(name)!r}")
    return [f"  stage {stage.stage}: {p}" for p in problems]


@pytest.mark.parametrize(("env", "policy_type"), SHIPPED)
def test_the_recipe_trains_as_the_model_card_says(env, policy_type, trained) -> None:
    """Each training command of the card is one of the shipping stage's lineage: the last stages of its
    policy type, in order; its steps (or the checkpoint step it names), batch size, seed and ``--policy.*``
    values must be the recipe's. Every ``idbf-lr collect`` command of the card is the shipping stage's
    collection; a shipped ``train_config.json`` must agree with the shipping stage's trainer settings."""
    shipped = shipped_recipe(env, policy_type)
    chain = lineage(shipped)
    text = card(env, policy_type)
    claims = train_claims(text)
    problems = []
    for kind in {c.policy_type for c in claims}:
        mine = [c for c in claims if c.policy_type == kind]
        theirs = [r for r in chain if r.policy_type == kind]
        assert len(mine) <= len(theirs), f"the card has {len(mine)} {kind} commands, the recipe {len(theirs)}"
        for claim, stage in zip(mine, theirs[len(theirs) - len(mine) :], strict=True):
            problems += claim_problems(claim, stage, trained[env][stage.stage])
    expected = dataclasses.asdict(shipped.dataset)
    for collection in collect_claims(text):
        if collection != {k: expected[k] for k in collection}:
            problems.append(f"  collection: card {collection}, recipe {expected}")
    train_config = REPO / "policies" / env / policy_type / "train_config.json"
    if train_config.exists():
        saved = json.loads(train_config.read_text())
        for name, value in shipped.trainer.items():
            if saved.get(name) != value:
                problems.append(f"  train_config.json {name}: {saved.get(name)}, recipe {value}")
    assert claims or collect_claims(text), f"policies/{env}/{policy_type}/README.md states no training"
    assert not problems, f"policies/{env}/{policy_type}/README.md and the recipe disagree:\n" + "\n".join(
        problems
    )


# --- scripts/reproduce.sh ----------------------------------------------------------------------

SCRIPT = (REPO / "scripts" / "reproduce.sh").read_text()


def script_chain(env: str) -> list[list[str]]:
    """The ``collect`` / ``train`` calls of reproduce.sh's ``stages_<env>`` function, as word lists."""
    body = re.search(rf"^stages_{env}\(\) \{{\n(.*?)^\}}", SCRIPT, re.MULTILINE | re.DOTALL)
    assert body, f"reproduce.sh has no stages_{env} function"
    lines = body.group(1).replace("\\\n", " ").splitlines()
    calls = [shlex.split(line, comments=True) for line in lines]
    return [words for words in calls if words[:1] in (["collect"], ["train"])]


@pytest.mark.parametrize("env", ["nav", "driving"])
def test_reproduce_sh_collects_and_trains_the_recipes(env) -> None:
    calls = script_chain(env)
    collected = {words[1]: words[2:] for words in calls if words[0] == "collect"}
    trained = [words[1:] for words in calls if words[0] == "train"]
    needed = [
        r for r in stages(env) if any(r in lineage(shipped_recipe(env, t)) for t in ("bc_density", "idbf"))
    ]
    assert [w[1] for w in trained] == [r.stage for r in needed], "reproduce.sh trains other stages"
    collections = {r.dataset.name: r.dataset for r in needed} | {HELD_OUT[env].name: HELD_OUT[env]}
    for collection in collections.values():
        flags = [f for f in collected.get(collection.name, []) if f not in ("--workers", "2")]
        assert flags == collection.collect_flags(), f"collect {collection.name}: {flags}"
    for words, stage in zip(trained, needed, strict=True):
        policy_type, name, data, *flags = words
        assert (policy_type, data) == (stage.policy_type, stage.dataset.name), words
        assert not [f for f in flags if f.startswith("--policy.") or f == "--"], words  # recipes only
        starts = dict(zip(flags[::2], flags[1::2], strict=True))
        expected = {}
        if stage.init_from:
            expected["--init-from"] = f"$(ckpt {stage.init_from})"
        if stage.bc_density_from:
            expected["--bc-density"] = f"$(ckpt {stage.bc_density_from})"
        assert starts == expected, words


# --- a dataset of the user's own (idbf-lr train without --env) ---------------------------------------


def own_spec(size: int = 96, state_dim: int | None = 2, frames: int = 24000):
    from idbf_lr.data.dataset_spec import DatasetSpec

    return DatasetSpec(
        image_key="observation.image",
        image_shape=(3, size, size),
        action_low=(-1.0, -1.0),
        action_high=(1.0, 1.0),
        state_key=None if state_dim is None else "observation.state",
        fps=10.0,
        state_dim=state_dim or 0,
        total_frames=frames,
    )


def own_survey(small: float | None, median: float | None, size: int = 96):
    from idbf_lr.data.frame_survey import FrameSurvey

    return FrameSurvey((size, size), 200, 200, 0.001, 400, small, median, 0.1)


def test_a_small_robot_seen_by_the_camera_alone_keeps_every_pixel_and_gets_a_keypoint_encoder() -> None:
    from idbf_lr.recipes import dataset_recipe

    survey = own_survey(3.4, 3.6)  # push's 3 px robot
    stage = dataset_recipe("latent_world_model", own_spec(state_dim=None), survey)
    assert stage.stage == "wm_1" and stage.trainer == {"steps": 2300, "batch_size": 64}
    assert stage.policy["image_downsample"] == 1 and stage.policy["encoder_type"] == "spatial_softmax"
    assert stage.policy["latent_dim"] == 8 and (stage.policy["T_pred"], stage.policy["N_dyn"]) == (1, 1)
    assert "proprio_in_latent" not in stage.policy
    assert stage.notes[0].startswith(
        "moving blobs ~3.4 px: image kept at 96 px, spatial-softmax (keypoint) encoder, 8-D latent"
    )
    assert "frame survey of observation.image: 200 frame pairs" in stage.notes[1]


def test_a_measured_state_becomes_latent_coordinates_beside_a_conv_encoder_of_the_camera() -> None:
    from idbf_lr.recipes import OWN_DATASET_CANDIDATE_BOX_SCALE, STATE_CAMERA_LATENT, dataset_recipe

    spec, survey = own_spec(state_dim=3), own_survey(3.4, 3.6)
    stage = dataset_recipe("latent_world_model", spec, survey)
    assert stage.policy["proprio_state_indices"] == (0, 1, 2) and stage.policy["proprio_in_latent"] is True
    assert stage.policy["latent_dim"] == 3 + STATE_CAMERA_LATENT
    assert stage.policy["encoder_type"] == "conv" and stage.policy["conv_channels"] == (16, 32)
    assert stage.policy["image_downsample"] == 2  # 96 px pooled to 48
    assert stage.notes[0] == (
        "3-D observation.state in the latent: image pooled 2x to 48 px, conv encoder, 9-D latent "
        "(observation.state + 6 from the camera)"
    )
    barrier = dataset_recipe("idbf", spec, survey)
    assert barrier.policy["proprio_in_latent"] is True
    assert barrier.policy["candidate_box_scale"] == OWN_DATASET_CANDIDATE_BOX_SCALE > 1
    assert barrier.policy["barrier_envelope_weight"] == 0.0  # driving's envelope off (journal 2026-12-17)
    # nav's flat camera-conditioned density kept no candidate by the ratio (journal 2026-12-25-density-quantile)
    assert barrier.policy["density_quantile"] == 0.25


def test_a_big_object_is_pooled_as_far_as_it_stays_3_px_wide() -> None:
    from idbf_lr.data.frame_survey import survey_frames
    from idbf_lr.recipes import MIN_BLOB_PX, dataset_recipe
    from tests.test_own_dataset import render

    rng = np.random.default_rng(0)
    positions = rng.uniform(0, 1, size=(40, 2))
    moved = positions + rng.choice([-0.03, 0.03], size=(40, 2))  # a 12 px square, ~2.5 px a frame
    survey = survey_frames(np.stack([render(p) for p in positions]), np.stack([render(p) for p in moved]))
    stage = dataset_recipe("latent_world_model", own_spec(state_dim=None, frames=72), survey)
    pool = stage.policy["image_downsample"]
    assert pool > 1 and survey.small_blob_px / pool >= MIN_BLOB_PX and 96 // pool >= 32
    assert 96 % (pool * 8) == 0  # a size the encoder and decoder take
    assert stage.policy["latent_dim"] == 8 and stage.trainer["steps"] == 500  # no state; 72 frames: the floor
    assert f"image pooled {pool}x to {96 // pool} px" in stage.notes[0]


@pytest.mark.parametrize(
    ("env", "small", "median"),
    [("nav", 11.0, 13.0), ("driving", 6.0, 30.0)],  # nav: a 13 px robot; driving: an egocentric view
)
def test_surveys_like_nav_and_driving_choose_their_recipes_encoder_and_pooling(env, small, median) -> None:
    from idbf_lr.recipes import ARCHITECTURE, dataset_recipe

    stage = dataset_recipe("latent_world_model", own_spec(64, state_dim=None), own_survey(small, median, 64))
    shipped = {"encoder_type": "conv", **ARCHITECTURE[env]}
    for name in ("encoder_type", "conv_channels", "decoder_channels", "image_downsample", "ensemble_size"):
        assert stage.policy[name] == shipped[name], name


def test_without_a_survey_or_motion_the_image_is_pooled_to_48_px_for_a_conv_encoder() -> None:
    from idbf_lr.recipes import dataset_recipe

    for survey in (None, own_survey(None, None)):
        stage = dataset_recipe("latent_world_model", own_spec(state_dim=None), survey)
        assert stage.policy["image_downsample"] == 2 and stage.policy["encoder_type"] == "conv"
    assert stage.notes[0].startswith("nothing seen to move: image pooled 2x to 48 px, conv encoder")


def test_a_camera_the_networks_cannot_take_is_refused() -> None:
    from idbf_lr.recipes import dataset_recipe

    with pytest.raises(ValueError, match="100 x 100: H and W must be multiples of 8"):
        dataset_recipe("idbf", own_spec(100), own_survey(3.0, 3.0, 100))


def test_steps_scale_with_the_frames_within_bounds() -> None:
    from idbf_lr.recipes import dataset_steps

    assert [dataset_steps("wm_1", n)[0] for n in (72, 24000, 10**6)] == [500, 2300, 2500]
    assert [dataset_steps("wm_2", n)[0] for n in (72, 24000, 10**6)] == [300, 1500, 1500]


def test_a_dataset_of_your_own_trains_nav_s_chain_of_stages() -> None:
    from lerobot.configs.policies import PreTrainedConfig

    import idbf_lr.policies  # noqa: F401  (registers the types)
    from idbf_lr.policies.idbf.configuration_idbf import WORLD_MODEL_ARCHITECTURE_FIELDS
    from idbf_lr.recipes import DATASET_STAGES, dataset_recipe, dataset_stage

    spec, survey = own_spec(), own_survey(3.4, 3.6)
    built = {name: dataset_recipe(kind, spec, survey, name) for name, kind in DATASET_STAGES.items()}
    assert not built["wm_1"].fine_tunes and built["wm_2"].fine_tunes and built["wm_2"].init_from == "wm_1"
    assert built["wm_2"].policy == {"T_pred": 4, "N_dyn": 2} and built["wm_2"].trainer["batch_size"] == 16
    idbf = built["idbf"]
    assert (idbf.init_from, idbf.bc_density_from, idbf.fine_tunes) == ("wm_2", "bc", False)
    shared = [n for n in WORLD_MODEL_ARCHITECTURE_FIELDS if n in built["wm_1"].policy]
    assert shared and all(idbf.policy[n] == built["wm_1"].policy[n] for n in shared)
    for stage in built.values():  # every field is a config field and the config class takes its value
        if not stage.fine_tunes:
            PreTrainedConfig.get_choice_class(stage.policy_type)(**stage.policy)
    assert dataset_stage("latent_world_model") == "wm_1" and dataset_stage("idbf") == "idbf"
    with pytest.raises(ValueError, match=r"no stage 'wm_2' of idbf on a dataset of your own: choose one of"):
        dataset_stage("idbf", "wm_2")


def test_an_env_without_shipped_recipes_points_to_the_data_adaptive_one():
    from idbf_lr.recipes import recipe

    with pytest.raises(ValueError, match="push has no shipped recipe: train on its dataset without --env"):
        recipe("latent_world_model", "push")


def test_a_dataset_in_pixels_gets_a_world_model_that_sees_normalised_actions_and_states() -> None:
    """Actions in pixels ([0, 96]) and a state in pixels: the world model's and the barrier's configs carry the
    box's centre and half-widths and the state's mean and std, so their networks see unit-sized inputs."""
    import dataclasses

    from idbf_lr.recipes import dataset_recipe

    spec = dataclasses.replace(
        own_spec(),
        action_low=(0.0, 10.0),
        action_high=(96.0, 50.0),
        state_mean=(40.0, 30.0),
        state_std=(12.0, 0.0),
    )
    for policy_type, stage in (("latent_world_model", "wm_1"), ("idbf", "idbf")):
        policy = dataset_recipe(policy_type, spec, None, stage).policy
        assert policy["action_offset"] == (48.0, 30.0) and policy["action_scale"] == (48.0, 20.0)
        # a constant entry's spread is floored at 1e-3 of its magnitude, not divided by ~0
        assert policy["state_offset"] == (40.0, 30.0) and policy["state_scale"] == pytest.approx((12.0, 0.03))
    without_state = dataset_recipe(
        "latent_world_model", dataclasses.replace(spec, state_key=None, state_dim=0)
    )
    assert "state_scale" not in without_state.policy and without_state.policy["action_scale"] == (48.0, 20.0)
