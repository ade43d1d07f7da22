"""The nav barrier field: B over the room's grid, saved as a picture."""

from __future__ import annotations

import numpy as np
import pytest


def test_barrier_field_is_b_over_the_room_with_rows_along_y_and_is_saved_as_png(tmp_path):
    from PIL import Image

    from idbf_lr.envs.spec import images_to_tensor
    from idbf_lr.envs.topdown_nav import NavGeometry, TopDownRenderer
    from idbf_lr.policies.loading import load_policy
    from idbf_lr.viz.barrier_field import nav_barrier_field, save_barrier_field_png
    from tests.test_golden_outputs import REPO

    policy = load_policy(REPO / "policies" / "nav" / "idbf", "idbf").policy  # trained: B varies over the room
    field = nav_barrier_field(policy, resolution=9)
    assert field.values.shape == (9, 9) and np.isfinite(field.values).all()
    np.testing.assert_allclose(field.xs, np.linspace(-0.5, 10.5, 9))  # the 10 m room and 0.5 m around it
    np.testing.assert_allclose(field.ys, np.linspace(-0.5, 10.5, 9))
    # values[row, column] is B with the robot at (xs[column], ys[row]), rendered as the env renders it
    renderer = TopDownRenderer(NavGeometry())
    for row, column in ((3, 4), (4, 3)):
        image = images_to_tensor(renderer.render(np.array([field.xs[column], field.ys[row]]))[None])
        expected = policy.barrier(policy.encode_still(image)).item()
        assert field.values[row, column] == pytest.approx(expected, abs=1e-5)
    assert abs(field.values[3, 4] - field.values[4, 3]) > 0.1  # so a transposed grid would fail
    assert field.values[4, 4] < 0 < field.values[1, 1]  # the obstacle in the middle, free space near a corner
    png = save_barrier_field_png(
        field, tmp_path / "field.png", trajectories=[np.array([[1.0, 1.0], [2.0, 1.5]])]
    )
    assert Image.open(png).size[0] > 400


def _red_and_blue_pixels(png) -> tuple[int, int]:
    from PIL import Image

    rgb = np.asarray(Image.open(png).convert("RGB")).astype(int)
    red = (rgb[..., 0] > rgb[..., 2] + 50).sum()
    blue = (rgb[..., 2] > rgb[..., 0] + 50).sum()
    return int(red), int(blue)


def test_the_png_and_the_viewer_share_one_colour_rule_red_below_zero(tmp_path):
    from idbf_lr.viz.barrier_field import BarrierField, barrier_colors, save_barrier_field_png

    xs = ys = np.linspace(-0.5, 10.5, 12)
    ramp = np.tile(np.linspace(-1.0, 0.2, 12), (12, 1))  # mostly below 0
    red, blue = _red_and_blue_pixels(save_barrier_field_png(BarrierField(xs, ys, ramp), tmp_path / "low.png"))
    assert red > 3 * blue
    red, blue = _red_and_blue_pixels(
        save_barrier_field_png(BarrierField(xs, ys, -ramp), tmp_path / "high.png")
    )
    assert blue > 3 * red
    (low, zero, high) = barrier_colors(np.array([[-1.0, 0.0, 1.0]]))[0].astype(int)
    assert low[0] > low[2] + 50 and high[2] > high[0] + 50 and (zero > 240).all()
