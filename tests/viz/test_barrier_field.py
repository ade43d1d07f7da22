"""The nav barrier field: B over the room's grid, saved as a picture."""

from __future__ import annotations

import numpy as np


def test_barrier_field_covers_the_room_and_is_saved_as_png(tiny_idbf_checkpoint, tmp_path):
    from PIL import Image

    from idbf_lr.policies.loading import load_policy
    from idbf_lr.viz.barrier_field import nav_barrier_field, save_barrier_field_png

    field = nav_barrier_field(load_policy(tiny_idbf_checkpoint, "idbf").policy, resolution=9)
    assert field.values.shape == (9, 9) and np.isfinite(field.values).all()
    assert field.xs[0] < 0 < 10 < field.xs[-1]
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
