"""`idbf-lr train`: the lerobot-train flags it assembles, its one-line errors, and fine-tuning (--init-from)."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from idbf_lr.recipes import recipe
from idbf_lr.train import lerobot_train_argv
from tests.policies.conftest import offline_env


def test_argv_carries_the_plugin_the_dataset_and_the_per_env_defaults(random_nav_dataset, tmp_path) -> None:
    argv = lerobot_train_argv(
        "nav",
        "latent_world_model",
        "local/tiny_nav",
        random_nav_dataset.root,
        tmp_path / "out",
        ["--steps=7"],
    )
    assert (
        argv[0] == "--policy.type=latent_world_model"
    )  # no plugin flag: LeRobot discovers lerobot_policy_idbf
    assert f"--dataset.root={random_nav_dataset.root}" in argv
    assert all(flag in argv for flag in recipe("latent_world_model", "nav").flags())
    assert argv[-1] == "--steps=7"  # user flags come last, so they win


@pytest.mark.parametrize(
    ("env", "policy", "match"),
    [("mars", "idbf", "unknown env 'mars'"), ("nav", "diffusion", "unknown policy type 'diffusion'")],
)
def test_unknown_env_or_policy_is_named(env, policy, match, random_nav_dataset, tmp_path) -> None:
    with pytest.raises(ValueError, match=match):
        lerobot_train_argv(env, policy, "local/x", random_nav_dataset.root, tmp_path)


def test_a_folder_that_is_not_a_dataset_is_refused(tmp_path) -> None:
    with pytest.raises(ValueError, match="is not a LeRobotDataset"):
        lerobot_train_argv("nav", "idbf", "local/x", tmp_path, tmp_path / "out")


def test_init_from_keeps_the_checkpoint_config_and_checks_its_type(random_nav_dataset, tmp_path) -> None:
    ckpt = tmp_path / "ckpt"
    ckpt.mkdir()
    (ckpt / "config.json").write_text(json.dumps({"type": "bc_density"}))
    argv = lerobot_train_argv(
        "nav", "bc_density", "local/x", random_nav_dataset.root, tmp_path / "o", init_from=ckpt
    )
    assert argv[0] == f"--policy.path={ckpt}"
    assert not any(
        a.startswith(("--policy.type", "--policy.discover", "--policy.num_components")) for a in argv
    )
    assert "--batch_size=256" in argv  # non-policy defaults still apply
    with pytest.raises(ValueError, match="policy type mismatch"):
        lerobot_train_argv("nav", "idbf", "local/x", random_nav_dataset.root, tmp_path / "o", init_from=ckpt)
    with pytest.raises(ValueError, match="not a checkpoint folder"):
        lerobot_train_argv(
            "nav", "idbf", "local/x", random_nav_dataset.root, tmp_path / "o", init_from=tmp_path
        )


def test_fine_tuning_a_world_model_with_a_longer_horizon(trained_runs, random_nav_dataset, tmp_path) -> None:
    source = trained_runs["latent_world_model"].checkpoint(2)
    out = tmp_path / "finetune"
    cmd = [
        sys.executable, "-m", "idbf_lr.cli", "train", "--env", "nav", "--policy", "latent_world_model",
        "--root", str(random_nav_dataset.root), "--repo-id", random_nav_dataset.repo_id, "--output-dir", str(out),
        "--init-from", str(source), "--",
        "--policy.T_pred=3", "--policy.N_dyn=1", "--policy.device=cpu", "--steps=1", "--save_freq=1",
        "--batch_size=2", "--num_workers=0",
    ]  # fmt: skip
    result = subprocess.run(cmd, capture_output=True, text=True, env=offline_env(), timeout=300)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    saved = json.loads((out / "checkpoints" / "000001" / "pretrained_model" / "config.json").read_text())
    original = json.loads((source / "config.json").read_text())
    assert (saved["T_pred"], saved["N_dyn"]) == (3, 1)
    # The checkpoint's architecture is kept, not the nav defaults (spatial_softmax encoder).
    assert saved["encoder_type"] == original["encoder_type"] == "conv"


def test_idbf_on_a_frozen_world_model_needs_one(random_nav_dataset, tmp_path) -> None:
    with pytest.raises(ValueError, match="pass --policy.world_model_path"):
        lerobot_train_argv("nav", "idbf", "local/x", random_nav_dataset.root, tmp_path / "o")
    joint = lerobot_train_argv(
        "nav",
        "idbf",
        "local/x",
        random_nav_dataset.root,
        tmp_path / "o",
        ["--policy.freeze_world_model=false"],
    )
    assert joint[-1] == "--policy.freeze_world_model=false"
    frozen = lerobot_train_argv(
        "nav", "idbf", "local/x", random_nav_dataset.root, tmp_path / "o", ["--policy.world_model_path=/wm"]
    )
    assert "--policy.freeze_world_model=true" in frozen


@pytest.mark.parametrize("policy", ["bc_density", "latent_world_model", "idbf"])
@pytest.mark.parametrize("env", ["nav", "driving"])
def test_every_recipe_field_names_a_config_field(policy, env) -> None:
    import dataclasses

    from lerobot.configs.policies import PreTrainedConfig

    import idbf_lr.policies  # noqa: F401  (registers the types)

    fields = {f.name for f in dataclasses.fields(PreTrainedConfig.get_choice_class(policy))}
    shipped = recipe(policy, env)
    assert shipped.policy and not [name for name in shipped.policy if name not in fields]
    assert set(shipped.trainer) <= {"steps", "batch_size"}
    # and the config class accepts every value the recipe gives it
    PreTrainedConfig.get_choice_class(policy)(**shipped.policy)
