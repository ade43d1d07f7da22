"""``idbf-lr eval``, ``eval-barrier`` and ``eval-model``: Table 1 and the robustness suite, the barrier
report, the world-model / BC report and the prediction check.

Each handler builds the library's config from its flags, calls ``idbf_lr.eval`` and prints the result
(tables on stdout; JSON reports keep stdout pure JSON, LeRobot's loaders print to stderr). ``eval``'s
whole handler is ``_cmd_eval`` (its ``EvaluationConfig`` in one place).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
from pathlib import Path

from idbf_lr.cli.options import (
    ModeRule,
    NeedsFlag,
    add_disturbance_gain_flag,
    add_env_flag,
    add_env_option_flag,
    add_fallback_flag,
    add_policy_path_flag,
    add_repo_id_flag,
    deprecated_alias,
    mode_rules,
    name_values,
    positive_int,
)

# What the robust suite decides for itself (its references, rollouts and recording): flags it ignores.
ROBUST_IGNORES = (
    "--methods",
    "--bc-density",
    "--bc-thresholds",
    "--ensemble-thresholds",
    "--memory-frames",
    "--settle-steps",
    "--barrier-floor",
    "--disturbance-gain",
    "--env-option",
    "--rerun",
    "--policy.path",
    "--shift",
)
# eval --policy.path without --methods: the learned policy unfiltered and filtered.
LEARNED_POLICY_METHODS = ("base", "idbf")
# eval-model: the flags of the prediction check.
PREDICTION_CHECK_FLAGS = ("--drives", "--horizon", "--seed", "--warmup", "--memory-frames")


def _cmd_robust_suite(args: argparse.Namespace) -> None:
    from idbf_lr.eval.robust import RobustSuiteConfig, markdown_table, run_robust_suite, save_robust_suite
    from idbf_lr.policies.shipped import shipped_checkpoint

    config = RobustSuiteConfig(
        idbf_path=str(args.idbf or shipped_checkpoint("nav", "idbf")),
        random_episodes=args.episodes if args.episodes is not None else 100,
        seed=args.seed if args.seed is not None else 5000,
        episode_steps=args.steps or 250,
        b0=args.b0,
        alpha=args.alpha,
        ood=args.ood,
    )
    with contextlib.redirect_stdout(sys.stderr):  # LeRobot's loaders print; stdout keeps the table
        result = run_robust_suite(config)
    output_dir = save_robust_suite(args.output_dir, result)
    print(markdown_table(result))
    print(f"per-episode records in {output_dir / 'robust_nav.json'}")


def _rerun_recorder(args: argparse.Namespace):
    """``(logger, on_step_for)`` for ``evaluate``: with ``--rerun``, a ``RerunLogger`` that records the iDBF
    method's rollouts (env 0 of each batch); without, ``(None, None)``."""
    from idbf_lr.envs.spec import get_env_spec

    spec = get_env_spec(args.env)
    logger, on_step_for = None, None
    if args.rerun:  # watch the iDBF method's rollouts in Rerun
        from idbf_lr.viz.rerun_logger import RerunLogger

        rrd = Path(args.output_dir) / f"eval_{args.env}.rrd"
        logger = RerunLogger(
            f"idbf_lr_eval_{args.env}",
            mode=args.rerun,
            path=rrd,
            action_names=spec.action_names,
            fps=spec.fps,
            env=args.env,
        )

        def on_step_for(name: str):
            if name != "iDBF":
                return None
            logger.new_episode(name)
            return logger.step

    return logger, on_step_for


def _cmd_eval(args: argparse.Namespace) -> None:
    if args.suite == "robust" and args.env != "nav":  # before any heavy import
        raise ValueError(
            f"the robust suite is for nav (its adversarial references are nav's), not {args.env!r}"
        )
    from idbf_lr.envs.spec import get_env_spec
    from idbf_lr.eval.evaluate import (
        EvaluationConfig,
        env_filter_config,
        evaluate,
        markdown_table,
        save_results,
    )
    from idbf_lr.eval.plots import plot_nav_trajectories, plot_time_series
    from idbf_lr.eval.shifts import parse_shifts

    if args.suite == "robust":
        _cmd_robust_suite(args)
        return
    methods = tuple(args.methods)
    if args.policy_path and "--methods" not in getattr(args, "given_flags", {}):
        methods = LEARNED_POLICY_METHODS
    config = EvaluationConfig(
        env=args.env,
        idbf_path=args.idbf,
        bc_density_path=args.bc_density,
        methods=methods,
        num_episodes=args.episodes if args.episodes is not None else 20,
        episode_steps=args.steps,
        seed=args.seed if args.seed is not None else 0,
        filter=env_filter_config(
            args.env,
            alpha=args.alpha,
            b0=args.b0,
            ood=args.ood,
            memory_frames=args.memory_frames,
            settle_steps=args.settle_steps,
            barrier_floor=args.barrier_floor,
            fallback=args.fallback,
            disturbance_gain=args.disturbance_gain,
        ),
        env_options=name_values(args.env_option),
        bc_thresholds=tuple(args.bc_thresholds) if args.bc_thresholds else None,
        ensemble_thresholds=tuple(args.ensemble_thresholds) if args.ensemble_thresholds else None,
        policy_path=args.policy_path,
        shifts=parse_shifts(args.shift, args.env),
    )
    logger, on_step_for = _rerun_recorder(args)
    with contextlib.redirect_stdout(sys.stderr):  # LeRobot's loaders print; stdout keeps the table
        results, logs = evaluate(config, on_step_for=on_step_for)
    if logger is not None:
        logger.close()
    output_dir = save_results(args.output_dir, config, results)
    plot_time_series(logs, output_dir / f"time_series_{args.env}.png", get_env_spec(args.env).dt)
    if args.env == "nav":
        plot_nav_trajectories(logs, output_dir / "trajectories_nav.png")
    print(markdown_table(args.env, results, config.shifts, "base" if config.policy_path else "pi_ref"))
    print(f"results, table and plots in {output_dir}")


def _cmd_eval_barrier(args: argparse.Namespace) -> None:
    from idbf_lr.data.collect import dataset_repo_id, env_of_dataset
    from idbf_lr.eval.barrier import barrier_report
    from idbf_lr.eval.checkpoints import load_for_env

    with contextlib.redirect_stdout(sys.stderr):  # LeRobot's loaders print; stdout stays pure JSON
        env = args.env or env_of_dataset(args.root)
        policy = load_for_env(args.policy_path, "idbf", env, processors=False).policy
        if args.bc_density:
            policy.config.bc_density_path = args.bc_density
        if not policy.config.bc_density_path:
            raise ValueError(
                f"{args.policy_path} records no bc_density checkpoint (shipped policies do not): pass "
                "--bc-density"
            )
        report = barrier_report(
            policy,
            args.repo_id or dataset_repo_id(args.root),
            args.root,
            env,
            seed=args.seed,
            holdout_fraction=args.holdout_fraction,
        )
    print(json.dumps(report, indent=2))


def _cmd_eval_model(args: argparse.Namespace) -> None:
    with contextlib.redirect_stdout(sys.stderr):  # LeRobot's loaders print; stdout stays pure JSON
        report = _eval_model_report(args)
    print(json.dumps(report, indent=2))


def _eval_model_report(args: argparse.Namespace) -> dict:
    from idbf_lr.data.collect import dataset_repo_id
    from idbf_lr.eval.model_report import evaluate_checkpoint

    if not (Path(args.root) / "meta" / "info.json").is_file():
        raise FileNotFoundError(f"no LeRobot dataset at {args.root} (meta/info.json missing)")
    repo_id = args.repo_id or dataset_repo_id(args.root)
    if args.prediction_check:
        from idbf_lr.data.collect import env_of_dataset, load_collection_config
        from idbf_lr.eval.checkpoints import load_for_env
        from idbf_lr.eval.prediction_check import prediction_check

        env = env_of_dataset(args.root)
        collection = load_collection_config(args.root)
        policy = load_for_env(args.policy_path, ("idbf", "latent_world_model"), env, processors=False).policy
        return prediction_check(
            policy,
            repo_id,
            args.root,
            env,
            drives=args.drives,
            horizon=args.horizon,
            seed=args.seed,
            holdout_fraction=args.holdout_fraction,
            warmup=args.warmup,
            env_options=collection.env_options if collection is not None else None,
            memory_frames=args.memory_frames,
        )
    return evaluate_checkpoint(
        args.policy_path, root=args.root, repo_id=repo_id, holdout_fraction=args.holdout_fraction
    )


def add_eval(sub, envs: list[str]) -> None:
    """The ``eval`` command, added to ``sub`` (the subparsers of ``build_parser``)."""
    evaluation = sub.add_parser(
        "eval",
        help="the paper's Table 1 protocol: pi_ref (or your own policy), iDBF-QP and the baselines, under shift",
    )
    add_env_flag(evaluation, envs, "the simulator to evaluate in", required=True)
    evaluation.add_argument("--idbf", help="idbf checkpoint (pretrained_model folder)")
    evaluation.add_argument(
        "--policy.path",
        dest="policy_path",
        metavar="PATH",
        help="a saved LeRobot policy (ACT, Diffusion, a safety_filtered, ...: a pretrained_model folder or hub "
        "repo id, with its processors) that replaces pi_ref as the reference: method base runs it unfiltered, "
        "the filters wrap it, intervention is measured against its own action (default --methods: base idbf)",
    )
    evaluation.add_argument(
        "--shift",
        action="append",
        type=_shift_text,
        metavar="NAME[=VALUE]",
        help="a distribution shift, the same for every method (repeatable; idbf_lr/eval/shifts.py): "
        "actuator_bias=B (added to the action after the filter; one value or one per action dimension), "
        "observation_noise=STD (on the image, [0, 1] units; default 0.05), start_shift=D / goal_shift=D (added "
        "to the drawn start / goal: nav, push; start also driving, road), horizon=STEPS (default: twice the "
        "env's episode)",
    )
    evaluation.add_argument(
        "--bc-density", help="state-conditioned bc_density checkpoint for the BC baseline"
    )
    evaluation.add_argument(
        "--methods",
        nargs="+",
        default=["pi_ref", "idbf", "bc", "ensemble"],
        help="the methods to run (table1): pi_ref, base (--policy.path unfiltered), idbf, bc, ensemble "
        "(with --policy.path: default base idbf)",
    )
    evaluation.add_argument(
        "--suite",
        choices=["table1", "robust"],
        default="table1",
        help="table1: the paper's protocol; robust (nav): 100+ episodes on a fresh seed block, adversarial "
        "full-speed references, goals reached, the worst episode (idbf_lr/eval/robust.py)",
    )
    evaluation.add_argument(
        "--episodes", type=positive_int, help="episodes (default: table1 20, robust 100 random)"
    )
    evaluation.add_argument("--steps", type=int, help="steps per episode (default: paper's 5 s / 50 s)")
    evaluation.add_argument("--seed", type=int, help="first episode seed (default: table1 0, robust 5000)")
    evaluation.add_argument(
        "--ood",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="the iDBF filter's out-of-distribution fallback (--no-ood: the paper's filter, relaxed QP)",
    )
    evaluation.add_argument(
        "--memory-frames",
        type=int,
        help="frames the filter's latent remembers (0: unbounded, the paper; default: the checkpoint's)",
    )
    evaluation.add_argument(
        "--settle-steps",
        type=int,
        help="steps after each reset without the B fallback (default: the checkpoint's)",
    )
    evaluation.add_argument(
        "--barrier-floor",
        type=float,
        help="B below this is off the data: the fallback action (with the fallback on; default: the "
        "checkpoint's filter_barrier_floor)",
    )
    add_fallback_flag(evaluation)
    add_disturbance_gain_flag(evaluation)
    add_env_option_flag(evaluation, "a simulator option, as the data were collected with")
    evaluation.add_argument("--alpha", type=float, help="run-time gamma slope (default: the checkpoint's)")
    evaluation.add_argument(
        "--b0",
        type=float,
        help="run-time barrier margin b0 (default: the checkpoint's filter_margin; 0 is the paper)",
    )
    evaluation.add_argument(
        "--bc-thresholds", type=float, nargs="+", help="BC density thresholds p (none: the paper's)"
    )
    evaluation.add_argument(
        "--ensemble-thresholds",
        type=float,
        nargs="+",
        help="ensemble variance thresholds (none: the paper's)",
    )
    evaluation.add_argument("--output-dir", default="outputs/eval", help="where tables, JSON and plots go")
    evaluation.add_argument(
        "--rerun",
        choices=["save", "spawn", "serve"],
        help="also record the iDBF rollouts to Rerun (save: <output-dir>/eval_<env>.rrd)",
    )
    mode_rules(
        evaluation,
        ModeRule(
            lambda a: a.suite == "robust",
            "eval --suite robust (it runs pi_ref and the iDBF its own way)",
            ROBUST_IGNORES,
        ),  # fmt: skip
        ModeRule(
            lambda a: "bc" not in a.methods, "--methods without bc", ("--bc-density", "--bc-thresholds")
        ),
        ModeRule(
            lambda a: "ensemble" not in a.methods, "--methods without ensemble", ("--ensemble-thresholds",)
        ),
        ModeRule(
            lambda a: "idbf" not in a.methods,
            "--methods without idbf (it records the iDBF's rollouts)",
            ("--rerun",),
        ),  # fmt: skip
        NeedsFlag(
            lambda a: a.suite != "robust" and "base" in a.methods,
            "--methods base",
            "--policy.path",
            "policy_path",
        ),
    )
    evaluation.set_defaults(func=_cmd_eval)


def _shift_text(text: str) -> str:
    """An argparse ``type`` for ``--shift``: the text, once its name and value parse (the env's own checks
    come when the command runs)."""
    from idbf_lr.eval.shifts import parse_shift

    try:
        parse_shift(text)
    except ValueError as error:
        raise argparse.ArgumentTypeError(str(error)) from None
    return text


def add_eval_barrier(sub, envs: list[str]) -> None:
    """The ``eval-barrier`` command, added to ``sub`` (the subparsers of ``build_parser``)."""
    eval_barrier = sub.add_parser("eval-barrier", help="does B separate? diagnostics on held-out episodes")
    add_policy_path_flag(eval_barrier, "the idbf checkpoint folder to report on")
    eval_barrier.add_argument("--root", required=True, help="dataset folder")
    add_env_flag(
        eval_barrier, envs, "the simulator whose collision states to render (default: the dataset's)"
    )
    add_repo_id_flag(eval_barrier)
    eval_barrier.add_argument("--bc-density", help="override the checkpoint's bc_density_path")
    eval_barrier.add_argument("--seed", type=int, default=0, help="seed of the sampled collision states")
    eval_barrier.add_argument(
        "--holdout-fraction",
        type=float,
        default=0.1,
        help="last fraction of episodes to use (1.0 for a separately collected test set)",
    )
    eval_barrier.set_defaults(func=_cmd_eval_barrier)


def add_eval_model(sub, envs: list[str]) -> None:
    """The ``eval-model`` command, added to ``sub`` (the subparsers of ``build_parser``)."""
    eval_model = sub.add_parser("eval-model", help="held-out quality of a world model or BC density")
    add_policy_path_flag(
        eval_model, "the checkpoint folder to report on: latent_world_model, bc_density or idbf"
    )
    eval_model.add_argument("--root", required=True, help="dataset folder")
    add_repo_id_flag(eval_model)
    deprecated_alias(eval_model, "--env", "--repo-id", "env", instead="nothing: the repo id is the dataset's")
    eval_model.add_argument(
        "--holdout-fraction",
        type=float,
        default=0.1,
        help="last fraction of episodes to use (1.0 for a separately collected test set)",
    )
    eval_model.add_argument(
        "--prediction-check",
        action="store_true",
        help="the gate before tuning a barrier (idbf or latent_world_model checkpoint): B along real drives "
        "into walls vs the world model's Lie derivative and k-step predictions (idbf), the latent's velocity "
        "vs its finite difference and linear probes of the latent (both)",
    )
    eval_model.add_argument(
        "--drives", type=int, default=60, help="prediction check: drives that end at a wall"
    )
    eval_model.add_argument(
        "--horizon", type=int, default=40, help="prediction check: steps an action is held"
    )
    eval_model.add_argument("--seed", type=int, default=0, help="prediction check: seed of the drives")
    eval_model.add_argument(
        "--warmup",
        type=int,
        default=0,
        help="prediction check: real frames before each drive's start encoded first (the tracker's history)",
    )
    eval_model.add_argument(
        "--memory-frames",
        type=int,
        default=0,
        help="prediction check: encode as a filter whose latent remembers this many frames (0: unbounded)",
    )
    mode_rules(
        eval_model,
        ModeRule(
            lambda a: not a.prediction_check, "eval-model without --prediction-check", PREDICTION_CHECK_FLAGS
        ),  # fmt: skip
    )
    eval_model.set_defaults(func=_cmd_eval_model)


__all__ = ["add_eval", "add_eval_barrier", "add_eval_model"]
