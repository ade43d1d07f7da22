"""The plots `idbf-lr eval` writes (idbf_lr/eval/plots.py): a 2-episode nav run of a tiny checkpoint through
the command, its time series and trajectory PNGs read back: their size follows the figure layout, and they
hold the room's obstacle, the paths and the B curve rather than a blank canvas."""

from __future__ import annotations

import contextlib
import io
import json
from pathlib import Path

import numpy as np
import pytest

from idbf_lr.cli import main

DPI = 110  # idbf_lr/eval/plots.py
STEPS = 20


def _image(path: Path) -> np.ndarray:
    import matplotlib.image as mpimg

    image = mpimg.imread(path)
    assert image.dtype == np.float32 and image.ndim == 3 and image.shape[2] in (3, 4), image.shape
    return image[..., :3]


def _pixels_near(image: np.ndarray, rgb: tuple[float, float, float], tol: float = 0.08) -> int:
    return int((np.abs(image - np.asarray(rgb, dtype=np.float32)).max(-1) < tol).sum())


def _in_range(actual: int, expected: float, slack: float = 0.2) -> bool:
    """Within ``slack`` of the figure's size (``bbox_inches="tight"`` trims or grows the margins a bit)."""
    return (1 - slack) * expected <= actual <= (1 + slack) * expected


@pytest.fixture(scope="module")
def eval_output(tiny_idbf_checkpoint, tmp_path_factory) -> tuple[Path, str]:
    output_dir = tmp_path_factory.mktemp("eval")
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        main(
            [
                "eval",
                "--env",
                "nav",
                "--idbf",
                str(tiny_idbf_checkpoint),
                "--methods",
                "pi_ref",
                "idbf",
                "--episodes",
                "2",
                "--steps",
                str(STEPS),
                "--output-dir",
                str(output_dir),
            ]
        )
    return output_dir, out.getvalue()


def test_eval_writes_both_plots_and_names_the_folder(eval_output):
    output_dir, out = eval_output
    assert f"results, table and plots in {output_dir}" in out
    for name in ("time_series_nav.png", "trajectories_nav.png"):
        assert (output_dir / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
    results = json.loads((output_dir / "results_nav.json").read_text())
    assert "iDBF" in json.dumps(results) and "pi_ref" in json.dumps(results)


def test_trajectory_plot_has_a_panel_per_method_with_the_room_obstacle_and_paths(eval_output):
    output_dir, _ = eval_output
    image = _image(output_dir / "trajectories_nav.png")
    height, width = image.shape[:2]
    assert _in_range(width, 2 * 3.2 * DPI) and _in_range(height, 3.2 * DPI)  # 2 methods: one row of 2
    assert (image.min(-1) < 0.95).mean() > 0.02  # not a blank canvas
    obstacle = _pixels_near(image, (1.0, 0.824, 0.5))  # orange at alpha 0.5 on white
    assert obstacle > 2 * 1_000  # both panels: a 4 m square of the 16 m view, ~ 60 x 60 px each
    left, right = image[:, : width // 2], image[:, width // 2 :]
    for panel in (left, right):
        assert _pixels_near(panel, (1.0, 0.824, 0.5)) > 1_000
        assert _pixels_near(panel, (0.122, 0.467, 0.706), tol=0.15) > 20  # tab:blue paths and starts


def test_time_series_plot_has_the_b_curve_and_the_intervention_panel(eval_output):
    output_dir, _ = eval_output
    image = _image(output_dir / "time_series_nav.png")
    height, width = image.shape[:2]
    assert _in_range(width, 7.5 * DPI) and _in_range(height, 6.0 * DPI)
    assert (image.min(-1) < 0.95).mean() > 0.01
    top, bottom = image[: height // 2], image[height // 2 :]
    assert _pixels_near(top, (0.122, 0.467, 0.706), tol=0.15) > 200  # iDBF's B(x_k), the first line
    assert _pixels_near(top, (1.0, 0.498, 0.055), tol=0.15) == 0  # pi_ref reports no B: one curve only
    # both methods' cumulative intervention, 0 here (the untrained B never binds): iDBF's (tab:orange, drawn
    # last) covers pi_ref's along the whole axis
    assert _pixels_near(bottom, (1.0, 0.498, 0.055), tol=0.15) > 500
    assert _pixels_near(bottom, (0.122, 0.467, 0.706), tol=0.15) > 20  # pi_ref's, in the legend at least
