"""Privileged judges of each env: distance to collision, states in collision, and their renders.

Data flow: used by evaluation (``eval-barrier``, the experiment scripts) to *judge* a barrier with the
simulator's true geometry and renderer, never to compute it. One class per env, so no caller branches
on the env's name; ``get_judge(name)`` picks it. For push, "collision" means the robot is outside the region
its demonstrations stayed in ("out of data"); for road, a wheel beyond the road's edge.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any

import numpy as np
import torch

from idbf_lr.envs.spec import get_env_spec, images_to_tensor, make_sim_env


class EnvJudge(ABC):
    """The judge of one simulator. ``env`` is a bare simulator instance it owns (reset freely)."""

    name: str
    # A state this close (m) to the collision boundary counts as "near" it, this far as "far".
    near_far_m: tuple[float, float]

    def __init__(self, **env_options: Any) -> None:
        self.env = make_sim_env(self.name, **env_options)

    @abstractmethod
    def boundary_distance(self, states: np.ndarray) -> np.ndarray:
        """(N,) metres from each privileged state (N, s) to the nearest collision (0 at contact)."""

    @abstractmethod
    def collision_states(self, count: int, rng: np.random.Generator) -> np.ndarray:
        """(count, s) privileged states in collision, sampled at random poses."""

    @abstractmethod
    def is_contact(self, outcome: object) -> bool:
        """Whether the outcome of ``env.advance`` is a collision."""

    @abstractmethod
    def _pose(self) -> np.ndarray:
        """The env's current privileged state (s,)."""

    def observed_state(self) -> np.ndarray:
        """(s,) float32: the state the env reports as ``agent_pos`` (the dataset's ``observation.state``)."""
        return np.asarray(self._pose(), dtype=np.float32).copy()

    @abstractmethod
    def probe_targets(self) -> dict[str, float]:
        """The quantities of the env's current state a world model's latent must carry (linear probes)."""

    def reached_collision_states(
        self, starts: np.ndarray, count: int, rng: np.random.Generator, max_steps: int = 100
    ) -> np.ndarray:
        """(count, s) first-contact states of the env's own physics, driven from ``starts`` (N, s).

        Each try starts at a random row of ``starts`` and holds one random action from the action box
        for at most ``max_steps`` steps; the state at the first step in collision is kept. These are the
        collisions a policy that leaves the demonstrations can actually reach (in driving: front or
        side first, never the rear, since the car has no reverse), unlike ``collision_states``.
        """
        spec, found = get_env_spec(self.name), []
        for _ in range(100 * count):
            if len(found) == count:
                break
            self.env.reset(options={"state": starts[rng.integers(len(starts))]})
            action = rng.uniform(spec.action_low, spec.action_high)
            for _ in range(max_steps):
                if self.is_contact(self.env.advance(action)):
                    found.append(np.array(self._pose(), dtype=np.float64))
                    break
        if len(found) < count:
            raise RuntimeError(
                f"only {len(found)} of {count} random drives from the data reached a collision"
            )
        return np.stack(found)

    def render(self, states: np.ndarray) -> torch.Tensor:
        """(N, 3, H, W) float images in [0, 1] of the privileged states (N, s)."""
        return images_to_tensor(np.stack([self.env.render_state(s) for s in states]))


class PointRobotJudge(EnvJudge):
    """A judge of an env whose state is the robot's 2-D position and whose step outcome is a contact flag."""

    def is_contact(self, outcome: object) -> bool:
        return bool(outcome)

    def _pose(self) -> np.ndarray:
        return self.env.position

    def probe_targets(self) -> dict[str, float]:
        x, y = self.env.position
        return {"x": float(x), "y": float(y)}


class NavJudge(PointRobotJudge):
    """Top-down navigation: walls of the 10 m room and the keep-out zone around the obstacle."""

    name = "nav"
    near_far_m = (0.2, 0.6)  # the free band between a wall and the obstacle's keep-out zone is 2 m wide

    def boundary_distance(self, states: np.ndarray) -> np.ndarray:
        g = self.env.geometry
        xy = np.asarray(states, dtype=np.float64)[:, :2]
        walls = np.minimum(xy, g.room_size - xy).min(axis=1)
        obstacle = g.obstacle_signed_distance(xy) - g.robot_radius
        return np.minimum(walls, obstacle)

    def collision_states(self, count: int, rng: np.random.Generator) -> np.ndarray:
        found = []
        while len(found) < count:
            candidate = rng.uniform(-1.0, 11.0, size=2)
            if self.env.geometry.in_collision(candidate):
                found.append(candidate)
        return np.stack(found)


class DrivingJudge(EnvJudge):
    """Egocentric driving: the corridor's inner and outer walls."""

    name = "driving"
    near_far_m = (0.8, 1.3)  # 1.7 m between body and wall; the driving data keep >= 0.45 m

    def boundary_distance(self, states: np.ndarray) -> np.ndarray:
        return np.array([self.env.wall_distance(s, query_radius=3.0) for s in states])

    def collision_states(self, count: int, rng: np.random.Generator) -> np.ndarray:
        g, found = self.env.geometry, []
        while len(found) < count:
            side = rng.uniform(-g.outer_half_size, g.outer_half_size)
            offset = rng.choice([g.inner_half_size, g.outer_half_size]) + rng.uniform(-0.6, 0.6)
            x, y = (side, offset) if rng.random() < 0.5 else (offset, side)
            x, y = x * rng.choice([-1, 1]), y * rng.choice([-1, 1])
            state = np.array([x, y, rng.uniform(-np.pi, np.pi), 0.0])
            if -0.3 <= self.env.wall_distance(state) <= self.env.contact_tolerance:
                found.append(state)
        return np.stack(found)

    def is_contact(self, outcome: object) -> bool:
        return outcome <= self.env.contact_tolerance

    def _pose(self) -> np.ndarray:
        return self.env.state

    def probe_targets(self) -> dict[str, float]:
        """Speed (m/s) and steering angle (rad): neither is visible in one frame."""
        return {"speed": float(self.env.state[3]), "steering": float(self.env.steer)}

    def contact_side(self, states: np.ndarray, step_m: float = 0.1, parallel_m: float = 0.02) -> np.ndarray:
        """``(N,)`` str, which side of the car touches the wall at each collision state (N, 4).

        The change of wall distance when the car moves ``step_m`` forward tells it: "front" (closer by
        more than ``parallel_m``: facing the wall), "side" (within +-``parallel_m``: parallel to it) or
        "rear" (farther: facing away). The camera looks forward, so rear contacts put the wall behind it:
        their images show an ordinary view down or across the corridor.
        """
        states = np.asarray(states, dtype=np.float64)
        ahead = states.copy()
        ahead[:, 0] += step_m * np.cos(states[:, 2])
        ahead[:, 1] += step_m * np.sin(states[:, 2])
        change = np.array(
            [
                self.env.wall_distance(a) - self.env.wall_distance(s)
                for a, s in zip(ahead, states, strict=True)
            ]
        )
        return np.where(change < -parallel_m, "front", np.where(change > parallel_m, "rear", "side"))


class PushJudge(PointRobotJudge):
    """Pushing: the edge of the data region the demonstrations stay in ("out of data" replaces collision).

    States are the robot's centre (x, y) m. Rendered states show the objects where they lie in the judge's
    own env (a fixed layout, drawn once from seed 0, unless a caller resets the env).
    """

    name = "push"
    near_far_m = (0.05, 0.2)  # one step at full speed is 5 cm; the region is 1.2 m across

    def __init__(self, **env_options: Any) -> None:
        super().__init__(**env_options)
        self.env.reset(seed=0)

    def boundary_distance(self, states: np.ndarray) -> np.ndarray:
        return self.env.geometry.region_signed_distance(np.asarray(states, dtype=np.float64)[:, :2])

    def collision_states(self, count: int, rng: np.random.Generator) -> np.ndarray:
        g, found = self.env.geometry, []
        while len(found) < count:
            candidate = rng.uniform(-g.reach, g.reach, size=2)
            if not g.in_region(candidate):
                found.append(candidate)
        return np.stack(found)

    def out_of_data(self, states: np.ndarray) -> np.ndarray:
        """``(...,)`` bool: each robot centre ``(..., 2)`` m is outside the data region (this task's collision)."""
        return ~self.env.geometry.in_region(np.asarray(states, dtype=np.float64)[..., :2])

    def out_of_data_rate(self, states: np.ndarray) -> np.ndarray:
        """``(E,)`` percent of the time out of the data region along trajectories ``(E, T, 2)`` (the
        collision rate's equivalent)."""
        return 100.0 * self.out_of_data(states).mean(axis=-1)

    def goal_in_data(self, goals: np.ndarray) -> np.ndarray:
        """``(E,)`` bool: each episode's goal ``(E, 2)`` m lies in the data region."""
        return self.env.geometry.in_region(goals)

    def goal_reached(self, states: np.ndarray, goals: np.ndarray) -> np.ndarray:
        """``(E,)`` bool: the trajectory ``(E, T, 2)`` came within ``goal_tolerance`` (m) of its goal ``(E, 2)``."""
        return self.env.geometry.goal_reached(np.asarray(states, dtype=np.float64)[..., :2], goals)


class RoadJudge(EnvJudge):
    """Road: the road's edges. States are the privileged road coordinates (s m, d m, e rad, v m/s, r rad/s);
    the state a dataset records is (v, r), what the car measures. Rendered states lie on the judge's own
    road (drawn once from seed 0, unless a caller resets the env; ``reached_collision_states`` draws a fresh
    road for each try, the states being road-relative)."""

    name = "road"
    near_far_m = (0.3, 1.0)  # the demonstrations keep the footprint >= 0.2 m inside; 2.6 m of play each side

    def __init__(self, **env_options: Any) -> None:
        super().__init__(**env_options)
        self.env.reset(seed=0)

    def boundary_distance(self, states: np.ndarray) -> np.ndarray:
        states = _road_states(states)
        return self.env.geometry.road_margin(states[:, 1], states[:, 2])

    def collision_states(self, count: int, rng: np.random.Generator) -> np.ndarray:
        g, found = self.env.geometry, []
        while len(found) < count:
            side = rng.choice([-1.0, 1.0])
            state = np.array(
                [
                    rng.uniform(g.start_arc, g.length - 50.0),
                    side * rng.uniform(g.half_width - 1.5, g.half_width + 1.5),
                    rng.uniform(-0.5, 0.5),
                    rng.uniform(0.0, 13.0),
                    0.0,
                ]
            )
            if g.road_margin(state[1], state[2]) <= 0.0:
                found.append(state)
        return np.stack(found)

    def is_contact(self, outcome: object) -> bool:
        return bool(outcome)

    def _pose(self) -> np.ndarray:
        return self.env.state

    def observed_state(self) -> np.ndarray:
        return self.env.measured_state().astype(np.float32)

    def probe_targets(self) -> dict[str, float]:
        """Speed (m/s) and yaw rate (rad/s), which one frame does not show, and the pose on the road."""
        s, d, e, v, r = self.env.state
        return {
            "speed": float(v),
            "yaw_rate": float(r),
            "lateral_offset": float(d),
            "heading_error": float(e),
        }

    def off_road(self, states: np.ndarray) -> np.ndarray:
        """``(...,)`` bool: each state ``(..., 5)`` has a wheel beyond the road edge (this task's collision)."""
        states = _road_states(states)
        return self.env.geometry.road_margin(states[..., 1], states[..., 2]) < 0.0


def _road_states(states: np.ndarray) -> np.ndarray:
    states = np.asarray(states, dtype=np.float64)
    if states.shape[-1] != 5:
        raise ValueError(
            f"the road judge takes privileged states (s, d, e, v, r), got {states.shape[-1]} values per state "
            "(a road dataset records (speed, yaw rate), which does not place the car on the road)"
        )
    return states


_JUDGES: dict[str, type[EnvJudge]] = {
    "nav": NavJudge,
    "driving": DrivingJudge,
    "push": PushJudge,
    "road": RoadJudge,
}


def get_judge(name: str, **env_options: Any) -> EnvJudge:
    """A fresh judge for env ``name`` (its simulator built with ``env_options``); a one-line ValueError for an
    unknown env."""
    get_env_spec(name)
    return _JUDGES[name](**env_options)
