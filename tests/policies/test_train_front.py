"""`idbf-lr train`: the lerobot-train flags it assembles from a recipe stage, its one-line errors, and what a
stage starts from (--init-from, --bc-density)."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from idbf_lr.recipes import STAGES, TRAINER_KEYS, recipe
from idbf_lr.train import lerobot_train_argv
from tests.policies.conftest import offline_env


def test_argv_names_the_policy_type_the_dataset_and_the_per_env_defaults_with_user_flags_last(
    random_nav_dataset, tmp_path
) -> None:
    argv = lerobot_train_argv(
        "nav",
        "latent_world_model",
        "local/tiny_nav",
        random_nav_dataset.root,
        tmp_path / "out",
        ["--steps=7"],
    )
    assert argv[0] == "--policy.type=latent_world_model"
    # No plugin flag: LeRobot's register_third_party_plugins() imports the lerobot_policy_idbf distribution.
    assert not any("discover_packages_path" in flag for flag in argv)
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


def test_an_unknown_stage_lists_the_policy_types_stages(random_nav_dataset, tmp_path) -> None:
    with pytest.raises(ValueError, match=r"no stage 'wm_1' of idbf on nav: choose one of \['idbf', "):
        lerobot_train_argv("nav", "idbf", "local/x", random_nav_dataset.root, tmp_path, stage="wm_1")
    with pytest.raises(
        ValueError, match=r"of latent_world_model on a dataset of your own: choose one of \['wm_1', "
    ):
        lerobot_train_argv(
            None, "latent_world_model", "local/x", random_nav_dataset.root, tmp_path, stage="w"
        )


def checkpoint(folder, policy_type: str):
    folder.mkdir()
    (folder / "config.json").write_text(json.dumps({"type": policy_type}))
    return folder


def test_a_stage_that_continues_another_needs_its_checkpoint(random_driving_dataset, tmp_path) -> None:
    root = random_driving_dataset.root
    with pytest.raises(
        ValueError, match="stage wm_2 continues the driving recipe's stage wm_1: pass --init-from"
    ):
        lerobot_train_argv("driving", "latent_world_model", "local/x", root, tmp_path, stage="wm_2")
    ckpt = checkpoint(tmp_path / "wm_2", "latent_world_model")
    argv = lerobot_train_argv(
        "driving", "latent_world_model", "local/x", root, tmp_path / "o", stage="wm_long", init_from=ckpt
    )
    assert argv[0] == f"--policy.path={ckpt}"
    assert "--policy.warmup_frames=80" in argv and "--steps=400" in argv and "--batch_size=16" in argv
    # only what the stage changes: the checkpoint keeps its architecture
    assert not any(a.startswith(("--policy.latent_dim", "--policy.T_pred", "--policy.type")) for a in argv)


def test_a_dataset_of_your_own_fine_tunes_its_world_model_in_a_second_stage(
    random_nav_dataset, tmp_path
) -> None:
    root, repo = random_nav_dataset.root, random_nav_dataset.repo_id
    with pytest.raises(ValueError, match="stage wm_2 continues your dataset's stage wm_1: pass --init-from"):
        lerobot_train_argv(None, "latent_world_model", repo, root, tmp_path, stage="wm_2")
    ckpt = checkpoint(tmp_path / "wm_1", "latent_world_model")
    argv = lerobot_train_argv(
        None, "latent_world_model", repo, root, tmp_path / "o", stage="wm_2", init_from=ckpt
    )
    assert argv[0] == f"--policy.path={ckpt}" and "--batch_size=16" in argv
    assert "--policy.T_pred=4" in argv and "--policy.N_dyn=2" in argv
    assert not any(a.startswith(("--policy.latent_dim", "--policy.encoder_type")) for a in argv)
    idbf = lerobot_train_argv(None, "idbf", repo, root, tmp_path / "o", init_from=ckpt)
    assert idbf[:2] == ["--policy.type=idbf", f"--policy.world_model_path={ckpt}"]
    with pytest.raises(ValueError, match=r"the recipe's: stage wm_2"):
        lerobot_train_argv(None, "idbf", repo, root, tmp_path / "o")


def test_an_idbf_stage_trains_b_on_the_world_model_and_density_it_is_given(
    random_driving_dataset, tmp_path
) -> None:
    world_model = checkpoint(tmp_path / "wm_long", "latent_world_model")
    bc = checkpoint(tmp_path / "bc_rest", "bc_density")
    argv = lerobot_train_argv(
        "driving",
        "idbf",
        "local/x",
        random_driving_dataset.root,
        tmp_path / "o",
        init_from=world_model,
        bc_density=bc,
    )
    assert argv[:2] == ["--policy.type=idbf", f"--policy.world_model_path={world_model}"]
    assert f"--policy.bc_density_path={bc}" in argv
    assert all(flag in argv for flag in recipe("idbf", "driving").policy_flags())
    with pytest.raises(ValueError, match="policy type mismatch"):
        lerobot_train_argv(
            "driving",
            "idbf",
            "local/x",
            random_driving_dataset.root,
            tmp_path,
            init_from=world_model,
            bc_density=world_model,
        )
    with pytest.raises(ValueError, match="only for --policy idbf"):
        lerobot_train_argv(
            "driving", "bc_density", "local/x", random_driving_dataset.root, tmp_path, bc_density=bc
        )
    # a barrier fine-tune continues an idbf, not a world model
    with pytest.raises(ValueError, match="policy type mismatch"):
        lerobot_train_argv(
            "nav",
            "idbf",
            "local/x",
            random_driving_dataset.root,
            tmp_path,
            stage="idbf_ratio",
            init_from=world_model,
        )


def test_the_default_repo_id_is_the_one_the_dataset_records_else_its_folders_name(tmp_path) -> None:
    import json

    from idbf_lr.data.collect import COLLECTION_FILE, dataset_repo_id

    root = tmp_path / "my_robot"
    assert dataset_repo_id(root) == "local/my_robot"  # nothing recorded (or no dataset yet)
    (root / "meta").mkdir(parents=True)
    (root / "meta" / COLLECTION_FILE).write_text(json.dumps({"env": "nav", "repo_id": "me/idbf_nav"}))
    assert dataset_repo_id(root) == "me/idbf_nav"  # what idbf-lr collect recorded
    (root / "meta" / "info.json").write_text(json.dumps({"repo_id": "someone/robot"}))
    assert dataset_repo_id(root) == "someone/robot"  # LeRobot's own metadata first


def test_a_dataset_from_another_collection_is_named(tmp_path, caplog) -> None:
    from dataclasses import asdict

    from idbf_lr.data.collect import COLLECTION_FILE, CollectionConfig

    root = tmp_path / "data"
    (root / "meta").mkdir(parents=True)
    (root / "meta" / "info.json").write_text(json.dumps({"total_episodes": 1}))
    for demonstrator, warned in (({}, True), ({"rest_start_fraction": 0.5}, False)):
        collection = CollectionConfig("driving", 4, 10, demonstrator=demonstrator)
        (root / "meta" / COLLECTION_FILE).write_text(json.dumps(asdict(collection)))
        caplog.clear()
        lerobot_train_argv("driving", "latent_world_model", "local/x", root, tmp_path / "o", stage="wm_1")
        assert ("expects local/idbf_driving_rest" in caplog.text) is warned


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
        sys.executable, "-m", "idbf_lr.cli", "train", "--env", "nav", "--policy.type", "latent_world_model",
        "--root", str(random_nav_dataset.root), "--repo-id", random_nav_dataset.repo_id, "--output-dir", str(out),
        "--init-from", str(source), "--no-check", "--",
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
    with pytest.raises(
        ValueError, match=r"pass --init-from <trained world model> \(the recipe's: stage wm_2\)"
    ):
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


@pytest.mark.parametrize(
    "stage", [r for env in STAGES.values() for r in env.values()], ids=lambda r: f"{r.env}-{r.stage}"
)
def test_every_recipe_field_names_a_config_field(stage) -> None:
    import dataclasses

    from lerobot.configs.policies import PreTrainedConfig

    import idbf_lr.policies  # noqa: F401  (registers the types)

    fields = {f.name for f in dataclasses.fields(PreTrainedConfig.get_choice_class(stage.policy_type))}
    assert stage.policy and not [name for name in stage.policy if name not in fields]
    assert set(stage.trainer) <= set(TRAINER_KEYS) and "steps" in stage.trainer
    # and the config class accepts every value the recipe gives it
    PreTrainedConfig.get_choice_class(stage.policy_type)(**stage.policy)


def test_the_cli_prints_the_lerobot_train_command_of_the_stage_it_is_told(
    random_driving_dataset, tmp_path, capsys
) -> None:
    from idbf_lr.cli import main

    ckpt = checkpoint(tmp_path / "wm_2", "latent_world_model")
    root = str(random_driving_dataset.root)
    main(["train", "--env", "driving", "--policy.type", "latent_world_model", "--stage", "wm_long", "--root", root,
          "--init-from", str(ckpt), "--print-only"])  # fmt: skip
    command = capsys.readouterr().out.split()
    assert command[:2] == ["lerobot-train", f"--policy.path={ckpt}"]
    # the root records no repo id: its folder's name
    assert "--dataset.repo_id=local/tiny_driving" in command
    assert "--policy.warmup_frames=80" in command
    assert "--output_dir=outputs/train/driving_wm_long" in command
