"""Does a filtered car keep driving? Progress figures of driving rollouts, from the privileged state.

Data flow: a ``RolloutLog`` of the driving env (states, applied and reference actions) -> numbers per
episode, reported next to the collision rate and intervention in ``idbf-lr eval``'s driving table. A filter
that stops the car is not safe but useless; these say which one a table shows:

- ``distance_m``: distance covered along the corridor's centre-line (m), counter-clockwise positive (the
  way the demonstrations and the reference drive);
- ``longest_stop_s``: the longest stretch with the speed below ``STOP_SPEED`` (s); ``parked``: longer than
  ``PARKED_S`` (the start from rest takes about 0.3 s);
- ``straight_unchanged``: on straight stretches (``straight_mask``) the fraction of steps on which the
  applied action is the reference's (within ``UNCHANGED_TOL`` in every normalised dimension).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from idbf_lr.envs.ego_driving import CorridorGeometry

STOP_SPEED = 0.5  # m/s
PARKED_S = 2.0  # s
UNCHANGED_TOL = 1e-4  # normalised action units
STRAIGHT_BEFORE_CORNER_M = 2.0  # a straight step is at least this far before the next corner zone
STRAIGHT_WALL_CLEARANCE_M = 1.0  # ... its centre farther than this from both walls
STRAIGHT_HEADING_RAD = 0.2  # ... and its heading this close to the corridor's


def _wrap(angle: np.ndarray) -> np.ndarray:
    return (angle + np.pi) % (2 * np.pi) - np.pi


def corridor_coordinates(states: np.ndarray, geometry: CorridorGeometry) -> tuple[np.ndarray, ...]:
    """states (..., 4) (x m, y m, heading rad, speed m/s) -> arc length (...) in [0, perimeter) m, offset (...)
    left of the centre-line m, heading error (...) rad against the counter-clockwise tangent."""
    flat = states.reshape(-1, states.shape[-1])
    arc = np.array([geometry.project(p) for p in flat[:, :2]])
    point, tangent = geometry.centre_line(arc)
    normal = np.stack([-tangent[:, 1], tangent[:, 0]], axis=1)
    offset = ((flat[:, :2] - point) * normal).sum(axis=1)
    heading_error = _wrap(flat[:, 2] - np.arctan2(tangent[:, 1], tangent[:, 0]))
    shape = states.shape[:-1]
    return arc.reshape(shape), offset.reshape(shape), heading_error.reshape(shape)


def straight_mask(states: np.ndarray, geometry: CorridorGeometry | None = None) -> np.ndarray:
    """(..., 4) states -> (...) bool: on a straight stretch, at least ``STRAIGHT_BEFORE_CORNER_M`` before the
    next corner zone (the square where two sides meet), more than ``STRAIGHT_WALL_CLEARANCE_M`` from both
    walls and heading within ``STRAIGHT_HEADING_RAD`` of the corridor."""
    geometry = geometry or CorridorGeometry()
    arc, offset, heading_error = corridor_coordinates(states, geometry)
    h = geometry.centre_half_size
    along_side = np.mod(arc + h, 2 * h) - h  # -h .. h on each side, counter-clockwise
    before_corner = (along_side >= -geometry.inner_half_size) & (
        along_side <= geometry.inner_half_size - STRAIGHT_BEFORE_CORNER_M
    )
    clear = np.abs(offset) < 0.5 * geometry.width - STRAIGHT_WALL_CLEARANCE_M
    return before_corner & clear & (np.abs(heading_error) < STRAIGHT_HEADING_RAD)


@dataclass
class DrivingProgress:
    """Per episode (E,): see the module doc."""

    distance_m: np.ndarray
    longest_stop_s: np.ndarray
    parked: np.ndarray
    straight_steps: np.ndarray
    straight_unchanged: np.ndarray  # NaN for an episode without a straight step


def driving_progress(
    states: np.ndarray,
    actions: np.ndarray,
    reference: np.ndarray,
    dt: float,
    geometry: CorridorGeometry | None = None,
) -> DrivingProgress:
    """states (E, T, 4) before each step, actions and reference (E, T, m) normalised, dt (s) per step."""
    geometry = geometry or CorridorGeometry()
    arc, _, _ = corridor_coordinates(states, geometry)
    steps = geometry.arc_step(arc[:, :-1], arc[:, 1:])
    stopped = states[..., 3] < STOP_SPEED
    longest = np.zeros(len(states))
    for e, row in enumerate(stopped):
        run = best = 0
        for value in row:
            run = run + 1 if value else 0
            best = max(best, run)
        longest[e] = best * dt
    straight = straight_mask(states, geometry)
    unchanged = np.all(np.abs(actions - reference) <= UNCHANGED_TOL, axis=-1)
    counts = straight.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        kept = np.where(counts > 0, (unchanged & straight).sum(axis=1) / counts, np.nan)
    return DrivingProgress(steps.sum(axis=1), longest, longest > PARKED_S, counts, kept)
