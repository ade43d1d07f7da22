"""Live Rerun views of filtered rollouts: camera, B(x_k), u_ref vs u, residuals, status, and the nav world.

Data flow: filter diagnostics -> viewer. ``RerunLogger.step`` is meant as ``run_rollouts(on_step=...)``.
Timelines: ``step`` (within an episode), ``time`` (s) and ``frame`` (a counter over the whole recording,
so batches and methods logged one after the other never share rows). Entity paths:

    camera                      the 64 x 64 observation of env 0
    barrier/B                   B(x_k) of env 0; barrier/all_envs: B of every env of the batch; barrier/zero
                                and barrier/b0 the lines B = 0 and B = b0 (after ``set_margin``)
    action/u_ref/<dim>, action/u/<dim>        env 0, env action units
    filter/residual_before, filter/residual_after, filter/intervention, filter/status      env 0
    world/room, world/obstacle  (nav) the room and the obstacle, metres, drawn with y up
    world/corridor/outer, world/corridor/inner   (driving) the corridor's two walls, metres, y up
    world/<method>/episode_<k>/robot, .../path   one entity per episode: the robot (nav: radius 1 m) or
                                the car (driving: its footprint radius, and .../heading an arrow), coloured
                                by the filter's status (green u_ref kept, yellow clamped to the box, orange
                                projected by the barrier, red relaxed or fallback
                                or relaxed), and its path so far
    world/barrier_field/heat    (nav) B over robot positions as a coloured image in world coordinates
                                (blue B < 0, red B > 0); world/barrier_field/zero and .../margin the B = 0
                                and B = b0 contours; barrier_field/values the field as a tensor
    barrier_field               the nav heat map picture (the PNG the demo also writes)

A default blueprint lays out the camera, the world and the three time series.
"""

from __future__ import annotations

import logging
import os
import sys
from pathlib import Path

import numpy as np

from idbf_lr.filters.outcome import FilterStatus, falls_back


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
        self.margin: float | None = None  # b0, drawn as a line next to B once set_margin is called
        # Driving: the corridor, env 0's arc length along its centre-line at the last step and its progress
        # so far (m).
        self._corridor = None
        if env == "driving":
            from idbf_lr.envs.ego_driving import CorridorGeometry

            self._corridor = CorridorGeometry()
        self._arc: float | None = None
        self._progress = 0.0
        self.stream.send_blueprint(self.blueprint())
        if env == "nav":
            self._log_nav_world()
        elif env == "driving":
            self._log_driving_world()

    def blueprint(self):
        """The default layout: camera and world view; B (with its 0 and b0 lines), u_ref vs u, the filter."""
        import rerun.blueprint as rrb

        views = [rrb.Spatial2DView(origin="/camera", name="camera")]
        if self.env in ("nav", "driving"):
            views.append(rrb.Spatial2DView(origin="/world", name="world (m)"))
        return rrb.Blueprint(
            rrb.Horizontal(
                rrb.Vertical(*views),
                rrb.Vertical(
                    rrb.TimeSeriesView(origin="/barrier", name="B"),
                    rrb.TimeSeriesView(origin="/action", name="u_ref vs u"),
                    rrb.TimeSeriesView(origin="/filter", name="filter"),
                    *([rrb.TimeSeriesView(origin="/car", name="car")] if self.env == "driving" else []),
                ),
            ),
            collapse_panels=True,
        )

    def _world_xy(self, points: np.ndarray) -> np.ndarray:
        """Metres (x, y up) -> Rerun 2D coordinates (y down): nav's room top edge at 0, driving's y negated."""
        points = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        if self.env == "driving":
            return np.stack([points[:, 0], -points[:, 1]], axis=1)
        from idbf_lr.envs.topdown_nav import NavGeometry

        return np.stack([points[:, 0], NavGeometry().room_size - points[:, 1]], axis=1)

    def _log_driving_world(self) -> None:
        g, rr = self._corridor, self.rr
        for name, half in (("outer", g.outer_half_size), ("inner", g.inner_half_size)):
            self.stream.log(
                f"world/corridor/{name}",
                rr.Boxes2D(mins=[[-half, -half]], sizes=[[2 * half, 2 * half]], colors=[[120, 120, 120]]),
                static=True,
            )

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

    def _log_robots(
        self, t: int, positions: np.ndarray, status: np.ndarray | None, headings: np.ndarray | None = None
    ) -> None:
        """Each env's robot (coloured by status) and its path so far, one entity per episode:
        ``world/<method>/episode_<k>`` with k counting the method's episodes across batches; ``headings``
        (B,) rad (driving) adds an arrow along the car."""
        rr = self.rr
        radius = 1.0 if self.env != "driving" else 0.6
        if t == 0:  # run_rollouts starts a new batch of episodes
            self.first_episode += len(self.paths)
            self.paths = [[] for _ in positions]
        colors = np.tile([40, 170, 60], (len(positions), 1))
        if status is not None:
            colors[status == FilterStatus.PROJECTED] = [240, 150, 30]
            colors[status == FilterStatus.CLAMPED] = [230, 210, 50]  # the action box alone acted
            colors[falls_back(status) | (status == FilterStatus.RELAXED)] = [220, 40, 40]
        for i, (position, color) in enumerate(zip(self._world_xy(positions), colors, strict=True)):
            path = f"world/{self.method}/episode_{self.first_episode + i}"
            self.paths[i].append(position)
            self.stream.log(f"{path}/robot", rr.Points2D([position], radii=radius, colors=[color]))
            if headings is not None:  # y is negated in the view, so is the heading's y component
                arrow = 1.5 * np.array([np.cos(headings[i]), -np.sin(headings[i])])
                self.stream.log(
                    f"{path}/heading", rr.Arrows2D(origins=[position], vectors=[arrow], colors=[color])
                )
            if len(self.paths[i]) > 1:
                self.stream.log(f"{path}/path", rr.LineStrips2D([np.stack(self.paths[i])], colors=[color]))

    def _log_car(self, t: int, state: np.ndarray) -> None:
        """Env 0's speed (m/s) and distance driven along the centre-line since its episode began (m)."""
        arc = self._corridor.project(state[:2])
        if t == 0 or self._arc is None:
            self._progress = 0.0
        else:
            self._progress += float(self._corridor.arc_step(self._arc, arc))
        self._arc = arc
        self.stream.log("car/speed", self.rr.Scalars(float(state[3])))
        self.stream.log("car/progress", self.rr.Scalars(self._progress))

    def set_margin(self, b0: float) -> None:
        """Draw ``barrier/zero`` (0) and ``barrier/b0`` (the filter's margin) next to B at every step."""
        self.margin = float(b0)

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
        if self.env in ("nav", "driving") and state is not None:
            state = np.asarray(state)
            status = None if diagnostics is None else diagnostics.status.numpy()
            self._log_robots(t, state[:, :2], status, state[:, 2] if self.env == "driving" else None)
            if self.env == "driving":
                self._log_car(t, state[0])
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
        if diagnostics.barrier is not None and self.margin is not None:
            s.log("barrier/zero", rr.Scalars(0.0))
            s.log("barrier/b0", rr.Scalars(self.margin))
        if diagnostics.barrier is not None and len(diagnostics.barrier) > 1:
            s.log("barrier/all_envs", rr.Scalars(diagnostics.barrier.numpy().astype(np.float64)))

    def log_barrier_field_values(self, field, b0: float | None = None) -> None:
        """A ``BarrierField`` as data: its values as a tensor, a coloured image of B placed in the world view
        (one pixel per grid cell), and its B = 0 and (``b0`` given) B = b0 contours there."""
        from contourpy import contour_generator

        rr = self.rr
        self.stream.log(
            "barrier_field/values", rr.Tensor(field.values, dim_names=["y (row)", "x (column)"]), static=True
        )
        dx, dy = float(field.xs[1] - field.xs[0]), float(field.ys[1] - field.ys[0])
        top_left = self._world_xy([[field.xs[0] - dx / 2, field.ys[-1] + dy / 2]])[0]
        self.stream.log(
            "world/barrier_field/heat",
            rr.Transform3D(translation=[top_left[0], top_left[1], 0.0], scale=[dx, dy, 1.0]),
            static=True,
        )
        self.stream.log(
            "world/barrier_field/heat",
            rr.Image(_diverging_colors(field.values[::-1]), draw_order=-10.0, opacity=0.8),
            static=True,
        )
        generator = contour_generator(field.xs, field.ys, field.values)
        for name, level, color in (("zero", 0.0, [0, 0, 0]), ("margin", b0, [255, 255, 255])):
            if level is None:
                continue
            strips = [self._world_xy(line) for line in generator.lines(level) if len(line) > 1]
            if strips:
                self.stream.log(
                    f"world/barrier_field/{name}", rr.LineStrips2D(strips, colors=[color]), static=True
                )

    def log_barrier_field(self, png_path: str | Path) -> None:
        """Show the saved barrier-field PNG in the viewer."""
        from PIL import Image

        self.stream.log(
            "barrier_field", self.rr.Image(np.asarray(Image.open(png_path).convert("RGB"))), static=True
        )

    def close(self) -> None:
        self.stream.flush()


def _diverging_colors(values: np.ndarray) -> np.ndarray:
    """(H, W) values -> (H, W, 3) uint8: blue below 0, white at 0, red above (scaled by max |value|)."""
    scale = float(np.nanmax(np.abs(values))) or 1.0
    v = np.clip(np.nan_to_num(values) / scale, -1.0, 1.0)[..., None]
    red, white, blue = np.array([200, 40, 40]), np.array([245, 245, 245]), np.array([40, 80, 200])
    colors = np.where(v >= 0, white + v * (red - white), white - v * (blue - white))
    return colors.astype(np.uint8)
