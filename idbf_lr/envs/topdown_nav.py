"""Top-down navigation (paper Section 6): a disc robot in a room with a square obstacle.

Data flow: this module is the *simulator* at the start of env -> dataset -> trainer -> checkpoint ->
filter -> env. It knows nothing about datasets, models or filters.

Geometry (metres, y up): the room is ``[0, 10] x [0, 10]``, the obstacle ``[3, 7] x [3, 7]``, the
robot a disc of radius 1. Dynamics: a 2-D single integrator simulated by pymunk, ``dt = 0.02 s``;
the action ``(vx, vy)`` in ``[-1, 1]^2`` is scaled by ``max_speed`` (m/s). The robot is a kinematic
sensor body, so it may pass into the obstacle: evaluation counts the *fraction of time* in collision,
as the paper does. ``info["collision"]`` is true when the disc overlaps the obstacle or its centre is
outside the room; ``info["is_success"]`` (what ``lerobot-eval`` reports as ``pc_success``) is true while
the episode has had no collision yet.
"""

from __future__ import annotations

import atexit
import weakref
from dataclasses import dataclass

import gymnasium as gym
import numpy as np
import pymunk
from gymnasium import spaces


@dataclass(frozen=True)
class NavGeometry:
    """Room, obstacle and robot sizes in metres."""

    room_size: float = 10.0
    obstacle_min: float = 3.0
    obstacle_max: float = 7.0
    robot_radius: float = 1.0
    goal_tolerance: float = 0.3  # m: a goal is reached when the centre comes this close

    def goal_reached(self, positions: np.ndarray, goals: np.ndarray) -> np.ndarray:
        """``(...,)`` bool: a trajectory of centres ``(..., T, 2)`` m comes within ``goal_tolerance`` of its
        goal ``(..., 2)`` m at some step."""
        positions, goals = np.asarray(positions, dtype=np.float64), np.asarray(goals, dtype=np.float64)
        return np.any(
            np.linalg.norm(positions - goals[..., None, :], axis=-1) <= self.goal_tolerance, axis=-1
        )

    def obstacle_signed_distance(self, positions: np.ndarray) -> np.ndarray:
        """Signed distance (m) from points ``(..., 2)`` to the obstacle square; negative inside."""
        centre = 0.5 * (self.obstacle_min + self.obstacle_max)
        half = 0.5 * (self.obstacle_max - self.obstacle_min)
        q = np.abs(np.asarray(positions, dtype=np.float64) - centre) - half
        outside = np.linalg.norm(np.maximum(q, 0.0), axis=-1)
        inside = np.minimum(np.max(q, axis=-1), 0.0)
        return outside + inside

    def distance_outside_room(self, positions: np.ndarray) -> np.ndarray:
        """``(...,)`` metres from each centre ``(..., 2)`` to the room square (0 inside it)."""
        positions = np.asarray(positions, dtype=np.float64)
        beyond = np.maximum(0.0, np.maximum(-positions, positions - self.room_size))
        return np.linalg.norm(beyond, axis=-1)

    def in_collision(self, positions: np.ndarray) -> np.ndarray:
        """``(...,)`` bool: the disc at each centre ``(..., 2)`` overlaps the obstacle or leaves the room."""
        positions = np.asarray(positions, dtype=np.float64)
        hits_obstacle = self.obstacle_signed_distance(positions) < self.robot_radius
        outside_room = np.any((positions < 0.0) | (positions > self.room_size), axis=-1)
        return hits_obstacle | outside_room


class TopDownRenderer:
    """Anti-aliased 64 x 64 RGB raster of the room seen from above; pure numpy, no display.

    Edges are drawn with pixel-coverage anti-aliasing so that sub-pixel robot motion changes the
    image (the encoder can then resolve positions finer than one pixel, 0.156 m).
    """

    floor_rgb = np.array([235.0, 235.0, 235.0])
    obstacle_rgb = np.array([245.0, 140.0, 30.0])
    robot_rgb = np.array([30.0, 80.0, 220.0])

    def __init__(self, geometry: NavGeometry, resolution: int = 64):
        self.geometry = geometry
        self.resolution = resolution
        self.pixels_per_metre = resolution / geometry.room_size
        cell_centres = (np.arange(resolution) + 0.5) / self.pixels_per_metre
        xs, ys = np.meshgrid(cell_centres, geometry.room_size - cell_centres)
        self._pixel_xy = np.stack([xs, ys], axis=-1)  # (H, W, 2) metres
        obstacle_alpha = self._coverage(geometry.obstacle_signed_distance(self._pixel_xy))
        self._background = self.floor_rgb * (1 - obstacle_alpha[..., None]) + (
            self.obstacle_rgb * obstacle_alpha[..., None]
        )

    def _coverage(self, signed_distance_m: np.ndarray) -> np.ndarray:
        return np.clip(0.5 - signed_distance_m * self.pixels_per_metre, 0.0, 1.0)

    def render(self, position: np.ndarray) -> np.ndarray:
        """``(H, W, 3)`` uint8 image with the robot centred at ``position`` (2,) metres."""
        distance = np.linalg.norm(self._pixel_xy - np.asarray(position, dtype=np.float64), axis=-1)
        alpha = self._coverage(distance - self.geometry.robot_radius)[..., None]
        image = self._background * (1 - alpha) + self.robot_rgb * alpha
        return np.rint(image).astype(np.uint8)


def sample_free_position(
    rng: np.random.Generator, geometry: NavGeometry, clearance: float = 0.0
) -> np.ndarray:
    """A robot centre (2,) metres, uniform over the collision-free region shrunk by ``clearance``."""
    while True:
        position = rng.uniform(clearance, geometry.room_size - clearance, size=2)
        if geometry.obstacle_signed_distance(position) >= geometry.robot_radius + clearance:
            return position


class TopDownNavEnv(gym.Env):
    """Gymnasium env ``idbf_lr/TopDownNav-v0``.

    Observation (LeRobot's convention, as gym_pusht): ``pixels`` (64, 64, 3) uint8, ``agent_pos``
    (2,) float32 the privileged robot centre in metres, and ``environment_state`` (2,) float32 the
    episode's goal point in metres (what the reference controller needs; unused by the filter).
    Action: (2,) float32 in [-1, 1], velocity as a fraction of ``max_speed``.
    ``reset(options={"state": (x, y), "goal": (gx, gy)})`` pins the start and the goal.

    Goals are drawn uniformly in ``[goal_low, goal_high]^2`` (the paper's, partly outside the room) unless
    ``goal_clearance`` (m) is given: then uniformly over the collision-free region shrunk by it
    (``sample_free_position``), where nav's safe data and the goal-reaching demonstrations are.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 50}

    def __init__(
        self,
        dt: float = 0.02,
        max_speed: float = 5.0,
        image_size: int = 64,
        goal_low: float = -3.0,
        goal_high: float = 13.0,
        render_mode: str | None = "rgb_array",
        goal_clearance: float | None = None,
    ):
        super().__init__()
        if dt <= 0 or max_speed <= 0:
            raise ValueError(f"dt and max_speed must be positive, got dt={dt}, max_speed={max_speed}")
        self.dt = dt
        self.max_speed = max_speed
        if goal_clearance is not None and not 0.0 <= goal_clearance < 2.0:
            raise ValueError(f"goal_clearance must be in [0, 2) m, got {goal_clearance}")
        self.goal_low, self.goal_high = goal_low, goal_high
        self.goal_clearance = goal_clearance
        self.render_mode = render_mode
        self.geometry = NavGeometry()
        self.renderer = TopDownRenderer(self.geometry, image_size)
        self.observation_space = spaces.Dict(
            {
                "pixels": spaces.Box(0, 255, (image_size, image_size, 3), np.uint8),
                "agent_pos": spaces.Box(-np.inf, np.inf, (2,), np.float32),
                "environment_state": spaces.Box(-np.inf, np.inf, (2,), np.float32),
            }
        )
        self.action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
        self._build_space()
        self.goal = np.zeros(2)
        self._collided = False
        _LIVE_ENVS.add(self)

    def _build_space(self) -> None:
        self.space = pymunk.Space()
        self.robot = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
        robot_shape = pymunk.Circle(self.robot, self.geometry.robot_radius)
        robot_shape.sensor = True
        g = self.geometry
        obstacle = pymunk.Poly(
            self.space.static_body,
            [
                (g.obstacle_min, g.obstacle_min),
                (g.obstacle_max, g.obstacle_min),
                (g.obstacle_max, g.obstacle_max),
                (g.obstacle_min, g.obstacle_max),
            ],
        )
        obstacle.sensor = True
        self.space.add(self.robot, robot_shape, obstacle)
        self.obstacle_shape = obstacle

    @property
    def position(self) -> np.ndarray:
        """Robot centre (2,) float64 metres."""
        return np.array(self.robot.position, dtype=np.float64)

    def in_collision(self) -> bool:
        """Disc overlaps the obstacle (pymunk's signed point query) or the centre is outside the room."""
        centre = self.robot.position
        overlaps = self.obstacle_shape.point_query(centre).distance < self.geometry.robot_radius
        outside = not (
            0.0 <= centre.x <= self.geometry.room_size and 0.0 <= centre.y <= self.geometry.room_size
        )
        return bool(overlaps or outside)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        options = options or {}
        start = options.get("state")
        self.robot.position = tuple(
            np.asarray(start, dtype=np.float64)
            if start is not None
            else sample_free_position(self.np_random, self.geometry)
        )
        self.robot.velocity = (0.0, 0.0)
        self._collided = self.in_collision()
        goal = options.get("goal")
        if goal is not None:
            self.goal = np.asarray(goal, dtype=np.float64)
        elif self.goal_clearance is not None:
            self.goal = sample_free_position(self.np_random, self.geometry, self.goal_clearance)
        else:
            self.goal = self.np_random.uniform(self.goal_low, self.goal_high, size=2)
        return self._get_obs(), self._get_info()

    def advance(self, action: np.ndarray) -> bool:
        """Physics only (no rendering): apply ``action`` (2,) for one ``dt``; returns ``in_collision()``."""
        action = np.clip(np.asarray(action, dtype=np.float64).reshape(2), -1.0, 1.0)
        self.robot.velocity = tuple(action * self.max_speed)
        self.space.step(self.dt)
        return self.in_collision()

    def step(self, action):
        self._collided |= self.advance(action)
        return self._get_obs(), 0.0, False, False, self._get_info()

    def render(self) -> np.ndarray:
        return self.renderer.render(self.position)

    def render_state(self, state: np.ndarray) -> np.ndarray:
        """``(H, W, 3)`` uint8 image of the robot at ``state`` (x, y) metres, without moving the env."""
        return self.renderer.render(np.asarray(state, dtype=np.float64)[:2])

    def close(self) -> None:
        self.__dict__.pop("space", None)
        self.__dict__.pop("obstacle_shape", None)
        self.__dict__.pop("robot", None)

    def _get_obs(self) -> dict[str, np.ndarray]:
        return {
            "pixels": self.render(),
            "agent_pos": self.position.astype(np.float32),
            "environment_state": self.goal.astype(np.float32),
        }

    def _get_info(self) -> dict:
        return {
            "collision": self.in_collision(),
            "is_success": not self._collided,
            "state": self.position.copy(),
            "goal": self.goal.copy(),
        }


_LIVE_ENVS: weakref.WeakSet[TopDownNavEnv] = weakref.WeakSet()


@atexit.register
def _free_spaces_before_shutdown() -> None:
    # pymunk frees a Space through a callback that fails once the interpreter is tearing down.
    for env in list(_LIVE_ENVS):
        env.close()


def nav_reference_action(position: np.ndarray, goal: np.ndarray, gain: float = 1.0, max_speed: float = 5.0):
    """Paper's pi_ref: velocity toward the goal, magnitude ``gain * distance`` (m/s), saturated.

    ``position`` and ``goal`` are ``(..., 2)`` metres; returns ``(..., 2)`` normalised actions in
    [-1, 1], scaled down along the goal direction (never clipped per axis, so the heading is kept).
    """
    velocity = (
        gain * (np.asarray(goal, dtype=np.float64) - np.asarray(position, dtype=np.float64)) / max_speed
    )
    scale = np.maximum(1.0, np.max(np.abs(velocity), axis=-1, keepdims=True))
    return (velocity / scale).astype(np.float32)
