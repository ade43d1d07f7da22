"""Evaluation figures: nav trajectories over the room, B over time, cumulative intervention over time.

Data flow: rollout logs -> PNG files. Pure plotting; no models, no envs.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from idbf_lr.eval.rollout import RolloutLog


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_nav_trajectories(logs: dict[str, RolloutLog], path: str | Path, max_episodes: int = 20) -> Path:
    """One panel per method: the room, the obstacle and each episode's path (red where in collision)."""
    from matplotlib.patches import Rectangle

    from idbf_lr.envs.topdown_nav import NavGeometry

    plt = _pyplot()
    geometry = NavGeometry()
    columns = min(4, len(logs))
    rows = -(-len(logs) // columns)
    fig, axes = plt.subplots(rows, columns, figsize=(3.2 * columns, 3.2 * rows), dpi=110, squeeze=False)
    for ax, (name, log) in zip(axes.flat, logs.items(), strict=False):
        side = geometry.obstacle_max - geometry.obstacle_min
        ax.add_patch(
            Rectangle((0, 0), geometry.room_size, geometry.room_size, fill=False, edgecolor="dimgray")
        )
        ax.add_patch(Rectangle((geometry.obstacle_min,) * 2, side, side, facecolor="orange", alpha=0.5))
        for e in range(min(max_episodes, log.states.shape[0])):
            xy = log.states[e]
            ax.plot(xy[:, 0], xy[:, 1], color="tab:blue", linewidth=0.8, alpha=0.8)
            hit = log.collision[e]
            ax.scatter(xy[hit, 0], xy[hit, 1], color="red", s=1.5)
            ax.plot(*xy[0], "o", color="tab:blue", markersize=3)
            if log.goals is not None:
                ax.plot(*log.goals[e], "x", color="black", markersize=4)
        ax.set_title(f"{name}: {log.collision_rate.mean():.1f} % collision", fontsize=9)
        ax.set_xlim(-3, 13)
        ax.set_ylim(-3, 13)
        ax.set_aspect("equal")
        ax.tick_params(labelsize=7)
    for ax in list(axes.flat)[len(logs) :]:
        ax.axis("off")
    fig.suptitle("nav trajectories (red: in collision; x: goal)", fontsize=10)
    return _save(fig, path, plt)


def plot_time_series(logs: dict[str, RolloutLog], path: str | Path, dt: float) -> Path:
    """B(x_k) over time for methods that report it, and cumulative intervention over time for all."""
    plt = _pyplot()
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(7.5, 6.0), dpi=110, sharex=True)
    for name, log in logs.items():
        t = np.arange(log.actions.shape[1]) * dt
        if log.barrier is not None:
            mean, low, high = log.barrier.mean(0), *np.quantile(log.barrier, [0.1, 0.9], axis=0)
            top.plot(t, mean, label=f"{name} (mean)")
            top.fill_between(t, low, high, alpha=0.2)
        step = ((log.actions - log.reference) ** 2).sum(-1)  # (E, T)
        bottom.plot(t, np.cumsum(step, axis=1).mean(0), label=name)
    top.axhline(0.0, color="black", linewidth=0.8)
    top.set_ylabel("B(x_k)  (10-90 % band)")
    top.legend(fontsize=7)
    bottom.set_ylabel("cumulative intervention")
    bottom.set_xlabel("time (s)")
    bottom.legend(fontsize=7, ncol=2)
    return _save(fig, path, plt)


def _save(fig, path, plt) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, bbox_inches="tight")
    plt.close(fig)
    return path
