"""Live Rerun views of filtered rollouts: camera, B(x_k), u_ref vs u, residuals, status, and the nav world.

Data flow: filter diagnostics -> viewer. ``RerunLogger.step`` is meant as ``run_rollouts(on_step=...)``.
Timelines: ``step`` (within an episode), ``time`` (s) and ``frame`` (a counter over the whole recording,
so batches and methods logged one after the other never share rows). Entity paths:

    camera                      the 64 x 64 observation of env 0
    barrier/B                   B(x_k) of env 0; barrier/all_envs: B of every env of the batch
    action/u_ref/<dim>, action/u/<dim>        env 0, env action units
    filter/residual_before, filter/residual_after, filter/intervention, filter/status      env 0
    world/room, world/obstacle  (nav) the room and the obstacle, metres, drawn with y up
    world/<method>/episode_<k>/robot, .../path   (nav) one entity per episode: the robot (radius 1 m),
                                coloured by the filter's status (green u_ref kept, orange projected, red
                                fallback or relaxed), and its path so far
    world/barrier_field/zero    (nav) the B = 0 contour of a barrier field; barrier_field/values the field
    barrier_field               the nav heat map picture (the PNG the demo also writes)

A default blueprint lays out the camera, the world and the three time series.
"""

from __future__ import annotations

import logging
import os
import sys
from pathlib import Path

import numpy as np


def headless() -> bool:
    """True on a Linux machine without an X or Wayland display (a spawned viewer would fail there)."""
    return sys.platform.startswith("linux") and not (
        os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
    )


class RerunLogger:
    """Record to a spawned viewer (``mode="spawn"``), an .rrd file (``"save"``) or a served web viewer."""

    def __init__(
        self,
        application_id: str = "idbf_lr",
        mode: str = "save",
        path: str | Path | None = None,
        action_names: tuple[str, ...] = ("u0", "u1"),
        fps: float = 50.0,
        env: str | None = None,
    ):
        import rerun as rr

        if mode not in ("spawn", "save", "serve"):
            raise ValueError(f"rerun mode must be 'spawn', 'save' or 'serve', got {mode!r}")
        if mode == "save" and path is None:
            raise ValueError("rerun mode 'save' needs a path for the .rrd file")
        if mode == "spawn" and headless():
            if path is None:
                raise ValueError(
                    "no display to spawn a Rerun viewer on: use mode 'save' (with a path) or 'serve'"
                )
            logging.warning("no display to spawn a Rerun viewer on: saving the recording to %s instead", path)
            mode = "save"
        self.mode = mode
        self.rr = rr
        self.stream = rr.RecordingStream(application_id)
        if mode == "spawn":
            self.stream.spawn()
        elif mode == "save":
            Path(path).parent.mkdir(parents=True, exist_ok=True)
            self.stream.save(str(path))
        else:
            self.stream.serve_web()
        self.path = Path(path) if path is not None else None
        self.action_names = action_names
        self.dt = 1.0 / fps
        self.episode = 0
        self.frame = 0
        self.method = "rollout"
        self.first_episode, self.paths = 0, []  # the method's episode counter and the current batch's paths
        self.env = env
        self.stream.send_blueprint(self._blueprint())
        if env == "nav":
            self._log_nav_world()

    def _blueprint(self):
        import rerun.blueprint as rrb

        views = [rrb.Spatial2DView(origin="/camera", name="camera")]
        if self.env == "nav":
            views.append(rrb.Spatial2DView(origin="/world", name="world (m)"))
        return rrb.Blueprint(
            rrb.Horizontal(
                rrb.Vertical(*views),
                rrb.Vertical(
                    rrb.TimeSeriesView(origin="/barrier", name="B"),
                    rrb.TimeSeriesView(origin="/action", name="u_ref vs u"),
                    rrb.TimeSeriesView(origin="/filter", name="filter"),
                ),
            ),
            collapse_panels=True,
        )

    @staticmethod
    def _world_xy(points: np.ndarray) -> np.ndarray:
        """Metres (x, y up) -> Rerun 2D coordinates (y down): the room's top edge at the top."""
        from idbf_lr.envs.topdown_nav import NavGeometry

        points = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        return np.stack([points[:, 0], NavGeometry().room_size - points[:, 1]], axis=1)

    def _log_nav_world(self) -> None:
        from idbf_lr.envs.topdown_nav import NavGeometry

        g, rr = NavGeometry(), self.rr
        self.stream.log(
            "world/room",
            rr.Boxes2D(mins=[[0.0, 0.0]], sizes=[[g.room_size] * 2], colors=[[120, 120, 120]]),
            static=True,
        )
        side = g.obstacle_max - g.obstacle_min
        top_left = self._world_xy([[g.obstacle_min, g.obstacle_max]])
        self.stream.log(
            "world/obstacle",
            rr.Boxes2D(mins=top_left, sizes=[[side, side]], colors=[[230, 150, 40]]),
            static=True,
        )

    def _log_robots(self, t: int, positions: np.ndarray, status: np.ndarray | None) -> None:
        """Each env's robot (radius 1 m, coloured by status) and its path so far, one entity per episode:
        ``world/<method>/episode_<k>`` with k counting the method's episodes across batches."""
        rr = self.rr
        if t == 0:  # run_rollouts starts a new batch of episodes
            self.first_episode += len(self.paths)
            self.paths = [[] for _ in positions]
        colors = np.tile([40, 170, 60], (len(positions), 1))
        if status is not None:
            colors[status == 1] = [240, 150, 30]
            colors[status >= 2] = [220, 40, 40]
        for i, (position, color) in enumerate(zip(self._world_xy(positions), colors, strict=True)):
            path = f"world/{self.method}/episode_{self.first_episode + i}"
            self.paths[i].append(position)
            self.stream.log(f"{path}/robot", rr.Points2D([position], radii=1.0, colors=[color]))
            if len(self.paths[i]) > 1:
                self.stream.log(f"{path}/path", rr.LineStrips2D([np.stack(self.paths[i])], colors=[color]))

    def new_episode(self, label: str) -> None:
        """Start the rollouts of ``label`` (a method name): an event, and their own world entity."""
        self.episode += 1
        self.method = label.replace(" ", "_")
        self.first_episode, self.paths = 0, []
        self.stream.log("events", self.rr.TextLog(f"episode {self.episode}: {label}"))

    def step(self, t: int, batch: dict, u, diagnostics) -> None:
        rr, s = self.rr, self.stream
        s.set_time("frame", sequence=self.frame)
        self.frame += 1
        s.set_time("step", sequence=t)
        s.set_time("time", duration=t * self.dt)
        state = batch.get("observation.state")
        if self.env == "nav" and state is not None:
            self._log_robots(
                t, np.asarray(state)[:, :2], None if diagnostics is None else diagnostics.status.numpy()
            )
        image = batch.get("observation.image")
        if image is not None:
            s.log("camera", rr.Image((image[0].permute(1, 2, 0).numpy() * 255).astype(np.uint8)))
        u = np.asarray(u)
        for i, name in enumerate(self.action_names):
            s.log(f"action/u/{name}", rr.Scalars(float(u[0, i])))
        if diagnostics is None:
            return
        u_ref = diagnostics.u_ref.numpy()
        for i, name in enumerate(self.action_names):
            s.log(f"action/u_ref/{name}", rr.Scalars(float(u_ref[0, i])))
        s.log("filter/intervention", rr.Scalars(float(diagnostics.intervention[0])))
        s.log("filter/status", rr.Scalars(float(diagnostics.status[0])))
        for name in ("barrier", "residual_before", "residual_after"):
            value = getattr(diagnostics, name)
            if value is not None:
                path = "barrier/B" if name == "barrier" else f"filter/{name}"
                s.log(path, rr.Scalars(float(value[0])))
        if diagnostics.barrier is not None and len(diagnostics.barrier) > 1:
            s.log("barrier/all_envs", rr.Scalars(diagnostics.barrier.numpy().astype(np.float64)))

    def log_barrier_field_values(self, field) -> None:
        """A ``BarrierField`` as data: its values as a tensor and its B = 0 contour in the world view."""
        from contourpy import contour_generator

        rr = self.rr
        self.stream.log(
            "barrier_field/values", rr.Tensor(field.values, dim_names=["y (row)", "x (column)"]), static=True
        )
        lines = contour_generator(field.xs, field.ys, field.values).lines(0.0)
        strips = [self._world_xy(line) for line in lines if len(line) > 1]
        if strips:
            self.stream.log(
                "world/barrier_field/zero", rr.LineStrips2D(strips, colors=[[0, 0, 0]]), static=True
            )

    def log_barrier_field(self, png_path: str | Path) -> None:
        """Show the saved barrier-field PNG in the viewer."""
        from PIL import Image

        self.stream.log(
            "barrier_field", self.rr.Image(np.asarray(Image.open(png_path).convert("RGB"))), static=True
        )

    def close(self) -> None:
        self.stream.flush()
