"""The driving runs seen from above: the corridor's walls and each method's paths, collisions marked.

Data flow: rollout logs -> picture (what ``idbf-lr demo --env driving`` writes next to its recording).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np


def save_driving_runs_png(
    paths: dict[str, np.ndarray],
    collisions: dict[str, np.ndarray],
    path: str | Path,
    title: str = "egocentric driving seen from above",
) -> Path:
    """One panel per method: corridor walls, every episode's path and the steps in collision (red).

    Args:
        paths: method -> (E, T, 2) car positions, metres.
        collisions: method -> (E, T) bool, in collision after each step.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    from idbf_lr.envs.ego_driving import CorridorGeometry

    g = CorridorGeometry()
    fig, axes = plt.subplots(1, len(paths), figsize=(4.2 * len(paths), 4.4), squeeze=False)
    for ax, (method, xy) in zip(axes[0], paths.items(), strict=True):
        for half in (g.outer_half_size, g.inner_half_size):
            ax.add_patch(Rectangle((-half, -half), 2 * half, 2 * half, fill=False, lw=1.5, color="0.3"))
        hit = collisions[method]
        for episode, (trajectory, touched) in enumerate(zip(xy, hit, strict=True)):
            ax.plot(trajectory[:, 0], trajectory[:, 1], lw=1.0, color=f"C{episode % 10}")
            ax.plot(*trajectory[0], "o", ms=3, color=f"C{episode % 10}")
            if touched.any():
                ax.plot(trajectory[touched, 0], trajectory[touched, 1], ".", ms=2, color="red")
        ax.set_title(f"{method}: {100 * hit.mean():.1f} % of the time in collision", fontsize=9)
        ax.set_aspect("equal")
        limit = g.outer_half_size + 1.0
        ax.set_xlim(-limit, limit)
        ax.set_ylim(-limit, limit)
        ax.set_xlabel("x (m)")
    axes[0][0].set_ylabel("y (m)")
    fig.suptitle(title)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
