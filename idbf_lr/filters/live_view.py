"""The filter's live view: B, u_ref vs u, the status and the intervention of every step, in Rerun.

Data flow: filter diagnostics -> viewer, from inside ``SafetyFilteredPolicy`` (so any loop that runs the
policy shows them: ``lerobot-record``, ``lerobot-eval``, a user's own). ``RerunViewConfig.mode``:

- ``"auto"`` (default): into the Rerun recording the loop already has, if any: the one
  ``lerobot-record --display_data=true`` makes (LeRobot's ``init_rerun``), next to LeRobot's
  ``observation.*`` and ``action.*``; with no active recording nothing is logged and Rerun is not imported.
  With a ``path``, that recording goes to the file instead of LeRobot's viewer (headless machines).
- ``"spawn"``, ``"serve"``, ``"save"``: a recording of its own (a spawned viewer, a served web viewer, an
  .rrd file), for loops that make none (``lerobot-eval``); it also shows the filter's camera.
- ``"off"``: never; the step does not look for a recording.

Entity paths, under ``RerunViewConfig.entity_prefix`` (``safety_filter``), env ``env_index`` of the batch:

    <prefix>/barrier/B                 B(x_k), units of B
    <prefix>/barrier/b0                the margin b0 (the constraint keeps B >= b0)
    <prefix>/action/u_ref/<name>       the base policy's action, env units, one series per dimension
    <prefix>/action/u/<name>           the applied action
    <prefix>/filter/intervention       ||u - u_ref||^2, each dimension scaled by the action box
    <prefix>/status/<STATUS>           a point at the status's row (``STATUS_ROWS``: the further from 0,
                                       the more the filter had to do) at each step with that status: one
                                       legend entry per status, coloured as ``STATUS_COLORS``
    <prefix>/events                    a text line at each change of status (with the episode and step)
    <prefix>/camera                    (own recording only) the image the barrier read

In a recording of its own the rows carry a ``filter_step`` timeline (steps since the policy was made) and
an ``episode_step`` one; in LeRobot's they carry only Rerun's ``log_time``, as LeRobot's own rows do, so the
two line up in time and LeRobot's time state is left alone.
"""

from __future__ import annotations

import logging
import os
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from idbf_lr.filters.outcome import FALLBACK_STATUSES, FilterDiagnostics, FilterStatus

LIVE_MODES = ("auto", "off", "spawn", "serve", "save")
OWN_APPLICATION_ID = "idbf_lr_filter"
# The colours and rows of the project's Rerun views (idbf_lr.viz.rerun_logger, which reads the filters):
# green u_ref kept, yellow the action box alone acted, orange the barrier moved u_ref, red it could not.
STATUS_COLORS: dict[FilterStatus, tuple[int, int, int]] = {
    FilterStatus.UNCHANGED: (40, 170, 60),
    FilterStatus.CLAMPED: (230, 210, 50),
    FilterStatus.PROJECTED: (240, 140, 30),
    FilterStatus.SAMPLED: (240, 140, 30),
    FilterStatus.SOLVER_FAILED: (240, 140, 30),
    FilterStatus.RELAXED: (220, 40, 40),
    FilterStatus.NO_ADMISSIBLE: (220, 40, 40),
    **dict.fromkeys(FALLBACK_STATUSES, (220, 40, 40)),
}
STATUS_ROWS: dict[FilterStatus, int] = {
    status: row
    for row, status in enumerate(
        [
            FilterStatus.UNCHANGED,
            FilterStatus.CLAMPED,
            FilterStatus.PROJECTED,
            FilterStatus.SAMPLED,
            FilterStatus.SOLVER_FAILED,
            FilterStatus.RELAXED,
            FilterStatus.NO_ADMISSIBLE,
            *FALLBACK_STATUSES,
        ]
    )
}
logger = logging.getLogger(__name__)


@dataclass
class RerunViewConfig:
    """Where ``SafetyFilteredPolicy`` shows its steps live (``--policy.rerun.mode=...``).

    Attributes:
        mode: ``"auto"``, ``"off"``, ``"spawn"``, ``"serve"`` or ``"save"`` (module docstring).
        path: the .rrd file of ``mode="save"`` (and of ``"spawn"`` on a machine without a display). With
            ``mode="auto"``: the loop's own recording goes to this file instead of its viewer, from the
            filter's first step on (a headless ``lerobot-record --display_data=true``).
        entity_prefix: the root of the filter's entities.
        blueprint: send a layout (the robot's camera, B, u_ref vs u, the filter, LeRobot's series) with the
            first step; ``False`` keeps the viewer's own.
        env_index: which env of a batch is shown (``lerobot-eval`` runs several).
    """

    mode: str = "auto"
    path: str | None = None
    entity_prefix: str = "safety_filter"
    blueprint: bool = True
    env_index: int = 0

    def __post_init__(self) -> None:
        if self.mode not in LIVE_MODES:
            raise ValueError(f"RerunViewConfig.mode must be one of {LIVE_MODES}, got {self.mode!r}")
        if self.mode == "save" and not self.path:
            raise ValueError(
                "RerunViewConfig.mode 'save' needs a path for the .rrd file (--policy.rerun.path)"
            )
        if not self.entity_prefix or self.entity_prefix.startswith("/"):
            raise ValueError(
                f"RerunViewConfig.entity_prefix must be a relative path, got {self.entity_prefix!r}"
            )
        if self.env_index < 0:
            raise ValueError(f"RerunViewConfig.env_index must be >= 0, got {self.env_index}")


@dataclass
class RobotKeys:
    """What a LeRobot robot loop logs, so the blueprint can show it beside the filter: LeRobot's entities
    are ``observation.<name>`` (state entries and cameras) and ``action.<name>``."""

    cameras: tuple[str, ...] = ()
    state_names: tuple[str, ...] = ()
    action_names: tuple[str, ...] = ()

    @classmethod
    def from_dataset_features(cls, features: dict[str, dict]) -> RobotKeys:
        """From a LeRobotDataset's ``features`` (``observation.images.<cam>``, ``observation.state`` and
        ``action`` with their ``names``)."""
        cameras = tuple(
            key.removeprefix("observation.images.")
            for key, ft in features.items()
            if ft.get("dtype") in ("image", "video") and key.startswith("observation.images.")
        )
        state = features.get("observation.state", {}).get("names") or ()
        action = features.get("action", {}).get("names") or ()
        return cls(cameras, tuple(map(str, state)), tuple(map(str, action)))


class LiveFilterView:
    """Logs a ``SafetyFilteredPolicy``'s steps to Rerun as ``RerunViewConfig`` says (module docstring).

    Args:
        config: where and what to log.
        action_names: names of the ``m`` action dimensions (the robot's, else ``u0``, ``u1``, ...).
        margin: the filter's b0 (units of B); ``None``: the filter has none (a sampling baseline).
        image_key: the observation key of the filter's image (shown in a recording of its own).
        robot: LeRobot's entities to lay out beside the filter's; ``None``: not in a robot loop.
    """

    def __init__(
        self,
        config: RerunViewConfig,
        action_names: tuple[str, ...],
        margin: float | None = None,
        image_key: str = "observation.image",
        robot: RobotKeys | None = None,
    ) -> None:
        self.config = config
        self.action_names = tuple(action_names)
        self.margin = margin
        self.image_key = image_key
        self.robot = robot
        self.episode = 0
        self._stream = None  # the recording of the current episode (None: nothing to log into)
        self._own = None  # a recording of its own, once opened
        self._resolved = False
        self._status: FilterStatus | None = None
        self._styled: set[str] = set()  # the status series styled in the current recording
        self._step = 0
        self._episode_step = 0
        if config.mode == "auto" and config.path:
            # Redirect the loop's recording now: the switch waits for its previous sink (a viewer that did
            # not start on a headless machine) to give up, better while loading than in the first episode.
            self._resolve()

    @property
    def stream(self):
        """The recording it logs into (resolved at the first step of each episode); ``None``: none."""
        return self._stream

    def new_episode(self) -> None:
        """The policy was reset: look for the recording again at the next step and mark the episode."""
        if self._episode_step:
            self.episode += 1
        self._resolved = False
        self._status = None
        self._episode_step = 0

    def close(self) -> None:
        """Flush a recording of its own."""
        if self._own is not None:
            self._own.flush()

    def _resolve(self):
        self._resolved = True
        previous, self._stream = _recording_id(self._stream), None
        mode = self.config.mode
        if mode == "off":
            return
        if mode != "auto":
            self._stream = self._own if self._own is not None else self._open_own()
        else:
            rr = sys.modules.get("rerun")  # a loop that made a recording has imported rerun
            self._stream = rr.get_data_recording() if rr is not None else None
        if self._stream is not None and _recording_id(self._stream) != previous:  # a new recording
            if mode == "auto" and self.config.path:
                Path(self.config.path).parent.mkdir(parents=True, exist_ok=True)
                self._stream.save(str(self.config.path))  # the loop's recording, to a file
                logger.info("safety filter: the loop's Rerun recording goes to %s", self.config.path)
            self._start_recording()

    def _open_own(self):
        import rerun as rr

        mode, path = self.config.mode, self.config.path
        if mode == "spawn" and _headless():
            if not path:
                raise ValueError(
                    "no display to spawn a Rerun viewer on: use --policy.rerun.mode=save with "
                    "--policy.rerun.path=<file.rrd>, or serve"
                )
            logger.warning("no display to spawn a Rerun viewer on: saving the filter's recording to %s", path)
            mode = "save"
        stream = rr.RecordingStream(OWN_APPLICATION_ID)
        if mode == "spawn":
            stream.spawn()
        elif mode == "save":
            Path(path).parent.mkdir(parents=True, exist_ok=True)
            stream.save(str(path))
        else:
            stream.serve_web()
        self._own = stream
        return stream

    def _start_recording(self) -> None:
        """Series styles (static) and the layout, once per recording."""
        import rerun as rr

        s, p = self._stream, self.config.entity_prefix
        s.log(
            f"{p}/barrier/B", rr.SeriesLines(colors=[[40, 90, 220]], names=["B"], widths=[2.0]), static=True
        )
        s.log(f"{p}/barrier/b0", rr.SeriesLines(colors=[[220, 40, 40]], names=["b0"]), static=True)
        for i, name in enumerate(self.action_names):
            color = _ACTION_COLORS[i % len(_ACTION_COLORS)]
            faded = [int(0.55 * c + 0.45 * 200) for c in color]
            s.log(
                f"{p}/action/u_ref/{name}",
                rr.SeriesLines(colors=[faded], names=[f"u_ref {name}"]),
                static=True,
            )
            s.log(
                f"{p}/action/u/{name}",
                rr.SeriesLines(colors=[color], names=[f"u {name}"], widths=[2.0]),
                static=True,
            )
        s.log(
            f"{p}/filter/intervention",
            rr.SeriesLines(colors=[[240, 150, 30]], names=["intervention"]),
            static=True,
        )
        self._styled = set()
        if self.config.blueprint:
            s.send_blueprint(self.blueprint())

    def blueprint(self):
        """Left: the camera (the robot's, or the filter's own in a recording of its own) and, in a robot loop,
        LeRobot's ``observation.*`` and ``action.*`` series; right: B with b0, u_ref vs u, the status and
        the intervention."""
        import rerun.blueprint as rrb

        p = self.config.entity_prefix
        robot = self.robot or RobotKeys()
        own = self._own is not None and _recording_id(self._stream) == _recording_id(self._own)
        left = [rrb.Spatial2DView(origin=f"/{p}/camera", name="filter camera")] if own else []
        left += [rrb.Spatial2DView(origin=f"/observation.{c}", name=f"camera {c}") for c in robot.cameras]
        for what, names in (("observation", robot.state_names), ("action", robot.action_names)):
            if names:
                contents = [f"+ /{what}.{n}" for n in names]
                left.append(rrb.TimeSeriesView(origin="/", contents=contents, name=f"LeRobot: {what}.*"))
        right = [
            rrb.TimeSeriesView(origin=f"/{p}/barrier", name="B and its margin b0"),
            rrb.TimeSeriesView(origin=f"/{p}/action", name="u_ref vs u"),
            rrb.TimeSeriesView(
                origin=f"/{p}/status",
                name="filter status",
                axis_y=rrb.ScalarAxis(range=(-0.5, max(STATUS_ROWS.values()) + 0.5), zoom_lock=True),
            ),
            rrb.TimeSeriesView(origin=f"/{p}/filter", name="intervention"),
        ]
        columns = [rrb.Vertical(*left, row_shares=[2.0] + [1.0] * (len(left) - 1))] if left else []
        return rrb.Blueprint(rrb.Horizontal(*columns, rrb.Vertical(*right)), collapse_panels=True)

    def log_step(self, batch: dict[str, Any], diagnostics: FilterDiagnostics) -> None:
        """One step of env ``env_index``: B and b0, u_ref and u per dimension, intervention, status."""
        if not self._resolved:
            self._resolve()
        s = self._stream
        if s is None:
            return
        import rerun as rr

        i, p = self.config.env_index, self.config.entity_prefix
        if i >= diagnostics.status.numel():
            return
        if s is self._own:  # the object it made itself, not a handle of the loop's recording
            s.set_time("filter_step", sequence=self._step)
            s.set_time("episode_step", sequence=self._episode_step)
            image = batch.get(self.image_key)
            if image is not None and getattr(image, "ndim", 0) == 4:
                frame = image[i].detach().float().cpu().clamp(0, 1).permute(1, 2, 0).numpy()
                s.log(f"{p}/camera", rr.Image((frame * 255).astype(np.uint8)))
        self._step += 1
        self._episode_step += 1
        if diagnostics.barrier is not None:
            s.log(f"{p}/barrier/B", rr.Scalars(float(diagnostics.barrier[i])))
            if self.margin is not None:
                s.log(f"{p}/barrier/b0", rr.Scalars(self.margin))
        u_ref, u = diagnostics.u_ref[i].tolist(), diagnostics.u[i].tolist()
        names = self.action_names if len(self.action_names) == len(u) else [f"u{k}" for k in range(len(u))]
        for name, ref, applied in zip(names, u_ref, u, strict=True):
            s.log(f"{p}/action/u_ref/{name}", rr.Scalars(float(ref)))
            s.log(f"{p}/action/u/{name}", rr.Scalars(float(applied)))
        s.log(f"{p}/filter/intervention", rr.Scalars(float(diagnostics.intervention[i])))
        status = FilterStatus(int(diagnostics.status[i]))
        path = f"{p}/status/{status.name}"
        if path not in self._styled:
            style = rr.SeriesPoints(colors=[STATUS_COLORS[status]], names=[status.name], marker_sizes=[3.0])
            s.log(path, style, static=True)
            self._styled.add(path)
        s.log(path, rr.Scalars(float(STATUS_ROWS[status])))
        if status != self._status:
            where = f"episode {self.episode}, step {self._episode_step - 1}"
            s.log(f"{p}/events", rr.TextLog(f"{where}: {status.name}", level=_level(status)))
            self._status = status


_ACTION_COLORS = ([30, 160, 60], [150, 60, 200], [0, 150, 190], [200, 120, 0])


def _recording_id(stream) -> str | None:
    """The id of a recording (``rr.get_data_recording()`` hands out a new handle on each call)."""
    return stream.get_recording_id() if stream is not None else None


def _level(status: int) -> str:
    if status in (FilterStatus.UNCHANGED, FilterStatus.CLAMPED):
        return "INFO"
    if status in (FilterStatus.PROJECTED, FilterStatus.SAMPLED):
        return "WARN"
    return "ERROR"


def _headless() -> bool:
    """True on a Linux machine without an X or Wayland display (a spawned viewer would fail there)."""
    return sys.platform.startswith("linux") and not (
        os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
    )
