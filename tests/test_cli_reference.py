"""docs/cli.md is what ``idbf-lr <command> --help`` prints, for every command."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from idbf_lr.cli.reference import PAGE, WIDTH, command_helps, reference_page


def test_the_cli_reference_page_is_the_parsers_help():
    assert PAGE.read_text(encoding="utf-8") == reference_page(), (
        "docs/cli.md drifted from the parser: run `python -m idbf_lr.cli.reference` and commit docs/cli.md"
    )


@pytest.mark.parametrize("command", list(command_helps()))
def test_each_commands_help_as_a_user_runs_it_is_on_the_page(command):
    argv = [sys.executable, "-m", "idbf_lr.cli", *command.split(), "--help"]
    env = {**os.environ, "COLUMNS": str(WIDTH)}
    printed = subprocess.run(argv, capture_output=True, text=True, env=env, check=True).stdout
    assert printed.rstrip() in PAGE.read_text(encoding="utf-8")
    assert printed.startswith(f"usage: idbf-lr {command}".strip())
