"""Live Rerun views of filtered rollouts: camera, B(x_k), u_ref vs u, margin, intervention, QP status.

Data flow: filter diagnostics -> viewer. ``RerunLogger.step`` is meant as ``run_rollouts(on_step=...)``;
it logs environment 0 of the batch. Entity paths:

    camera                      the 64 x 64 observation
    barrier/B                   B(x_k)
    action/u_ref/<dim>, action/u/<dim>
    filter/residual_before, filter/residual_after, filter/intervention, filter/status
    barrier_field               the nav heat map with the B = 0 contour and the trajectories (the PNG)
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

    def new_episode(self, label: str) -> None:
        self.episode += 1
        self.stream.log("events", self.rr.TextLog(f"episode {self.episode}: {label}"))

    def step(self, t: int, batch: dict, u, diagnostics) -> None:
        rr, s = self.rr, self.stream
        s.set_time("step", sequence=t)
        s.set_time("time", duration=t * self.dt)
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

    def log_barrier_field(self, png_path: str | Path) -> None:
        """Show the saved barrier-field PNG in the viewer."""
        from PIL import Image

        self.stream.log(
            "barrier_field", self.rr.Image(np.asarray(Image.open(png_path).convert("RGB"))), static=True
        )

    def close(self) -> None:
        self.stream.flush()
