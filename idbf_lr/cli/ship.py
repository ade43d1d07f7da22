"""``idbf-lr wrap``, ``push-policy`` and ``serve``: a filtered checkpoint for ``lerobot-eval``, a saved policy to
the hub, LeRobot's policy server with filtered policies allowed.

The handlers call ``idbf_lr.wrap.wrap_policy``, ``idbf_lr.publish.push_policy`` and ``idbf_lr.serve.serve`` once
the command runs.
"""

from __future__ import annotations

import argparse
import contextlib
import sys

from idbf_lr.cli.options import (
    add_disturbance_gain_flag,
    add_env_flag,
    add_fallback_flag,
    add_policy_path_flag,
)


def _cmd_wrap(args: argparse.Namespace) -> None:
    from idbf_lr.wrap import wrap_policy

    with contextlib.redirect_stdout(sys.stderr):
        output = wrap_policy(
            args.policy_path,
            args.idbf,
            args.output_dir,
            env=args.env,
            b0=args.b0,
            ood=args.ood,
            fallback=args.fallback,
            link_idbf=args.link_idbf,
            force=args.force,
            disturbance_gain=args.disturbance_gain,
        )
    print(f"wrote the filtered policy to {output} (load it with lerobot-eval --policy.path={output})")


def _cmd_push_policy(args: argparse.Namespace) -> None:
    from idbf_lr.publish import push_policy

    with contextlib.redirect_stdout(sys.stderr):
        url = push_policy(args.policy_path, args.repo_id, private=args.private, branch=args.branch)
    print(url)


def add_wrap(sub, envs: list[str]) -> None:
    """The ``wrap`` command, added to ``sub`` (the subparsers of ``build_parser``)."""
    wrap = sub.add_parser(
        "wrap",
        help="one safety_filtered checkpoint from a saved LeRobot policy and an idbf (for lerobot-eval)",
    )
    add_policy_path_flag(
        wrap,
        "the policy to filter: a saved LeRobot policy folder, a hub repo id, or idbf_reference (pi_ref of "
        "--env)",
        old="--base",
    )
    wrap.add_argument("--idbf", required=True, help="the idbf checkpoint (folder or hub repo id)")
    wrap.add_argument("--output-dir", required=True, help="where the filtered checkpoint is written")
    add_env_flag(
        wrap,
        envs,
        "the env whose action box and fallback action the filter takes (default: the box recorded in the idbf "
        "checkpoint, the dataset's action range for a dataset of your own, and a stop)",
    )
    wrap.add_argument("--b0", type=float, help="run-time margin (default: the idbf checkpoint's)")
    wrap.add_argument(
        "--force",
        action="store_true",
        help="wrap a barrier whose trust report (trust_report.json, from idbf-lr check --save) failed",
    )
    wrap.add_argument(
        "--ood",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="out-of-distribution fallback (--no-ood: the paper's filter)",
    )
    add_fallback_flag(wrap)
    add_disturbance_gain_flag(wrap)
    wrap.add_argument(
        "--link-idbf",
        action="store_true",
        help="record the idbf folder relative to the output instead of copying it (push_to_hub still copies)",
    )
    wrap.set_defaults(func=_cmd_wrap)


def add_push_policy(sub, envs: list[str]) -> None:
    """The ``push-policy`` command, added to ``sub`` (the subparsers of ``build_parser``)."""
    push_policy = sub.add_parser(
        "push-policy",
        help="upload a saved policy (idbf, bc_density, a filtered policy, any LeRobot policy) to the hub",
    )
    add_policy_path_flag(
        push_policy, "the checkpoint folder, e.g. policies/nav/filtered_reference", old="--path"
    )
    push_policy.add_argument(
        "--repo-id", required=True, help="hub model repo, e.g. me/nav_filtered_reference"
    )
    push_policy.add_argument("--private", action="store_true", help="create the hub repo as private")
    push_policy.add_argument("--branch", help="hub branch to push to (none: main)")
    push_policy.set_defaults(func=_cmd_push_policy)


def _cmd_serve(args: argparse.Namespace) -> None:
    from idbf_lr.serve import serve

    serve(args.server_flags)


def add_serve(sub, envs: list[str]) -> None:
    """The ``serve`` command, added to ``sub`` (the subparsers of ``build_parser``)."""
    serve = sub.add_parser(
        "serve",
        help="LeRobot's async policy server, safety_filtered policies allowed (robot client: LeRobot's own)",
        description="Runs LeRobot's asynchronous policy server with the safety_filtered type added; every flag "
        "is LeRobot's PolicyServerConfig's: --host=HOST --port=PORT --fps=FPS --inference_latency=S "
        "--obs_queue_timeout=S. The client: python -m lerobot.async_inference.robot_client "
        "--policy_type=safety_filtered --pretrained_name_or_path=<wrapped checkpoint> ... (docs/lerobot.md)",
    )
    serve.add_argument("server_flags", nargs="*", help="LeRobot's PolicyServerConfig flags, e.g. --port=8080")
    serve.set_defaults(func=_cmd_serve)


__all__ = ["add_push_policy", "add_serve", "add_wrap"]
