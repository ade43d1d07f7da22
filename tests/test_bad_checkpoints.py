"""A checkpoint that does not fit is one line with exit status 2, never a traceback or a silent run."""

from __future__ import annotations

import shutil

import pytest

from idbf_lr import IDBFPolicy
from idbf_lr.cli import main
from idbf_lr.eval.checkpoints import env_feature_mismatch, load_for_env
from tests.test_golden_outputs import REPO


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
