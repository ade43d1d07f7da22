"""The ``idbf-lr`` command: a thin layer over library functions that the tests call directly.

Subcommands: ``collect``, ``info``, ``push``, ``push-policy``, ``pull``, ``train``, ``eval``,
``eval-barrier``, ``eval-model``, ``check``, ``wrap``, ``viz``, ``demo`` and ``bench`` (``idbf-lr <cmd>
--help``). Every failure a user can fix ends in one line on stderr (``idbf-lr: error: ...``) and exit
status 2; a failed trust report (``check``) exits with status 1.

One module per command group, each with its flags (``add_<command>``) and its handler: ``data``
(collect, info, push, pull), ``train``, ``evaluate`` (eval, eval-barrier, eval-model), ``check`` (the
trust report), ``ship`` (wrap, push-policy), ``viz`` (viz, demo), ``bench``; ``options`` holds the parsing they share. Importing the
CLI loads neither torch nor LeRobot: each handler imports the library when its command runs.
"""

from __future__ import annotations

import argparse

from idbf_lr import __version__
from idbf_lr.cli import bench, check, data, evaluate, ship, train, viz
from idbf_lr.cli.options import CommandParser
from idbf_lr.envs.spec import ENV_SPECS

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
    viz.add_viz,
    viz.add_demo,
    bench.add_bench,
)


def build_parser() -> argparse.ArgumentParser:
    """The ``idbf-lr`` parser with every subcommand."""
    return build_parsers()[0]


def build_parsers() -> tuple[argparse.ArgumentParser, dict[str, argparse.ArgumentParser]]:
    """The ``idbf-lr`` parser and {command name: its parser}, in the order ``idbf-lr --help`` lists them."""
    parser = argparse.ArgumentParser(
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


def main(argv: list[str] | None = None) -> None:
    parser = build_parser()
    args = parser.parse_args(argv)
    from idbf_lr.data.collect import CollectionError
    from idbf_lr.data.hub import HubError

    try:
        args.func(args)
    except (CollectionError, HubError, ValueError, FileNotFoundError, RuntimeError) as error:
        parser.exit(2, f"idbf-lr: error: {str(error).splitlines()[0]}\n")


__all__ = ["build_parser", "build_parsers", "main"]
