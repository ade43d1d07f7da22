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
