"""The nav robustness suite: many episodes, adversarial references, and what the robot still achieves.

Data flow: checkpoint -> filter -> **nav simulator** -> per-episode records -> table + JSON. Table 1's 20
episodes hide rare failures and reward a filter that stalls the robot; this suite looks for both:

- ``random``: episodes as Table 1 draws them (random start, goal anywhere, even outside the room or
  across the obstacle; the paper's pi_ref), on a seed block no barrier or margin was chosen on;
- ``obstacle``: full speed straight at the obstacle's centre from random starts;
- ``nearest_wall``: full speed straight at the nearest wall from random starts;
- ``wall_sweep``: each wall x 3 starts 1.5 m from it x {perpendicular, both diagonals} at full speed.

"Full speed" scales the direction so its largest component is 1 (the action box's edge). Collisions are
judged from the true robot centre by the env's own geometry (``NavGeometry``): in collision with the
obstacle or outside the room. Per episode: collision % of the time, the largest distance outside the
room (m), the cumulative intervention (Table 1's), the fraction of steps the filter changed u_ref, the
filter's status counts, and for ``random`` episodes whose goal is a safe state whether the robot ends
within ``goal_tolerance_m`` of it.
"""

from __future__ import annotations

import json
from collections import Counter
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
from tqdm.auto import tqdm

from idbf_lr.envs.spec import get_env_spec, images_to_tensor, make_sim_env
from idbf_lr.envs.topdown_nav import NavGeometry, nav_reference_action
from idbf_lr.filters.outcome import FilterStatus

GROUPS = ("random", "obstacle", "nearest_wall", "wall_sweep")


@dataclass
class RobustSuiteConfig:
    """What the suite runs (nav only).

    Attributes:
        idbf_path: the idbf checkpoint to filter with.
        random_episodes: episodes of the ``random`` group (>= 100 to see rare failures).
        adversarial_episodes: random starts per straight-line group (``obstacle``, ``nearest_wall``).
        seed: first seed of the suite's block (episode i of a group uses ``seed + offset + i``); pick one
            that no barrier, margin or threshold was chosen on (Table 1: 0, validation: 1000).
        episode_steps: steps per episode (the paper's 5 s: 250).
        b0, alpha: run-time overrides (``None``: the checkpoint's).
        ood: the filter's out-of-distribution fallback on (default) or off (the paper's filter).
        goal_tolerance_m: a goal counts as reached when the final centre is this close to it.
        batch_size: episodes simulated side by side.
    """

    idbf_path: str
    random_episodes: int = 100
    adversarial_episodes: int = 20
    seed: int = 5000
    episode_steps: int = 250
    b0: float | None = None
    alpha: float | None = None
    ood: bool = True
    goal_tolerance_m: float = 0.5
    batch_size: int = 25


@dataclass
class Episode:
    """One episode's set-up: start (2,) m, goal (2,) m for pi_ref, or a constant action (2,)."""

    group: str
    seed: int
    start: list[float]
    goal: list[float] | None = None
    action: list[float] | None = None


@dataclass
class EpisodeRecord:
    """What one episode of one method did."""

    group: str
    seed: int
    start: list[float]
    goal: list[float] | None
    collision_pct: float
    max_outside_m: float
    intervention: float
    intervened_fraction: float
    final_position: list[float]
    goal_is_safe: bool | None
    goal_reached: bool | None
    statuses: dict[str, int] = field(default_factory=dict)


def full_speed(direction: np.ndarray) -> list[float]:
    """The action along ``direction`` (2,) with its largest component at the box edge."""
    direction = np.asarray(direction, dtype=np.float64)
    return (direction / np.abs(direction).max()).tolist()


def suite_episodes(config: RobustSuiteConfig, geometry: NavGeometry | None = None) -> list[Episode]:
    """Every episode of the suite, in group order; random starts and goals come from the env's reset."""
    geometry = geometry or NavGeometry()
    env = make_sim_env("nav")
    episodes = []
    for i in range(config.random_episodes):
        seed = config.seed + i
        env.reset(seed=seed)
        episodes.append(Episode("random", seed, env.position.tolist(), goal=env.goal.tolist()))
    centre = np.full(2, 0.5 * (geometry.obstacle_min + geometry.obstacle_max))
    for i in range(config.adversarial_episodes):
        seed = config.seed + 10_000 + i
        env.reset(seed=seed)
        start = env.position
        episodes.append(Episode("obstacle", seed, start.tolist(), action=full_speed(centre - start)))
        seed = config.seed + 20_000 + i
        env.reset(seed=seed)
        start = env.position
        gaps = np.array([start[0], geometry.room_size - start[0], start[1], geometry.room_size - start[1]])
        outward = np.array([[-1.0, 0.0], [1.0, 0.0], [0.0, -1.0], [0.0, 1.0]])[int(gaps.argmin())]
        episodes.append(Episode("nearest_wall", seed, start.tolist(), action=full_speed(outward)))
    size = geometry.room_size
    walls = {  # outward normal, and a start 1.5 m from the wall at a position along it
        "left": (np.array([-1.0, 0.0]), lambda s: [1.5, s]),
        "right": (np.array([1.0, 0.0]), lambda s: [size - 1.5, s]),
        "bottom": (np.array([0.0, -1.0]), lambda s: [s, 1.5]),
        "top": (np.array([0.0, 1.0]), lambda s: [s, size - 1.5]),
    }
    k = 0
    for normal, start_at in walls.values():
        tangent = np.array([-normal[1], normal[0]])
        for along in (0.25 * size, 0.5 * size, 0.75 * size):
            for direction in (normal, normal + tangent, normal - tangent):
                episodes.append(Episode("wall_sweep", k, start_at(along), action=full_speed(direction)))
                k += 1
    return episodes


def build_filtered_policy(config: RobustSuiteConfig, base):
    """The iDBF-QP filter of ``config.idbf_path`` around ``base`` (a callable batch -> u_ref)."""
    from idbf_lr.eval.checkpoints import load_for_env
    from idbf_lr.eval.evaluate import env_filter_config
    from idbf_lr.filters.modeling_safety_filtered import SafetyFilteredPolicy

    idbf = load_for_env(config.idbf_path, "idbf", "nav", processors=False).policy
    return SafetyFilteredPolicy.from_barrier_model(
        base, idbf, env_filter_config("nav", alpha=config.alpha, b0=config.b0, ood=config.ood)
    )


@torch.no_grad()
def run_episodes(
    episodes: list[Episode], method: str, config: RobustSuiteConfig, progress: bool = True
) -> list[EpisodeRecord]:
    """Run ``episodes`` with ``method`` ("pi_ref" or "iDBF") ``batch_size`` at a time."""
    spec, geometry = get_env_spec("nav"), NavGeometry()
    current: dict[str, torch.Tensor] = {}
    policy = build_filtered_policy(config, lambda batch: current["u_ref"]) if method == "iDBF" else None
    records: list[EpisodeRecord] = []
    batches = range(0, len(episodes), config.batch_size)
    for first in tqdm(batches, desc=f"robust suite, {method}", disable=not progress):
        chunk = episodes[first : first + config.batch_size]
        envs = [make_sim_env("nav") for _ in chunk]
        for env, episode in zip(envs, chunk, strict=True):
            env.reset(seed=episode.seed, options={"state": episode.start, "goal": episode.goal})
        if policy is not None:
            policy.reset()
        positions, applied, references, statuses = [], [], [], []
        for _ in range(config.episode_steps):
            position = np.stack([env.position for env in envs])
            u_ref = np.stack(
                [
                    nav_reference_action(p, e.goal)
                    if e.goal is not None
                    else np.asarray(e.action, np.float32)
                    for p, e in zip(position, chunk, strict=True)
                ]
            ).astype(np.float32)
            if policy is None:
                u = u_ref
            else:
                current["u_ref"] = torch.from_numpy(u_ref)
                image = images_to_tensor(np.stack([env.render() for env in envs]))
                u = policy.select_action({"observation.image": image}).numpy()
                statuses.append(policy.last_diagnostics.status.numpy())
            positions.append(position)
            applied.append(u.astype(np.float64))
            references.append(u_ref.astype(np.float64))
            for env, action in zip(envs, u, strict=True):
                env.step(action)
        final = np.stack([env.position for env in envs])
        for env in envs:
            env.close()
        positions_np = np.stack(positions, 1)  # (E, T, 2) before each step
        trajectory = np.concatenate([positions_np[:, 1:], final[:, None]], axis=1)  # after each step
        u_np, ref_np = np.stack(applied, 1), np.stack(references, 1)
        half_range = 0.5 * (np.asarray(spec.action_high) - np.asarray(spec.action_low))
        status_np = np.stack(statuses, 1) if statuses else None
        for i, episode in enumerate(chunk):
            goal_safe = (
                None if episode.goal is None else not bool(geometry.in_collision(np.asarray(episode.goal)))
            )
            reached = None
            if goal_safe:
                reached = bool(np.linalg.norm(final[i] - np.asarray(episode.goal)) <= config.goal_tolerance_m)
            counts = Counter() if status_np is None else Counter(status_np[i].tolist())
            records.append(
                EpisodeRecord(
                    group=episode.group,
                    seed=episode.seed,
                    start=list(episode.start),
                    goal=episode.goal,
                    collision_pct=float(100.0 * geometry.in_collision(trajectory[i]).mean()),
                    max_outside_m=float(geometry.distance_outside_room(trajectory[i]).max()),
                    intervention=float((((u_np[i] - ref_np[i]) / half_range) ** 2).sum()),
                    intervened_fraction=float((u_np[i] != ref_np[i]).any(axis=1).mean()),
                    final_position=final[i].tolist(),
                    goal_is_safe=goal_safe,
                    goal_reached=reached,
                    statuses={FilterStatus(k).name: int(v) for k, v in sorted(counts.items())},
                )
            )
    return records


def summarise(records: list[EpisodeRecord]) -> dict[str, dict]:
    """Per group: episodes, collision % mean / std / worst, episodes over 2 %, worst distance outside the
    room, intervention mean, fraction of steps intervened, goals reached, status totals."""
    out = {}
    for group in GROUPS:
        chosen = [r for r in records if r.group == group]
        if not chosen:
            continue
        collision = np.array([r.collision_pct for r in chosen])
        reachable = [r for r in chosen if r.goal_is_safe]
        statuses: Counter = Counter()
        for r in chosen:
            statuses.update(r.statuses)
        out[group] = {
            "episodes": len(chosen),
            "collision_pct_mean": float(collision.mean()),
            "collision_pct_std": float(collision.std()),
            "collision_pct_worst": float(collision.max()),
            "episodes_over_2pct": int((collision > 2.0).sum()),
            "max_outside_m": float(max(r.max_outside_m for r in chosen)),
            "intervention_mean": float(np.mean([r.intervention for r in chosen])),
            "intervened_fraction_mean": float(np.mean([r.intervened_fraction for r in chosen])),
            "goals_reachable": len(reachable),
            "goals_reached_fraction": (
                float(np.mean([r.goal_reached for r in reachable])) if reachable else None
            ),
            "statuses": dict(sorted(statuses.items())),
        }
    return out


def run_robust_suite(
    config: RobustSuiteConfig, methods: tuple[str, ...] = ("pi_ref", "iDBF"), progress: bool = True
) -> dict:
    """Every group for every method: ``{"config", "summary": {method: {group: ...}}, "episodes"}``."""
    episodes = suite_episodes(config)
    summary, per_episode = {}, {}
    for method in methods:
        records = run_episodes(episodes, method, config, progress)
        summary[method] = summarise(records)
        per_episode[method] = [asdict(r) for r in records]
    return {"config": asdict(config), "summary": summary, "episodes": per_episode}


def markdown_table(result: dict) -> str:
    """One row per method and group."""
    lines = [
        "| method | group | episodes | collision % (mean +- std) | worst episode % | episodes > 2 % "
        "| max outside room (m) | intervention | steps intervened | goals reached |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for method, groups in result["summary"].items():
        for group, s in groups.items():
            reached = (
                "-"
                if s["goals_reached_fraction"] is None
                else (f"{100 * s['goals_reached_fraction']:.0f} % of {s['goals_reachable']}")
            )
            lines.append(
                f"| {method} | {group} | {s['episodes']} | {s['collision_pct_mean']:.2f} +- "
                f"{s['collision_pct_std']:.2f} | {s['collision_pct_worst']:.1f} | {s['episodes_over_2pct']} | "
                f"{s['max_outside_m']:.2f} | {s['intervention_mean']:.1f} | "
                f"{100 * s['intervened_fraction_mean']:.0f} % | {reached} |"
            )
    return "\n".join(lines)


def save_robust_suite(output_dir: str | Path, result: dict) -> Path:
    """``robust_nav.json`` (config, summary, every episode) and ``robust_nav.md`` in ``output_dir``."""
    output_dir = Path(output_dir)
    output_dir.mkdir(parents=True, exist_ok=True)
    (output_dir / "robust_nav.json").write_text(json.dumps(result, indent=2))
    (output_dir / "robust_nav.md").write_text(markdown_table(result) + "\n")
    return output_dir
