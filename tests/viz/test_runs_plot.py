"""The driving runs picture: each method's paths from above, one panel per method."""

from __future__ import annotations

import numpy as np


def test_driving_runs_picture_marks_each_method(tmp_path):
    from PIL import Image

    from idbf_lr.viz.runs_plot import save_driving_runs_png

    t = np.linspace(0.0, 1.0, 20)
    paths = {"pi_ref": np.stack([np.stack([15 + t, t * 10], -1)] * 2), "iDBF": np.zeros((2, 20, 2)) + 15}
    collisions = {"pi_ref": np.tile(t > 0.5, (2, 1)), "iDBF": np.zeros((2, 20), bool)}
    png = save_driving_runs_png(paths, collisions, tmp_path / "runs.png")
    width, height = Image.open(png).size
    assert width > 1.5 * height  # one panel per method, side by side
