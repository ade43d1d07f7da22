"""Every command block a user reads is run by a test, or says why not; the quick starts run as printed.

The pages a user follows (README.md, CONTRIBUTING.md, the docs pages, the model cards) mark each ``bash`` or
``python`` block on the line before it: ``<!-- tested: TARGET -->``, where TARGET is a test of this repository
(``tests/<file>.py::<test>``) that runs the block as printed, or ``.ci/run`` (the block is CI's own install
and test commands), or ``<!-- illustrative: why -->`` (hours of training, a hub login, a viewer). The
measurement records (docs/RESULTS.md, docs/BENCHMARKS.md, the journal) are exempt. Every ``idbf-lr``
command in a block, illustrative ones included, must parse with the current CLI, and every ``lerobot-record``
must pass ``--play_sounds=false`` (LeRobot 0.4.4 stops without speech-dispatcher otherwise).

The tests below run the blocks that name them, in page order, in one temporary folder holding a link to the
shipped ``policies/``: shell blocks with ``bash -e`` (``rerun FILE``, which opens a viewer, checks that FILE
exists), python blocks in one namespace per page.
"""

from __future__ import annotations

import ast
import contextlib
import io
import os
import re
import shlex
import subprocess
import warnings
from dataclasses import dataclass
from pathlib import Path

import pytest

from idbf_lr.cli import parse_args
from idbf_lr.cli.options import DeprecatedFlag

REPO = Path(__file__).resolve().parents[1]
EXEMPT = {"RESULTS.md", "BENCHMARKS.md", "cli.md"}  # measurement records; cli.md holds --help text only
PAGES = [
    REPO / "README.md",
    REPO / "CONTRIBUTING.md",
    *sorted(p for p in (REPO / "docs").glob("*.md") if p.name not in EXEMPT),
    *sorted((REPO / "policies").glob("*/*/README.md")),
]
SHELL, PYTHON = {"bash", "sh", "shell", "console"}, {"python", "py"}
MARKER = re.compile(r"^<!--\s*(tested|illustrative):\s*(.+?)\s*-->$")
FENCE = re.compile(r"^\s*```(\w*)")


@dataclass(frozen=True)
class Block:
    """One fenced code block of a page: its language, text, and the marker on the line before it."""

    page: Path
    line: int
    lang: str
    text: str
    marker: tuple[str, str] | None  # ("tested", target) or ("illustrative", why)

    @property
    def where(self) -> str:
        return f"{self.page.relative_to(REPO) if self.page.is_relative_to(REPO) else self.page}:{self.line}"


def code_blocks(page: Path) -> list[Block]:
    """Every fenced code block of ``page``, with its marker (the last non-blank line before the fence)."""
    lines = page.read_text(encoding="utf-8").splitlines()
    blocks, i = [], 0
    while i < len(lines):
        match = FENCE.match(lines[i])
        if not match:
            i += 1
            continue
        end = next(j for j in range(i + 1, len(lines)) if lines[j].strip().startswith("```"))
        before = next((lines[j].strip() for j in range(i - 1, -1, -1) if lines[j].strip()), "")
        marker = MARKER.match(before)
        blocks.append(
            Block(
                page,
                i + 1,
                match.group(1),
                "\n".join(lines[i + 1 : end]),
                marker.groups() if marker else None,
            )
        )
        i = end + 1
    return blocks


def command_blocks(pages: list[Path] = PAGES) -> list[Block]:
    return [b for page in pages for b in code_blocks(page) if b.lang in SHELL | PYTHON]


def shell_commands(text: str) -> list[list[str]]:
    """The commands of a shell block as argument lists: continuation lines joined, comments dropped,
    ``&&`` / ``;`` / ``|`` split, leading ``NAME=value`` assignments dropped."""
    commands = []
    for line in text.replace("\\\n", " ").splitlines():
        tokens, current = shlex.split(line, comments=True), []
        for token in [*tokens, ";"]:
            if token in ("&&", ";", "|", "||"):
                while current and re.match(r"^[A-Za-z_]\w*=", current[0]):
                    current.pop(0)
                if current:
                    commands.append(current)
                current = []
            else:
                current.append(token)
    return commands


def idbf_lr_argv(command: list[str]) -> list[str] | None:
    """The arguments an ``idbf-lr`` command (or ``... -m idbf_lr.cli ...``) passes to the CLI, else None."""
    if command[0] == "idbf-lr":
        return command[1:]
    if "idbf_lr.cli" in command:
        return command[command.index("idbf_lr.cli") + 1 :]
    return None


def marker_target_problem(target: str) -> str | None:
    """Why ``target`` (a ``tested:`` marker's) names no test, or None when it does."""
    file_part, _, name = target.partition("::")
    path = REPO / file_part
    if not path.is_file():
        return f"no file {file_part}"
    if not name:
        return None if file_part == ".ci/run" else f"{target}: name a test (tests/<file>.py::<test>)"
    tree = ast.parse(path.read_text())
    if not any(isinstance(n, ast.FunctionDef) and n.name == name for n in tree.body):
        return f"{file_part} has no test {name}"
    return None


def marker_problems(blocks: list[Block]) -> list[str]:
    problems = []
    ci_run = {tuple(c) for c in shell_commands((REPO / ".ci" / "run").read_text())}
    for block in blocks:
        if block.marker is None:
            problems.append(
                f"{block.where}: a {block.lang} block without <!-- tested: ... --> or <!-- illustrative: ... -->"
            )
            continue
        kind, target = block.marker
        if kind != "tested":
            continue
        why = marker_target_problem(target)
        if why:
            problems.append(f"{block.where}: {why}")
        elif target == ".ci/run":  # the block is CI's own commands, comments aside
            missing = [c for c in shell_commands(block.text) if tuple(c) not in ci_run]
            problems += [f"{block.where}: {shlex.join(c)!r} is not a command of .ci/run" for c in missing]
    return problems


def command_problems(blocks: list[Block]) -> list[str]:
    problems = []
    for block in blocks:
        if block.lang not in SHELL:
            continue
        for command in shell_commands(block.text):
            if command[0] == "lerobot-record" and "--play_sounds=false" not in command:
                problems.append(f"{block.where}: lerobot-record without --play_sounds=false")
            argv = idbf_lr_argv(command)
            if argv is None or any("$" in a for a in argv):
                continue  # not ours, or a shell variable the page defines
            problems += [f"{block.where}: {shlex.join(command)}: {why}" for why in parse_problems(argv)]
    return problems


def parse_problems(argv: list[str]) -> list[str]:
    """Why the CLI refuses ``argv`` (its one-line usage error), or what in it is deprecated; [] when fine."""
    err = io.StringIO()
    try:
        with contextlib.redirect_stderr(err), warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", DeprecatedFlag)
            parse_args(argv)
    except SystemExit:
        return [err.getvalue().strip().splitlines()[-1]]
    except ValueError as error:  # options.UsageError: flags that do not go together
        return [str(error)]
    return [str(w.message) for w in caught if issubclass(w.category, DeprecatedFlag)]


def test_every_command_block_is_tested_or_illustrative():
    blocks = command_blocks()
    assert len(blocks) >= 20 and {b.page.name for b in blocks} >= {"README.md", "filtering.md", "lerobot.md"}
    assert marker_problems(blocks) == []


def test_every_idbf_lr_command_in_the_docs_parses_and_lerobot_record_is_silent():
    assert command_problems(command_blocks()) == []


def test_a_block_without_a_marker_or_with_a_stale_command_is_reported(tmp_path):
    page = tmp_path / "page.md"
    page.write_text(
        "```bash\nidbf-lr demo\n```\n\n<!-- illustrative: a viewer -->\n```bash\n"
        "idbf-lr demo --no-such-flag  # comment\nlerobot-record --robot.type=x \\\n  --display_data=true\n"
        "idbf-lr viz --policy p\nidbf-lr eval --env nav --suite robust --rerun save\n```\n"
        "<!-- tested: tests/test_docs_commands.py::no_such_test -->\n```python\nprint(1)\n```\n"
        "```text\nidbf-lr --not-a-command output\n```\n"
    )
    blocks = command_blocks([page])
    assert [(b.lang, b.marker) for b in blocks] == [
        ("bash", None),
        ("bash", ("illustrative", "a viewer")),
        ("python", ("tested", "tests/test_docs_commands.py::no_such_test")),
    ]
    assert marker_problems(blocks) == [
        f"{page}:1: a bash block without <!-- tested: ... --> or <!-- illustrative: ... -->",
        f"{page}:14: tests/test_docs_commands.py has no test no_such_test",
    ]
    problems = command_problems(blocks)
    assert problems[0].startswith(f"{page}:6: idbf-lr demo --no-such-flag: idbf-lr: error: unrecognized arg")
    assert problems[1:] == [
        f"{page}:6: lerobot-record without --play_sounds=false",
        f"{page}:6: idbf-lr viz --policy p: --policy is deprecated: use --idbf",
        f"{page}:6: idbf-lr eval --env nav --suite robust --rerun save: --rerun has no effect with eval --suite "
        "robust (it runs pi_ref and the iDBF its own way): leave it out",
    ]
    assert shell_commands("A=1 B= torchrun -m idbf_lr.cli train --env nav && idbf-lr info --root d  # x") == [
        ["torchrun", "-m", "idbf_lr.cli", "train", "--env", "nav"],
        ["idbf-lr", "info", "--root", "d"],
    ]


# --- the blocks that name a test below are run as printed -------------------------------------------------


@pytest.fixture
def user_folder(tmp_path, monkeypatch):
    """A fresh working folder with the shipped ``policies/`` (a clone's), and the environment a user's
    shell has: offline, one thread, LeRobot's home inside the folder."""
    (tmp_path / "policies").symlink_to(REPO / "policies")
    env = {
        **os.environ,
        "OMP_NUM_THREADS": "1",
        "HF_HUB_OFFLINE": "1",
        "HF_LEROBOT_HOME": str(tmp_path / "lerobot_home"),
        "MUJOCO_GL": "egl",
    }
    monkeypatch.setenv("HF_LEROBOT_HOME", env["HF_LEROBOT_HOME"])
    monkeypatch.chdir(tmp_path)
    return tmp_path, env


def run_blocks(test_name: str, folder: Path, env: dict[str, str]) -> list[Block]:
    """Run every block whose marker names ``test_name``, in page order, in ``folder``; returns them. A shell
    block whose commands all ran already (the same command on two pages) is not run twice."""
    target = f"tests/test_docs_commands.py::{test_name}"
    blocks = [b for b in command_blocks() if b.marker == ("tested", target)]
    namespaces: dict[Path, dict] = {}
    ran: set[tuple[str, ...]] = set()
    for block in blocks:
        commands = {tuple(c) for c in shell_commands(block.text)} if block.lang in SHELL else set()
        if commands and commands <= ran:
            continue
        ran |= commands
        if block.lang in SHELL:
            script = 'rerun() { test -f "$1" || { echo "no recording $1" >&2; exit 1; }; }\n' + block.text
            done = subprocess.run(
                ["bash", "-e", "-c", script], cwd=folder, env=env, capture_output=True, text=True, timeout=600
            )
            assert done.returncode == 0, (
                f"{block.where} failed:\n{done.stdout[-1500:]}\n{done.stderr[-3000:]}"
            )
        else:
            exec(compile(block.text, block.where, "exec"), namespaces.setdefault(block.page, {}))
    return blocks


@pytest.mark.slow
def test_the_quick_start_runs_as_printed(user_folder):
    folder, env = user_folder
    blocks = run_blocks("test_the_quick_start_runs_as_printed", folder, env)
    assert {b.page.name for b in blocks} >= {"README.md", "rerun.md", "lerobot.md"}
    assert (folder / "outputs" / "demo" / "barrier_field_nav.png").is_file()
    assert list((folder / "outputs" / "eval").rglob("eval_episode_1.mp4"))  # lerobot-eval's two episodes


@pytest.mark.slow
def test_lerobot_record_runs_as_printed(user_folder):
    folder, env = user_folder
    (block,) = run_blocks("test_lerobot_record_runs_as_printed", folder, env)
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    dataset = LeRobotDataset("me/eval_nav", root=folder / "lerobot_home" / "me" / "eval_nav")
    assert dataset.num_episodes == 2 and dataset.meta.robot_type == "idbf_nav_sim"


@pytest.mark.slow
def test_the_small_dataset_collects_as_printed(user_folder):
    folder, env = user_folder
    blocks = run_blocks("test_the_small_dataset_collects_as_printed", folder, env)
    assert {b.page.name for b in blocks} == {"data.md", "training.md"}
    assert (folder / "data" / "idbf_nav_tiny" / "meta" / "info.json").is_file()


@pytest.mark.slow
def test_the_trust_report_runs_as_printed(user_folder):
    folder, env = user_folder
    run_blocks("test_the_trust_report_runs_as_printed", folder, env)
    assert (folder / "data" / "idbf_nav_test" / "meta" / "info.json").is_file()


@pytest.mark.slow
def test_the_python_blocks_run(user_folder):
    folder, env = user_folder
    blocks = run_blocks("test_the_python_blocks_run", folder, env)
    assert {b.page.name for b in blocks} == {"filtering.md", "lerobot.md"} and len(blocks) == 3
