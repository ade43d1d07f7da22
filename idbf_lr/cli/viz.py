"""``idbf-lr viz`` and ``demo``: filtered rollouts in Rerun, the shipped policies filtered vs unfiltered.

The handlers call ``idbf_lr.demo.run_demo`` once the command runs.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
import time

from idbf_lr.cli.options import add_env_flag, deprecated_alias, positive_int


def _cmd_viz(args: argparse.Namespace) -> None:
    from idbf_lr.demo import run_demo

    with contextlib.redirect_stdout(sys.stderr):  # LeRobot's loaders print; stdout keeps the results
        outputs = run_demo(
            args.env,
            episodes=args.episodes,
            output_dir=args.output_dir,
            seed=args.seed,
            rerun_mode=args.rerun,
            idbf_path=args.idbf,
        )
    print(json.dumps(outputs, indent=2))
    if args.rerun == "serve":  # the web viewer lives in this process: keep it up until Ctrl-C
        print("serving the recording in the Rerun web viewer (the browser tab it opened); Ctrl-C to stop")
        with contextlib.suppress(KeyboardInterrupt):
            while True:
                time.sleep(1.0)


def _cmd_demo(args: argparse.Namespace) -> None:
    from idbf_lr.demo import run_demo

    with contextlib.redirect_stdout(sys.stderr):  # LeRobot's loaders print; stdout keeps the results
        outputs = run_demo(args.env, episodes=args.episodes, output_dir=args.output_dir, seed=args.seed)
    print(outputs.pop("table"))
    print(json.dumps(outputs, indent=2))


def add_viz(sub, envs: list[str]) -> None:
    """The ``viz`` command, added to ``sub`` (the subparsers of ``build_parser``)."""
    viz = sub.add_parser(
        "viz", help="filtered rollouts live in Rerun (spawned viewer, .rrd file or web viewer)"
    )
    add_env_flag(viz, envs, "the simulator", default="nav")
    viz.add_argument("--idbf", help="the idbf checkpoint the filter is built from (default: the shipped one)")
    deprecated_alias(viz, "--policy", "--idbf", "idbf")
    viz.add_argument(
        "--rerun", choices=["spawn", "save", "serve"], default="spawn", help="how to show the recording"
    )
    viz.add_argument("--episodes", type=positive_int, default=2, help="episodes to record")
    viz.add_argument("--seed", type=int, default=0, help="first episode seed")
    viz.add_argument("--output-dir", default="outputs/viz", help="where the .rrd goes (save)")
    viz.set_defaults(func=_cmd_viz)


def add_demo(sub, envs: list[str]) -> None:
    """The ``demo`` command, added to ``sub`` (the subparsers of ``build_parser``)."""
    demo = sub.add_parser(
        "demo", help="the shipped policies: filtered vs unfiltered, table, .rrd, barrier field"
    )
    add_env_flag(demo, envs, "the simulator", default="nav")
    demo.add_argument("--episodes", type=positive_int, default=4, help="episodes per method")
    demo.add_argument("--seed", type=int, default=0, help="first episode seed")
    demo.add_argument("--output-dir", default="outputs/demo", help="where the table, .rrd and picture go")
    demo.set_defaults(func=_cmd_demo)


__all__ = ["add_demo", "add_viz"]
