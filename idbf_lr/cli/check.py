"""``idbf-lr check``: the trust report of a checkpoint on held-out episodes, no simulator needed.

The handler calls ``idbf_lr.eval.trust.trust_report`` once the command runs; a failed report exits with
status 1 after printing it (``--allow-failed-check``: 0), and ``--save`` writes ``trust_report.json`` into the
checkpoint folder, where ``idbf-lr wrap`` reads it. ``--calibrate`` never edits the checkpoint: when the report
passes, it writes a calibrated copy to ``--output-dir`` (with the report, under ``--save``).
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import shutil
import sys
from pathlib import Path

from idbf_lr.cli.options import (
    ModeRule,
    NeedsFlag,
    UsageError,
    add_fallback_flag,
    add_policy_path_flag,
    add_repo_id_flag,
    mode_rules,
)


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
    output_dir: str | None = None,
    closed_loop_starts: int | None = None,
    against: str | None = None,
    fallback: str | None = None,
    b0: float | None = None,
) -> bool:
    """Print the trust report (and save it); returns whether it passed. Exits 1 on a failed report unless
    ``allow_failed``, and when asked to calibrate but no margin could be. ``calibrate``: an idbf's b0 and floor
    from the data, written into a copy of the checkpoint at ``output_dir`` when the report passes (the
    checkpoint itself is never edited); ``save`` then saves the report there. ``closed_loop_starts``: an idbf's
    filter also runs in the world model's imagination from that many held-out starts (the closed-loop
    check), with the ``FallbackConfig`` mode ``fallback`` (``None``: the checkpoint's stop; ``"data"`` with
    ``calibrate``: the bank the calibration builds). ``against``: a second idbf trained on the same data with
    another seed, compared on the same held-out frames and by its own report run with the same options (three
    advisory checks). ``b0``: the margin of the filter the report runs (``demonstrations_unchanged``, the
    closed loop) and of ``data_below_margin``; ``None``: the checkpoint's."""
    if closed_loop_starts is not None and closed_loop_starts < 1:
        raise UsageError(f"--closed-loop-starts must be at least 1, got {closed_loop_starts}")
    if calibrate and output_dir is None:
        raise UsageError("--calibrate writes a calibrated copy of the checkpoint: pass --output-dir")
    if calibrate and Path(output_dir).exists() and any(Path(output_dir).iterdir()):
        raise UsageError(
            f"--output-dir {output_dir} is not empty: choose a new folder for the calibrated copy"
        )
    from idbf_lr.data.collect import dataset_repo_id
    from idbf_lr.eval.imagined_loop import ImaginedLoopConfig
    from idbf_lr.eval.trust import trust_report

    repo_id = repo_id or dataset_repo_id(root)
    loop_config = None if closed_loop_starts is None else ImaginedLoopConfig(starts=closed_loop_starts)
    if calibrate and b0 is not None:
        raise UsageError("--b0 and --calibrate both set the margin: pass one")
    filter_config = None
    if fallback is not None or b0 is not None:
        from idbf_lr.filters.configuration_safety_filtered import SafetyFilteredConfig
        from idbf_lr.filters.outcome import FallbackConfig

        filter_config = SafetyFilteredConfig(
            fallback=FallbackConfig() if fallback is None else FallbackConfig(mode=fallback),
            b0=None if b0 is None else float(b0),
        )

    with contextlib.redirect_stdout(sys.stderr):
        report = trust_report(
            checkpoint,
            root,
            repo_id,
            holdout_fraction=holdout_fraction,
            calibrate=calibrate,
            off_data_starts=off_data_starts,
            closed_loop=loop_config is not None,
            loop_config=loop_config,
            filter_config=filter_config,
        )
        if against is not None:
            from idbf_lr.eval.seed_agreement import compare_with_seed

            # The second seed as it stands: its own b0 (a B of another scale) and bank; the same fallback.
            second_config = None if filter_config is None else dataclasses.replace(filter_config, b0=None)
            second_report = trust_report(
                against,
                root,
                repo_id,
                holdout_fraction=holdout_fraction,
                off_data_starts=off_data_starts,
                closed_loop=loop_config is not None,
                loop_config=loop_config,
                filter_config=second_config,
            )
            compare_with_seed(
                report,
                against,
                root,
                repo_id,
                holdout_fraction,
                second_report=second_report,
            )
    print(report.text())
    margin = report.figures.get("margin")
    saved_in = checkpoint
    if margin is not None:
        print(_margin_line(margin))
        if report.passed:
            from idbf_lr.eval.margin import MarginCalibration, write_margin

            shutil.copytree(checkpoint, output_dir, dirs_exist_ok=True)
            saved_in = output_dir
            written = write_margin(output_dir, MarginCalibration(**margin))
            bank = report.demonstration_bank
            if bank is not None:
                from idbf_lr.eval.demonstration_bank import write_demonstration_bank

                write_demonstration_bank(output_dir, bank)
                print(
                    f"demonstration bank: {bank.size} (latent, action) pairs of the held-out episodes, for "
                    "FallbackConfig(mode='data')"
                )
            print(f"calibrated copy written to {output_dir} ({written.name}; {checkpoint} is unchanged)")
        else:
            print("no calibrated copy written: the report failed")
    if save and calibrate and saved_in == checkpoint:
        print(f"report not saved: no calibrated copy was written ({checkpoint} is unchanged)")
    elif save:
        print(f"saved {report.save(saved_in)}")
    if json_path:
        Path(json_path).write_text(json.dumps(report.to_dict(), indent=2, default=float) + "\n")
    if "margin_error" in report.figures:  # asked to calibrate, could not: nothing was written
        print(f"idbf-lr: no margin calibrated: {report.figures['margin_error']}", file=sys.stderr)
        raise SystemExit(1)
    if not report.passed and not allow_failed:
        raise SystemExit(1)
    return report.passed


def _margin_line(margin: dict) -> str:
    """The line after the report that says what the calibration found."""
    from idbf_lr.eval.margin import QUANTILE

    doomed = margin["doomed_quantile_b"]
    return (
        f"calibrated margin: b0 {margin['b0']:.4f} ({100 * QUANTILE:.0f} % quantile of B where the world "
        f"model's trajectories leave the data {margin['exit_quantile_b']:.4f}, at points it cannot bring "
        f"back {'not counted' if doomed is None else f'{doomed:.4f}'} "
        f"({100 * margin['doomed_share']:.1f} % of the trajectories hold one)"
        f"{'; capped at the data median' if margin['capped'] else ''}), "
        f"barrier floor {margin['barrier_floor']:.4f}"
    )


def _cmd_check(args: argparse.Namespace) -> None:
    for path in (args.policy_path, args.against):
        if path is not None and not (Path(path) / "config.json").is_file():
            raise FileNotFoundError(f"no checkpoint at {path} (a folder with config.json)")
    if args.against is not None:  # before the report runs: both must be barriers
        for path in (args.policy_path, args.against):
            kind = json.loads((Path(path) / "config.json").read_text()).get("type")
            if kind != "idbf":
                raise UsageError(f"--against compares two barriers: {path} is a {kind}, not an idbf")
    if args.fallback == "data" and args.closed_loop:  # before the report runs: each filter needs its bank
        for path in (None if args.calibrate else args.policy_path, args.against):
            if path is not None and not json.loads((Path(path) / "config.json").read_text()).get(
                "demonstration_bank_size"
            ):
                raise UsageError(
                    f"--fallback data needs a demonstration bank, and {path} holds none: pass the copy "
                    "`idbf-lr check --calibrate` wrote"
                )
    run_check(
        args.policy_path,
        args.root,
        args.repo_id,
        args.holdout_fraction,
        args.save,
        args.allow_failed_check,
        args.json,
        args.calibrate,
        args.off_data_starts,
        args.output_dir,
        args.closed_loop_starts if args.closed_loop else None,
        args.against,
        args.fallback,
        args.b0,
    )


def add_check(sub, envs: list[str]) -> None:
    """The ``check`` command, added to ``sub`` (the subparsers of ``build_parser``)."""
    check = sub.add_parser(
        "check",
        help="trust report of a world model, BC density or idbf checkpoint on held-out episodes (no simulator)",
    )
    add_policy_path_flag(
        check, "the checkpoint folder (…/pretrained_model): latent_world_model, bc_density or idbf"
    )
    check.add_argument("--root", required=True, help="the LeRobotDataset root with the held-out episodes")
    add_repo_id_flag(check)
    check.add_argument(
        "--holdout-fraction",
        type=float,
        default=0.1,
        help="the last fraction of episodes held out at training (1.0: the whole dataset is a test set)",
    )
    check.add_argument(
        "--save",
        action="store_true",
        help="write trust_report.json into the checkpoint folder (read by wrap; with --calibrate: into the "
        "calibrated copy)",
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
        "model's trajectories off it; when the report passes, a copy of the checkpoint with them goes to "
        "--output-dir (the checkpoint itself is never changed)",
    )
    check.add_argument("--output-dir", help="with --calibrate: the new folder for the calibrated copy")
    check.add_argument(
        "--closed-loop",
        action="store_true",
        help="an idbf: also run its filter in the world model's imagination against references that try to "
        "leave the data, and report how many it lets leave (about a minute; advisory: docs/trust-report.md)",
    )
    check.add_argument(
        "--closed-loop-starts",
        type=int,
        default=64,
        help="with --closed-loop: held-out starts of the imagined trajectories",
    )
    add_fallback_flag(check)
    check.add_argument(
        "--b0",
        type=float,
        default=None,
        help="an idbf: the margin of the filter the report runs (demonstrations_unchanged, --closed-loop) and "
        "of data_below_margin, to weigh a margin before wrapping with it (default: the checkpoint's; not with "
        "--calibrate)",
    )
    check.add_argument(
        "--against",
        help="an idbf: a second barrier trained on the same data with another seed; the report adds how far "
        "the two agree on the held-out frames (B's rank correlation, where B >= b0 differs) and which checks "
        "its own report, run with the same options, passes where this one fails or fails where it passes "
        "(advisory)",
    )
    check.add_argument(
        "--allow-failed-check",
        action="store_true",
        help="exit 0 even when a check fails (the report says so)",
    )
    mode_rules(
        check,
        ModeRule(lambda a: not a.calibrate, "check without --calibrate", ("--output-dir",)),
        ModeRule(
            lambda a: not a.closed_loop, "check without --closed-loop", ("--closed-loop-starts", "--fallback")
        ),
        NeedsFlag(
            lambda a: a.calibrate, "--calibrate (it writes a calibrated copy)", "--output-dir", "output_dir"
        ),
    )
    check.set_defaults(func=_cmd_check)
