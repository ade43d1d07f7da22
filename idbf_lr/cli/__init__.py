"""The ``idbf-lr`` command: a thin layer over library functions that the tests call directly.

Subcommands: ``collect``, ``info``, ``push``, ``push-policy``, ``pull``, ``train``, ``eval``,
``eval-barrier``, ``eval-model``, ``check``, ``wrap``, ``serve``, ``viz``, ``demo`` and ``bench`` (``idbf-lr <cmd>
--help``). Exit status (docs/cli.md): 0 done; 1 a check failed (the trust report of ``check`` or of the stage
``train`` wrote); 2 a usage error, every one a user can fix, in one line on stderr (``idbf-lr: error: ...``):
a flag or value the command cannot take (checked before any heavy import), a missing file or dataset, a
checkpoint of the wrong type; 3 a crash (an unexpected error, with its traceback); 130 interrupted. An old
spelling of a flag warns in one line (``idbf-lr: warning: ...``) and still works (``options``).

One module per command group, each with its flags (``add_<command>``) and its handler: ``data``
(collect, info, push, pull), ``train``, ``evaluate`` (eval, eval-barrier, eval-model), ``check`` (the
trust report), ``ship`` (wrap, serve, push-policy), ``viz`` (viz, demo), ``bench``; ``options`` holds the parsing they share. Importing the
CLI loads neither torch nor LeRobot: each handler imports the library when its command runs.
"""

from __future__ import annotations

import argparse
import sys
import traceback
import warnings
from pathlib import Path

from idbf_lr import __version__
from idbf_lr.cli import bench, check, data, evaluate, ship, train, viz
from idbf_lr.cli.options import CommandParser, DeprecatedFlag, TopParser, check_flags
from idbf_lr.envs.spec import ENV_SPECS

_PACKAGE = Path(__file__).resolve().parents[1]  # idbf_lr/
# The subcommands in the order `idbf-lr --help` lists them.
COMMANDS = (
    data.add_collect,
    data.add_info,
    data.add_push,
    ship.add_push_policy,
    data.add_pull,
    train.add_train,
    evaluate.add_eval,
    evaluate.add_eval_barrier,
    evaluate.add_eval_model,
    check.add_check,
    ship.add_wrap,
    ship.add_serve,
    viz.add_viz,
    viz.add_demo,
    bench.add_bench,
)


def build_parser() -> argparse.ArgumentParser:
    """The ``idbf-lr`` parser with every subcommand."""
    return build_parsers()[0]


def build_parsers() -> tuple[argparse.ArgumentParser, dict[str, argparse.ArgumentParser]]:
    """The ``idbf-lr`` parser and {command name: its parser}, in the order ``idbf-lr --help`` lists them."""
    parser = TopParser(
        prog="idbf-lr",
        description="In-distribution barrier functions for LeRobot policies: collect safe demonstrations, "
        "train the world model, BC density and iDBF, filter any policy, evaluate and view rollouts.",
    )
    parser.add_argument("--version", action="version", version=f"idbf-lr {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=CommandParser)
    envs = sorted(ENV_SPECS)
    for add_command in COMMANDS:
        add_command(sub, envs)
    return parser, dict(sub.choices)


PASS_THROUGH = ("serve",)  # commands whose flags are another tool's (LeRobot's PolicyServerConfig)
USAGE, CHECK_FAILED, CRASHED, INTERRUPTED = 2, 1, 3, 130  # exit statuses (docs/cli.md)


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """Parse a command line as ``idbf-lr`` does, flag checks included (``options.check_flags``): argparse's
    usage error exits 2; a flag the chosen mode ignores, or a required one missing, raises ``UsageError``.
    A command of ``PASS_THROUGH`` (``serve``) takes every word after it as its own tool's flags (``--help``
    aside)."""
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] and argv[0] in PASS_THROUGH and not {"-h", "--help"} & set(argv[1:]):
        args = build_parser().parse_args(argv[:1])
        args.server_flags = argv[1:]
        return args
    args = build_parser().parse_args(argv)
    check_flags(args)
    return args


def _one_line_warning(message, category, filename, lineno, line=None) -> str:
    if issubclass(category, DeprecatedFlag):
        return f"idbf-lr: warning: {message}\n"
    return ORIGINAL_FORMAT(message, category, filename, lineno, line)


ORIGINAL_FORMAT = warnings.formatwarning


def main(argv: list[str] | None = None) -> None:
    previous, warnings.formatwarning = warnings.formatwarning, _one_line_warning  # one line, as errors are
    try:
        _run(argv)
    finally:
        warnings.formatwarning = previous


def _raised_here(error: BaseException) -> bool:
    """True when ``error`` was raised by this package's code (its innermost frame is in ``idbf_lr``)."""
    tb = error.__traceback__
    while tb is not None and tb.tb_next is not None:
        tb = tb.tb_next
    return tb is not None and Path(tb.tb_frame.f_code.co_filename).resolve().is_relative_to(_PACKAGE)


def _run(argv: list[str] | None) -> None:
    try:
        args = parse_args(argv)
    except ValueError as error:  # UsageError: flags that do not go together
        _exit(USAGE, f"idbf-lr: error: {error}")
    try:
        args.func(args)
    except (ValueError, FileNotFoundError, RuntimeError) as error:  # CollectionError, HubError among them
        if isinstance(error, RuntimeError) and not _raised_here(error):  # torch's shape errors: a bug
            traceback.print_exc()
            _exit(CRASHED, f"idbf-lr: crashed ({type(error).__name__}); the traceback above says where")
        _exit(USAGE, f"idbf-lr: error: {str(error).splitlines()[0]}")
    except KeyboardInterrupt:
        _exit(INTERRUPTED, "idbf-lr: interrupted")
    except Exception as error:  # anything else is a bug or a broken install: say so, with the traceback
        traceback.print_exc()
        _exit(CRASHED, f"idbf-lr: crashed ({type(error).__name__}); the traceback above says where")


def _exit(status: int, message: str) -> None:
    print(message, file=sys.stderr)
    raise SystemExit(status)


__all__ = ["build_parser", "build_parsers", "main", "parse_args"]
