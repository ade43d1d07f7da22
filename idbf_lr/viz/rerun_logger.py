"""Rerun recordings of filtered rollouts: camera, B(x_k), u_ref vs u, residuals, status, and the 2-D world.

Data flow: filter diagnostics -> viewer. ``RerunLogger.step`` is meant as ``run_rollouts(on_step=...)``;
``new_episode(method)`` starts a method's rollouts. Every env of every batch is its own episode, numbered
per method in the order of ``run_rollouts``' seeds, so ``pi_ref`` episode k and ``iDBF`` episode k start
from the same state with the same goal. Timelines: ``step`` and ``time`` (s) within an episode. Entities:

    world/room, world/obstacle              (nav) the room and the obstacle, metres, drawn with y down
                                            (``world_xy``: the room's top edge at 0)
    world/corridor/outer, .../inner         (driving) the corridor's two walls, metres, y negated
    world/barrier_field/heat                (nav) B over robot positions as an image in world coordinates,
                                            ``barrier_field.barrier_colors``: red B < 0 (out of
                                            distribution), white 0, blue B > 0; .../zero and .../margin
                                            the B = 0 (black) and B = b0 (white) contours
    world/<method>/episode_<k>/robot        the robot (nav: its 1 m radius) or car (driving: 0.6 m) as a
                                            disc: a filtered method's coloured by its status
                                            (``STATUS_COLORS``), an unfiltered one in ``method_color``;
                                            (nav) labelled ``<method> <k>``
    world/<method>/episode_<k>/path/<n>     the path so far in ``method_color``, one strip per
                                            ``PATH_CHUNK`` steps; .../heading (driving) an arrow along the
                                            car; .../goal (nav) the goal
    episodes/<method>/episode_<k>/camera    the 64 x 64 observation (PNG-encoded)
    episodes/<method>/episode_<k>/barrier/B                 B(x_k)
    episodes/<method>/episode_<k>/action/u/<dim>, .../action/u_ref/<dim>     env action units
    episodes/<method>/episode_<k>/filter/residual_before, .../residual_after, .../intervention
    episodes/<method>/episode_<k>/status/<STATUS>           a point at the status's row
                                            (``STATUS_ROWS``) at each step with that status: a
                                            categorical series, one legend entry per status
    episodes/<method>/episode_<k>/car/speed, .../car/progress    (driving) m/s, m along the centre-line
    barrier/zero, barrier/b0                the lines B = 0 and B = b0 (after ``set_margin``)
    barrier_field/values                    (nav) the field as a tensor; barrier_field: the PNG picture
    legend                                  how to read the views (markdown)

The blueprint (``blueprint``, sent again at each new batch and at ``close``) opens on the ``time``
timeline at the end of the episodes with one tab per episode (up to ``episode_tabs``): the world views of
that episode side by side, one per method, with bounds that hold the scene and everywhere its robots and
goals went; the cameras; and its time series (B, u_ref vs u, the filter's residuals, the status, and for
driving speed and progress), then a tab with every episode.
"""

from __future__ import annotations

import logging
import os
import sys
from pathlib import Path

import numpy as np

from idbf_lr.filters.live_view import STATUS_COLORS, STATUS_ROWS
from idbf_lr.filters.outcome import FilterStatus

BARRIER = "barrier/B"
BARRIER_ZERO = "barrier/zero"
BARRIER_MARGIN = "barrier/b0"
ACTION_U = "action/u"
ACTION_U_REF = "action/u_ref"
RESIDUAL_BEFORE = "filter/residual_before"
RESIDUAL_AFTER = "filter/residual_after"
INTERVENTION = "filter/intervention"
STATUS = "status"
CAMERA = "camera"

KEPT_COLOR = STATUS_COLORS[FilterStatus.UNCHANGED]
METHOD_COLORS = {"pi_ref": (230, 60, 230), "iDBF": (0, 230, 0)}  # the PNGs draw iDBF in lime
_PALETTE = [(30, 200, 220), (250, 130, 200), (140, 90, 40), (120, 120, 255), (0, 150, 120)]
# matplotlib's tab10 without its red, which the series keep for B = 0
EPISODE_PALETTE = [(31, 119, 180), (255, 127, 14), (44, 160, 44), (148, 103, 189), (140, 86, 75)]
EPISODE_PALETTE += [(227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207)]
SCENE_COLOR = (120, 120, 120)
PATH_CHUNK = 50  # steps per path strip: a step re-logs at most this many points, not the whole path


def headless() -> bool:
    """True on a Linux machine without an X or Wayland display (a spawned viewer would fail there)."""
    return sys.platform.startswith("linux") and not (
        os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
    )


def episode_root(method: str, episode: int) -> str:
    """Entity prefix of one episode's time series and camera: ``episodes/<method>/episode_<k>``."""
    return f"episodes/{method}/episode_{episode}"


def world_root(method: str, episode: int) -> str:
    """Entity prefix of one episode's robot in the world view: ``world/<method>/episode_<k>``."""
    return f"world/{method}/episode_{episode}"


def method_color(method: str) -> tuple[int, int, int]:
    """RGB of a method's paths and series: ``METHOD_COLORS`` or a fixed palette entry by name."""
    if method in METHOD_COLORS:
        return METHOD_COLORS[method]
    return _PALETTE[sum(map(ord, method)) % len(_PALETTE)]


def status_colors(status: np.ndarray) -> np.ndarray:
    """(B,) ``FilterStatus`` codes -> (B, 3) uint8 RGB (``STATUS_COLORS``)."""
    return np.array([STATUS_COLORS[FilterStatus(int(code))] for code in np.asarray(status)], dtype=np.uint8)


WORLD_ENVS = ("nav", "driving")  # the envs whose 2-D world the recording draws


class RerunLogger:
    """Record to a spawned viewer (``mode="spawn"``), an .rrd file (``"save"``) or a served web viewer.

    Args:
        application_id: the recording's application id (the viewer keys its blueprints by it).
        mode: ``"spawn"`` (falls back to ``"save"`` without a display), ``"save"`` or ``"serve"``.
        path: the .rrd file (``"save"``).
        action_names: one name per action dimension (the series' names).
        fps: steps per second of the env (the ``time`` timeline is ``step / fps``).
        env: ``"nav"`` or ``"driving"`` draws that world; None records the series and cameras only.
        episode_tabs: at most this many per-episode tabs in the blueprint (the all-episodes tab has all).
        flush_every: steps between two sends of the buffered rows (a live viewer updates this often).
    """

    def __init__(
        self,
        application_id: str = "idbf_lr",
        mode: str = "save",
        path: str | Path | None = None,
        action_names: tuple[str, ...] = ("u0", "u1"),
        fps: float = 50.0,
        env: str | None = None,
        episode_tabs: int = 8,
        flush_every: int = 25,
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
        self.env = env
        self.episode_tabs = episode_tabs
        self.method = "rollout"
        self.first_episode, self.paths = 0, []  # the method's first episode in this batch, its paths
        self.episode_counts: dict[str, int] = {}  # method -> episodes logged so far
        self.filtered: set[str] = set()  # methods whose steps came with filter diagnostics
        self.margin: float | None = None
        self.last_step = -1  # the latest step logged by any episode
        self.scene_bounds = np.array([np.inf, np.inf, -np.inf, -np.inf])  # x0, y0, x1, y1 (view coords)
        self.episode_bounds: dict[int, np.ndarray] = {}  # episode k -> what its robots and goals covered
        self.flush_every = flush_every
        self._styled: set[str] = set()
        self._rows: dict[str, tuple[str, list]] = {}  # path -> (kind, [(step, value)]), see ``_row``
        self._t = 0
        self._lines_until = -1
        self._corridor = None
        if env == "driving":
            from idbf_lr.envs.ego_driving import CorridorGeometry

            self._corridor = CorridorGeometry()
        self._arcs: np.ndarray | None = None  # driving: each env's arc length at its last step (m)
        self._progress: np.ndarray | None = None  # driving: each env's distance along the centre-line (m)
        self.stream.log("legend", rr.TextDocument(self._legend(), media_type="text/markdown"), static=True)
        if env == "nav":
            self._log_nav_world()
        elif env == "driving":
            self._log_driving_world()
        self.stream.send_blueprint(self.blueprint())

    def world_xy(self, points: np.ndarray) -> np.ndarray:
        """(..., 2) metres (x, y up) -> (N, 2) Rerun 2D coordinates (y down): nav's room top edge at 0,
        driving's y negated."""
        points = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        if self.env == "driving":
            return np.stack([points[:, 0], -points[:, 1]], axis=1)
        from idbf_lr.envs.topdown_nav import NavGeometry

        return np.stack([points[:, 0], NavGeometry().room_size - points[:, 1]], axis=1)

    # ----------------------------------------------------------------------------------------- blueprint

    def view_bounds(self, episode: int | None = None) -> tuple[list[float], list[float]]:
        """``(x_range, y_range)`` in view coordinates (m) that hold the scene and everything episode
        ``episode``'s robots and goals (None: every episode's) covered, with 1.5 m to spare."""
        boxes = [self.scene_bounds]
        if episode is None:
            boxes += list(self.episode_bounds.values())
        elif episode in self.episode_bounds:
            boxes.append(self.episode_bounds[episode])
        stacked = np.stack(boxes)
        low, high = stacked[:, :2].min(axis=0), stacked[:, 2:].max(axis=0)
        if not np.isfinite(low).all() or not np.isfinite(high).all():
            low, high = np.zeros(2), np.ones(2)
        return [float(low[0] - 1.5), float(high[0] + 1.5)], [float(low[1] - 1.5), float(high[1] + 1.5)]

    def blueprint(self):
        """The layout for what is logged so far: the ``time`` timeline, one tab per episode and an
        all-episodes tab (or, before any step, an empty world and series)."""
        import rerun.blueprint as rrb

        methods = list(self.episode_counts)
        episodes = max(self.episode_counts.values(), default=0)
        tabs = [self._episode_tab(k, methods) for k in range(min(episodes, self.episode_tabs))]
        if episodes:
            tabs.append(self._all_episodes_tab(methods, episodes))
        else:
            tabs.append(
                rrb.Horizontal(
                    *self._world_views("/world/**", None, "world (m)"),
                    rrb.TimeSeriesView(origin="/episodes", name="series"),
                    name="recording",
                )
            )
        cursor = max(self.last_step, 0) * self.dt
        return rrb.Blueprint(
            rrb.Tabs(*tabs, active_tab=0),
            rrb.TimePanel(timeline="time", state="collapsed", duration_cursor=cursor),
            rrb.BlueprintPanel(state="collapsed"),
            rrb.SelectionPanel(state="collapsed"),
        )

    def _scene_contents(self) -> list[str]:
        return ["/world/room", "/world/obstacle", "/world/corridor/**", "/world/barrier_field/**"]

    def _world_views(self, contents: str | list[str], episode: int | None, name: str) -> list:
        import rerun.blueprint as rrb

        if self.env not in ("nav", "driving"):
            return []
        x_range, y_range = self.view_bounds(episode)
        contents = [contents] if isinstance(contents, str) else contents
        return [
            rrb.Spatial2DView(
                origin="/world",
                contents=self._scene_contents() + contents,
                name=name,
                visual_bounds=rrb.VisualBounds2D(x_range=x_range, y_range=y_range),
            )
        ]

    def _method_title(self, method: str) -> str:
        return f"{method} (filtered)" if method in self.filtered else f"{method} (unfiltered)"

    def _episode_tab(self, k: int, methods: list[str]):
        import rerun.blueprint as rrb

        here = [m for m in methods if k < self.episode_counts[m]]
        filtered = [m for m in here if m in self.filtered]
        worlds = []
        for m in here:
            worlds += self._world_views(f"/{world_root(m, k)}/**", k, f"{self._method_title(m)}, episode {k}")
        cameras = [
            rrb.Spatial2DView(origin=f"/{episode_root(m, k)}/{CAMERA}", name=f"{m} camera") for m in here
        ]
        bottom = rrb.Horizontal(*cameras, rrb.TextDocumentView(origin="/legend", name="how to read this"))
        left = rrb.Vertical(rrb.Horizontal(*worlds), bottom, row_shares=[2, 1]) if worlds else bottom
        roots = [f"/{episode_root(m, k)}" for m in filtered]
        series = []
        if filtered:
            series += [
                rrb.TimeSeriesView(
                    origin="/",
                    contents=[f"/{BARRIER_ZERO}", f"/{BARRIER_MARGIN}"] + [f"{r}/{BARRIER}" for r in roots],
                    name="B(x_k): below 0 = out of distribution",
                ),
                rrb.TimeSeriesView(
                    origin="/", contents=[f"{r}/action/**" for r in roots], name="u_ref vs applied u"
                ),
                rrb.TimeSeriesView(
                    origin="/", contents=[f"{r}/filter/**" for r in roots], name="filter residuals"
                ),
                rrb.TimeSeriesView(
                    origin="/", contents=[f"{r}/{STATUS}/**" for r in roots], name="filter status"
                ),
            ]
        else:
            series.append(
                rrb.TimeSeriesView(
                    origin="/", contents=[f"/{episode_root(m, k)}/action/**" for m in here], name="u"
                )
            )
        if self.env == "driving":
            series.append(
                rrb.Horizontal(
                    rrb.TimeSeriesView(
                        origin="/",
                        contents=[f"/{episode_root(m, k)}/car/speed" for m in here],
                        name="speed (m/s)",
                    ),
                    rrb.TimeSeriesView(
                        origin="/",
                        contents=[f"/{episode_root(m, k)}/car/progress" for m in here],
                        name="progress along the corridor (m)",
                    ),
                )
            )
        return rrb.Horizontal(left, rrb.Vertical(*series), column_shares=[1, 1], name=f"episode {k}")

    def _all_episodes_tab(self, methods: list[str], episodes: int):
        import rerun as rr
        import rerun.blueprint as rrb

        worlds = []
        for m in methods:
            worlds += self._world_views(f"/world/{m}/**", None, f"{self._method_title(m)}, every episode")
        series = []
        for m in [m for m in methods if m in self.filtered]:
            paths = [f"/{episode_root(m, k)}/{BARRIER}" for k in range(self.episode_counts[m])]
            overrides = {
                path: rr.SeriesLines(colors=[EPISODE_PALETTE[k % len(EPISODE_PALETTE)]], names=[f"{m} {k}"])
                for k, path in enumerate(paths)
            }
            series.append(
                rrb.TimeSeriesView(
                    origin="/",
                    contents=[f"/{BARRIER_ZERO}", f"/{BARRIER_MARGIN}", *paths],
                    name=f"B(x_k) of every {m} episode",
                    overrides=overrides,
                )
            )
        top = rrb.Horizontal(*worlds) if worlds else None
        parts = [p for p in (top, rrb.Vertical(*series) if series else None) if p is not None]
        if not parts:
            parts = [rrb.TimeSeriesView(origin="/episodes", name="series")]
        return rrb.Vertical(*parts, row_shares=[3, 1][: len(parts)], name="all episodes")

    def _legend(self) -> str:
        if self.env not in WORLD_ENVS:  # no world view: the cameras and the series
            return (
                "**Camera** (what the barrier sees) and, on the right, B, u_ref against the applied u, the "
                "filter's residuals and each step's status.\n\n"
                "**Tabs**: one episode each, then all episodes. Drag the time cursor to replay."
            )
        robot = "robot" if self.env != "driving" else "car"
        text = [
            "**World** (m), one view per method; episode k of each method has the same start"
            + (" and goal." if self.env == "nav" else "."),
            f"- disc: the {robot} at the time cursor. Filtered: green u_ref kept, yellow clamped to"
            " the box, orange projected by the barrier, red relaxed or fallback",
            "- line: its path (pi_ref magenta, iDBF green)",
        ]
        if self.env == "nav":
            text += [
                "- background: B, **red < 0 = out of distribution**, blue > 0; black line B = 0,"
                " white line B = b0; dot: the goal",
            ]
        elif self.env == "driving":
            text += ["- grey squares: the corridor's walls; arrow: heading"]
        text += ["", "**Tabs**: one episode each, then all episodes. Drag the time cursor to replay."]
        return "\n".join(text)

    # ------------------------------------------------------------------------------------------- world

    def _grow(self, bounds: np.ndarray, points: np.ndarray, radius: float = 0.0) -> np.ndarray:
        points = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        points = points[np.isfinite(points).all(axis=1)]
        if not len(points):
            return bounds
        low, high = points.min(axis=0) - radius, points.max(axis=0) + radius
        return np.concatenate([np.minimum(bounds[:2], low), np.maximum(bounds[2:], high)])

    def _log_driving_world(self) -> None:
        g, rr = self._corridor, self.rr
        for name, half in (("outer", g.outer_half_size), ("inner", g.inner_half_size)):
            self.stream.log(
                f"world/corridor/{name}",
                rr.Boxes2D(mins=[[-half, -half]], sizes=[[2 * half, 2 * half]], colors=[SCENE_COLOR]),
                static=True,
            )
        half = g.outer_half_size
        self.scene_bounds = self._grow(self.scene_bounds, [[-half, -half], [half, half]])

    def _log_nav_world(self) -> None:
        from idbf_lr.envs.topdown_nav import NavGeometry

        g, rr = NavGeometry(), self.rr
        self.stream.log(
            "world/room",
            rr.Boxes2D(mins=[[0.0, 0.0]], sizes=[[g.room_size] * 2], colors=[SCENE_COLOR], radii=0.05),
            static=True,
        )
        side = g.obstacle_max - g.obstacle_min
        top_left = self.world_xy([[g.obstacle_min, g.obstacle_max]])
        self.stream.log(
            "world/obstacle",
            rr.Boxes2D(mins=top_left, sizes=[[side, side]], colors=[[230, 150, 40]], radii=0.05),
            static=True,
        )
        self.scene_bounds = self._grow(self.scene_bounds, [[0.0, 0.0], [g.room_size, g.room_size]])

    def _log_robots(
        self,
        positions: np.ndarray,
        status: np.ndarray | None,
        headings: np.ndarray | None = None,
        goals: np.ndarray | None = None,
    ) -> None:
        """Each env's robot and its path so far (``world_root``); ``positions`` (B, 2) m, ``status`` (B,)
        codes, ``headings`` (B,) rad (driving: an arrow along the car), ``goals`` (B, 2) m (nav, logged
        at the batch's first step)."""
        radius = 1.0 if self.env != "driving" else 0.6
        path_color = method_color(self.method)
        colors = np.tile(path_color, (len(positions), 1)) if status is None else status_colors(status)
        view = self.world_xy(positions)
        for i, (position, color) in enumerate(zip(view, colors, strict=True)):
            k = self.first_episode + i
            root = world_root(self.method, k)
            label = f"{self.method} {k}" if self.env != "driving" else None  # a label would hide a car
            self.paths[i].append(position)
            self.episode_bounds[k] = self._grow(
                self.episode_bounds.get(k, np.array([np.inf, np.inf, -np.inf, -np.inf])), position, radius
            )
            self._row(f"{root}/robot", "points", (position, color, radius, label))
            if headings is not None:  # y is negated in the view, so is the heading's y component
                arrow = 1.5 * np.array([np.cos(headings[i]), -np.sin(headings[i])])
                self._row(f"{root}/heading", "arrows", (position, arrow, color))
            if goals is not None:
                goal = self.world_xy(goals[i])[0]
                self.episode_bounds[k] = self._grow(self.episode_bounds[k], goal, 0.3)
                self._row(f"{root}/goal", "points", (goal, path_color, 0.3, f"goal {k}"))
            chunk, start = divmod(len(self.paths[i]) - 1, PATH_CHUNK)
            if len(self.paths[i]) > 1 and (chunk == 0 or start > 0):
                points = np.stack(self.paths[i][chunk * PATH_CHUNK : (chunk + 1) * PATH_CHUNK + 1])
                self._row(f"{root}/path/{chunk}", "strip", (points, path_color))

    def _log_cars(self, t: int, states: np.ndarray) -> None:
        """Each env's speed (m/s) and distance driven along the centre-line since its episode began (m)."""
        arcs = np.array([self._corridor.project(state[:2]) for state in states])
        if t == 0 or self._arcs is None or len(self._arcs) != len(arcs):
            self._progress = np.zeros(len(arcs))
        else:
            self._progress = self._progress + self._corridor.arc_step(self._arcs, arcs)
        self._arcs = arcs
        for i, state in enumerate(states):
            root = episode_root(self.method, self.first_episode + i)
            self._series(f"{root}/car/speed", float(state[3]), method_color(self.method), self.method)
            self._series(
                f"{root}/car/progress", float(self._progress[i]), method_color(self.method), self.method
            )

    # ------------------------------------------------------------------------------------------ series

    def _series(self, path: str, value: float, color, name: str, width: float = 2.0) -> None:
        """One scalar on a line whose colour and legend name are logged once (static)."""
        if path not in self._styled:
            self.stream.log(
                path, self.rr.SeriesLines(colors=[color], names=[name], widths=[width]), static=True
            )
            self._styled.add(path)
        self._row(path, "scalar", value)

    def _status_point(self, root: str, code: int) -> None:
        status = FilterStatus(code)
        path = f"{root}/{STATUS}/{status.name}"
        if path not in self._styled:
            self.stream.log(
                path,
                self.rr.SeriesPoints(
                    colors=[STATUS_COLORS[status]],
                    names=[status.name],
                    markers=["circle"],
                    marker_sizes=[3.0],
                ),
                static=True,
            )
            self._styled.add(path)
        self._row(path, "scalar", float(STATUS_ROWS[status]))

    def _log_lines(self, t: int) -> None:
        """B = 0 and B = b0 as lines over every step any episode reached."""
        if t <= self._lines_until:
            return
        self._lines_until = t
        self._series(BARRIER_ZERO, 0.0, (230, 60, 60), "B = 0", width=1.5)
        if self.margin is not None:
            self._series(BARRIER_MARGIN, self.margin, (235, 235, 235), f"b0 = {self.margin:g}", width=1.5)

    def set_margin(self, b0: float) -> None:
        """Draw ``barrier/b0`` (the filter's margin) next to B from the next step on."""
        self.margin = float(b0)

    def new_episode(self, label: str) -> None:
        """Start the rollouts of ``label`` (a method name): its episodes continue its count so far."""
        self.flush()
        self.method = label.replace(" ", "_")
        self.episode_counts.setdefault(self.method, 0)
        self.first_episode, self.paths = self.episode_counts[self.method], []

    def step(self, t: int, batch: dict, u, diagnostics) -> None:
        """Log step ``t`` of every env of the batch: ``batch`` holds ``observation.image`` (B, 3, H, W) in
        [0, 1], ``observation.state`` (B, s) (nav: x, y m; driving: x, y m, heading rad, speed m/s) and
        ``observation.environment_state`` (nav: the goal, m); ``u`` (B, m) the applied action;
        ``diagnostics`` the filter's ``FilterDiagnostics`` or None (an unfiltered policy)."""
        u = np.asarray(u, dtype=np.float64)
        if t == 0:  # run_rollouts starts a new batch of episodes
            self.flush()
            self.first_episode += len(self.paths)
            self.paths = [[] for _ in range(len(u))]
            self.episode_counts[self.method] = self.first_episode + len(u)
            if diagnostics is not None:
                self.filtered.add(self.method)
            self.stream.send_blueprint(self.blueprint())
        self.last_step = max(self.last_step, t)
        self._t = t
        state = batch.get("observation.state")
        if self.env in ("nav", "driving") and state is not None:
            state = np.asarray(state, dtype=np.float64)
            status = None if diagnostics is None else diagnostics.status.numpy()
            goals = batch.get("observation.environment_state") if self.env == "nav" and t == 0 else None
            self._log_robots(
                state[:, :2],
                status,
                state[:, 2] if self.env == "driving" else None,
                None if goals is None else np.asarray(goals, dtype=np.float64)[:, :2],
            )
            if self.env == "driving":
                self._log_cars(t, state)
        image = batch.get("observation.image")
        color = method_color(self.method)
        for i in range(len(u)):
            root = episode_root(self.method, self.first_episode + i)
            if image is not None:
                self._row(f"{root}/{CAMERA}", "image", _png(image[i]))
            for j, name in enumerate(self.action_names):
                self._series(
                    f"{root}/{ACTION_U}/{name}", float(u[i, j]), EPISODE_PALETTE[j], f"u {name}", 3.0
                )
            if diagnostics is None:
                continue
            u_ref = diagnostics.u_ref.numpy()
            for j, name in enumerate(self.action_names):
                light = tuple(int(c + 0.55 * (255 - c)) for c in EPISODE_PALETTE[j])
                self._series(f"{root}/{ACTION_U_REF}/{name}", float(u_ref[i, j]), light, f"u_ref {name}", 1.0)
            self._series(
                f"{root}/{INTERVENTION}", float(diagnostics.intervention[i]), (200, 200, 200), "intervention"
            )
            for path, name, line in (
                (RESIDUAL_BEFORE, "residual_before", (240, 140, 30)),
                (RESIDUAL_AFTER, "residual_after", (40, 170, 60)),
            ):
                value = getattr(diagnostics, name)
                if value is not None:
                    self._series(f"{root}/{path}", float(value[i]), line, name)
            if diagnostics.barrier is not None:
                self._series(f"{root}/{BARRIER}", float(diagnostics.barrier[i]), color, f"{self.method} B")
            self._status_point(root, int(diagnostics.status[i]))
        if diagnostics is not None and diagnostics.barrier is not None:
            self._log_lines(t)
        if (t + 1) % self.flush_every == 0:
            self.flush()

    def _row(self, path: str, kind: str, value) -> None:
        """Buffer one row of ``path`` at the current step; ``flush`` sends each entity's rows as columns
        (one ``send_columns`` call instead of a ``log`` call per row). ``kind``: ``scalar`` (float),
        ``points`` (position (2,), rgb, radius, label or None), ``arrows`` (origin (2,), vector (2,), rgb),
        ``strip`` ((n, 2) points, rgb) or ``image`` (PNG bytes)."""
        rows = self._rows.setdefault(path, (kind, []))[1]
        rows.append((self._t, value))

    def flush(self) -> None:
        """Send the buffered rows to the recording (on the ``step`` and ``time`` timelines)."""
        rr = self.rr
        for path, (kind, rows) in self._rows.items():
            if not rows:
                continue
            steps = np.array([t for t, _ in rows], dtype=np.int64)
            values = [v for _, v in rows]
            if kind == "scalar":
                columns = rr.Scalars.columns(scalars=np.asarray(values, dtype=np.float64))
            elif kind == "points":
                labels = [v[3] for v in values]
                columns = rr.Points2D.columns(
                    positions=np.stack([v[0] for v in values]),
                    colors=_rgba32([v[1] for v in values]),
                    radii=np.array([v[2] for v in values], dtype=np.float32),
                    **({"labels": labels} if all(label is not None for label in labels) else {}),
                )
            elif kind == "arrows":
                columns = rr.Arrows2D.columns(
                    origins=np.stack([v[0] for v in values]),
                    vectors=np.stack([v[1] for v in values]),
                    colors=_rgba32([v[2] for v in values]),
                )
            elif kind == "strip":
                columns = rr.LineStrips2D.columns(
                    strips=[v[0] for v in values],
                    colors=_rgba32([v[1] for v in values]),
                    radii=np.full(len(values), 0.08, dtype=np.float32),
                )
            else:
                columns = rr.EncodedImage.columns(blob=values, media_type=["image/png"] * len(values))
            self.stream.send_columns(
                path,
                indexes=[
                    rr.TimeColumn("step", sequence=steps),
                    rr.TimeColumn("time", duration=steps * self.dt),
                ],
                columns=columns,
            )
            rows.clear()

    # ---------------------------------------------------------------------------------- barrier field

    def log_barrier_field_values(self, field, b0: float | None = None) -> None:
        """A ``BarrierField`` as data: its values as a tensor, a coloured image of B placed in the world view
        (one pixel per grid cell, ``barrier_colors``) and its B = 0 and (``b0`` given) B = b0 contours."""
        from contourpy import contour_generator

        from idbf_lr.viz.barrier_field import barrier_colors

        rr = self.rr
        self.stream.log(
            "barrier_field/values", rr.Tensor(field.values, dim_names=["y (row)", "x (column)"]), static=True
        )
        dx, dy = float(field.xs[1] - field.xs[0]), float(field.ys[1] - field.ys[0])
        top_left = self.world_xy([[field.xs[0] - dx / 2, field.ys[-1] + dy / 2]])[0]
        bottom_right = self.world_xy([[field.xs[-1] + dx / 2, field.ys[0] - dy / 2]])[0]
        self.scene_bounds = self._grow(self.scene_bounds, [top_left, bottom_right])
        self.stream.log(
            "world/barrier_field/heat",
            rr.Transform3D(translation=[top_left[0], top_left[1], 0.0], scale=[dx, dy, 1.0]),
            static=True,
        )
        self.stream.log(
            "world/barrier_field/heat",
            rr.Image(barrier_colors(field.values[::-1]), draw_order=-10.0, opacity=0.8),
            static=True,
        )
        generator = contour_generator(field.xs, field.ys, field.values)
        for name, level, color in (("zero", 0.0, [0, 0, 0]), ("margin", b0, [255, 255, 255])):
            if level is None:
                continue
            strips = [self.world_xy(line) for line in generator.lines(level) if len(line) > 1]
            if strips:
                self.stream.log(
                    f"world/barrier_field/{name}",
                    rr.LineStrips2D(strips, colors=[color], radii=0.06, draw_order=-5.0),
                    static=True,
                )

    def log_barrier_field(self, png_path: str | Path) -> None:
        """Keep the saved barrier-field PNG in the recording (entity ``barrier_field``)."""
        from PIL import Image

        self.stream.log(
            "barrier_field", self.rr.Image(np.asarray(Image.open(png_path).convert("RGB"))), static=True
        )

    def close(self) -> None:
        """Send the buffered rows and the final blueprint (every episode, the bounds of everything logged)."""
        self.flush()
        self.stream.send_blueprint(self.blueprint())
        self.stream.flush()


def _png(image) -> bytes:
    """A (3, H, W) image in [0, 1] (tensor or array) -> PNG bytes: lossless, and a few hundred bytes for
    the simulators' flat-coloured frames instead of H * W * 3."""
    import io

    from PIL import Image

    pixels = (np.asarray(image).transpose(1, 2, 0) * 255).round().clip(0, 255).astype(np.uint8)
    buffer = io.BytesIO()
    Image.fromarray(pixels).save(buffer, format="PNG", compress_level=1)
    return buffer.getvalue()


def _rgba32(colors) -> np.ndarray:
    """(N, 3) RGB 0-255 -> (N,) uint32 packed RGBA, opaque (a colour column ``send_columns`` splits by row)."""
    rgb = np.asarray(colors, dtype=np.uint32).reshape(-1, 3)
    return (rgb[:, 0] << 24) | (rgb[:, 1] << 16) | (rgb[:, 2] << 8) | np.uint32(255)
