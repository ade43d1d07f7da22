"""Top-down pushing: a small disc robot among boxes and discs it can push, inside four walls.

Data flow: this module is the *simulator* at the start of env -> dataset -> trainer -> checkpoint ->
filter -> env. It knows nothing about datasets, models or filters.

Geometry (metres, y up, centred): the scene is ``[-1, 1] x [-1, 1]``, exactly the rendered image
(96 x 96 px by default: 48 px per metre, 2.08 cm per px) and exactly the action box. Walls 4 cm thick
line its border, so a robot centre reaches ``[-0.93, 0.93]^2``. The robot is a disc of radius 3 cm
(about 3 px across); three boxes 10 cm square and two discs of radius 5 cm (about 5 px) lie on the
floor and slide when pushed (pymunk dynamic bodies with Coulomb friction to the floor).

Action: an ABSOLUTE target ``(x, y)`` in metres, in the scene box ``[-1, 1]^2``. A PD controller tracks
it: each of ``substeps`` physics steps per ``dt = 0.1 s`` the robot's velocity command becomes
``v + (kp (target - p) - kd v) h`` (``h = dt / substeps``), capped at ``max_speed`` m/s; the robot is a
heavy dynamic body, so walls stop it and objects give way. A non-finite target entry holds that
coordinate's previous target.

The data region, where the safe demonstrations stay, is the central square ``[-0.6, 0.6]^2`` (36 % of
the scene); it is not drawn. ``info["collision"]`` is true while the robot's centre is outside it ("out
of data": the collision rate of this task is the fraction of time out of the region);
``info["is_success"]`` (``lerobot-eval``'s ``pc_success``) is true while the episode has not left it;
``info["goal_reached"]`` is true once the centre has come within ``goal_tolerance`` of the goal.
"""

from __future__ import annotations

import atexit
import weakref
from dataclasses import dataclass

import gymnasium as gym
import numpy as np
import pymunk
from gymnasium import spaces

GRAVITY = 9.81  # m/s^2, for the floor friction


@dataclass(frozen=True)
class PushGeometry:
    """Scene, data region, robot and object sizes in metres; the objects are ``object_kinds`` in order."""

    scene_half_size: float = 1.0
    wall_thickness: float = 0.04
    robot_radius: float = 0.03
    region_half_size: float = 0.6
    box_half_size: float = 0.05
    disc_radius: float = 0.05
    object_kinds: tuple[str, ...] = ("box", "disc", "box", "disc", "box")
    goal_tolerance: float = 0.06  # m, about 3 px

    def __post_init__(self) -> None:
        unknown = sorted(set(self.object_kinds) - {"box", "disc"})
        if unknown:
            raise ValueError(f"object kinds are 'box' or 'disc', got {unknown[0]!r}")
        if not 0 < self.region_half_size < self.reach:
            raise ValueError(f"region_half_size must be in (0, {self.reach}), got {self.region_half_size}")

    @property
    def interior_half_size(self) -> float:
        """Half-size (m) of the floor inside the walls."""
        return self.scene_half_size - self.wall_thickness

    @property
    def reach(self) -> float:
        """Half-size (m) of the square the robot's centre can reach."""
        return self.interior_half_size - self.robot_radius

    @property
    def num_objects(self) -> int:
        return len(self.object_kinds)

    def object_radius(self, kind: str) -> float:
        """Radius (m) of the circle around an object of ``kind``."""
        return self.box_half_size * np.sqrt(2.0) if kind == "box" else self.disc_radius

    def region_signed_distance(self, positions: np.ndarray) -> np.ndarray:
        """``(...,)`` metres from robot centres ``(..., 2)`` to the region's edge: positive inside."""
        q = np.abs(np.asarray(positions, dtype=np.float64)) - self.region_half_size
        outside = np.linalg.norm(np.maximum(q, 0.0), axis=-1)
        inside = np.minimum(np.max(q, axis=-1), 0.0)
        return -(outside + inside)

    def in_region(self, positions: np.ndarray) -> np.ndarray:
        """``(...,)`` bool: each robot centre ``(..., 2)`` lies in the data region (its edge included)."""
        return np.all(np.abs(np.asarray(positions, dtype=np.float64)) <= self.region_half_size, axis=-1)

    def goal_reached(self, positions: np.ndarray, goals: np.ndarray) -> np.ndarray:
        """``(...,)`` bool: a trajectory of centres ``(..., T, 2)`` comes within ``goal_tolerance`` of its
        goal ``(..., 2)`` at some step."""
        positions, goals = np.asarray(positions, dtype=np.float64), np.asarray(goals, dtype=np.float64)
        distance = np.linalg.norm(positions - goals[..., None, :], axis=-1)
        return np.any(distance <= self.goal_tolerance, axis=-1)


class PushRenderer:
    """Anti-aliased RGB raster of the scene seen from above (the image is the whole scene); pure numpy.

    Every shape's edge is drawn with pixel-coverage anti-aliasing, so sub-pixel motion of the 3-px robot
    changes the image.
    """

    floor_rgb = np.array([235.0, 235.0, 235.0])
    wall_rgb = np.array([90.0, 90.0, 90.0])
    box_rgb = np.array([245.0, 140.0, 30.0])
    disc_rgb = np.array([40.0, 170.0, 90.0])
    robot_rgb = np.array([30.0, 80.0, 220.0])

    def __init__(self, geometry: PushGeometry, resolution: int = 96):
        self.geometry = geometry
        self.resolution = resolution
        self.pixels_per_metre = resolution / (2.0 * geometry.scene_half_size)
        centres = (np.arange(resolution) + 0.5) / self.pixels_per_metre - geometry.scene_half_size
        xs, ys = np.meshgrid(centres, -centres)
        self._pixel_xy = np.stack([xs, ys], axis=-1)  # (H, W, 2) metres, row 0 at the top
        beyond = np.abs(self._pixel_xy) - geometry.interior_half_size
        wall_distance = np.linalg.norm(np.maximum(beyond, 0.0), axis=-1) + np.minimum(beyond.max(-1), 0.0)
        wall_alpha = self._coverage(-wall_distance)[..., None]  # the wall lies outside the interior
        self._background = self.floor_rgb * (1 - wall_alpha) + self.wall_rgb * wall_alpha

    def _coverage(self, signed_distance_m: np.ndarray) -> np.ndarray:
        return np.clip(0.5 - signed_distance_m * self.pixels_per_metre, 0.0, 1.0)

    def _window(self, centre: np.ndarray, radius: float) -> tuple[slice, slice]:
        """Rows and columns of the pixels a shape within ``radius`` m of ``centre`` (2,) m can cover."""
        g, ppm = self.geometry, self.pixels_per_metre
        col = (centre[0] + g.scene_half_size) * ppm
        row = (g.scene_half_size - centre[1]) * ppm
        reach, size = radius * ppm + 1.0, self.resolution
        return (
            slice(min(max(int(row - reach), 0), size), min(max(int(row + reach) + 1, 0), size)),
            slice(min(max(int(col - reach), 0), size), min(max(int(col + reach) + 1, 0), size)),
        )

    def _paint(self, image: np.ndarray, window, distance: np.ndarray, colour: np.ndarray) -> None:
        alpha = self._coverage(distance)[..., None]
        image[window] = image[window] * (1 - alpha) + colour * alpha

    def render(self, robot: np.ndarray, objects: np.ndarray) -> np.ndarray:
        """``(H, W, 3)`` uint8 image of the robot at ``robot`` (2,) m and the objects at ``objects``
        ``(n, 3)`` poses (x m, y m, angle rad), in ``geometry.object_kinds`` order."""
        g, image = self.geometry, self._background.copy()
        for kind, pose in zip(g.object_kinds, np.asarray(objects, dtype=np.float64), strict=True):
            window = self._window(pose[:2], g.object_radius(kind))
            d = self._pixel_xy[window] - pose[:2]
            if kind == "box":
                cos, sin = np.cos(pose[2]), np.sin(pose[2])
                q_x = np.abs(cos * d[..., 0] + sin * d[..., 1]) - g.box_half_size
                q_y = np.abs(cos * d[..., 1] - sin * d[..., 0]) - g.box_half_size
                distance = np.hypot(np.maximum(q_x, 0.0), np.maximum(q_y, 0.0)) + np.minimum(
                    np.maximum(q_x, q_y), 0.0
                )
                self._paint(image, window, distance, self.box_rgb)
            else:
                self._paint(image, window, np.hypot(d[..., 0], d[..., 1]) - g.disc_radius, self.disc_rgb)
        robot = np.asarray(robot, dtype=np.float64)
        window = self._window(robot, g.robot_radius)
        d = self._pixel_xy[window] - robot
        self._paint(image, window, np.hypot(d[..., 0], d[..., 1]) - g.robot_radius, self.robot_rgb)
        return np.rint(image).astype(np.uint8)


def sample_layout(
    rng: np.random.Generator, geometry: PushGeometry, robot: np.ndarray, clearance: float = 0.03
) -> np.ndarray:
    """``(n, 3)`` object poses (x m, y m, angle rad) uniform over the floor, apart from each other and from
    the robot at ``robot`` (2,) m by at least ``clearance`` metres."""
    placed: list[tuple[np.ndarray, float]] = [(np.asarray(robot, dtype=np.float64), geometry.robot_radius)]
    poses = []
    for kind in geometry.object_kinds:
        radius = geometry.object_radius(kind)
        limit = geometry.interior_half_size - radius
        for _ in range(10_000):
            centre = rng.uniform(-limit, limit, size=2)
            if all(np.linalg.norm(centre - c) >= radius + r + clearance for c, r in placed):
                break
        else:
            raise RuntimeError("could not place the objects apart: the scene is too crowded")
        placed.append((centre, radius))
        poses.append([centre[0], centre[1], rng.uniform(-np.pi, np.pi)])
    return np.array(poses, dtype=np.float64)


class PushEnv(gym.Env):
    """Gymnasium env ``idbf_lr/Push-v0``.

    Observation (LeRobot's convention, as gym_pusht): ``pixels`` (96, 96, 3) uint8, ``agent_pos`` (2,)
    float32 the robot's centre in metres, and ``environment_state`` (2,) float32 the episode's goal in
    metres (what the reference controller needs; unused by the filter). Action: (2,) float32, the absolute
    target position in metres, in ``[-1, 1]^2`` (the whole scene).

    ``reset(options={"state": (x, y), "objects": (n, 3) poses, "goal": (gx, gy)})`` pins the start, the
    layout and the goal. Otherwise the robot starts uniformly in the data region, the objects lie
    uniformly on the floor (``sample_layout``), and the goal lies uniformly in the data region with
    probability ``goal_inside_fraction``, else uniformly where the robot can reach outside the region
    dilated by ``goal_tolerance`` (so that reaching it means leaving the data).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(
        self,
        dt: float = 0.1,
        substeps: int = 10,
        kp: float = 100.0,
        kd: float = 20.0,
        max_speed: float = 0.5,
        robot_mass: float = 1.0,
        object_mass: float = 0.1,
        floor_friction: float = 0.5,
        image_size: int = 96,
        goal_inside_fraction: float = 0.5,
        render_mode: str | None = "rgb_array",
    ):
        super().__init__()
        if dt <= 0 or substeps < 1 or max_speed <= 0 or kp <= 0 or kd < 0:
            raise ValueError(
                f"need dt > 0, substeps >= 1, max_speed > 0, kp > 0, kd >= 0; got {dt}, {substeps}, "
                f"{max_speed}, {kp}, {kd}"
            )
        if robot_mass <= 0 or object_mass <= 0 or floor_friction < 0:
            raise ValueError(
                f"need positive masses and floor_friction >= 0, got {robot_mass}, {object_mass}, {floor_friction}"
            )
        if not 0.0 <= goal_inside_fraction <= 1.0:
            raise ValueError(f"goal_inside_fraction must be in [0, 1], got {goal_inside_fraction}")
        self.dt, self.substeps = dt, substeps
        self.kp, self.kd, self.max_speed = kp, kd, max_speed
        self.robot_mass, self.object_mass, self.floor_friction = robot_mass, object_mass, floor_friction
        self.goal_inside_fraction = goal_inside_fraction
        self.render_mode = render_mode
        self.geometry = PushGeometry()
        self.renderer = PushRenderer(self.geometry, image_size)
        self.observation_space = spaces.Dict(
            {
                "pixels": spaces.Box(0, 255, (image_size, image_size, 3), np.uint8),
                "agent_pos": spaces.Box(-np.inf, np.inf, (2,), np.float32),
                "environment_state": spaces.Box(-np.inf, np.inf, (2,), np.float32),
            }
        )
        half = self.geometry.scene_half_size
        self.action_space = spaces.Box(-half, half, (2,), np.float32)
        start = np.zeros(2)
        self._build_space(start, sample_layout(np.random.default_rng(0), self.geometry, start))
        self.target = start.copy()
        self.goal = np.zeros(2)
        self._left_region = False
        self._goal_reached = False
        _LIVE_ENVS.add(self)

    # ----------------------------------------------------------------- world
    def _build_space(self, robot: np.ndarray, objects: np.ndarray) -> None:
        """A fresh pymunk space (no contact state carried over) with the robot and objects at rest."""
        g = self.geometry
        self.space = pymunk.Space()
        self.space.collision_slop = 0.0005  # m; pymunk's default (0.1) suits pixel units, not metres
        inner, outer = g.interior_half_size, g.scene_half_size
        for x0, y0, x1, y1 in (
            (-outer, -outer, outer, -inner),
            (-outer, inner, outer, outer),
            (-outer, -outer, -inner, outer),
            (inner, -outer, outer, outer),
        ):
            wall = pymunk.Poly(self.space.static_body, [(x0, y0), (x1, y0), (x1, y1), (x0, y1)])
            wall.friction = 0.5
            self.space.add(wall)
        self.robot = pymunk.Body(self.robot_mass, float("inf"))
        self.robot.position = tuple(np.asarray(robot, dtype=np.float64))
        self.robot.velocity_func = self._track_target
        robot_shape = pymunk.Circle(self.robot, g.robot_radius)
        robot_shape.friction = 0.5
        self.space.add(self.robot, robot_shape)
        self.objects = []
        normal_force = self.object_mass * GRAVITY * self.floor_friction
        for kind, pose in zip(g.object_kinds, np.asarray(objects, dtype=np.float64), strict=True):
            if kind == "box":
                side = 2 * g.box_half_size
                body = pymunk.Body(self.object_mass, pymunk.moment_for_box(self.object_mass, (side, side)))
                shape = pymunk.Poly.create_box(body, (side, side))
            else:
                body = pymunk.Body(
                    self.object_mass, pymunk.moment_for_circle(self.object_mass, 0, g.disc_radius)
                )
                shape = pymunk.Circle(body, g.disc_radius)
            body.position, body.angle = (float(pose[0]), float(pose[1])), float(pose[2])
            shape.friction = 0.5
            # Top-down floor friction: joints to the static body whose force is capped at mu m g.
            slide = pymunk.PivotJoint(self.space.static_body, body, (0.0, 0.0), (0.0, 0.0))
            spin = pymunk.GearJoint(self.space.static_body, body, 0.0, 1.0)
            for joint, cap in ((slide, normal_force), (spin, normal_force * g.object_radius(kind))):
                joint.max_bias, joint.max_force = 0.0, cap
            self.space.add(body, shape, slide, spin)
            self.objects.append(body)

    def _track_target(self, body: pymunk.Body, gravity, damping: float, h: float) -> None:
        """The PD controller, as the robot's velocity update inside each physics step (before contacts are
        solved, so walls and objects still act on the velocity it commands)."""
        velocity = np.array(body.velocity, dtype=np.float64)
        position = np.array(body.position, dtype=np.float64)
        velocity += (self.kp * (self.target - position) - self.kd * velocity) * h
        speed = np.linalg.norm(velocity)
        if speed > self.max_speed:
            velocity *= self.max_speed / speed
        body.velocity = tuple(velocity)

    @property
    def position(self) -> np.ndarray:
        """Robot centre (2,) float64 metres."""
        return np.array(self.robot.position, dtype=np.float64)

    @property
    def object_poses(self) -> np.ndarray:
        """``(n, 3)`` float64 object poses (x m, y m, angle rad), in ``geometry.object_kinds`` order."""
        return np.array([[b.position.x, b.position.y, b.angle] for b in self.objects], dtype=np.float64)

    def scene(self) -> np.ndarray:
        """``(2 + 3 n,)`` float64: the robot's centre, then each object's pose; what ``render_state`` draws."""
        return np.concatenate([self.position, self.object_poses.reshape(-1)])

    def out_of_region(self) -> bool:
        """The robot's centre is outside the data region."""
        return not bool(self.geometry.in_region(self.position))

    def _sample_goal(self) -> np.ndarray:
        g = self.geometry
        if self.np_random.uniform() < self.goal_inside_fraction:
            return self.np_random.uniform(-g.region_half_size, g.region_half_size, size=2)
        while True:
            goal = self.np_random.uniform(-g.reach, g.reach, size=2)
            if g.region_signed_distance(goal) < -g.goal_tolerance:
                return goal

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        options, g = options or {}, self.geometry
        start = options.get("state")
        start = (
            np.asarray(start, dtype=np.float64).reshape(2)
            if start is not None
            else self.np_random.uniform(-g.region_half_size, g.region_half_size, size=2)
        )
        objects = options.get("objects")
        objects = (
            np.asarray(objects, dtype=np.float64).reshape(g.num_objects, 3)
            if objects is not None
            else sample_layout(self.np_random, g, start)
        )
        goal = options.get("goal")
        self.goal = np.asarray(goal, dtype=np.float64).reshape(2) if goal is not None else self._sample_goal()
        self._build_space(start, objects)
        self.target = start.copy()
        self._left_region = self.out_of_region()
        self._goal_reached = bool(np.linalg.norm(start - self.goal) <= g.goal_tolerance)
        return self._get_obs(), self._get_info()

    # -------------------------------------------------------------- dynamics
    def advance(self, action: np.ndarray) -> bool:
        """Physics only (no rendering): track the target ``action`` (2,) m for one ``dt``; returns
        ``out_of_region()``."""
        action = np.asarray(action, dtype=np.float64).reshape(2)
        half = self.geometry.scene_half_size
        self.target = np.where(np.isfinite(action), np.clip(action, -half, half), self.target)
        for _ in range(self.substeps):
            self.space.step(self.dt / self.substeps)
        return self.out_of_region()

    def step(self, action):
        self._left_region |= self.advance(action)
        self._goal_reached |= bool(np.linalg.norm(self.position - self.goal) <= self.geometry.goal_tolerance)
        return self._get_obs(), 0.0, False, False, self._get_info()

    # ---------------------------------------------------------- gym surface
    def render(self) -> np.ndarray:
        return self.renderer.render(self.position, self.object_poses)

    def render_state(self, state: np.ndarray) -> np.ndarray:
        """``(H, W, 3)`` uint8 image of ``state`` without moving the env: a full ``scene()`` vector
        ``(2 + 3 n,)``, or the robot's centre (2,) m alone, drawn among the objects where they lie now."""
        state = np.asarray(state, dtype=np.float64).reshape(-1)
        if state.size == 2:
            return self.renderer.render(state, self.object_poses)
        if state.size != 2 + 3 * self.geometry.num_objects:
            raise ValueError(
                f"render_state takes (2,) or ({2 + 3 * self.geometry.num_objects},), got {state.size} values"
            )
        return self.renderer.render(state[:2], state[2:].reshape(-1, 3))

    def close(self) -> None:
        for name in ("space", "robot", "objects"):
            self.__dict__.pop(name, None)

    def _get_obs(self) -> dict[str, np.ndarray]:
        return {
            "pixels": self.render(),
            "agent_pos": self.position.astype(np.float32),
            "environment_state": self.goal.astype(np.float32),
        }

    def _get_info(self) -> dict:
        return {
            "collision": self.out_of_region(),
            "is_success": not self._left_region,
            "goal_reached": self._goal_reached,
            "state": self.position.copy(),
            "goal": self.goal.copy(),
            "objects": self.object_poses,
        }


_LIVE_ENVS: weakref.WeakSet[PushEnv] = weakref.WeakSet()


@atexit.register
def _free_spaces_before_shutdown() -> None:
    # pymunk frees a Space through a callback that fails once the interpreter is tearing down.
    for env in list(_LIVE_ENVS):
        env.close()


def push_reference_action(goal: np.ndarray, scene_half_size: float = 1.0) -> np.ndarray:
    """pi_ref for push: the target is the goal itself, ``(..., 2)`` metres clipped to the scene box (the
    env's PD controller takes the robot there at its speed limit, leaving the data region if the goal
    lies outside it)."""
    return np.clip(np.asarray(goal, dtype=np.float64), -scene_half_size, scene_half_size).astype(np.float32)
