"""Driving progress figures: distance along the centre-line, parking, the reference kept on straights."""

from __future__ import annotations

import numpy as np
import pytest

from idbf_lr.envs.ego_driving import CorridorGeometry
from idbf_lr.eval.driving_progress import driving_progress, straight_mask
from idbf_lr.eval.evaluate import MethodResult, markdown_table
from idbf_lr.eval.rollout import RolloutLog

GEOMETRY = CorridorGeometry()
DT = 0.05


def drive_along_centre_line(arc_start: float, speeds: np.ndarray, offset: float = 0.0) -> np.ndarray:
    """(T, 4) states of a car on the centre-line (shifted left by ``offset``) at the given speeds."""
    arc = arc_start + np.concatenate([[0.0], np.cumsum(speeds[:-1] * DT)])
    point, tangent = GEOMETRY.centre_line(arc)
    normal = np.stack([-tangent[:, 1], tangent[:, 0]], axis=1)
    heading = np.arctan2(tangent[:, 1], tangent[:, 0])
    return np.concatenate([point + offset * normal, heading[:, None], speeds[:, None]], axis=1)


def test_distance_follows_the_centre_line_around_a_corner_and_across_the_wrap():
    speeds = np.full(400, 3.0)  # 20 s at 3 m/s = 60 m, past the corner at arc 15 and the wrap at 120
    for start in (0.0, 100.0):
        states = drive_along_centre_line(start, speeds)[None]
        zeros = np.zeros((1, 400, 2))
        figures = driving_progress(states, zeros, zeros, DT)
        assert figures.distance_m[0] == pytest.approx(3.0 * 399 * DT, abs=0.2)
        assert not figures.parked[0] and figures.longest_stop_s[0] == 0.0


def test_a_car_that_stops_for_more_than_two_seconds_is_parked():
    speeds = np.concatenate([np.full(100, 3.0), np.zeros(50), np.full(100, 3.0)])  # a 2.5 s stop
    short = np.concatenate([np.full(100, 3.0), np.zeros(30), np.full(120, 3.0)])  # 1.5 s
    states = np.stack([drive_along_centre_line(-10.0, s) for s in (speeds, short)])
    zeros = np.zeros((2, 250, 2))
    figures = driving_progress(states, zeros, zeros, DT)
    assert figures.parked.tolist() == [True, False]
    assert figures.longest_stop_s == pytest.approx([2.5, 1.5])


def test_straight_stretches_exclude_corners_the_last_two_metres_before_them_walls_and_bad_headings():
    h = GEOMETRY.centre_half_size
    along = np.array([-12.0, 0.0, 10.5, 11.5, 14.0])  # along the bottom side, counter-clockwise
    states = drive_along_centre_line(0.0, np.zeros(1)).repeat(5, axis=0)
    states[:, 0], states[:, 1] = along, -h
    assert straight_mask(states).tolist() == [True, True, True, False, False]
    near_wall = states[1:2].copy()
    near_wall[0, 1] = -h + 1.5  # 0.5 m from the inner wall
    turned = states[1:2].copy()
    turned[0, 2] = 0.3
    assert not straight_mask(near_wall)[0] and not straight_mask(turned)[0]


def test_the_driving_table_reports_progress_and_how_often_the_reference_is_kept():
    states = drive_along_centre_line(-10.0, np.full(100, 3.0))[None]
    reference = np.zeros((1, 100, 2))
    changed = reference.copy()
    changed[0, ::4, 1] = 0.5  # a quarter of the steps steered
    logs = {
        "pi_ref": RolloutLog(
            states, reference, reference, np.zeros((1, 100), bool), step_time_s=np.ones(100)
        ),
        "iDBF": RolloutLog(states, changed, reference, np.zeros((1, 100), bool), step_time_s=np.ones(100)),
    }
    results = {name: MethodResult.from_log(name, log, 1, "driving") for name, log in logs.items()}
    assert results["pi_ref"].straight_unchanged == [1.0]
    assert results["iDBF"].straight_unchanged == pytest.approx([0.75])
    table = markdown_table("driving", results)
    assert "| u_ref kept on straight stretches (%) | 100.0 | 75.0 |" in table
    assert "episodes parked (below 0.5 m/s for > 2 s) | 0 of 1 | 0 of 1 |" in table
    nav = MethodResult.from_log("pi_ref", logs["pi_ref"], 1, "nav")
    assert nav.distance_m is None and "centre-line" not in markdown_table("nav", {"pi_ref": nav})
