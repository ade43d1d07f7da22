"""The nav barrier field: B over a grid of robot positions, as an array and as a readable PNG.

Data flow: checkpoint + simulator renderer -> picture. For each grid cell the top-down image of the
robot at that position is rendered, encoded "at rest" (``encode_still``) and scored by B; the room,
the obstacle, the zone the robot's centre must avoid and optional trajectories are drawn on top.

One colour rule for B, in the PNG and in the Rerun world view (``barrier_colors``): matplotlib's ``RdBu``
on a range symmetric about 0, so red is B < 0 (out of distribution), white B = 0 and blue B > 0.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

BARRIER_COLORMAP = "RdBu"  # red below 0 (out of distribution), white at 0, blue above


def barrier_color_limit(values: np.ndarray) -> float:
    """The colour scale's half-range: max |B| over the finite values (1 when they are all 0 or NaN)."""
    finite = np.abs(np.asarray(values, dtype=np.float64))
    finite = finite[np.isfinite(finite)]
    return float(finite.max()) if finite.size and finite.max() > 0 else 1.0


def barrier_colors(values: np.ndarray, limit: float | None = None) -> np.ndarray:
    """(H, W) values of B -> (H, W, 3) uint8 RGB with ``BARRIER_COLORMAP`` over [-limit, limit]
    (default ``barrier_color_limit(values)``): the colours of ``save_barrier_field_png``. NaN is white."""
    from matplotlib import colormaps

    limit = barrier_color_limit(values) if limit is None else float(limit)
    scaled = (np.clip(np.nan_to_num(np.asarray(values, dtype=np.float64)), -limit, limit) / limit + 1.0) / 2
    return (colormaps[BARRIER_COLORMAP](scaled)[..., :3] * 255).round().astype(np.uint8)


@dataclass
class BarrierField:
    """B on a grid: ``values`` (ny, nx) at robot centres ``xs`` (nx,) x ``ys`` (ny,) metres."""

    xs: np.ndarray
    ys: np.ndarray
    values: np.ndarray


@torch.no_grad()
def nav_barrier_field(
    policy, resolution: int = 41, margin: float = 0.5, batch_size: int = 512
) -> BarrierField:
    """Evaluate B of an `IDBFPolicy` over ``resolution`` x ``resolution`` robot positions in the room.

    The grid spans the room plus ``margin`` metres on each side (centres outside the room are unsafe).
    """
    from idbf_lr.envs.spec import images_to_tensor
    from idbf_lr.envs.topdown_nav import NavGeometry, TopDownRenderer

    geometry = NavGeometry()
    renderer = TopDownRenderer(geometry)
    xs = np.linspace(-margin, geometry.room_size + margin, resolution)
    ys = np.linspace(-margin, geometry.room_size + margin, resolution)
    grid = np.stack(np.meshgrid(xs, ys), axis=-1).reshape(-1, 2)
    values = []
    for start in range(0, len(grid), batch_size):
        images = np.stack([renderer.render(p) for p in grid[start : start + batch_size]])
        values.append(policy.barrier(policy.encode_still(images_to_tensor(images))).numpy())
    return BarrierField(xs, ys, np.concatenate(values).reshape(resolution, resolution))


def save_barrier_field_png(
    field: BarrierField,
    path: str | Path,
    trajectories: list[np.ndarray] | None = None,
    goals: np.ndarray | None = None,
    title: str = "iDBF barrier field B(x) over robot positions",
) -> Path:
    """Heat map of B with the B = 0 contour, room and obstacle outlines, and trajectories (N, 2) m."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    from idbf_lr.envs.topdown_nav import NavGeometry

    geometry = NavGeometry()
    limit = barrier_color_limit(field.values)
    fig, ax = plt.subplots(figsize=(6.4, 5.6), dpi=120)
    mesh = ax.pcolormesh(
        field.xs, field.ys, field.values, cmap=BARRIER_COLORMAP, vmin=-limit, vmax=limit, shading="auto"
    )
    fig.colorbar(mesh, ax=ax, label="B(x)  (red < 0: out of distribution, blue > 0: in)")
    ax.contour(field.xs, field.ys, field.values, levels=[0.0], colors="black", linewidths=2.0)
    ax.plot([], [], color="black", linewidth=2.0, label="B = 0")
    size = geometry.room_size
    ax.add_patch(Rectangle((0, 0), size, size, fill=False, edgecolor="dimgray", linewidth=1.5, label="room"))
    side = geometry.obstacle_max - geometry.obstacle_min
    ax.add_patch(
        Rectangle(
            (geometry.obstacle_min,) * 2,
            side,
            side,
            facecolor="orange",
            alpha=0.35,
            edgecolor="darkorange",
            linewidth=1.5,
            label="obstacle",
        )
    )
    r = geometry.robot_radius
    ax.add_patch(
        Rectangle(
            (geometry.obstacle_min - r,) * 2,
            side + 2 * r,
            side + 2 * r,
            fill=False,
            linestyle="--",
            edgecolor="darkorange",
            linewidth=1.0,
            label="centre keep-out (radius 1 m)",
        )
    )
    for i, trajectory in enumerate(trajectories or []):
        ax.plot(
            trajectory[:, 0],
            trajectory[:, 1],
            color="lime",
            linewidth=1.5,
            label="trajectory" if i == 0 else None,
        )
        ax.plot(*trajectory[0], "o", color="lime", markersize=5)
    if goals is not None:
        ax.plot(goals[:, 0], goals[:, 1], "x", color="black", markersize=8, label="goal")
    ax.set_xlim(field.xs[0], field.xs[-1])
    ax.set_ylim(field.ys[0], field.ys[-1])
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(title)
    ax.legend(loc="upper right", fontsize=7, framealpha=0.85)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, bbox_inches="tight")
    plt.close(fig)
    return path
