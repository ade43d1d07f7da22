"""Floor markings make forward motion visible in the egocentric camera; plain floor and walls hide it."""

from __future__ import annotations

import numpy as np
import pytest

from idbf_lr.envs.ego_driving import EgoDrivingEnv


def forward_change(env: EgoDrivingEnv) -> float:
    """Mean absolute pixel change after 0.75 m straight along the bottom side of the corridor."""
    env.reset(options={"state": [0.0, -15.0, 0.0, 3.0]})
    before = env.render().astype(int)
    for _ in range(5):
        env.advance(np.array([0.2, 0.0]))
    assert env.state[0] == pytest.approx(0.75, abs=0.05)
    return float(np.abs(env.render().astype(int) - before).mean())


def test_forward_motion_is_invisible_on_the_plain_floor_and_visible_with_markings():
    plain, marked = EgoDrivingEnv(), EgoDrivingEnv(floor_marking_spacing=1.0)
    assert forward_change(plain) == 0.0  # why the driving latent cannot carry the car's speed
    assert forward_change(marked) > 5.0
    # Markings are paint: they change no contact or distance.
    for env in (plain, marked):
        env.reset(options={"state": [0.0, -15.0, 0.0, 0.0]})
    assert plain.wall_distance() == marked.wall_distance()
    with pytest.raises(ValueError, match="floor_marking_spacing"):
        EgoDrivingEnv(floor_marking_spacing=-1.0)
