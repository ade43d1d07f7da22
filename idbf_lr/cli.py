"""The ``idbf-lr`` command: a thin layer over library functions that the tests call directly.

Subcommands: ``collect``, ``push``, ``pull``, ``info``, ``train``, ``eval``, ``eval-barrier``,
``eval-model``, ``viz``, ``demo`` and ``bench`` (``idbf-lr <cmd> --help``). Every failure a user can fix
ends in one line on stderr (``idbf-lr: error: ...``) and exit status 2.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import signal
import sys
import time
from dataclasses import asdict
from pathlib import Path

from idbf_lr import __version__
from idbf_lr.envs.spec import ENV_SPECS


def _sigterm_as_interrupt(signum, frame):
    raise KeyboardInterrupt


def _name_values(pairs: list[str] | None, flag: str = "--env-option") -> dict:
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


def _add_env_option_flag(parser: argparse.ArgumentParser, what: str) -> None:
    """``--env-option NAME=VALUE`` (repeatable), read by ``_name_values``."""
    parser.add_argument(
        "--env-option",
        action="append",
        metavar="NAME=VALUE",
        help=f"{what} (e.g. driving's floor_marking_spacing=1.0: light stripes across the floor every "
        "metre); repeatable",
    )


def _cmd_collect(args: argparse.Namespace) -> None:
    from idbf_lr.data.collect import CollectionConfig, collect_dataset
    from idbf_lr.envs.spec import get_env_spec

    spec = get_env_spec(args.env)
    config = CollectionConfig(
        env=args.env,
        episodes=args.episodes if args.episodes is not None else spec.demo_episodes,
        episode_length=args.episode_length if args.episode_length is not None else spec.demo_episode_steps,
        seed=args.seed,
        videos=args.videos,
        shard_size=args.shard_size,
        env_options=_name_values(args.env_option),
        demonstrator=_name_values(args.demonstrator_option, "--demonstrator-option"),
    )
    repo_id = args.repo_id or f"local/idbf_{args.env}"
    root = Path(args.root) if args.root else Path("data") / repo_id.replace("/", "__")
    signal.signal(signal.SIGTERM, _sigterm_as_interrupt)
    try:
        collect_dataset(config, repo_id, root, resume=args.resume, workers=args.workers)
    except KeyboardInterrupt:
        print(
            f"idbf-lr: interrupted; finished episodes are kept, continue with --resume (root {root})",
            file=sys.stderr,
        )
        raise SystemExit(130) from None
    print(json.dumps(dataset_summary(root), indent=2))


def dataset_summary(root: str | Path) -> dict:
    """Env, episodes, frames, fps, features and collection settings of the LeRobotDataset at ``root``
    (read through LeRobot's ``LeRobotDatasetMetadata``, offline)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    from idbf_lr.data.collect import env_of_dataset, load_collection_config

    root = Path(root)
    if not (root / "meta" / "info.json").exists():
        raise ValueError(f"{root} is not a LeRobotDataset (no meta/info.json)")
    with contextlib.redirect_stdout(sys.stderr):
        meta = LeRobotDatasetMetadata(f"local/{root.name}", root=root)
    collection = load_collection_config(root)
    try:
        env = env_of_dataset(root)
    except ValueError:
        env = None
    return {
        "root": str(root),
        "env": env,
        "codebase_version": meta.info.get("codebase_version"),
        "episodes": meta.total_episodes,
        "frames": meta.total_frames,
        "fps": meta.fps,
        "features": {k: {"dtype": v["dtype"], "shape": list(v["shape"])} for k, v in meta.features.items()},
        "collection": asdict(collection) if collection is not None else None,
    }


def _cmd_info(args: argparse.Namespace) -> None:
    print(json.dumps(dataset_summary(args.root), indent=2))


def _cmd_push(args: argparse.Namespace) -> None:
    from idbf_lr.data.hub import push_dataset

    print(
        push_dataset(
            args.repo_id, args.root, private=args.private, branch=args.branch, push_videos=not args.no_videos
        )
    )


def _cmd_push_policy(args: argparse.Namespace) -> None:
    from idbf_lr.publish import push_policy

    with contextlib.redirect_stdout(sys.stderr):
        url = push_policy(args.path, args.repo_id, private=args.private, branch=args.branch)
    print(url)


def _cmd_pull(args: argparse.Namespace) -> None:
    from idbf_lr.data.hub import pull_dataset

    root = pull_dataset(args.repo_id, args.root, revision=args.revision, force=args.force)
    print(json.dumps(dataset_summary(root), indent=2))


def _cmd_train(args: argparse.Namespace) -> None:
    from idbf_lr.train import lerobot_train_argv, run_lerobot_train

    name = args.env or Path(args.root).name  # a dataset of your own: named by its folder
    repo_id = args.repo_id or (f"local/idbf_{args.env}" if args.env else f"local/{name}")
    output_dir = args.output_dir or f"outputs/train/{name}_{args.policy}"
    extra = [a for a in args.lerobot_args if a != "--"]
    argv = lerobot_train_argv(
        args.env,
        args.policy,
        repo_id,
        args.root,
        output_dir,
        extra,
        hold_out=args.hold_out,
        init_from=args.init_from,
        frame_cache=args.frame_cache,
        image_key=args.image_key,
    )
    if args.print_only:
        print(
            "lerobot-train "
            + " ".join(a if "episodes=" not in a else "--dataset.episodes=[...]" for a in argv)
        )
        return
    run_lerobot_train(argv, frame_cache=args.frame_cache, frame_cache_dir=args.frame_cache_dir)


def _cmd_robust_suite(args: argparse.Namespace) -> None:
    from idbf_lr.eval.robust import RobustSuiteConfig, markdown_table, run_robust_suite, save_robust_suite
    from idbf_lr.policies.shipped import shipped_checkpoint

    if args.env != "nav":
        raise ValueError(
            f"the robust suite is for nav (its adversarial references are nav's), not {args.env!r}"
        )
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


def _cmd_eval(args: argparse.Namespace) -> None:
    from idbf_lr.envs.spec import get_env_spec
    from idbf_lr.eval.evaluate import EvaluationConfig, evaluate, markdown_table, save_results
    from idbf_lr.eval.plots import plot_nav_trajectories, plot_time_series

    if args.suite == "robust":
        _cmd_robust_suite(args)
        return
    config = EvaluationConfig(
        env=args.env,
        idbf_path=args.idbf,
        bc_density_path=args.bc_density,
        methods=tuple(args.methods),
        num_episodes=args.episodes if args.episodes is not None else 20,
        episode_steps=args.steps,
        seed=args.seed if args.seed is not None else 0,
        alpha=args.alpha,
        b0=args.b0,
        ood=args.ood,
        constraint=args.constraint,
        horizon_steps=args.horizon_steps,
        memory_frames=args.memory_frames,
        settle_steps=args.settle_steps,
        barrier_floor=args.barrier_floor,
        env_options=_name_values(args.env_option),
        bc_thresholds=tuple(args.bc_thresholds) if args.bc_thresholds else None,
        ensemble_thresholds=tuple(args.ensemble_thresholds) if args.ensemble_thresholds else None,
    )
    spec = get_env_spec(args.env)
    logger, on_step_for = None, None
    if args.rerun:  # watch the iDBF method's rollouts (env 0 of each batch) in Rerun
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

    results, logs = evaluate(config, on_step_for=on_step_for)
    if logger is not None:
        logger.close()
    output_dir = save_results(args.output_dir, config, results)
    plot_time_series(logs, output_dir / f"time_series_{args.env}.png", get_env_spec(args.env).dt)
    if args.env == "nav":
        plot_nav_trajectories(logs, output_dir / "trajectories_nav.png")
    print(markdown_table(args.env, results))
    print(f"results, table and plots in {output_dir}")


def _cmd_eval_barrier(args: argparse.Namespace) -> None:
    from idbf_lr.data.collect import env_of_dataset
    from idbf_lr.eval.barrier import barrier_report
    from idbf_lr.eval.checkpoints import load_for_env

    with contextlib.redirect_stdout(sys.stderr):  # LeRobot's loaders print; stdout stays pure JSON
        env = args.env or env_of_dataset(args.root)
        policy = load_for_env(args.policy, "idbf", env, processors=False).policy
        if args.bc_density:
            policy.config.bc_density_path = args.bc_density
        if not policy.config.bc_density_path:
            raise ValueError(
                f"{args.policy} records no bc_density checkpoint (shipped policies do not): pass --bc-density"
            )
        report = barrier_report(
            policy,
            args.repo_id or f"local/idbf_{env}",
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
    from idbf_lr.eval.model_report import evaluate_checkpoint

    if not (Path(args.root) / "meta" / "info.json").is_file():
        raise FileNotFoundError(f"no LeRobot dataset at {args.root} (meta/info.json missing)")
    repo_id = args.repo_id or f"local/idbf_{args.env}"
    if args.prediction_check:
        from idbf_lr.data.collect import env_of_dataset, load_collection_config
        from idbf_lr.eval.checkpoints import load_for_env
        from idbf_lr.eval.prediction_check import prediction_check

        env = env_of_dataset(args.root)
        collection = load_collection_config(args.root)
        policy = load_for_env(args.policy, ("idbf", "latent_world_model"), env, processors=False).policy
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
        args.policy, root=args.root, repo_id=repo_id, holdout_fraction=args.holdout_fraction
    )


def _cmd_wrap(args: argparse.Namespace) -> None:
    from idbf_lr.wrap import wrap_policy

    with contextlib.redirect_stdout(sys.stderr):
        output = wrap_policy(
            args.base,
            args.idbf,
            args.output_dir,
            env=args.env,
            b0=args.b0,
            ood=args.ood,
            link_idbf=args.link_idbf,
        )
    print(f"wrote the filtered policy to {output} (load it with lerobot-eval --policy.path={output})")


def _cmd_viz(args: argparse.Namespace) -> None:
    from idbf_lr.demo import run_demo

    with contextlib.redirect_stdout(sys.stderr):  # LeRobot's loaders print; stdout keeps the results
        outputs = run_demo(
            args.env,
            episodes=args.episodes,
            output_dir=args.output_dir,
            seed=args.seed,
            rerun_mode=args.rerun,
            idbf_path=args.policy,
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


def _cmd_bench(args: argparse.Namespace) -> None:
    if args.what == "collect":
        from idbf_lr.bench.collect import benchmark_collection

        results = [
            benchmark_collection(env, args.episodes, args.episode_length, args.workers) for env in args.envs
        ]
        print(json.dumps(results, indent=2))
    elif args.what == "train":
        from idbf_lr.bench.train import benchmark_recipes

        env = args.envs[0] if len(args.envs) == 1 else "nav"
        repo_id = args.repo_id or f"local/idbf_{env}"
        if not args.root or not (Path(args.root) / "meta" / "info.json").is_file():
            raise FileNotFoundError(f"bench train needs --root with a LeRobot dataset (got {args.root})")
        with contextlib.redirect_stdout(sys.stderr):  # LeRobot's loaders print; stdout stays pure JSON
            results = benchmark_recipes(env, repo_id, args.root, args.steps)
        print(json.dumps(results, indent=2))
    elif args.what == "cli":
        from idbf_lr.bench.cli import benchmark_cli

        print(json.dumps(benchmark_cli(), indent=2))
    elif args.what == "filter":
        from idbf_lr.bench.filter import benchmark_filter
        from idbf_lr.policies.shipped import shipped_checkpoint

        env = args.envs[0] if len(args.envs) == 1 else "nav"
        path = args.policy or shipped_checkpoint(env, "idbf")
        with contextlib.redirect_stdout(sys.stderr):  # LeRobot's loaders print; stdout stays pure JSON
            result = benchmark_filter(str(path), env, steps=args.steps)
        print(json.dumps(result, indent=2))


class _ShowDefaults(argparse.HelpFormatter):
    """Help that names each option's default, where it has one worth naming."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        default = action.default
        if default is None or default is False or default == argparse.SUPPRESS or not action.option_strings:
            return action.help
        return f"{action.help or ''} (default: %(default)s)".strip()


def _positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {value}")
    return value


class _CommandParser(argparse.ArgumentParser):
    def __init__(self, *args, **kwargs) -> None:
        kwargs.setdefault("formatter_class", _ShowDefaults)
        super().__init__(*args, **kwargs)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="idbf-lr",
        description="In-distribution barrier functions for LeRobot policies: collect safe demonstrations, "
        "train the world model, BC density and iDBF, filter any policy, evaluate and view rollouts.",
    )
    parser.add_argument("--version", action="version", version=f"idbf-lr {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_CommandParser)
    envs = sorted(ENV_SPECS)

    collect = sub.add_parser("collect", help="collect safe demonstrations into a LeRobotDataset")
    collect.add_argument("--env", required=True, help=f"one of {envs}")
    collect.add_argument("--episodes", type=int, help="episodes to keep (paper: nav 5000, driving 450)")
    collect.add_argument("--episode-length", type=int, help="steps per episode (paper: 100)")
    collect.add_argument("--repo-id", help="dataset repo id, e.g. me/idbf_nav (default local/idbf_<env>)")
    collect.add_argument("--root", help="dataset folder (default data/<repo id>)")
    collect.add_argument("--seed", type=int, default=0, help="seed of the first shard (same seed: same data)")
    collect.add_argument(
        "--resume", action="store_true", help="continue an interrupted or smaller collection"
    )
    collect.add_argument(
        "--videos",
        action=argparse.BooleanOptionalAction,
        default=False,
        help="store frames as AV1 video (smaller) instead of PNG images",
    )
    _add_env_option_flag(collect, "a keyword argument of the simulator, recorded with the dataset")
    collect.add_argument(
        "--demonstrator-option",
        action="append",
        metavar="NAME=VALUE",
        help="a field of the env's demonstrator config, recorded with the dataset (e.g. driving's "
        "steering_noise=0.3: more varied steering; idbf_lr/data/demonstrators.py); repeatable",
    )
    collect.add_argument("--workers", type=int, default=1, help="processes collecting shards in parallel")
    collect.add_argument("--shard-size", type=int, default=100, help="episodes per resumable shard")
    collect.set_defaults(func=_cmd_collect)

    info = sub.add_parser("info", help="print episodes, frames, features and fps of a dataset")
    info.add_argument("--root", required=True, help="dataset folder")
    info.set_defaults(func=_cmd_info)

    push = sub.add_parser("push", help="upload a dataset to the Hugging Face hub")
    push.add_argument("--repo-id", required=True, help="hub dataset repo, e.g. me/idbf_nav")
    push.add_argument("--root", required=True, help="the local LeRobotDataset folder to upload")
    push.add_argument("--private", action="store_true", help="create the hub repo as private")
    push.add_argument("--branch", help="hub branch to push to (none: main)")
    push.add_argument("--no-videos", action="store_true", help="skip the videos/ folder")
    push.set_defaults(func=_cmd_push)

    push_policy = sub.add_parser(
        "push-policy",
        help="upload a saved policy (idbf, bc_density, a filtered policy, any LeRobot policy) to the hub",
    )
    push_policy.add_argument(
        "--path", required=True, help="the checkpoint folder, e.g. policies/nav/filtered_reference"
    )
    push_policy.add_argument(
        "--repo-id", required=True, help="hub model repo, e.g. me/nav_filtered_reference"
    )
    push_policy.add_argument("--private", action="store_true", help="create the hub repo as private")
    push_policy.add_argument("--branch", help="hub branch to push to (none: main)")
    push_policy.set_defaults(func=_cmd_push_policy)

    pull = sub.add_parser("pull", help="download a dataset from the Hugging Face hub")
    pull.add_argument("--repo-id", required=True, help="hub dataset repo, e.g. me/idbf_nav")
    pull.add_argument("--root", required=True, help="new folder to download into")
    pull.add_argument("--revision", help="branch, tag or commit on the hub (none: main)")
    pull.add_argument("--force", action="store_true", help="replace an existing --root")
    pull.set_defaults(func=_cmd_pull)

    train = sub.add_parser(
        "train",
        help="train a policy type with LeRobot's trainer (per-env defaults; extra lerobot flags after --)",
    )
    train.add_argument(
        "--env",
        help=f"one of {envs} (the shipped recipes); leave out for a dataset of your own: camera, image size "
        "and action box then come from its metadata and stats",
    )
    train.add_argument("--policy", required=True, help="bc_density, latent_world_model or idbf")
    train.add_argument("--root", required=True, help="dataset folder")
    train.add_argument(
        "--image-key", help="without --env: the camera to learn from (default: the dataset's only one)"
    )
    train.add_argument(
        "--repo-id", help="dataset repo id (default local/idbf_<env>, or local/<root folder name>)"
    )
    train.add_argument(
        "--output-dir", help="lerobot output dir (default outputs/train/<env or root folder name>_<policy>)"
    )
    train.add_argument(
        "--hold-out",
        action="store_true",
        help="leave the last 10 %% of episodes out (slow in LeRobot 0.4.4; prefer a test set "
        "collected with another --seed)",
    )
    train.add_argument(
        "--init-from",
        help="fine-tune from this checkpoint of the same policy type (keeps its architecture; e.g. a "
        "world model pre-trained on short sequences, continued with a longer --policy.T_pred)",
    )
    train.add_argument(
        "--frame-cache",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="serve training from the dataset's decoded frame store, built once (--no-frame-cache: "
        "plain lerobot-train, decoding PNG/video frames for every sample)",
    )
    train.add_argument(
        "--frame-cache-dir",
        help="where frame stores live (default $IDBF_LR_CACHE/frames or ~/.cache/idbf_lr/frames)",
    )
    train.add_argument("--print-only", action="store_true", help="print the lerobot-train command and stop")
    train.add_argument("lerobot_args", nargs=argparse.REMAINDER, help="flags passed on to lerobot-train")
    train.set_defaults(func=_cmd_train)

    evaluation = sub.add_parser(
        "eval", help="the paper's Table 1 protocol: pi_ref, iDBF-QP and the baselines"
    )
    evaluation.add_argument("--env", required=True, help=f"one of {envs}")
    evaluation.add_argument("--idbf", help="idbf checkpoint (pretrained_model folder)")
    evaluation.add_argument(
        "--bc-density", help="state-conditioned bc_density checkpoint for the BC baseline"
    )
    evaluation.add_argument(
        "--methods",
        nargs="+",
        default=["pi_ref", "idbf", "bc", "ensemble"],
        help="table1: the methods to run",
    )
    evaluation.add_argument(
        "--suite",
        choices=["table1", "robust"],
        default="table1",
        help="table1: the paper's protocol; robust (nav): 100+ episodes on a fresh seed block, adversarial "
        "full-speed references, goals reached, the worst episode (idbf_lr/eval/robust.py)",
    )
    evaluation.add_argument(
        "--episodes", type=_positive_int, help="episodes (default: table1 20, robust 100 random)"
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
        "--constraint",
        choices=["lie", "k_step"],
        default="lie",
        help="the iDBF condition: lie (paper, dB/dt >= -gamma(B)) or k_step (B after --horizon-steps of the "
        "world model's prediction, linearised in u)",
    )
    evaluation.add_argument(
        "--horizon-steps", type=int, default=10, help="k of --constraint k_step (steps of dt)"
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
        default=0.0,
        help="B below this is off the data: the fallback action (with the fallback on; default 0)",
    )
    _add_env_option_flag(evaluation, "a simulator option, as the data were collected with")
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
    evaluation.set_defaults(func=_cmd_eval)

    eval_barrier = sub.add_parser("eval-barrier", help="does B separate? diagnostics on held-out episodes")
    eval_barrier.add_argument("--policy", required=True, help="idbf checkpoint")
    eval_barrier.add_argument("--root", required=True, help="dataset folder")
    eval_barrier.add_argument(
        "--env", help=f"one of {envs} (default: told by the dataset's observation.state size)"
    )
    eval_barrier.add_argument("--repo-id", help="dataset repo id (none: local/idbf_<env>)")
    eval_barrier.add_argument("--bc-density", help="override the checkpoint's bc_density_path")
    eval_barrier.add_argument("--seed", type=int, default=0, help="seed of the sampled collision states")
    eval_barrier.add_argument(
        "--holdout-fraction",
        type=float,
        default=0.1,
        help="last fraction of episodes to use (1.0 for a separately collected test set)",
    )
    eval_barrier.set_defaults(func=_cmd_eval_barrier)

    eval_model = sub.add_parser("eval-model", help="held-out quality of a world model or BC density")
    eval_model.add_argument(
        "--policy", required=True, help="latent_world_model / bc_density / idbf checkpoint"
    )
    eval_model.add_argument("--root", required=True, help="dataset folder")
    eval_model.add_argument("--env", default="nav", help=f"one of {envs} (for the default repo id)")
    eval_model.add_argument("--repo-id", help="dataset repo id (none: local/idbf_<env>)")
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
    eval_model.set_defaults(func=_cmd_eval_model)

    wrap = sub.add_parser(
        "wrap",
        help="one safety_filtered checkpoint from a saved LeRobot policy and an idbf (for lerobot-eval)",
    )
    wrap.add_argument(
        "--base",
        required=True,
        help="the policy to filter: a saved LeRobot policy folder, a hub repo id, or idbf_reference (pi_ref of --env)",
    )
    wrap.add_argument("--idbf", required=True, help="the idbf checkpoint (folder or hub repo id)")
    wrap.add_argument("--output-dir", required=True, help="where the filtered checkpoint is written")
    wrap.add_argument(
        "--env",
        help=f"one of {envs}: its action box and fallback action (default: the barrier's [-1, 1] box, stop)",
    )
    wrap.add_argument("--b0", type=float, help="run-time margin (default: the idbf checkpoint's)")
    wrap.add_argument(
        "--ood",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="out-of-distribution fallback (--no-ood: the paper's filter)",
    )
    wrap.add_argument(
        "--link-idbf",
        action="store_true",
        help="record the idbf folder relative to the output instead of copying it (push_to_hub still copies)",
    )
    wrap.set_defaults(func=_cmd_wrap)

    viz = sub.add_parser(
        "viz", help="filtered rollouts live in Rerun (spawned viewer, .rrd file or web viewer)"
    )
    viz.add_argument("--env", default="nav", help=f"one of {envs}")
    viz.add_argument("--policy", help="idbf checkpoint (default: the shipped one)")
    viz.add_argument(
        "--rerun", choices=["spawn", "save", "serve"], default="spawn", help="how to show the recording"
    )
    viz.add_argument("--episodes", type=_positive_int, default=2, help="episodes to record")
    viz.add_argument("--seed", type=int, default=0, help="first episode seed")
    viz.add_argument("--output-dir", default="outputs/viz", help="where the .rrd goes (save)")
    viz.set_defaults(func=_cmd_viz)

    demo = sub.add_parser(
        "demo", help="the shipped policies: filtered vs unfiltered, table, .rrd, barrier field"
    )
    demo.add_argument("--env", default="nav", help=f"one of {envs}")
    demo.add_argument("--episodes", type=_positive_int, default=4, help="episodes per method")
    demo.add_argument("--seed", type=int, default=0, help="first episode seed")
    demo.add_argument("--output-dir", default="outputs/demo", help="where the table, .rrd and picture go")
    demo.set_defaults(func=_cmd_demo)

    bench = sub.add_parser("bench", help="measure throughput against a baseline in the same run")
    bench.add_argument("what", choices=["cli", "collect", "filter", "train"], help="what to time")
    bench.add_argument("--root", help="train bench: dataset folder")
    bench.add_argument("--repo-id", help="train bench: dataset repo id")
    bench.add_argument("--policy", help="filter bench: idbf checkpoint (default: the shipped one)")
    bench.add_argument("--steps", type=int, default=300, help="filter bench: single-env steps to time")
    bench.add_argument("--envs", nargs="+", default=envs, choices=envs, help="envs to time")
    bench.add_argument("--episodes", type=int, default=20, help="collect bench: episodes per run")
    bench.add_argument("--episode-length", type=int, default=100, help="collect bench: steps per episode")
    bench.add_argument(
        "--workers", type=int, default=2, help="also measure collection with this many workers"
    )
    bench.set_defaults(func=_cmd_bench)
    return parser


def main(argv: list[str] | None = None) -> None:
    parser = build_parser()
    args = parser.parse_args(argv)
    from idbf_lr.data.collect import CollectionError
    from idbf_lr.data.hub import HubError

    try:
        args.func(args)
    except (CollectionError, HubError, ValueError, FileNotFoundError, RuntimeError) as error:
        parser.exit(2, f"idbf-lr: error: {str(error).splitlines()[0]}\n")


if __name__ == "__main__":
    main()
