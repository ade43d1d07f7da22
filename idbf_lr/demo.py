"""``idbf-lr demo``: the shipped policies, filtered vs unfiltered, a table, a Rerun recording, a barrier field.

Data flow: shipped checkpoints (``policies/<env>/``) -> filters -> env rollouts -> table + .rrd + PNG.
No training and no hub access: everything it loads ships with the repository.
"""

from __future__ import annotations

import time
from pathlib import Path

from idbf_lr.eval.evaluate import (
    EvaluationConfig,
    MethodResult,
    build_methods,
    markdown_table,
    reference_policy,
)
from idbf_lr.eval.rollout import run_rollouts
from idbf_lr.policies.shipped import shipped_checkpoint


def run_demo(
    env: str = "nav",
    episodes: int = 4,
    output_dir: str | Path = "outputs/demo",
    seed: int = 0,
    rerun_mode: str = "save",
    idbf_path: str | Path | None = None,
) -> dict:
    """pi_ref vs iDBF-QP on ``episodes`` seeded episodes; writes table, .rrd and a picture (nav: the barrier
    field with the iDBF paths; driving: both methods' paths seen from above)."""
    from idbf_lr.envs import get_env_spec
    from idbf_lr.viz.rerun_logger import RerunLogger

    start = time.perf_counter()
    output_dir = Path(output_dir)
    output_dir.mkdir(parents=True, exist_ok=True)
    spec = get_env_spec(env)
    idbf_path = idbf_path or shipped_checkpoint(env, "idbf")
    config = EvaluationConfig(
        env=env,
        idbf_path=str(idbf_path),
        methods=("pi_ref", "idbf"),
        num_episodes=episodes,
        seed=seed,
        batch_size=episodes,
    )
    methods = build_methods(config)
    reference = reference_policy(env)
    rrd = output_dir / f"demo_{env}.rrd"
    logger = RerunLogger(
        f"idbf_lr_demo_{env}",
        mode=rerun_mode,
        path=rrd,
        action_names=spec.action_names,
        fps=spec.fps,
        env=env,
    )
    logger.set_margin(methods["iDBF"].action_filter.class_k.b0)
    results, logs = {}, {}
    for name, policy in methods.items():
        logger.new_episode(name)
        log = run_rollouts(
            env,
            policy,
            reference,
            episodes,
            seed,
            batch_size=episodes,
            on_step=logger.step,  # pi_ref's rollouts too: the world view shows both
        )
        logs[name], results[name] = log, MethodResult.from_log(name, log, episodes, env)
    outputs = {"rrd": str(rrd)} if logger.mode == "save" else {"rerun": logger.mode}  # no file when live
    outputs["table"] = markdown_table(env, results)
    if env == "nav":
        from idbf_lr.viz.barrier_field import nav_barrier_field, save_barrier_field_png

        field = nav_barrier_field(methods["iDBF"].action_filter.model, resolution=33)
        png = save_barrier_field_png(
            field,
            output_dir / "barrier_field_nav.png",
            trajectories=list(logs["iDBF"].states),
            goals=logs["iDBF"].goals,
        )
        logger.log_barrier_field(png)
        logger.log_barrier_field_values(field, b0=methods["iDBF"].action_filter.class_k.b0)
        outputs["barrier_field_png"] = str(png)
    else:
        from idbf_lr.viz.runs_plot import save_driving_runs_png

        png = save_driving_runs_png(
            {name: log.states[..., :2] for name, log in logs.items()},
            {name: log.collision for name, log in logs.items()},
            output_dir / "runs_driving.png",
        )
        outputs["runs_png"] = str(png)
    logger.close()
    outputs["seconds"] = round(time.perf_counter() - start, 1)
    (output_dir / f"table_{env}.md").write_text(outputs["table"] + "\n")
    return outputs
