"""Argument parsing shared by the ``idbf-lr`` commands: help that names defaults, positive counts and
repeatable ``NAME=VALUE`` options.
"""

from __future__ import annotations

import argparse
import json


def name_values(pairs: list[str] | None, flag: str = "--env-option") -> dict:
    """``["name=value", ...]`` -> {name: value} with numbers parsed (one-line error otherwise)."""
    options = {}
    for pair in pairs or []:
        name, sep, value = pair.partition("=")
        if not sep or not name:
            raise ValueError(f"{flag} takes name=value, got {pair!r}")
        try:
            options[name] = json.loads(value)
        except json.JSONDecodeError:
            options[name] = value
    return options


def add_env_option_flag(parser: argparse.ArgumentParser, what: str) -> None:
    """``--env-option NAME=VALUE`` (repeatable), read by ``name_values``."""
    parser.add_argument(
        "--env-option",
        action="append",
        metavar="NAME=VALUE",
        help=f"{what} (e.g. driving's floor_marking_spacing=1.0: light stripes across the floor every "
        "metre); repeatable",
    )


class ShowDefaults(argparse.HelpFormatter):
    """Help that names each option's default, where it has one worth naming."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        default = action.default
        if default is None or default is False or default == argparse.SUPPRESS or not action.option_strings:
            return action.help
        return f"{action.help or ''} (default: %(default)s)".strip()


def positive_int(text: str) -> int:
    """An argparse ``type``: an integer >= 1 (episode counts), else argparse's one-line usage error."""
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {value}")
    return value


class CommandParser(argparse.ArgumentParser):
    """The parser of each subcommand: ``ShowDefaults`` help unless told otherwise."""

    def __init__(self, *args, **kwargs) -> None:
        kwargs.setdefault("formatter_class", ShowDefaults)
        super().__init__(*args, **kwargs)


__all__ = ["CommandParser", "ShowDefaults", "add_env_option_flag", "name_values", "positive_int"]
