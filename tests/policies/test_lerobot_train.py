"""`lerobot-train` trains, checkpoints and resumes both plugin policies offline; loads fail clearly."""

from __future__ import annotations

import json

import pytest
import torch
from lerobot.configs.policies import PreTrainedConfig
from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata
from lerobot.policies.factory import make_policy, make_pre_post_processors

from idbf_lr.policies.bc_density.modeling_bc_density import BCDensityPolicy
from idbf_lr.policies.latent_world_model.modeling_latent_world_model import LatentWorldModelPolicy

CLASSES = {"latent_world_model": LatentWorldModelPolicy, "bc_density": BCDensityPolicy}


def test_lerobot_train_writes_a_loadable_checkpoint_for_each_type(trained_runs) -> None:
    for name, run in trained_runs.items():
        ckpt = run.checkpoint(2)
        assert json.loads((ckpt / "config.json").read_text())["type"] == name
        assert (ckpt / "model.safetensors").is_file() and (ckpt / "policy_preprocessor.json").is_file()
        assert "step:2 " in run.train_log and "Checkpoint policy after step 2" in run.train_log
        policy = CLASSES[name].from_pretrained(ckpt)
        assert policy.config.type == name
        pre, post = make_pre_post_processors(policy.config, pretrained_path=str(ckpt))
        assert pre.name == "policy_preprocessor" and post.name == "policy_postprocessor"
    wm = LatentWorldModelPolicy.from_pretrained(trained_runs["latent_world_model"].checkpoint(2))
    assert wm.config.dt == pytest.approx(0.02)  # filled in from the dataset's fps and saved
    assert wm.config.ensemble_size == 2 and wm.config.sequence_length == 5


def test_lerobot_train_resumes_each_type_from_its_checkpoint(trained_runs) -> None:
    for name, run in trained_runs.items():
        state = run.output_dir / "checkpoints" / "000004" / "training_state" / "training_step.json"
        assert json.loads(state.read_text())["step"] == 4, name
        assert "step:3 " in run.resume_log and "step:1 " not in run.resume_log, name  # continued
        before = CLASSES[name].from_pretrained(run.checkpoint(2)).state_dict()
        after = CLASSES[name].from_pretrained(run.checkpoint(4)).state_dict()
        assert any(not torch.equal(before[k], after[k]) for k in before), name  # it kept training


@pytest.mark.parametrize(
    ("cls", "other"), [(LatentWorldModelPolicy, "bc_density"), (BCDensityPolicy, "latent_world_model")]
)
def test_loading_a_checkpoint_of_the_other_type_fails_with_one_line_error(
    trained_runs, cls, other: str
) -> None:
    with pytest.raises(ValueError, match=f"is a '{other}' policy, not '{cls.name}'") as info:
        cls.from_pretrained(trained_runs[other].checkpoint(2))
    assert "\n" not in str(info.value)


@pytest.mark.parametrize(
    ("name", "match"),
    [
        ("bc_density", r"'observation.state' is \(4,\) in the dataset but \(2,\) in the policy"),
        ("latent_world_model", r"does not match the dataset's fps 20"),
    ],
)
def test_a_checkpoint_on_a_mismatched_dataset_fails_with_one_line_error(
    trained_runs, random_driving_dataset, name: str, match: str
) -> None:
    ckpt = trained_runs[name].checkpoint(2)
    cfg = PreTrainedConfig.from_pretrained(ckpt)
    cfg.pretrained_path = ckpt
    meta = LeRobotDatasetMetadata(random_driving_dataset.repo_id, root=random_driving_dataset.root)
    with pytest.raises(ValueError, match=match) as info:
        make_policy(cfg, ds_meta=meta)
    assert "\n" not in str(info.value)


def test_weights_that_do_not_fit_the_config_fail_with_one_line_error(trained_runs) -> None:
    ckpt = trained_runs["bc_density"].checkpoint(2)
    cfg = PreTrainedConfig.from_pretrained(ckpt)
    cfg.num_components = 7
    with pytest.raises(ValueError, match="tensors differ in shape") as info:
        BCDensityPolicy.from_pretrained(ckpt, config=cfg)
    assert "\n" not in str(info.value)
    policy = BCDensityPolicy.from_pretrained(ckpt)
    assert torch.isfinite(policy.select_action({"observation.state": torch.zeros(1, 2)})).all()
