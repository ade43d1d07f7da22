"""The `idbf-lr` command itself: light to start, honest help, one-line errors."""

from __future__ import annotations

import subprocess
import sys

import pytest

from idbf_lr import __version__
from idbf_lr.cli import build_parser, main


def test_the_cli_starts_without_torch_or_lerobot():
    code = "import sys, idbf_lr.cli; print(sorted(m for m in ('torch', 'lerobot') if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"  # so `idbf-lr --help` takes a fraction of a second, not seconds


def test_python_dash_m_runs_the_same_command():
    out = subprocess.run(
        [sys.executable, "-m", "idbf_lr.cli", "--version"], capture_output=True, text=True, check=True
    ).stdout
    assert out.strip() == f"idbf-lr {__version__}"  # what `idbf-lr bench cli` and the train tests call


def test_version_and_defaults_in_help(capsys):
    with pytest.raises(SystemExit):
        main(["--version"])
    assert capsys.readouterr().out.strip() == f"idbf-lr {__version__}"
    demo = build_parser()._subparsers._group_actions[0].choices["demo"].format_help()
    assert "episodes per method (default: 4)" in demo and "(default: 0)" in demo
    push = build_parser()._subparsers._group_actions[0].choices["push"].format_help()
    assert "hub dataset repo" in push and "(default: None)" not in push


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["demo", "--episodes", "0"], "must be a positive integer, got 0"),
        (["eval-model", "--policy", "policies/nav/idbf", "--root", "/no/such/dataset"], "no LeRobot dataset"),
        (["info", "--root", "/no/such/dataset"], "is not a LeRobotDataset"),
        (
            ["eval-barrier", "--policy", "policies/nav/idbf", "--root", "/no/such/dataset"],
            "no LeRobot dataset",
        ),
        (
            ["train", "--env", "nav", "--policy", "idbf", "--root", "/no/such/dataset"],
            "is not a LeRobotDataset",
        ),
        (["bench", "train", "--envs", "nav"], "bench train needs --root"),
        (["viz", "--episodes", "0"], "must be a positive integer"),
    ],
)
def test_bad_input_is_one_line(argv, message, capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(argv)
    assert exit_info.value.code == 2
    err = [line for line in capsys.readouterr().err.strip().splitlines() if "pybullet build time" not in line]
    assert message in err[-1] and err[-1].startswith("idbf-lr")


def test_every_flag_of_every_command_has_help_text():
    parser = build_parser()
    commands = parser._subparsers._group_actions[0].choices
    missing = [
        f"{name} {action.dest}"
        for name, command in commands.items()
        for action in command._actions
        if action.dest != "help" and not action.help
    ]
    assert not missing, missing
    assert {"wrap", "push-policy", "train", "eval", "eval-model"} <= set(commands)
