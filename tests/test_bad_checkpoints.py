"""A checkpoint that does not fit is one line with exit status 2, never a traceback or a silent run."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from idbf_lr import IDBFPolicy
from idbf_lr.cli import main
from idbf_lr.eval.checkpoints import env_feature_mismatch, load_for_env
from idbf_lr.policies.loading import REMOVED_FIELDS, read_config
from tests.test_golden_outputs import REPO

REMOVED = [(kind, name, old) for kind, fields in REMOVED_FIELDS.items() for name, old in fields.items()]


def last_error_line(capsys) -> str:
    lines = [
        line for line in capsys.readouterr().err.strip().splitlines() if "pybullet build time" not in line
    ]
    return lines[-1]


@pytest.fixture(scope="module")
def corrupt_idbf(tmp_path_factory):
    folder = tmp_path_factory.mktemp("corrupt") / "idbf"
    shutil.copytree(REPO / "policies" / "nav" / "idbf", folder)
    weights = folder / "model.safetensors"
    weights.write_bytes(weights.read_bytes()[:1000])  # a download cut short
    return folder


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (
            ["eval", "--env", "nav", "--idbf", "policies/driving/idbf", "--methods", "idbf"],
            "another env than nav",
        ),
        (
            ["eval", "--env", "driving", "--idbf", "policies/nav/idbf", "--methods", "idbf"],
            "observation.state (2,)",
        ),
        (["eval", "--env", "nav", "--methods", "idbf"], "pass --idbf"),
        (["eval", "--env", "nav", "--methods", "bc"], "pass --bc-density"),
        (
            ["eval", "--env", "nav", "--idbf", "policies/nav/missing", "--methods", "idbf"],
            "no idbf checkpoint at",
        ),
    ],
)
def test_eval_refuses_a_checkpoint_that_does_not_fit(argv, message, capsys, monkeypatch):
    monkeypatch.chdir(REPO)
    with pytest.raises(SystemExit) as exit_info:
        main([*argv, "--episodes", "1"])
    line = last_error_line(capsys)
    assert exit_info.value.code == 2 and line.startswith("idbf-lr: error:") and message in line, line


def test_a_corrupt_weights_file_is_one_line(corrupt_idbf, capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["eval", "--env", "nav", "--idbf", str(corrupt_idbf), "--methods", "idbf", "--episodes", "1"])
    line = last_error_line(capsys)
    assert exit_info.value.code == 2 and "is not a readable safetensors file" in line, line


def test_from_pretrained_of_a_missing_folder_names_it(tmp_path):
    with pytest.raises(FileNotFoundError, match="no idbf checkpoint at .*missing"):
        IDBFPolicy.from_pretrained(tmp_path / "missing")


def test_env_feature_mismatch_names_the_feature_and_both_shapes():
    nav = load_for_env(REPO / "policies" / "nav" / "idbf", "idbf", "nav", processors=False).policy
    assert env_feature_mismatch(nav.config, "nav") is None
    assert (
        env_feature_mismatch(nav.config, "driving")
        == "observation.state (2,) in the checkpoint vs (4,) in env driving"
    )


def older_config(tmp_path: Path, kind: str, **fields) -> Path:
    """A checkpoint folder whose config.json is a current one of ``kind`` plus ``fields`` (what a config
    saved before those fields were removed holds)."""
    folder = tmp_path / kind
    folder.mkdir()
    if kind == "latent_world_model":
        from tests.policies.test_latent_world_model import tiny_config

        tiny_config()._save_pretrained(folder)
    else:
        shutil.copy(REPO / "policies" / "nav" / kind / "config.json", folder)
    raw = json.loads((folder / "config.json").read_text())
    (folder / "config.json").write_text(json.dumps(raw | fields, indent=4))
    return folder


@pytest.mark.parametrize(("kind", "name", "old"), REMOVED, ids=[f"{k}-{n}" for k, n, _ in REMOVED])
def test_a_removed_config_field_loads_at_its_old_default_and_is_one_line_otherwise(kind, name, old, tmp_path):
    folder = older_config(tmp_path, kind, **{name: old})
    config = read_config(folder, cli_overrides=["--device=cpu"])
    assert config.type == kind and not hasattr(config, name)
    other = not old if isinstance(old, bool) else old + "_variant" if isinstance(old, str) else old + 1
    raw = json.loads((folder / "config.json").read_text())
    (folder / "config.json").write_text(json.dumps(raw | {name: other}))
    with pytest.raises(ValueError, match=f"`{name}` = .*variant was removed") as info:
        read_config(folder)
    assert "\n" not in str(info.value)


def test_every_loader_reads_an_older_config_as_the_current_one(tmp_path):
    """The nav idbf's and BC density's config.json as saved before the removed fields went (each at its old
    default): ``load_policy`` and ``from_pretrained`` give the shipped configs and the shipped barrier."""
    import torch

    from idbf_lr.policies.loading import load_policy

    folder = tmp_path / "idbf"
    shutil.copytree(REPO / "policies" / "nav" / "idbf", folder)
    raw = json.loads((folder / "config.json").read_text())
    (folder / "config.json").write_text(json.dumps(raw | REMOVED_FIELDS["idbf"], indent=4))
    shipped = load_policy(REPO / "policies" / "nav" / "idbf", "idbf").policy
    x = torch.randn(4, shipped.latent_dim)
    for older in (load_policy(folder, "idbf").policy, IDBFPolicy.from_pretrained(folder)):
        assert older.config == shipped.config
        torch.testing.assert_close(older.barrier(x), shipped.barrier(x), rtol=0, atol=0)
    from idbf_lr.policies.bc_density.modeling_bc_density import BCDensityPolicy

    folder = tmp_path / "bc_density"
    shutil.copytree(REPO / "policies" / "nav" / "bc_density", folder)
    raw = json.loads((folder / "config.json").read_text())
    (folder / "config.json").write_text(json.dumps(raw | REMOVED_FIELDS["bc_density"], indent=4))
    shipped = load_policy(REPO / "policies" / "nav" / "bc_density", "bc_density").policy
    for older in (load_policy(folder, "bc_density").policy, BCDensityPolicy.from_pretrained(folder)):
        assert older.config == shipped.config


def test_eval_of_a_checkpoint_that_used_a_removed_variant_is_one_line(tmp_path, capsys):
    folder = tmp_path / "idbf"
    shutil.copytree(REPO / "policies" / "nav" / "idbf", folder)
    raw = json.loads((folder / "config.json").read_text())
    (folder / "config.json").write_text(json.dumps(raw | {"contrastive_target": "graded"}, indent=4))
    with pytest.raises(SystemExit) as exit_info:
        main(["eval", "--env", "nav", "--idbf", str(folder), "--methods", "idbf", "--episodes", "1"])
    line = last_error_line(capsys)
    assert exit_info.value.code == 2 and "`contrastive_target` = 'graded'" in line, line
