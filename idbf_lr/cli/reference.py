"""docs/cli.md, the CLI reference: every command's ``--help``, written from the parser itself.

``python -m idbf_lr.cli.reference`` rewrites docs/cli.md; ``tests/test_cli_reference.py`` fails when the page
differs from what the parser prints, so a changed flag shows up in the reference in the same commit. Help is
formatted at a fixed width (``WIDTH`` columns), whatever the terminal.
"""

from __future__ import annotations

import contextlib
import os
import sys
from collections.abc import Iterator
from pathlib import Path

WIDTH = 100  # columns of the help text in the reference (argparse reads $COLUMNS)
PAGE = Path(__file__).resolve().parents[2] / "docs" / "cli.md"

HEADER = """# CLI reference

Every `idbf-lr` command with its `--help`, generated from the parser (`python -m idbf_lr.cli.reference`
rewrites this page; `tests/test_cli_reference.py` fails when it drifts from `idbf-lr <command> --help`). The
workflows that use them: [training](training.md), [the trust report](trust-report.md),
[evaluation](evaluation.md), [data](data.md), [LeRobot integration](lerobot.md).

## One vocabulary

| concept | flag |
|---|---|
| the checkpoint a command reports on or ships | `--policy.path` (LeRobot's spelling): `check`, `eval-model`, `eval-barrier`, `wrap` (the policy to filter), `push-policy` |
| the barrier a filter is built from | `--idbf`: `eval`, `wrap`, `viz` |
| the policy type to train | `--policy.type`: `train` |
| a BC density checkpoint / a stage's starting checkpoint | `--bc-density` / `--init-from` |
| a dataset | `--root`; its repo id, `--repo-id`, defaults to the one the dataset records (`idbf-lr collect` records it), else `local/<root folder name>` |
| held-out data | `--holdout-fraction` (the last fraction of the episodes; 1.0: a test set collected on its own); `train --test-root` (a test set to check each stage on) |
| a simulator | `--env`, checked by the parser |

Old spellings still work for now, hidden from `--help`, each with a one-line `idbf-lr: warning: ... is deprecated`:
`--policy` (`--policy.type` in `train`, `--policy.path` in `check`, `eval-model`, `eval-barrier`; `--idbf` in
`viz`), `wrap --base`, `push-policy --path`, `train --hold-out` (`--holdout-fraction 0.1`), `train --check-root`
(`--test-root`), `train --check-repo-id` and `eval-model --env` (the repo id comes from the dataset). A flag the
chosen mode ignores is an error, not a silent no-op.

## Exit status

| status | meaning |
|---|---|
| 0 | the command did what it was asked |
| 1 | a check failed: the trust report of `check`, or of the stage `train` just wrote (the report is printed first; `--allow-failed-check` exits 0), or `check --calibrate` could calibrate no margin |
| 2 | a usage error, one line on stderr (`idbf-lr: error: ...`): a flag or value the command cannot take, a flag the chosen mode ignores (`eval --suite robust --rerun save`), a missing file or dataset, a checkpoint of the wrong type; flags are checked before anything heavy is imported |
| 3 | a crash: an unexpected error, with its traceback (a bug, a broken install: please report it) |
| 130 | interrupted (Ctrl-C or SIGTERM); `collect --resume` continues |
"""


@contextlib.contextmanager
def fixed_width(columns: int = WIDTH) -> Iterator[None]:
    """argparse formats help to ``$COLUMNS``: fix it while the reference is written."""
    old = os.environ.get("COLUMNS")
    os.environ["COLUMNS"] = str(columns)
    try:
        yield
    finally:
        if old is None:
            del os.environ["COLUMNS"]
        else:
            os.environ["COLUMNS"] = old


def command_helps() -> dict[str, str]:
    """{command: its ``--help`` text} for ``idbf-lr`` itself ("") and each subcommand, in --help order."""
    from idbf_lr.cli import build_parsers

    with fixed_width():
        parser, commands = build_parsers()
        return {"": parser.format_help()} | {
            name: command.format_help() for name, command in commands.items()
        }


def reference_page() -> str:
    """The text of docs/cli.md."""
    sections = [HEADER]
    for name, text in command_helps().items():
        title = f"idbf-lr {name}".strip()
        sections.append(f"## `{title}`\n\n```text\n{text.rstrip()}\n```\n")
    return "\n".join(sections)


def main() -> None:
    PAGE.write_text(reference_page(), encoding="utf-8")
    print(f"wrote {PAGE}", file=sys.stderr)


if __name__ == "__main__":
    main()


__all__ = ["WIDTH", "command_helps", "fixed_width", "reference_page"]
