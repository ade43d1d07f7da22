"""Egocentric driving (paper Section 6): a car in a square corridor with four 90-degree turns.

Data flow: this module is the *simulator* at the start of env -> dataset -> trainer -> checkpoint ->
filter -> env. It knows nothing about datasets, models or filters.

World (metres, z up): the corridor's centre-line is the square with corners ``(+-15, +-15)``; the
corridor is 4 m wide, so the inner wall block spans ``[-13, 13]^2`` and the outer walls enclose
``[-17, 17]^2``. pybullet (DIRECT, no display) holds the walls and the car body, answers the
distance queries for contacts and renders the 64 x 64 egocentric camera with its tiny renderer.

Car: kinematic bicycle (wheelbase 0.8 m) with a first-order speed lag (``speed_time_constant``)
and a steering lag, integrated in ``substeps`` Euler steps per ``dt = 0.05 s``. The action is
``(speed command, steering)`` in [-1, 1]^2: speed command -1..1 maps to 0..``max_speed`` m/s and
steering to -``max_steer``..``max_steer`` rad (positive turns left). A move that would push the body
into a wall is cut at the contact point and the car stops there, so a car driving into a wall stays
in contact: ``info["collision"]`` is true while the body is within ``contact_tolerance`` of a wall;
``info["is_success"]`` (``lerobot-eval``'s ``pc_success``) is true while the episode has had no collision.
"""

from __future__ import annotations

import contextlib
import functools
from dataclasses import dataclass

import gymnasium as gym
import numpy as np
import pybullet
from gymnasium import spaces


@dataclass(frozen=True)
class CorridorGeometry:
    """Square corridor sizes in metres and the car's footprint."""

    centre_half_size: float = 15.0
    width: float = 4.0
    wall_height: float = 1.2
    wall_thickness: float = 0.5
    car_length: float = 1.2
    car_width: float = 0.6
    car_height: float = 0.5
    wheelbase: float = 0.8

    @property
    def inner_half_size(self) -> float:
        return self.centre_half_size - 0.5 * self.width

    @property
    def outer_half_size(self) -> float:
        return self.centre_half_size + 0.5 * self.width

    @property
    def perimeter(self) -> float:
        return 8.0 * self.centre_half_size

    def centre_line(self, arc_length: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Counter-clockwise centre-line point ``(..., 2)`` and unit tangent ``(..., 2)`` at arc length (m).

        Arc length 0 is the middle of the bottom side ``(0, -centre_half_size)``, heading +x.
        """
        h = self.centre_half_size
        s = np.mod(np.asarray(arc_length, dtype=np.float64) + h, self.perimeter)
        side = np.minimum((s // (2 * h)).astype(int), 3)
        t = s - side * 2 * h - h
        starts = np.array([[0.0, -h], [h, 0.0], [0.0, h], [-h, 0.0]])
        tangents = np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0]])
        point = starts[side] + tangents[side] * t[..., None]
        return point, tangents[side]

    def arc_step(self, start: np.ndarray, end: np.ndarray) -> np.ndarray:
        """Signed arc length (m) from ``start`` to ``end`` (arc lengths, any shape) the short way round the
        loop: a car cannot drive half a lap in one step, so crossing arc 0 is not a lap."""
        half = 0.5 * self.perimeter
        return (np.asarray(end) - np.asarray(start) + half) % self.perimeter - half

    def project(self, position: np.ndarray) -> np.ndarray:
        """Arc length (m) of the closest centre-line point to ``position`` (2,)."""
        h = self.centre_half_size
        x, y = float(position[0]), float(position[1])
        cx, cy = float(np.clip(x, -h, h)), float(np.clip(y, -h, h))
        # distances to each side's closest point (not to its line: beyond a corner the two differ)
        candidates = [
            (np.hypot(x - cx, y + h), cx),  # bottom side, heading +x
            (np.hypot(x - h, y - cy), 2 * h + cy),  # right side, heading +y
            (np.hypot(x - cx, y - h), 4 * h - cx),  # top side, heading -x
            (np.hypot(x + h, y - cy), 6 * h - cy),  # left side, heading -y
        ]
        _, s = min(candidates, key=lambda c: c[0])
        return float(np.mod(s, self.perimeter))


class _BulletClient:
    """One private pybullet DIRECT connection; ``client.fn(...)`` calls ``pybullet.fn(..., physicsClientId=id)``."""

    def __init__(self):
        self.client_id = pybullet.connect(pybullet.DIRECT)

    def __getattr__(self, name: str):
        return functools.partial(getattr(pybullet, name), physicsClientId=self.client_id)

    def disconnect(self) -> None:
        if self.client_id >= 0:
            pybullet.disconnect(physicsClientId=self.client_id)
            self.client_id = -1


class EgoDrivingEnv(gym.Env):
    """Gymnasium env ``idbf_lr/EgoDriving-v0``.

    Observation: ``pixels`` (64, 64, 3) uint8 egocentric camera and ``agent_pos`` (4,) float32, the
    privileged state ``(x m, y m, heading rad, speed m/s)``. ``reset(options={"state": (x, y, heading,
    speed)})`` pins the start; otherwise (the paper's evaluation: random initial headings) the car starts
    at rest on the centre-line of a random side, 1-4 m past its first corner, heading along the corridor
    plus ``U(-initial_heading_noise, +initial_heading_noise)`` rad.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 20}

    def __init__(
        self,
        dt: float = 0.05,
        max_speed: float = 5.0,
        max_steer: float = 0.5,
        speed_time_constant: float = 0.3,
        steer_time_constant: float = 0.1,
        substeps: int = 5,
        image_size: int = 64,
        contact_tolerance: float = 0.02,
        initial_heading_noise: float = 0.1,
        render_mode: str | None = "rgb_array",
        floor_marking_spacing: float = 0.0,
    ):
        super().__init__()
        if dt <= 0 or max_speed <= 0 or substeps < 1:
            raise ValueError(f"need dt > 0, max_speed > 0, substeps >= 1; got {dt}, {max_speed}, {substeps}")
        self.dt, self.max_speed, self.max_steer = dt, max_speed, max_steer
        self.speed_time_constant, self.steer_time_constant = speed_time_constant, steer_time_constant
        self.substeps, self.image_size = substeps, image_size
        self.contact_tolerance = contact_tolerance
        self.initial_heading_noise = initial_heading_noise
        self.render_mode = render_mode
        if floor_marking_spacing < 0:
            raise ValueError(f"floor_marking_spacing must be >= 0 m, got {floor_marking_spacing}")
        self.floor_marking_spacing = floor_marking_spacing
        self.geometry = CorridorGeometry()
        self.observation_space = spaces.Dict(
            {
                "pixels": spaces.Box(0, 255, (image_size, image_size, 3), np.uint8),
                "agent_pos": spaces.Box(-np.inf, np.inf, (4,), np.float32),
            }
        )
        self.action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
        self._client = _BulletClient()
        self._build_world()
        self.state = np.zeros(4)
        self.steer = 0.0
        self._collided = False

    # ----------------------------------------------------------------- world
    def _build_world(self) -> None:
        c, g = self._client, self.geometry
        floor = c.createCollisionShape(pybullet.GEOM_PLANE)
        floor_visual = c.createVisualShape(
            pybullet.GEOM_BOX, halfExtents=[20, 20, 0.01], rgbaColor=[0.35, 0.35, 0.35, 1]
        )
        c.createMultiBody(0, floor, floor_visual, basePosition=[0, 0, -0.01])
        if self.floor_marking_spacing > 0:
            self._lay_floor_markings()
        self._walls = []
        outer, t = g.outer_half_size, g.wall_thickness
        long_half = outer + t
        outer_colours = [[0.2, 0.4, 0.9, 1], [0.2, 0.7, 0.3, 1], [0.9, 0.8, 0.2, 1], [0.7, 0.3, 0.8, 1]]
        for (cx, cy, hx, hy), rgba in zip(
            [
                (0, -outer - t / 2, long_half, t / 2),
                (outer + t / 2, 0, t / 2, long_half),
                (0, outer + t / 2, long_half, t / 2),
                (-outer - t / 2, 0, t / 2, long_half),
            ],
            outer_colours,
            strict=True,
        ):
            self._walls.append(self._box([cx, cy, g.wall_height / 2], [hx, hy, g.wall_height / 2], rgba))
        inner = g.inner_half_size
        self._walls.append(
            self._box([0, 0, g.wall_height / 2], [inner, inner, g.wall_height / 2], [0.85, 0.25, 0.2, 1])
        )
        half = [g.car_length / 2, g.car_width / 2, g.car_height / 2]
        self._car = self._box([0, -g.centre_half_size, half[2]], half, [0.95, 0.95, 0.95, 1], mass=1.0)
        c.setGravity(0, 0, 0)

    def _lay_floor_markings(self) -> None:
        """Light stripes across the corridor every ``floor_marking_spacing`` metres along the centre-line:
        visual only (no collision shape), so that driving forward changes the camera image (on the plain
        floor between plain walls it does not)."""
        c, g = self._client, self.geometry
        spacing = self.floor_marking_spacing
        stripe = c.createVisualShape(
            pybullet.GEOM_BOX, halfExtents=[0.15, 0.5 * g.width, 0.002], rgbaColor=[0.75, 0.75, 0.72, 1]
        )
        arcs = np.arange(0.5 * spacing, g.perimeter, spacing)
        points, tangents = g.centre_line(arcs)
        corner = np.abs(points).min(axis=1) > g.centre_half_size - 0.5 * g.width  # inside a corner square
        for point, tangent in zip(points[~corner], tangents[~corner], strict=True):
            yaw = float(np.arctan2(tangent[1], tangent[0]))
            c.createMultiBody(
                0,
                -1,
                stripe,
                basePosition=[float(point[0]), float(point[1]), 0.0],
                baseOrientation=c.getQuaternionFromEuler([0, 0, yaw]),
            )

    def _box(self, position, half_extents, rgba, mass: float = 0.0) -> int:
        c = self._client
        collision = c.createCollisionShape(pybullet.GEOM_BOX, halfExtents=half_extents)
        visual = c.createVisualShape(pybullet.GEOM_BOX, halfExtents=half_extents, rgbaColor=rgba)
        return c.createMultiBody(mass, collision, visual, basePosition=position)

    def _place_car(self, state: np.ndarray) -> None:
        x, y, heading = state[:3]
        rear_to_centre = 0.5 * self.geometry.wheelbase
        centre = [
            x + rear_to_centre * np.cos(heading),
            y + rear_to_centre * np.sin(heading),
            self.geometry.car_height / 2,
        ]
        orientation = self._client.getQuaternionFromEuler([0, 0, heading])
        self._client.resetBasePositionAndOrientation(self._car, centre, orientation)

    def wall_distance(self, state: np.ndarray | None = None, query_radius: float = 1.0) -> float:
        """Signed distance (m) from the car body at ``state`` to the nearest wall (negative: penetrating).

        Returns ``query_radius`` when no wall is closer than that.
        """
        if state is not None:
            self._place_car(np.asarray(state, dtype=np.float64))
        best = query_radius
        for wall in self._walls:
            for point in self._client.getClosestPoints(self._car, wall, distance=query_radius):
                best = min(best, point[8])
        return float(best)

    # -------------------------------------------------------------- dynamics
    def _integrate(self, state: np.ndarray, steer: float, action: np.ndarray) -> tuple[np.ndarray, float]:
        speed_command = 0.5 * (action[0] + 1.0) * self.max_speed
        steer_command = action[1] * self.max_steer
        h = self.dt / self.substeps
        x, y, heading, speed = state
        for _ in range(self.substeps):
            speed += (speed_command - speed) * min(1.0, h / self.speed_time_constant)
            steer += (steer_command - steer) * min(1.0, h / self.steer_time_constant)
            x += speed * np.cos(heading) * h
            y += speed * np.sin(heading) * h
            heading += speed / self.geometry.wheelbase * np.tan(steer) * h
        heading = (heading + np.pi) % (2 * np.pi) - np.pi
        return np.array([x, y, heading, speed]), steer

    def advance(self, action: np.ndarray) -> float:
        """Physics only (no rendering): apply ``action`` (2,) for one ``dt``; returns the wall distance (m)."""
        action = np.clip(np.asarray(action, dtype=np.float64).reshape(2), -1.0, 1.0)
        proposal, steer = self._integrate(self.state, self.steer, action)
        distance = self.wall_distance(proposal)
        if distance < 0.0:
            proposal = self._cut_at_contact(self.state, proposal)
            distance = self.wall_distance(proposal)
        self.state, self.steer = proposal, steer
        return distance

    def step(self, action):
        distance = self.advance(action)
        obs = self._get_obs()
        self._collided |= distance <= self.contact_tolerance
        info = {
            "collision": distance <= self.contact_tolerance,
            "is_success": not self._collided,
            "wall_distance": distance,
            "state": self.state.copy(),
        }
        return obs, 0.0, False, False, info

    def _cut_at_contact(self, start: np.ndarray, end: np.ndarray, iterations: int = 8) -> np.ndarray:
        """Last pose on the segment start -> end that does not penetrate a wall; the car stops there."""
        free, blocked = 0.0, 1.0
        if self.wall_distance(start) < 0.0:
            free = 0.0  # already touching: stay put
        else:
            for _ in range(iterations):
                mid = 0.5 * (free + blocked)
                if self.wall_distance(start + mid * (end - start)) < 0.0:
                    blocked = mid
                else:
                    free = mid
        stopped = start + free * (end - start)
        stopped[3] = 0.0
        return stopped

    # ---------------------------------------------------------- gym surface
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        options = options or {}
        if options.get("state") is not None:
            self.state = np.asarray(options["state"], dtype=np.float64).reshape(4).copy()
        else:
            side_start = (
                -self.geometry.centre_half_size
                + 2 * self.geometry.centre_half_size * self.np_random.integers(4)
            )
            s = side_start + self.np_random.uniform(1.0, 4.0)
            point, tangent = self.geometry.centre_line(s)
            heading = np.arctan2(tangent[1], tangent[0]) + self.np_random.uniform(
                -self.initial_heading_noise, self.initial_heading_noise
            )
            self.state = np.array([point[0], point[1], heading, 0.0])
        self.steer = 0.0
        self._collided = self.wall_distance(self.state) <= self.contact_tolerance
        return self._get_obs(), self._get_info()

    def render(self) -> np.ndarray:
        return self.render_state(self.state)

    def render_state(self, state: np.ndarray) -> np.ndarray:
        """``(H, W, 3)`` uint8 egocentric image from the camera on the car's bonnet at ``state``."""
        state = np.asarray(state, dtype=np.float64)
        self._place_car(state)  # the camera sits just ahead of the body, which must not be left elsewhere
        x, y, heading = state[:3]
        forward = np.array([np.cos(heading), np.sin(heading), 0.0])
        eye = np.array([x, y, 0.0]) + forward * (self.geometry.wheelbase + 0.25) + np.array([0, 0, 0.6])
        target = eye + forward * 3.0 + np.array([0, 0, -0.6])
        c = self._client
        view = c.computeViewMatrix(eye.tolist(), target.tolist(), [0, 0, 1])
        projection = c.computeProjectionMatrixFOV(fov=90.0, aspect=1.0, nearVal=0.05, farVal=40.0)
        _, _, rgba, _, _ = c.getCameraImage(
            self.image_size,
            self.image_size,
            view,
            projection,
            renderer=pybullet.ER_TINY_RENDERER,
            shadow=0,
        )
        return np.asarray(rgba, dtype=np.uint8).reshape(self.image_size, self.image_size, 4)[..., :3].copy()

    def _get_obs(self) -> dict[str, np.ndarray]:
        return {"pixels": self.render(), "agent_pos": self.state.astype(np.float32)}

    def _get_info(self) -> dict:
        distance = self.wall_distance(self.state)
        return {
            "collision": distance <= self.contact_tolerance,
            "is_success": not self._collided,
            "wall_distance": distance,
            "state": self.state.copy(),
        }

    def close(self) -> None:
        client = self.__dict__.get("_client")
        if client is not None and pybullet is not None:
            with contextlib.suppress(Exception):  # interpreter shutdown or an already closed server
                client.disconnect()
        self._client = None

    def __del__(self):
        self.close()


def driving_reference_action(state: np.ndarray, speed: float = 3.5, max_speed: float = 5.0) -> np.ndarray:
    """Paper's pi_ref for driving: constant forward ``speed`` (m/s), zero steering; ``(..., 2)`` actions."""
    state = np.asarray(state)
    action = np.zeros((*state.shape[:-1], 2), dtype=np.float32)
    action[..., 0] = 2.0 * speed / max_speed - 1.0
    return action
