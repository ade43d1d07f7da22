"""The driving runs picture: each method's paths from above, one panel per method."""

from __future__ import annotations

import numpy as np


def _pixels(png, rgb: tuple[int, int, int], tolerance: int = 40) -> np.ndarray:
    """(H, W) bool: pixels within ``tolerance`` of ``rgb`` in every channel."""
    from PIL import Image

    image = np.asarray(Image.open(png).convert("RGB")).astype(int)
    return (np.abs(image - np.array(rgb)) <= tolerance).all(axis=-1)


def test_driving_runs_picture_has_a_panel_per_method_and_marks_its_collisions_red(tmp_path):
    from idbf_lr.viz.runs_plot import save_driving_runs_png

    t = np.linspace(0.0, 1.0, 20)
    drive = np.stack([15 + t, t * 10], -1)
    paths = {"pi_ref": np.stack([drive, drive - [0.0, 8.0]]), "iDBF": np.zeros((2, 20, 2)) + 15}
    collisions = {"pi_ref": np.tile(t > 0.5, (2, 1)), "iDBF": np.zeros((2, 20), bool)}
    png = save_driving_runs_png(paths, collisions, tmp_path / "runs.png")
    red = _pixels(png, (255, 0, 0))
    drawn = _pixels(png, (31, 119, 180)) | _pixels(png, (255, 127, 14))  # matplotlib's C0, C1: episodes 0, 1
    height, width = red.shape
    assert width > 1.5 * height  # one panel per method, side by side
    left, right = slice(0, width // 2), slice(width // 2, width)
    assert drawn[:, left].sum() > 20 and drawn[:, right].sum() > 5  # each panel draws its episodes
    assert red[:, left].sum() > 10 and red[:, right].sum() == 0  # pi_ref's collisions, none for iDBF
    clean = save_driving_runs_png(paths, {m: np.zeros((2, 20), bool) for m in paths}, tmp_path / "clean.png")
    assert _pixels(clean, (255, 0, 0)).sum() == 0  # the red marks are the collisions, nothing else
