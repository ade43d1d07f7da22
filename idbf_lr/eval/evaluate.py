"""The paper's Table 1 protocol: pi_ref, iDBF-QP, BC-density and ensemble-variance filters, same starts.

Data flow: checkpoints -> filters -> env rollouts -> metrics. Every method sees the same seeded
episodes (starts and goals), so differences come from the filter alone.

A learned base policy (``EvaluationConfig.policy_path``: any saved LeRobot policy, ACT, Diffusion, a saved
``safety_filtered``, with its processors) replaces pi_ref as the reference: method ``base`` runs it
unfiltered, ``idbf`` (``bc``, ``ensemble``) runs it through the filter, and each method's intervention is
measured against its own base action. ``EvaluationConfig.shifts`` (``idbf_lr.eval.shifts``) puts every method
in the same shifted episodes.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import torch

from idbf_lr.envs.push import PushGeometry
from idbf_lr.envs.spec import get_env_spec
from idbf_lr.envs.topdown_nav import NavGeometry
from idbf_lr.eval.checkpoints import env_feature_mismatch, load_for_env
from idbf_lr.eval.driving_progress import driving_progress
from idbf_lr.eval.rollout import RolloutLog, run_rollouts
from idbf_lr.eval.shifts import Shifts, resolve_episode_steps

if TYPE_CHECKING:
    from idbf_lr.filters.configuration_safety_filtered import SafetyFilteredConfig
    from idbf_lr.policies.loading import LoadedPolicy

PAPER_THRESHOLDS = {  # push is not in the paper: its baselines need thresholds passed
    "nav": {"bc": (0.32, 0.35, 0.38), "ensemble": (0.0005, 0.001, 0.002)},
    "driving": {"bc": (0.2, 0.5, 0.8), "ensemble": (0.0005, 0.001, 0.002)},
}


@dataclass
class EvaluationConfig:
    """What to evaluate and how (defaults: the paper's protocol)."""

    env: str
    idbf_path: str | None = None
    bc_density_path: str | None = None  # state-conditioned bc_density for the BC baseline
    methods: tuple[str, ...] = ("pi_ref", "idbf", "bc", "ensemble")
    num_episodes: int = 20
    episode_steps: int | None = None  # None: the paper's 5 s (nav) / 50 s (driving)
    seed: int = 0
    bc_thresholds: tuple[float, ...] | None = None  # None: the paper's
    ensemble_thresholds: tuple[float, ...] | None = None
    n_candidates: int = 200
    # The iDBF filter's settings (``env_filter_config``); None: the env's box and fallback, the rest the
    # checkpoint's. Its action box and fallback also serve the sampling baselines.
    filter: SafetyFilteredConfig | None = None
    env_options: dict = field(default_factory=dict)  # simulator options, e.g. {"floor_marking_spacing": 1.0}
    batch_size: int = 20
    # A saved LeRobot policy (folder or hub repo id) that replaces pi_ref as the reference: method "base" runs
    # it unfiltered, the filters wrap it. None: pi_ref.
    policy_path: str | None = None
    shifts: Shifts = field(default_factory=Shifts)  # distribution shifts, the same for every method

    def __post_init__(self) -> None:
        """One-line errors before anything loads: a shift the env cannot take, two episode lengths."""
        self.shifts.check(self.env, get_env_spec(self.env).action_dim)
        resolve_episode_steps(self.shifts, self.episode_steps)


@dataclass
class MethodResult:
    """Mean and std over episodes of the two metrics, plus per-episode values."""

    name: str
    collision_rate_mean: float
    collision_rate_std: float
    intervention_mean: float
    intervention_std: float
    step_time_ms_p50: float
    collision_rate: list[float]
    intervention: list[float]
    # Driving only (`idbf_lr.eval.driving_progress`), per episode: does the car keep driving?
    distance_m: list[float] | None = None
    longest_stop_s: list[float] | None = None
    parked: list[bool] | None = None
    straight_unchanged: list[float] | None = None  # NaN: no straight step in that episode
    # Push and nav, per episode: whether the goal lies in the data region (nav: where the disc is
    # collision-free), and whether the robot came within the geometry's goal_tolerance of it.
    goal_in_data: list[bool] | None = None
    goal_reached: list[bool] | None = None
    # Per episode: the env's own success at the episode's end (info["is_success"]: nav and driving no
    # collision, push never out of the data region, road never off the road).
    success: list[bool] | None = None
    # Per episode: the share of steps the filter left the base action UNCHANGED or only CLAMPED it into the
    # action box (FilterStatus); None for a method without a filter.
    unchanged: list[float] | None = None
    # The episode with the highest collision / out-of-data rate: its index, seed, collision rate (%),
    # intervention, success and unchanged share.
    worst_episode: dict | None = None
    # The iDBF filter's settings as it ran (the checkpoint's where the evaluation did not override them).
    filter_settings: dict | None = None

    @classmethod
    def from_log(
        cls, name: str, log: RolloutLog, num_envs: int, env: str | None = None, first_seed: int = 0
    ) -> MethodResult:
        """``env`` "driving" adds the progress figures, "push" the goals reached; ``first_seed``: the seed of
        episode 0 (episode ``i`` ran on ``first_seed + i``), for the worst episode."""
        from idbf_lr.filters.outcome import FilterStatus

        rates, interventions = log.collision_rate, log.intervention
        per_env_ms = 1000.0 * np.median(log.step_time_s) / max(1, num_envs)
        progress = {}
        if env == "driving":
            figures = driving_progress(log.states, log.actions, log.reference, get_env_spec("driving").dt)
            progress = {
                "distance_m": figures.distance_m.tolist(),
                "longest_stop_s": figures.longest_stop_s.tolist(),
                "parked": figures.parked.tolist(),
                "straight_unchanged": figures.straight_unchanged.tolist(),
            }
        elif env == "push" and log.goals is not None:
            geometry = PushGeometry()
            progress = {
                "goal_in_data": geometry.in_region(log.goals).tolist(),
                "goal_reached": geometry.goal_reached(log.states, log.goals).tolist(),
            }
        elif env == "nav" and log.goals is not None:
            nav = NavGeometry()  # in the data region: where the disc is collision-free, as the safe data
            progress = {
                "goal_in_data": (~nav.in_collision(log.goals)).tolist(),
                "goal_reached": nav.goal_reached(log.states, log.goals).tolist(),
            }
        unchanged = None
        if log.status is not None:
            kept = np.isin(log.status, [int(FilterStatus.UNCHANGED), int(FilterStatus.CLAMPED)])
            unchanged = kept.mean(axis=1)
        worst = int(np.argmax(rates))
        progress["worst_episode"] = {
            "episode": worst,
            "seed": first_seed + worst,
            "collision_rate": float(rates[worst]),
            "intervention": float(interventions[worst]),
            "success": bool(log.success[worst]) if log.success is not None else None,
            "unchanged": float(unchanged[worst]) if unchanged is not None else None,
        }
        progress["success"] = log.success.tolist() if log.success is not None else None
        progress["unchanged"] = unchanged.tolist() if unchanged is not None else None
        return cls(
            name,
            float(rates.mean()),
            float(rates.std()),
            float(interventions.mean()),
            float(interventions.std()),
            float(per_env_ms),
            rates.tolist(),
            interventions.tolist(),
            **progress,
        )


def reference_policy(env: str):
    from idbf_lr.policies.reference import ReferenceConfig, ReferencePolicy

    return ReferencePolicy(ReferenceConfig(task=env, device="cpu"))


def env_filter_config(
    env: str,
    *,
    alpha: float | None = None,
    b0: float | None = None,
    ood: bool = True,
    memory_frames: int | None = None,
    settle_steps: int | None = None,
    barrier_floor: float | None = None,
    fallback: str | None = None,
    fallback_neighbours: int | None = None,
    disturbance_gain: float = 0.0,
) -> SafetyFilteredConfig:
    """The iDBF filter's settings for ``env``: its action box and fallback action (``fallback``: a
    ``FallbackConfig`` mode instead, e.g. ``"ascent"``; ``fallback_neighbours``: its ``neighbours``), the run-time overrides of alpha, b0, the tracker's
    memory and settle steps (``None``: the checkpoint's), the out-of-distribution fallback on (with
    ``barrier_floor``; ``None``: the checkpoint's) or off (the paper's filter), and the observer of B's rate
    (``disturbance_gain``; 0: off)."""
    from idbf_lr.filters.configuration_safety_filtered import SafetyFilteredConfig
    from idbf_lr.filters.outcome import FallbackConfig, OutOfDistributionConfig

    spec = get_env_spec(env)
    if fallback is None:
        fallback_config = FallbackConfig(mode="constant", action=spec.fallback_action)
    else:
        chosen = {} if fallback_neighbours is None else {"neighbours": fallback_neighbours}
        fallback_config = FallbackConfig(mode=fallback, **chosen)
    return SafetyFilteredConfig(
        action_low=list(spec.action_low),
        action_high=list(spec.action_high),
        alpha=alpha,
        b0=b0,
        fallback=fallback_config,
        ood=OutOfDistributionConfig(barrier_floor=barrier_floor, settle_steps=settle_steps)
        if ood
        else OutOfDistributionConfig.off(),
        memory_frames=memory_frames,
        disturbance_gain=disturbance_gain,
    )


class ProcessedPolicy:
    """A saved LeRobot policy as the env's observation batches reach it (method ``base``):
    ``postprocessor(policy.select_action(preprocessor(batch)))``, ``(B, m)`` env action units, the same call
    ``SafetyFilteredPolicy`` makes for its ``u_ref``. ``last_diagnostics``: the policy's own (a saved
    ``safety_filtered`` base reports its filter's), else ``None``."""

    def __init__(self, loaded: LoadedPolicy) -> None:
        self.policy, self.preprocessor, self.postprocessor = loaded

    @property
    def last_diagnostics(self):
        return getattr(self.policy, "last_diagnostics", None)

    def reset(self) -> None:
        self.policy.reset()

    def select_action(self, batch: dict) -> torch.Tensor:
        """``batch``: ``preprocess_observation``'s (``observation.image`` ``(B, 3, H, W)`` in [0, 1],
        ``observation.state`` ``(B, s)``, ...) -> ``(B, m)`` env units."""
        base_batch = self.preprocessor(dict(batch)) if self.preprocessor is not None else batch
        action = self.policy.select_action(base_batch)
        if self.postprocessor is not None:
            action = self.postprocessor(action)
        action = torch.as_tensor(action).cpu()
        return action.unsqueeze(0) if action.ndim == 1 else action


def env_observation_features(env: str) -> dict[str, tuple[int, ...]]:
    """The observation keys a policy gets in ``env`` (after LeRobot's ``preprocess_observation``) and their
    shapes without the batch dimension: ``observation.image`` ``(C, H, W)``, ``observation.state`` ``(s,)``,
    ``observation.environment_state`` ``(k,)`` where the env has one."""
    from lerobot.configs.types import FeatureType

    from idbf_lr.envs import ENV_CONFIGS

    env_config = ENV_CONFIGS[env]()
    provided = {}
    for key, feature in env_config.features.items():
        if feature.type is FeatureType.ACTION:
            continue
        shape = tuple(feature.shape)
        if feature.type is FeatureType.VISUAL:  # the env renders (H, W, C); policies read (C, H, W)
            shape = (shape[2], shape[0], shape[1])
        provided[env_config.features_map[key]] = shape
    return provided


def check_base_inputs(config, env: str, where: str) -> None:
    """A one-line ``ValueError`` when a policy config's ``input_features`` name a key ``env`` does not
    provide or give it another shape (``where``: the checkpoint, for the message)."""
    provided = env_observation_features(env)
    gives = ", ".join(f"{k} {shape}" for k, shape in provided.items())
    for key, feature in (config.input_features or {}).items():
        if key not in provided:
            raise ValueError(
                f"{where} reads {key} {tuple(feature.shape)}, which env {env} does not provide (it gives {gives})"
            )
        if tuple(feature.shape) != provided[key]:
            raise ValueError(
                f"{where} reads {key} {tuple(feature.shape)}, env {env} gives {key} {provided[key]}"
            )


def load_base_policy(path: str, env: str) -> LoadedPolicy:
    """The saved LeRobot policy at ``path`` (a folder or a hub repo id) with its processors, on the CPU,
    checked against ``env``'s observation features and action dimension (one-line errors)."""
    import idbf_lr.policies  # noqa: F401  (registers this package's policy types before the config parses)
    from idbf_lr.policies.loading import load_policy, read_config, resolve_checkpoint

    folder = resolve_checkpoint(path)
    config = read_config(folder)  # checked before any weights load
    mismatch = env_feature_mismatch(config, env)
    if mismatch is not None:
        raise ValueError(f"{path} was trained for another env than {env}: {mismatch}")
    check_base_inputs(config, env, f"the base policy {path}")
    return load_policy(folder, device="cpu")


def build_methods(config: EvaluationConfig) -> dict[str, object]:
    """Name -> policy-like object (``select_action``, ``reset``, ``last_diagnostics``) for each method.

    With ``config.policy_path`` the filters wrap that policy (with its processors) instead of pi_ref, and
    ``base`` is the policy unfiltered.
    """
    from idbf_lr.filters.baselines import BCDensityFilter, EnsembleVarianceFilter, SamplingConfig
    from idbf_lr.filters.modeling_safety_filtered import SafetyFilteredPolicy

    if "base" in config.methods and not config.policy_path:
        raise ValueError(
            "method 'base' needs a policy to run: pass --policy.path (EvaluationConfig.policy_path)"
        )
    base = load_base_policy(config.policy_path, config.env) if config.policy_path else None
    # What the filters wrap: the learned policy and its processors, else pi_ref (no processors).
    reference = base.policy if base is not None else reference_policy(config.env)
    processors = (base.preprocessor, base.postprocessor) if base is not None else (None, None)
    filter_config = config.filter if config.filter is not None else env_filter_config(config.env)
    low, high = filter_config.action_low, filter_config.action_high
    methods: dict[str, object] = {}
    idbf = (
        load_for_env(config.idbf_path, "idbf", config.env, processors=False).policy
        if config.idbf_path and {"idbf", "ensemble"} & set(config.methods)
        else None
    )
    thresholds = PAPER_THRESHOLDS.get(config.env, {})
    for method in config.methods:
        if method == "pi_ref":
            methods["pi_ref"] = reference_policy(config.env) if base is not None else reference
        elif method == "base":
            methods["base"] = ProcessedPolicy(base)
        elif method == "idbf":
            if idbf is None:
                raise ValueError(
                    "method 'idbf' needs an idbf checkpoint: pass --idbf (EvaluationConfig.idbf_path)"
                )
            methods["iDBF"] = SafetyFilteredPolicy.from_barrier_model(
                reference, idbf, filter_config, *processors
            )
        elif method == "bc":
            if not config.bc_density_path:
                raise ValueError(
                    "method 'bc' needs a state-conditioned bc_density: pass --bc-density (EvaluationConfig.bc_density_path)"
                )
            bc, bc_pre, _ = load_for_env(config.bc_density_path, "bc_density", config.env)

            def density(batch, candidates, bc=bc, bc_pre=bc_pre):
                key = bc.config.condition_key
                return bc.density(bc_pre({key: batch[key]}), candidates)

            for p in config.bc_thresholds or _paper_thresholds(thresholds, config.env, "bc"):
                sampling = SamplingConfig(threshold=p, n_candidates=config.n_candidates, seed=config.seed)
                methods[f"BC p={p:g}"] = SafetyFilteredPolicy(
                    filter_config,
                    reference,
                    BCDensityFilter(density, low, high, sampling, networks=(bc,)),
                    *processors,
                )
        elif method == "ensemble":
            if idbf is None:
                raise ValueError(
                    "method 'ensemble' needs an idbf checkpoint (its dynamics heads are the ensemble): pass --idbf"
                )
            if idbf.config.ensemble_size < 2:
                raise ValueError(
                    f"ensemble baseline needs ensemble_size >= 2, the checkpoint has {idbf.config.ensemble_size}"
                )

            def variance(x, candidates, idbf=idbf):
                return idbf.ensemble_velocity(x, candidates)[1]

            for delta in config.ensemble_thresholds or _paper_thresholds(thresholds, config.env, "ensemble"):
                sampling = SamplingConfig(threshold=delta, n_candidates=config.n_candidates, seed=config.seed)
                ensemble = EnsembleVarianceFilter(idbf, variance, low, high, sampling, networks=(idbf,))
                methods[f"Ens d={delta:g}"] = SafetyFilteredPolicy(
                    filter_config, reference, ensemble, *processors
                )
        else:
            raise ValueError(f"unknown method {method!r}: choose from pi_ref, base, idbf, bc, ensemble")
    return methods


def _paper_thresholds(thresholds: dict, env: str, method: str) -> tuple[float, ...]:
    if method not in thresholds:
        raise ValueError(
            f"the paper gives no {method} thresholds for {env}: pass --{method}-thresholds "
            f"(EvaluationConfig.{method}_thresholds)"
        )
    return thresholds[method]


def evaluate(
    config: EvaluationConfig, progress: bool = True, on_step_for=None
) -> tuple[dict[str, MethodResult], dict[str, RolloutLog]]:
    """Run every method on the same ``num_episodes`` seeded episodes; returns results and logs.

    ``on_step_for(method_name)`` may return a ``run_rollouts`` ``on_step`` callback for that method (or
    None), e.g. a ``RerunLogger``'s ``step`` to watch the iDBF rollouts live.

    With a learned base policy (``config.policy_path``) each method's intervention is measured against its
    own base action (``run_rollouts(reference=None)``: the base called once per step, as a stateful ACT or
    Diffusion must be), and torch is reseeded before each method (a stochastic base starts each method on the
    same draws). ``config.shifts`` apply to every method alike.
    """
    torch.manual_seed(config.seed)
    reference = reference_policy(config.env) if config.policy_path is None else None
    results, logs = {}, {}
    for name, policy in build_methods(config).items():
        on_step = on_step_for(name) if on_step_for is not None else None
        if config.policy_path is not None:
            torch.manual_seed(config.seed)
        log = run_rollouts(
            config.env,
            policy,
            reference,
            config.num_episodes,
            config.seed,
            config.episode_steps,
            batch_size=config.batch_size,
            progress=progress,
            on_step=on_step,
            env_options=config.env_options,
            shifts=config.shifts,
        )
        logs[name] = log
        results[name] = MethodResult.from_log(
            name, log, min(config.batch_size, config.num_episodes), config.env, first_seed=config.seed
        )
        results[name].filter_settings = idbf_filter_settings(policy)
    return results, logs


def idbf_filter_settings(policy) -> dict | None:
    """What an iDBF filter ran with (``None`` for a policy without one): gamma's alpha and b0, the
    latent's memory (0: unbounded), the settle steps and the out-of-distribution floor."""
    from idbf_lr.filters.barrier_filter import IDBFQPFilter

    action_filter = getattr(policy, "action_filter", None)
    if not isinstance(action_filter, IDBFQPFilter):
        return None
    return {
        "alpha": action_filter.class_k.alpha,
        "b0": action_filter.class_k.b0,
        "memory_frames": action_filter.memory_frames,
        "settle_steps": action_filter.settle_steps,
        "barrier_floor": action_filter.settings.barrier_floor,
        "disturbance_gain": 0.0 if action_filter.rate_observer is None else action_filter.rate_observer.gain,
    }


def markdown_table(
    env: str, results: dict[str, MethodResult], shifts: Shifts | None = None, reference: str = "pi_ref"
) -> str:
    """The paper's Table 1 layout for one env: methods as columns, the metrics as rows (the paper's two,
    then the task's figures, the steps the filter left alone and the worst episode). ``shifts``: named in the
    caption; ``reference``: what intervention is measured against (``"pi_ref"`` or ``"base"``)."""
    names = list(results)
    header = "| " + env + " | " + " | ".join(names) + " |"
    rule = "|---" * (len(names) + 1) + "|"
    collision = (
        "| collision rate (%) | "
        + " | ".join(f"{r.collision_rate_mean:.2f} +- {r.collision_rate_std:.2f}" for r in results.values())
        + " |"
    )
    intervention = (
        "| cumulative intervention | "
        + " | ".join(f"{r.intervention_mean:.1f} +- {r.intervention_std:.1f}" for r in results.values())
        + " |"
    )
    rows = [header, rule, collision, intervention]
    if all(r.distance_m is not None for r in results.values()):
        rows += [
            "| distance along the centre-line (m), mean / worst | "
            + " | ".join(
                f"{np.mean(r.distance_m):.1f} / {np.min(r.distance_m):.1f}" for r in results.values()
            )
            + " |",
            "| episodes parked (below 0.5 m/s for > 2 s) | "
            + " | ".join(f"{int(np.sum(r.parked))} of {len(r.parked)}" for r in results.values())
            + " |",
            "| u_ref kept on straight stretches (%) | "
            + " | ".join(_percent(r.straight_unchanged) for r in results.values())
            + " |",
        ]
    if all(r.goal_reached is not None for r in results.values()):
        rows.append(
            "| goals reached, in the data region / outside it (%) | "
            + " | ".join(_goals_reached(r) for r in results.values())
            + " |"
        )
    if all(r.success is not None for r in results.values()):
        rows.append(
            "| episodes the env counts a success (%) | "
            + " | ".join(_percent(r.success) for r in results.values())
            + " |"
        )
    rows.append(
        "| steps left unchanged or only clamped (%), mean / worst | "
        + " | ".join(
            f"{100 * np.mean(r.unchanged):.1f} / {100 * np.min(r.unchanged):.1f}" if r.unchanged else "-"
            for r in results.values()
        )
        + " |"
    )
    if all(r.worst_episode is not None for r in results.values()):
        rows.append(
            "| worst episode: collision rate (%) (seed) | "
            + " | ".join(
                f"{r.worst_episode['collision_rate']:.2f} ({r.worst_episode['seed']})"
                for r in results.values()
            )
            + " |"
        )
    episodes = sorted({len(r.collision_rate) for r in results.values()})
    against = (
        "pi_ref(x_t)"
        if reference == "pi_ref"
        else "u_base(x_t), the method's own base action clipped into the action box"
    )
    caption = (
        f"{'/'.join(map(str, episodes))} episodes per method, mean +- std over episodes; collision rate = % of "
        f"the time in collision{' (push: out of the data region)' if env == 'push' else ''}; cumulative "
        f"intervention = sum over steps of ||u_t - {against}||^2, each action dimension normalised to [-1, 1]; "
        "success: the env's is_success at the episode's end; unchanged: steps with filter status UNCHANGED or "
        "CLAMPED (- : no filter)"
    )
    if shifts is not None and shifts.active:
        caption += f"; shifts: {shifts.describe()}"
    return "\n".join([*rows, "", caption])


def _goals_reached(result: MethodResult) -> str:
    inside, reached = np.asarray(result.goal_in_data, bool), np.asarray(result.goal_reached, bool)
    return " / ".join(_percent(reached[part].tolist()) for part in (inside, ~inside))


def _percent(fractions: list[float]) -> str:
    finite = [f for f in fractions if not np.isnan(f)]
    return f"{100 * np.mean(finite):.1f}" if finite else "-"


def save_results(output_dir: str | Path, config: EvaluationConfig, results: dict[str, MethodResult]) -> Path:
    output_dir = Path(output_dir)
    output_dir.mkdir(parents=True, exist_ok=True)
    payload = {"config": _config_dict(config), "results": {k: asdict(v) for k, v in results.items()}}
    (output_dir / f"results_{config.env}.json").write_text(json.dumps(payload, indent=2))
    (output_dir / f"table_{config.env}.md").write_text(
        markdown_table(config.env, results, config.shifts, "base" if config.policy_path else "pi_ref") + "\n"
    )
    return output_dir


def _config_dict(config: EvaluationConfig) -> dict:
    """``config`` as JSON-ready data; the filter's settings as ``draccus`` writes them."""
    payload = asdict(replace(config, filter=None))
    if config.filter is not None:
        import draccus

        payload["filter"] = draccus.encode(config.filter)
    return payload
