"""``idbf-lr check``: the trust report of a checkpoint on held-out episodes, no simulator needed.

The handler calls ``idbf_lr.eval.trust.trust_report`` once the command runs; a failed report exits with
status 1 after printing it (``--allow-failed-check``: 0), and ``--save`` writes ``trust_report.json`` into the
checkpoint folder, where ``idbf-lr wrap`` reads it.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
from pathlib import Path


def run_check(
    checkpoint: str,
    root: str,
    repo_id: str | None,
    holdout_fraction: float,
    save: bool,
    allow_failed: bool,
    json_path: str | None = None,
    calibrate: bool = False,
    off_data_starts: int | None = None,
) -> bool:
    """Print the trust report (and save it); returns whether it passed. Exits 1 on a failed report unless
    ``allow_failed``. ``calibrate``: an idbf's b0 and floor from the data, written into its config.json
    when the report passes."""
    from idbf_lr.eval.trust import trust_report

    with contextlib.redirect_stdout(sys.stderr):
        report = trust_report(
            checkpoint,
            root,
            repo_id or f"local/{Path(root).name}",
            holdout_fraction=holdout_fraction,
            calibrate=calibrate,
            off_data_starts=off_data_starts,
        )
    print(report.text())
    margin = report.figures.get("margin")
    if margin is not None:
        from idbf_lr.eval.margin import QUANTILE

        doomed = margin["doomed_quantile_b"]
        print(
            f"calibrated margin: b0 {margin['b0']:.4f} ({100 * QUANTILE:.0f} % quantile of B where the world "
            f"model's trajectories leave the data {margin['exit_quantile_b']:.4f}, at points it cannot bring "
            f"back {'not counted' if doomed is None else f'{doomed:.4f}'} "
            f"({100 * margin['doomed_share']:.1f} % of the trajectories hold one)"
            f"{'; capped at the data median' if margin['capped'] else ''}), "
            f"barrier floor {margin['barrier_floor']:.4f}"
        )
        if report.passed:
            from idbf_lr.eval.margin import MarginCalibration, write_margin

            print(f"recorded in {write_margin(checkpoint, MarginCalibration(**margin))}")
        else:
            print("not recorded: the report failed")
    if save:
        print(f"saved {report.save(checkpoint)}")
    if json_path:
        Path(json_path).write_text(json.dumps(report.to_dict(), indent=2, default=float) + "\n")
    if "margin_error" in report.figures:  # asked to calibrate, could not: nothing was recorded
        raise ValueError(f"no margin calibrated: {report.figures['margin_error']}")
    if not report.passed and not allow_failed:
        raise SystemExit(1)
    return report.passed


def _cmd_check(args: argparse.Namespace) -> None:
    if not (Path(args.policy) / "config.json").is_file():
        raise FileNotFoundError(f"no checkpoint at {args.policy} (a folder with config.json)")
    run_check(
        args.policy,
        args.root,
        args.repo_id,
        args.holdout_fraction,
        args.save,
        args.allow_failed_check,
        args.json,
        args.calibrate,
        args.off_data_starts,
    )


def add_check(sub, envs: list[str]) -> None:
    """The ``check`` command, added to ``sub`` (the subparsers of ``build_parser``)."""
    check = sub.add_parser(
        "check",
        help="trust report of a world model, BC density or idbf checkpoint on held-out episodes (no simulator)",
    )
    check.add_argument("--policy", required=True, help="the checkpoint folder (…/pretrained_model)")
    check.add_argument("--root", required=True, help="the LeRobotDataset root with the held-out episodes")
    check.add_argument("--repo-id", help="its repo id (default: local/<root folder name>)")
    check.add_argument(
        "--holdout-fraction",
        type=float,
        default=0.1,
        help="the last fraction of episodes held out at training (1.0: the whole dataset is a test set)",
    )
    check.add_argument(
        "--save",
        action="store_true",
        help="write trust_report.json into the checkpoint folder (read by wrap)",
    )
    check.add_argument("--json", help="also write the report to this file")
    check.add_argument(
        "--off-data-starts",
        type=int,
        default=None,
        help="held-out latents the world model propagates off the data (more: steadier figures, slower; "
        "default 2000, 8000 with --calibrate)",
    )
    check.add_argument(
        "--calibrate",
        action="store_true",
        help="an idbf: set its run-time margin b0 and barrier floor from the held-out data and the world "
        "model's trajectories off it (written into its config.json when the report passes)",
    )
    check.add_argument(
        "--allow-failed-check",
        action="store_true",
        help="exit 0 even when a check fails (the report says so)",
    )
    check.set_defaults(func=_cmd_check)
