"""Argument parsing shared by the ``idbf-lr`` commands: one flag per concept, and the checks every command's
flags get before any heavy import.

The vocabulary (docs/cli.md lists every flag):

- ``--policy.path``: the checkpoint a command reports on or ships (LeRobot's spelling); ``--policy.type``: the
  policy type ``train`` trains; ``--idbf``: the barrier a filter is built from; ``--bc-density``: a BC
  density checkpoint; ``--init-from``: the checkpoint a training stage starts from.
- ``--root``: a dataset folder; ``--repo-id``: its repo id, by default the one the folder records, else
  ``local/<root folder name>`` (``idbf_lr.data.collect.dataset_repo_id``).
- ``--holdout-fraction``: the last fraction of a dataset's episodes, held out (``train`` leaves them out of
  training; the reports score them; 1.0: a test set collected on its own); ``--test-root``: a test set
  ``train`` checks its stage on.
- ``--env``: one of the simulators, checked by the parser.

Old spellings stay as deprecated aliases (``deprecated_alias``): hidden from ``--help``, they warn in one line
(a ``FutureWarning``) and do what the new flag does. ``check_flags`` runs after parsing: a required flag
given by neither spelling, or a flag the chosen mode ignores, is a one-line ``UsageError``.
"""

from __future__ import annotations

import argparse
import json
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any


class UsageError(ValueError):
    """Flags a command cannot take together (one line; exit status 2)."""


class DeprecatedFlag(FutureWarning):
    """An old spelling of a flag was used (``idbf-lr: warning: ...``, one line)."""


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


def add_env_flag(parser: argparse.ArgumentParser, envs: list[str], help: str, **kwargs: Any) -> None:
    """``--env``, one of ``envs``: checked by the parser, before anything is imported."""

    def env_name(text: str) -> str:
        if text not in envs:
            raise argparse.ArgumentTypeError(f"unknown env {text!r}: one of {', '.join(envs)}")
        return text

    parser.add_argument("--env", type=env_name, metavar="{" + ",".join(envs) + "}", help=help, **kwargs)


FALLBACK_MODES = ("zero", "reference_clipped", "ascent", "data")


def add_fallback_flag(parser: argparse.ArgumentParser) -> None:
    """``--fallback``: the ``FallbackConfig`` mode the filter applies where it does not trust its inputs."""
    parser.add_argument(
        "--fallback",
        choices=FALLBACK_MODES,
        help="the action where the filter does not trust its inputs (default: the env's with --env, else zero): "
        "data = the demonstrations' action at the nearest data latent (needs a barrier calibrated by "
        "idbf-lr check --calibrate), ascent = the box's action that raises B fastest, reference_clipped = "
        "the base policy's, clipped (docs/filtering.md)",
    )


def add_disturbance_gain_flag(parser: argparse.ArgumentParser) -> None:
    """``--disturbance-gain``: the observer of B's rate (``SafetyFilteredConfig.disturbance_gain``; 0: off)."""
    parser.add_argument(
        "--disturbance-gain",
        type=float,
        default=0.0,
        help="0 (the paper's filter) or a gain in (0, 1]: the constraint asks as much more of the world "
        "model as B has risen slower than it predicted, per env (an actuator bias; docs/filtering.md)",
    )


def add_repo_id_flag(parser: argparse.ArgumentParser, what: str = "the dataset's repo id") -> None:
    """``--repo-id`` of a dataset that exists at ``--root`` (default: the one the folder records)."""
    parser.add_argument(
        "--repo-id",
        help=f"{what} (default: the one the dataset at --root records, else local/<root folder name>)",
    )


NOT_SET = object()


class DeprecatedAlias(argparse.Action):
    """An old spelling of the flag ``new``: warns in one line (``instead``: what to write instead, default
    ``new``), then stores into ``new``'s ``dest`` the value given, or a fixed ``value`` for an old switch
    (``--hold-out``: ``--holdout-fraction 0.1``)."""

    def __init__(
        self, option_strings, dest, new: str, value: Any = NOT_SET, instead: str | None = None, **kwargs: Any
    ) -> None:
        if value is not NOT_SET:
            kwargs["nargs"] = 0
        super().__init__(option_strings, dest, default=argparse.SUPPRESS, help=argparse.SUPPRESS, **kwargs)
        self.new, self.value, self.instead = new, value, instead or new

    def __call__(self, parser, namespace, values, option_string=None) -> None:
        warnings.warn(f"{option_string} is deprecated: use {self.instead}", DeprecatedFlag, stacklevel=2)
        setattr(namespace, self.dest, values if self.value is NOT_SET else self.value)


def deprecated_alias(
    parser: argparse.ArgumentParser,
    old: str,
    new: str,
    dest: str,
    value: Any = NOT_SET,
    instead: str | None = None,
    **kwargs: Any,
) -> None:
    """Keep ``old`` working as a hidden, warning spelling of ``new`` (whose parsed value is ``dest``)."""
    parser.add_argument(
        old, action=DeprecatedAlias, dest=dest, new=new, value=value, instead=instead, **kwargs
    )


@dataclass(frozen=True)
class ModeRule:
    """Flags a mode of a command ignores: when ``applies(args)``, giving any of ``flags`` is an error."""

    applies: Callable[[argparse.Namespace], bool]
    mode: str  # how the error names the mode, e.g. "eval --suite robust"
    flags: tuple[str, ...]  # option strings, as --help shows them


@dataclass(frozen=True)
class NeedsFlag:
    """A flag a mode of a command needs: when ``applies(args)``, leaving out ``flag`` (parsed as ``dest``) is
    an error."""

    applies: Callable[[argparse.Namespace], bool]
    mode: str
    flag: str
    dest: str


def check_flags(args: argparse.Namespace) -> None:
    """Raise a one-line ``UsageError`` for a required flag given by no spelling, a flag a mode needs and did
    not get (``NeedsFlag``), or a flag given to a mode that ignores it (``ModeRule``); the rules are the
    command's ``required_flags`` and ``mode_rules`` defaults."""
    given: dict[str, str] = getattr(args, "given_flags", {})
    for flag, dest in getattr(args, "required_flags", ()):
        if getattr(args, dest, None) is None:
            raise UsageError(f"the following argument is required: {flag}")
    for rule in getattr(args, "mode_rules", ()):
        if isinstance(rule, NeedsFlag) and rule.applies(args) and getattr(args, rule.dest, None) is None:
            raise UsageError(f"{rule.mode} needs {rule.flag}")
    for rule in getattr(args, "mode_rules", ()):
        if isinstance(rule, NeedsFlag) or not rule.applies(args):
            continue
        ignored = [given[flag] for flag in rule.flags if flag in given]
        if ignored:
            them = "it" if len(ignored) == 1 else "them"
            raise UsageError(f"{', '.join(ignored)} {'has' if len(ignored) == 1 else 'have'} no effect with "
                             f"{rule.mode}: leave {them} out")  # fmt: skip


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
    """The parser of each subcommand: ``ShowDefaults`` help unless told otherwise; it records which flags the
    command line gave (``args.given_flags``: the canonical option string -> the spelling typed), which is
    how ``check_flags`` tells a flag given at its default from one left out."""

    def __init__(self, *args, **kwargs) -> None:
        kwargs.setdefault("formatter_class", ShowDefaults)
        super().__init__(*args, **kwargs)

    def error(self, message: str):
        """argparse's usage errors in the project's form: one line, exit status 2."""
        self.exit(2, f"idbf-lr: error: {message} ({self.prog} --help lists the flags)\n")

    def parse_known_args(self, args: Sequence[str] | None = None, namespace=None):
        namespace, rest = super().parse_known_args(args, namespace)
        given: dict[str, str] = {}
        for token in args or []:
            if token == "--":
                break  # what follows goes to another program (train's lerobot-train flags)
            flag = token.split("=", 1)[0]
            action = self._option_string_actions.get(flag)
            if action is not None and action.option_strings:
                canonical = action.new if isinstance(action, DeprecatedAlias) else action.option_strings[-1]
                given[canonical] = flag
        namespace.given_flags = given
        return namespace, rest


class TopParser(argparse.ArgumentParser):
    """The ``idbf-lr`` parser itself: its usage errors (an unknown command, a flag no command has) in one line."""

    def error(self, message: str):
        self.exit(2, f"idbf-lr: error: {message} (idbf-lr --help lists the commands, idbf-lr <command> --help "
                     "their flags)\n")  # fmt: skip


def add_policy_path_flag(parser: argparse.ArgumentParser, help: str, old: str = "--policy") -> None:
    """``--policy.path PATH`` (required; parsed as ``policy_path``), with ``old`` as its deprecated spelling."""
    parser.add_argument("--policy.path", dest="policy_path", metavar="PATH", help=f"{help} (required)")
    deprecated_alias(parser, old, "--policy.path", "policy_path")
    require(parser, ("--policy.path", "policy_path"))


def require(parser: argparse.ArgumentParser, *flags: tuple[str, str]) -> None:
    """Flags (option string, dest) the command needs, given by their name or a deprecated alias."""
    parser.set_defaults(required_flags=tuple(flags))


def mode_rules(parser: argparse.ArgumentParser, *rules: ModeRule | NeedsFlag) -> None:
    """The ``ModeRule``s and ``NeedsFlag``s ``check_flags`` applies to this command."""
    parser.set_defaults(mode_rules=tuple(rules))


__all__ = [
    "CommandParser",
    "DeprecatedAlias",
    "DeprecatedFlag",
    "ModeRule",
    "NeedsFlag",
    "ShowDefaults",
    "TopParser",
    "UsageError",
    "add_env_flag",
    "add_env_option_flag",
    "add_policy_path_flag",
    "add_repo_id_flag",
    "check_flags",
    "deprecated_alias",
    "mode_rules",
    "name_values",
    "positive_int",
    "require",
]
