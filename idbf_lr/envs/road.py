"""Road: a car with momentum on a winding road, seen from above by a camera that turns with the car.

Data flow: this module is the *simulator* at the start of env -> dataset -> trainer -> checkpoint ->
filter -> env. It knows nothing about datasets, models or filters.

Road (metres): a centre-line ``RoadGeometry.length`` m long, sampled every ``spacing`` m, drawn from the
reset seed (``generate_road``): straights and curves of random radius and turn angle, the curvature
smoothed by a Gaussian of ``smoothing`` m so it never jumps; most curves are gentle (radius 30-100 m), a
share ``tight_fraction`` is tight (radius 12-25 m). The road is ``road_width`` m wide, with white edge lines
and a dashed centre line on dark asphalt, green grass (a faint 5 m checker, so motion shows off the road
too) around it. Road-relative ("Frenet") coordinates: ``s`` the arc length (m) of the nearest centre-line
point, ``d`` the lateral offset (m, positive to the left of the direction of travel), ``e`` the heading
error (rad, the car's heading minus the road's, positive: turned left).

Car: a kinematic bicycle (wheelbase 2.5 m, footprint 4.0 x 1.8 m) with real longitudinal dynamics,
integrated in ``substeps`` Euler steps per ``dt = 0.05 s`` (20 fps; 10 fps with a 2-entry state is push's
signature in ``idbf_lr.data.collect.env_of_dataset``, and a step stays under 1 m at 20 m/s). Speed ``v``
(m/s, never negative: no reverse) is a state:

    dv/dt = throttle_accel * throttle - brake_decel * brake - drag * v^2 - rolling      (the last three
                                                                                      only while v > 0)
    yaw rate r = v tan(steer * max_steer) / wheelbase, clipped to +- lateral_grip / v  (tyre grip:
                                                                                      a fast car understeers)

so the car must brake before a tight curve: at 12.8 m/s the grip of 4 m/s^2 holds a radius of 41 m at
best, at 8 m/s one of 16 m, at 6 m/s one of 9 m. Full throttle tops out near 19.7 m/s.

Action ``(3,)`` float32: steer in ``[-1, 1]`` (positive turns left), throttle in ``[0, 1]``, brake in
``[0, 1]`` (a box that is not ``[-1, 1]^m``). A non-finite entry holds that entry's previous value.

``info["collision"]`` is true while the car's footprint reaches beyond the road edge:
``|d| + (car_length / 2) |sin e| + (car_width / 2) |cos e| > road_width / 2`` (``road_margin`` < 0: a wheel
is on the grass). ``info["is_success"]`` (``lerobot-eval``'s ``pc_success``) is true while the episode has
not left the road.
"""

from __future__ import annotations

from dataclasses import dataclass

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from scipy.ndimage import gaussian_filter1d
from scipy.spatial import cKDTree


@dataclass(frozen=True)
class RoadGeometry:
    """Road, car and procedural-road sizes in metres (radians for angles)."""

    road_width: float = 7.0
    car_length: float = 4.0
    car_width: float = 1.8
    wheelbase: float = 2.5
    length: float = 400.0  # m of road: more than 300 steps at full throttle (< 20 m/s) from the start
    spacing: float = 0.25  # m between centre-line samples
    start_arc: float = 10.0  # m: where an episode starts by default
    smoothing: float = 4.0  # m, Gaussian sigma of the curvature
    straight_length: tuple[float, float] = (10.0, 40.0)  # m
    turn_angle: tuple[float, float] = (0.4, 1.4)  # rad per curve
    gentle_radius: tuple[float, float] = (30.0, 100.0)  # m
    tight_radius: tuple[float, float] = (12.0, 25.0)  # m
    tight_fraction: float = 0.3  # of the curves
    straight_fraction: float = 0.35  # of the segments
    max_heading: float = 0.6  # rad from +y beyond which the next curve turns back (no loops)
    preview: float = 25.0  # m ahead over which environment_state's curvature preview looks
    edge_line_width: float = 0.45  # m, painted inside the edge
    centre_line_width: float = 0.4  # m
    dash_period: float = 8.0  # m: 4 m dash, 4 m gap
    grass_tile: float = 5.0  # m

    def __post_init__(self) -> None:
        if self.road_width <= self.car_width:
            raise ValueError(f"road_width must exceed car_width, got {self.road_width} <= {self.car_width}")
        if not 0.0 <= self.tight_fraction <= 1.0 or not 0.0 <= self.straight_fraction < 1.0:
            raise ValueError(
                f"tight_fraction in [0, 1] and straight_fraction in [0, 1), got {self.tight_fraction}, "
                f"{self.straight_fraction}"
            )

    @property
    def half_width(self) -> float:
        return 0.5 * self.road_width

    def road_margin(self, d: np.ndarray, e: np.ndarray) -> np.ndarray:
        """``(...,)`` metres from the car's footprint to the road edge (negative: beyond it) at lateral offsets
        ``d`` (...,) m and heading errors ``e`` (...,) rad."""
        d, e = np.asarray(d, dtype=np.float64), np.asarray(e, dtype=np.float64)
        extent = 0.5 * self.car_length * np.abs(np.sin(e)) + 0.5 * self.car_width * np.abs(np.cos(e))
        return self.half_width - np.abs(d) - extent


@dataclass(frozen=True)
class CarDynamics:
    """The car's longitudinal and lateral limits (SI units)."""

    max_steer: float = 0.5  # rad at steer = 1
    throttle_accel: float = 4.0  # m/s^2 at throttle = 1
    brake_decel: float = 8.0  # m/s^2 at brake = 1
    drag: float = 0.01  # 1/m: deceleration drag * v^2
    rolling: float = 0.1  # m/s^2 while moving
    lateral_grip: float = 4.0  # m/s^2: the largest |v * r|

    def acceleration(self, speed: np.ndarray, throttle: np.ndarray, brake: np.ndarray) -> np.ndarray:
        """``(...,)`` dv/dt (m/s^2) at ``speed`` (...,) m/s; resistance and brake act only while moving."""
        speed = np.asarray(speed, dtype=np.float64)
        moving = speed > 0.0
        resist = np.where(moving, self.drag * speed**2 + self.rolling + self.brake_decel * brake, 0.0)
        return self.throttle_accel * np.asarray(throttle) - resist

    def yaw_rate(self, speed: np.ndarray, steer: np.ndarray, wheelbase: float) -> np.ndarray:
        """``(...,)`` rad/s at ``speed`` m/s and normalised ``steer`` in [-1, 1], capped by the tyres' grip."""
        speed = np.asarray(speed, dtype=np.float64)
        rate = speed * np.tan(np.asarray(steer) * self.max_steer) / wheelbase
        cap = self.lateral_grip / np.maximum(speed, 1e-3)
        return np.clip(rate, -cap, cap)


class Road:
    """A sampled centre-line: arc lengths ``s`` (n,) m, points ``xy`` (n, 2) m, headings ``theta`` (n,) rad
    (0 along +x), curvatures ``kappa`` (n,) 1/m (positive: turning left)."""

    def __init__(self, s: np.ndarray, xy: np.ndarray, theta: np.ndarray, kappa: np.ndarray):
        self.s, self.xy, self.theta, self.kappa = s, xy, theta, kappa
        self.tangent = np.stack([np.cos(theta), np.sin(theta)], axis=-1)
        self.normal = np.stack([-np.sin(theta), np.cos(theta)], axis=-1)  # to the left
        self.spacing = float(s[1] - s[0])
        self._tree: cKDTree | None = None

    @classmethod
    def straight(cls, length: float = 400.0, spacing: float = 0.25) -> Road:
        """A straight road ``length`` m long from the origin along +y (for tests and calibration)."""
        s = np.arange(int(round(length / spacing)) + 1) * spacing
        xy = np.stack([np.zeros_like(s), s], axis=-1)
        return cls(s, xy, np.full_like(s, 0.5 * np.pi), np.zeros_like(s))

    @property
    def length(self) -> float:
        return float(self.s[-1])

    @property
    def tree(self) -> cKDTree:
        if self._tree is None:
            self._tree = cKDTree(self.xy)
        return self._tree

    def index(self, s: float) -> int:
        return int(np.clip(round(s / self.spacing), 0, len(self.s) - 1))

    def pose(self, s: float, d: float, e: float) -> np.ndarray:
        """``(3,)`` world pose (x m, y m, heading rad) of road coordinates ``s`` m, ``d`` m, ``e`` rad."""
        i = self.index(s)
        point = self.xy[i] + (s - self.s[i]) * self.tangent[i] + d * self.normal[i]
        return np.array([point[0], point[1], self.theta[i] + e])

    def project(self, xy: np.ndarray, s_guess: float | None = None, window: tuple[float, float] = (-5, 20)):
        """Road coordinates ``(s, d, theta)`` of the world point ``xy`` (2,) m: arc length (m) and lateral
        offset (m) to the nearest centre-line sample, and the road's heading (rad) there. With ``s_guess``
        only samples within ``window`` m of it are searched (so the car keeps to its own stretch of road)."""
        xy = np.asarray(xy, dtype=np.float64)
        if s_guess is None:
            i = int(self.tree.query(xy)[1])
        else:
            lo, hi = self.index(s_guess + window[0]), self.index(s_guess + window[1]) + 1
            i = lo + int(np.argmin(np.sum((self.xy[lo:hi] - xy) ** 2, axis=-1)))
        delta = xy - self.xy[i]
        s = float(np.clip(self.s[i] + delta @ self.tangent[i], 0.0, self.length))
        return s, float(delta @ self.normal[i]), float(self.theta[i])

    def curvature_preview(self, s: float, distance: float) -> float:
        """The signed curvature (1/m) of largest magnitude over the next ``distance`` m from ``s``."""
        ahead = self.kappa[self.index(s) : self.index(s + distance) + 1]
        return float(ahead[np.argmax(np.abs(ahead))])


def generate_road(rng: np.random.Generator, geometry: RoadGeometry) -> Road:
    """A procedural road (``Road``) from ``rng``: segments of straight or curved road (see ``RoadGeometry``)
    whose curvature is smoothed, starting at the origin heading +y; a curve turns back toward +y when the
    heading is more than ``max_heading`` rad off it, so the road never loops."""
    g, n = geometry, int(round(geometry.length / geometry.spacing)) + 1
    kappa, heading, filled = np.zeros(n), 0.0, 0
    while filled < n:
        if rng.uniform() < g.straight_fraction:
            count, curvature = int(rng.uniform(*g.straight_length) / g.spacing), 0.0
        else:
            tight = rng.uniform() < g.tight_fraction
            radius = rng.uniform(*(g.tight_radius if tight else g.gentle_radius))
            turn = rng.uniform(*g.turn_angle)
            sign = -np.sign(heading) if abs(heading) > g.max_heading else rng.choice([-1.0, 1.0])
            count, curvature = max(1, int(turn * radius / g.spacing)), sign / radius
            heading += sign * turn
        kappa[filled : filled + count] = curvature
        filled += count
    kappa = gaussian_filter1d(kappa, g.smoothing / g.spacing, mode="nearest")
    s = np.arange(n) * g.spacing
    theta = 0.5 * np.pi + np.concatenate([[0.0], np.cumsum(0.5 * (kappa[1:] + kappa[:-1]) * g.spacing)])
    steps = np.stack([np.cos(theta), np.sin(theta)], axis=-1) * g.spacing
    xy = np.concatenate([np.zeros((1, 2)), np.cumsum(0.5 * (steps[1:] + steps[:-1]), axis=0)])
    return Road(s, xy, theta, kappa)


class RoadRenderer:
    """Anti-aliased RGB raster of the road around the car, in the car's frame (the car faces up, at the
    image's centre column and ``car_row``); pure numpy with a k-d tree of the centre-line."""

    grass_rgb = np.array([70.0, 150.0, 60.0])
    grass_alt_rgb = np.array([60.0, 135.0, 52.0])
    road_rgb = np.array([70.0, 70.0, 78.0])
    line_rgb = np.array([240.0, 240.0, 240.0])
    car_rgb = np.array([220.0, 40.0, 40.0])

    def __init__(self, geometry: RoadGeometry, resolution: int = 96, pixels_per_metre: float = 3.0):
        self.geometry, self.resolution, self.pixels_per_metre = geometry, resolution, pixels_per_metre
        self.car_row = 0.7 * resolution  # px from the top: 22 m visible ahead, 10 m behind
        centres = np.arange(resolution) + 0.5
        forward = (self.car_row - centres)[:, None] / pixels_per_metre * np.ones((1, resolution))
        left = ((0.5 * resolution - centres) / pixels_per_metre)[None, :] * np.ones((resolution, 1))
        self._car_frame = np.stack([forward, left], axis=-1).reshape(-1, 2)  # (H W, 2) metres
        q_f = np.abs(self._car_frame[:, 0]) - 0.5 * geometry.car_length
        q_l = np.abs(self._car_frame[:, 1]) - 0.5 * geometry.car_width
        box = np.hypot(np.maximum(q_f, 0.0), np.maximum(q_l, 0.0)) + np.minimum(np.maximum(q_f, q_l), 0.0)
        self._car_alpha = self._coverage(box)[:, None]

    def _coverage(self, signed_distance_m: np.ndarray) -> np.ndarray:
        return np.clip(0.5 - signed_distance_m * self.pixels_per_metre, 0.0, 1.0)

    def render(self, road: Road, pose: np.ndarray) -> np.ndarray:
        """``(H, W, 3)`` uint8 image around the car at world ``pose`` (3,) (x m, y m, heading rad)."""
        g = self.geometry
        x, y, heading = (float(v) for v in pose)
        cos, sin = np.cos(heading), np.sin(heading)
        f, lft = self._car_frame[:, 0], self._car_frame[:, 1]
        world = np.stack([x + f * cos - lft * sin, y + f * sin + lft * cos], axis=-1)
        tile = np.floor(world / g.grass_tile).sum(axis=-1) % 2 == 0
        image = np.where(tile[:, None], self.grass_rgb, self.grass_alt_rgb)
        # Only pixels within a metre of the road's edge can show any of it.
        distance, nearest = road.tree.query(world, distance_upper_bound=g.half_width + 1.0)
        near = np.flatnonzero(np.isfinite(distance))
        nearest = nearest[near]
        delta = world[near] - road.xy[nearest]
        lateral = np.abs(np.einsum("ij,ij->i", delta, road.normal[nearest]))
        along = road.s[nearest] + np.einsum("ij,ij->i", delta, road.tangent[nearest])
        beyond_ends = (along < 0.0) | (along > road.length)
        lateral = np.where(beyond_ends, np.hypot(lateral, np.maximum(-along, along - road.length)), lateral)
        part = self._blend(image[near], self._coverage(lateral - g.half_width), self.road_rgb)
        edge = np.abs(lateral - (g.half_width - 0.5 * g.edge_line_width - 0.1)) - 0.5 * g.edge_line_width
        part = self._blend(part, self._coverage(edge), self.line_rgb)
        phase = np.mod(along, g.dash_period) - 0.5 * g.dash_period  # [-P/2, P/2): dash on [-P/2, 0)
        dash = np.maximum(np.abs(phase + 0.25 * g.dash_period) - 0.25 * g.dash_period, 0.0)
        dash = np.maximum(dash, lateral - 0.5 * g.centre_line_width)
        image[near] = self._blend(part, self._coverage(dash) * ~beyond_ends, self.line_rgb)
        image = image * (1 - self._car_alpha) + self.car_rgb * self._car_alpha
        return np.rint(image).reshape(self.resolution, self.resolution, 3).astype(np.uint8)

    @staticmethod
    def _blend(image: np.ndarray, alpha: np.ndarray, colour: np.ndarray) -> np.ndarray:
        return image * (1 - alpha[:, None]) + colour * alpha[:, None]


class RoadEnv(gym.Env):
    """Gymnasium env ``idbf_lr/Road-v0``.

    Observation (LeRobot's convention): ``pixels`` (96, 96, 3) uint8 the car-centred camera, ``agent_pos``
    (2,) float32 what a car measures, (speed m/s, yaw rate rad/s), and ``environment_state`` (4,) float32
    what the reference controller needs (not recorded in datasets): lateral offset d (m), heading error e
    (rad), the road's curvature at the car (1/m) and the signed curvature of largest magnitude over the next
    ``geometry.preview`` m (1/m). Action: (3,) float32 (steer in [-1, 1], throttle in [0, 1], brake in [0, 1]).

    The privileged state ``state`` is ``(s, d, e, v, r)``: arc length (m), lateral offset (m), heading error
    (rad), speed (m/s), yaw rate (rad/s); ``render_state`` draws it on the current road.

    ``reset(options={"state": (s, d, e, v[, r]), "road_seed": k, "road": road})`` pins the start (road
    coordinates on the episode's road), draws the road from seed ``k``, or drives on a given ``Road``
    (e.g. ``Road.straight()``). Otherwise the road comes from the episode's RNG and the
    car starts at arc ``start_arc`` with d ~ U(-1, 1) m, e ~ U(-0.05, 0.05) rad, v ~ U(3, 7) m/s, r 0.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 20}

    def __init__(
        self,
        dt: float = 0.05,
        substeps: int = 2,
        image_size: int = 96,
        pixels_per_metre: float = 3.0,
        tight_fraction: float = RoadGeometry.tight_fraction,
        render_mode: str | None = "rgb_array",
    ):
        super().__init__()
        if dt <= 0 or substeps < 1 or pixels_per_metre <= 0:
            raise ValueError(
                f"need dt > 0, substeps >= 1, pixels_per_metre > 0; got {dt}, {substeps}, {pixels_per_metre}"
            )
        self.dt, self.substeps, self.render_mode = dt, substeps, render_mode
        self.geometry = RoadGeometry(tight_fraction=tight_fraction)
        self.dynamics = CarDynamics()
        self.renderer = RoadRenderer(self.geometry, image_size, pixels_per_metre)
        self.observation_space = spaces.Dict(
            {
                "pixels": spaces.Box(0, 255, (image_size, image_size, 3), np.uint8),
                "agent_pos": spaces.Box(-np.inf, np.inf, (2,), np.float32),
                "environment_state": spaces.Box(-np.inf, np.inf, (4,), np.float32),
            }
        )
        self.action_space = spaces.Box(
            np.array([-1.0, 0.0, 0.0], np.float32), np.array([1.0, 1.0, 1.0], np.float32), dtype=np.float32
        )
        self.road = generate_road(np.random.default_rng(0), self.geometry)
        self.pose = self.road.pose(self.geometry.start_arc, 0.0, 0.0)
        self.speed, self.yaw_rate, self.arc = 0.0, 0.0, self.geometry.start_arc
        self.last_action = np.zeros(3)
        self.distance = 0.0
        self._left_road = False

    # ----------------------------------------------------------------- state
    @property
    def state(self) -> np.ndarray:
        """``(5,)`` float64 privileged state (s m, d m, e rad, v m/s, r rad/s)."""
        s, d, theta = self.road.project(self.pose[:2], self.arc)
        return np.array([s, d, _wrap(self.pose[2] - theta), self.speed, self.yaw_rate])

    def measured_state(self) -> np.ndarray:
        """``(2,)`` float64 (speed m/s, yaw rate rad/s): ``agent_pos``, the dataset's ``observation.state``."""
        return np.array([self.speed, self.yaw_rate])

    def road_observation(self) -> np.ndarray:
        """``(4,)`` float64 ``environment_state``: d (m), e (rad), curvature here and the preview's (1/m)."""
        s, d, e = self.state[:3]
        i = self.road.index(s)
        return np.array([d, e, self.road.kappa[i], self.road.curvature_preview(s, self.geometry.preview)])

    def road_margin(self) -> float:
        """Metres from the footprint to the road edge (negative: off the road)."""
        _, d, e = self.state[:3]
        return float(self.geometry.road_margin(d, e))

    def off_road(self) -> bool:
        return self.road_margin() < 0.0

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        options = options or {}
        road, road_seed = options.get("road"), options.get("road_seed")
        if road is not None:
            self.road = road
        else:
            rng = self.np_random if road_seed is None else np.random.default_rng(int(road_seed))
            self.road = generate_road(rng, self.geometry)
        start = options.get("state")
        if start is not None:
            start = np.asarray(start, dtype=np.float64).reshape(-1)
            if start.size not in (4, 5):
                raise ValueError(
                    f"reset state is (s, d, e, v) or (s, d, e, v, r), got {start.size} values (a measured "
                    "(speed, yaw rate) does not place the car on the road)"
                )
            s, d, e, v = start[:4]
            r = start[4] if start.size == 5 else 0.0
        else:
            s, d = self.geometry.start_arc, self.np_random.uniform(-1.0, 1.0)
            e, v, r = self.np_random.uniform(-0.05, 0.05), self.np_random.uniform(3.0, 7.0), 0.0
        if v < 0:
            raise ValueError(f"the car has no reverse: reset speed must be >= 0, got {v}")
        self.pose = self.road.pose(float(s), float(d), float(e))
        self.arc, self.speed, self.yaw_rate = float(s), float(v), float(r)
        self.last_action = np.zeros(3)
        self.distance = 0.0
        self._left_road = self.off_road()
        return self._get_obs(), self._get_info()

    # -------------------------------------------------------------- dynamics
    def advance(self, action: np.ndarray) -> bool:
        """Physics only (no rendering): apply ``action`` (3,) for one ``dt``; returns ``off_road()``."""
        action = np.asarray(action, dtype=np.float64).reshape(3)
        action = np.where(np.isfinite(action), action, self.last_action)
        action = np.clip(action, self.action_space.low, self.action_space.high)
        self.last_action = action
        steer, throttle, brake = action
        h, g, dyn = self.dt / self.substeps, self.geometry, self.dynamics
        x, y, heading = self.pose
        start_arc = self.arc
        for _ in range(self.substeps):
            self.yaw_rate = float(dyn.yaw_rate(self.speed, steer, g.wheelbase))
            x += self.speed * np.cos(heading) * h
            y += self.speed * np.sin(heading) * h
            heading += self.yaw_rate * h
            self.speed = max(0.0, self.speed + float(dyn.acceleration(self.speed, throttle, brake)) * h)
        self.pose = np.array([x, y, _wrap(heading)])
        self.arc = self.road.project(self.pose[:2], self.arc)[0]
        self.distance += self.arc - start_arc
        return self.off_road()

    def step(self, action):
        self._left_road |= self.advance(action)
        return self._get_obs(), 0.0, False, False, self._get_info()

    # ---------------------------------------------------------- gym surface
    def render(self) -> np.ndarray:
        return self.renderer.render(self.road, self.pose)

    def render_state(self, state: np.ndarray) -> np.ndarray:
        """``(H, W, 3)`` uint8 image of the privileged ``state`` (s, d, e[, v, r]) on the current road,
        without moving the env (speed and yaw rate do not show in one frame)."""
        state = np.asarray(state, dtype=np.float64).reshape(-1)
        if state.size not in (3, 5):
            raise ValueError(f"render_state takes (s, d, e) or (s, d, e, v, r), got {state.size} values")
        return self.renderer.render(self.road, self.road.pose(*state[:3]))

    def close(self) -> None:
        return None

    def _get_obs(self) -> dict[str, np.ndarray]:
        return {
            "pixels": self.render(),
            "agent_pos": self.measured_state().astype(np.float32),
            "environment_state": self.road_observation().astype(np.float32),
        }

    def _get_info(self) -> dict:
        margin = self.road_margin()
        return {
            "collision": margin < 0.0,
            "is_success": not self._left_road,
            "road_margin": margin,
            "state": self.state,
            "distance": self.distance,
        }


def _wrap(angle: float) -> float:
    return float((angle + np.pi) % (2 * np.pi) - np.pi)


@dataclass(frozen=True)
class RoadFollowerGains:
    """pi_ref's road follower: a Stanley-type steering law with curvature feed-forward, and a speed
    controller that compensates drag (``road_reference_action``)."""

    heading_gain: float = 1.0  # steering rad per rad of heading error
    offset_gain: float = 0.5  # 1/s: atan(offset_gain * d / (v + offset_speed))
    offset_speed: float = 1.0  # m/s
    speed_gain: float = 1.5  # 1/s: commanded m/s^2 per m/s of speed error


FAST_SPEED = 12.8  # m/s: pi_ref's cruise speed, 1.6 x the demonstrations' cap of 8 m/s
GOOD_SPEED = 6.0  # m/s: the good-driver setting, inside the demonstrations' speeds


def road_reference_action(
    measured: np.ndarray,
    road: np.ndarray,
    cruise_speed: float = FAST_SPEED,
    target_offset: np.ndarray | float = 0.0,
    gains: RoadFollowerGains = RoadFollowerGains(),
    geometry: RoadGeometry = RoadGeometry(),
    dynamics: CarDynamics = CarDynamics(),
) -> np.ndarray:
    """pi_ref for road: ``(..., 3)`` float32 (steer, throttle, brake) that follows the lane at lateral offset
    ``target_offset`` (m) at ``cruise_speed`` (m/s), curvature-blind in speed (it does not brake for curves).

    ``measured`` (..., 2) is ``agent_pos`` (speed m/s, yaw rate rad/s), ``road`` (..., 4) is
    ``environment_state`` (d m, e rad, curvature 1/m, preview 1/m). Steering angle ``atan(wheelbase kappa) -
    heading_gain e - atan(offset_gain (d - target_offset) / (v + offset_speed))``; commanded acceleration
    ``speed_gain (cruise - v) + drag v^2 + rolling``, as throttle when positive, as brake when negative.
    """
    measured, road = np.asarray(measured, dtype=np.float64), np.asarray(road, dtype=np.float64)
    speed, d, e, kappa = measured[..., 0], road[..., 0], road[..., 1], road[..., 2]
    angle = (
        np.arctan(geometry.wheelbase * kappa)
        - gains.heading_gain * e
        - np.arctan(gains.offset_gain * (d - target_offset) / (np.maximum(speed, 0.0) + gains.offset_speed))
    )
    command = gains.speed_gain * (cruise_speed - speed) + dynamics.drag * speed**2 + dynamics.rolling
    return np.stack(
        [
            np.clip(angle / dynamics.max_steer, -1.0, 1.0),
            np.clip(command / dynamics.throttle_accel, 0.0, 1.0),
            np.clip(-command / dynamics.brake_decel, 0.0, 1.0),
        ],
        axis=-1,
    ).astype(np.float32)
