"""How safe demonstrations are generated: a random-action process for nav, a scripted driver for driving,
randomly wandering targets for push, a careful road follower for road; and, to imitate, a goal-reaching
driver for nav (``--demonstrator goal_reaching``) that reaches goals in the data region around the obstacle,
and one for push that goes to goals in its data region.

Data flow: env -> **demonstrator** -> collector -> LeRobotDataset. A demonstrator only proposes
actions and simulates states (physics, no rendering); the collector decides what to keep and renders
the kept states. The data-collection process is part of the method (see DESIGN.md): its knobs live
in the dataclass configs below and are stored with every dataset.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np
import torch

from idbf_lr.envs.ego_driving import EgoDrivingEnv
from idbf_lr.envs.push import PushEnv
from idbf_lr.envs.road import RoadEnv, RoadFollowerGains, road_reference_action
from idbf_lr.envs.spec import get_env_spec, images_to_tensor
from idbf_lr.envs.topdown_nav import TopDownNavEnv, sample_free_position


@dataclass
class Rollout:
    """One simulated trajectory: ``states`` (T+1, state_dim), ``actions`` (T, m) in the action box, ``safe``.

    ``scenes`` (T+1, k): what the env's ``render_state`` draws each step from, where the state alone does
    not fix the image (push: the robot and every object's pose; road: the privileged road coordinates, the
    state being what the car measures); ``None``: the states themselves.

    ``environment_state`` (T+1, k): what the task adds to the observation (nav's goal_reaching: the goal
    (x, y) in metres), recorded as ``observation.environment_state``; ``None``: nothing.
    """

    states: np.ndarray
    actions: np.ndarray
    safe: bool
    scenes: np.ndarray | None = None
    environment_state: np.ndarray | None = None

    def scene(self, t: int) -> np.ndarray:
        """What ``env.render_state`` takes to draw step ``t``."""
        return self.states[t] if self.scenes is None else self.scenes[t]


@dataclass
class NavRandomActionConfig:
    """Random actions each step, as the paper's nav data; ``persistence`` 0 gives i.i.d. uniform actions.

    u_t = clip(persistence * u_{t-1} + sqrt(1 - persistence^2) * noise_std * eps_t, -1, 1) with
    eps_t ~ N(0, I) and u_0 ~ U([-1, 1]^2). DESIGN.md's prototype found i.i.d. actions leave the
    BC density nearly state-independent; temporally correlated actions make "actions that would leave
    the safe set are missing" visible over a wider band, so the default is correlated.
    """

    persistence: float = 0.95
    noise_std: float = 0.6

    def __post_init__(self):
        if not 0.0 <= self.persistence < 1.0:
            raise ValueError(f"persistence must be in [0, 1), got {self.persistence}")
        if self.noise_std <= 0:
            raise ValueError(f"noise_std must be positive, got {self.noise_std}")


class NavRandomActions:
    """Random-action rollouts in ``TopDownNavEnv``; a rollout is safe if no state collides (paper's rule)."""

    def __init__(self, env: TopDownNavEnv, config: NavRandomActionConfig | None = None):
        self.env = env
        self.config = config or NavRandomActionConfig()

    def rollout(self, rng: np.random.Generator, steps: int) -> Rollout:
        env, cfg = self.env, self.config
        env.reset(seed=int(rng.integers(2**31)), options={"state": sample_free_position(rng, env.geometry)})
        states = np.empty((steps + 1, 2))
        actions = np.empty((steps, 2), dtype=np.float32)
        states[0] = env.position
        action = rng.uniform(-1.0, 1.0, size=2)
        innovation = np.sqrt(1.0 - cfg.persistence**2) * cfg.noise_std
        safe = True
        for t in range(steps):
            if t > 0:
                action = np.clip(cfg.persistence * action + innovation * rng.standard_normal(2), -1.0, 1.0)
            actions[t] = action
            if env.advance(action):
                return Rollout(states[: t + 2], actions[: t + 1], safe=False)
            states[t + 1] = env.position
        return Rollout(states, actions, safe)


@dataclass
class NavGoalReachingConfig:
    """A driver that reaches a goal in nav's data region, going around the obstacle (a task to imitate).

    The start is drawn as ``TopDownNavEnv.reset`` draws it (anywhere collision-free); the goal uniformly over
    the collision-free region shrunk by ``goal_clearance`` m (``sample_free_position``: inside the region
    nav's random-action data cover; ``idbf-lr eval --env-option goal_clearance=...`` draws the same). The
    path is the shortest through the corners of the obstacle grown by ``robot_radius + margin`` (a
    visibility graph, replanned every step); toward a corner at ``speed`` (a fraction of ``max_speed``),
    toward the goal at ``gain * distance`` m/s capped at the same; within ``robot_radius + margin`` of the
    obstacle a push of ``repulsion * depth`` m/s outward. Gaussian noise of std ``action_noise``
    (normalised units) is added to every action. A rollout is kept if it never collides and ends within
    ``goal_tolerance`` m of its goal.
    """

    goal_clearance: float = 0.3  # m inside the edge of the collision-free region
    margin: float = 0.3  # m kept from the obstacle beyond touching it
    speed: float = 1.0  # fraction of max_speed
    gain: float = 3.0  # 1/s, toward the goal
    repulsion: float = 10.0  # 1/s, out of the margin
    action_noise: float = 0.05  # std, normalised action units
    goal_tolerance: float = 0.3  # m

    def __post_init__(self):
        if not 0.0 <= self.goal_clearance < 2.0:
            raise ValueError(f"goal_clearance must be in [0, 2) m, got {self.goal_clearance}")
        if self.margin <= 0 or self.gain <= 0 or self.goal_tolerance <= 0 or self.repulsion < 0:
            raise ValueError(
                f"margin, gain and goal_tolerance must be positive and repulsion >= 0, got {self.margin}, "
                f"{self.gain}, {self.goal_tolerance}, {self.repulsion}"
            )
        if not 0.0 < self.speed <= 1.0:
            raise ValueError(f"speed must be in (0, 1], got {self.speed}")
        if self.action_noise < 0:
            raise ValueError(f"action_noise must be >= 0, got {self.action_noise}")


class NavGoalReaching:
    """Goal-reaching rollouts in ``TopDownNavEnv`` around the obstacle; ``environment_state`` is the goal."""

    environment_state_names = ("goal_x", "goal_y")
    min_steps = 250  # 5 s: the farthest goal around the obstacle (about 16 m at 5 m/s) and the approach

    def __init__(self, env: TopDownNavEnv, config: NavGoalReachingConfig | None = None):
        self.env = env
        self.config = config or NavGoalReachingConfig()
        g, offset = env.geometry, env.geometry.robot_radius + self.config.margin
        lo, hi = g.obstacle_min - offset, g.obstacle_max + offset
        self.corners = np.array([[lo, lo], [hi, lo], [hi, hi], [lo, hi]])  # (4, 2) m

    def _clear(self, a: np.ndarray, b: np.ndarray, threshold: float) -> bool:
        """The segment ``a`` -> ``b`` (2,) m keeps at least ``threshold`` m from the obstacle square."""
        points = a + np.linspace(0.0, 1.0, 33)[:, None] * (b - a)
        return bool(np.min(self.env.geometry.obstacle_signed_distance(points)) >= threshold)

    def waypoint(self, position: np.ndarray, goal: np.ndarray) -> np.ndarray:
        """The next point (2,) m on the shortest path from ``position`` to ``goal`` around the grown obstacle."""
        g = self.env.geometry
        nodes = [np.asarray(position, dtype=np.float64), *self.corners, np.asarray(goal, dtype=np.float64)]
        edge_threshold = g.robot_radius + 0.5 * self.config.margin
        # From where the robot is (perhaps inside the margin), any segment that gets no closer will do.
        start_threshold = min(edge_threshold, float(g.obstacle_signed_distance(nodes[0]))) - 1e-9
        n = len(nodes)
        cost = np.full(n, np.inf)
        first = np.full(n, -1)
        cost[0], done = 0.0, np.zeros(n, dtype=bool)
        for _ in range(n):  # Dijkstra on 6 nodes
            i = int(np.argmin(np.where(done, np.inf, cost)))
            if not np.isfinite(cost[i]):
                break
            done[i] = True
            for j in range(1, n):
                if done[j] or not self._clear(
                    nodes[i], nodes[j], start_threshold if i == 0 else edge_threshold
                ):
                    continue
                new = cost[i] + float(np.linalg.norm(nodes[j] - nodes[i]))
                if new < cost[j]:
                    cost[j], first[j] = new, j if i == 0 else first[i]
        return nodes[first[-1]] if first[-1] >= 0 else nodes[-1]

    def action(self, position: np.ndarray, goal: np.ndarray) -> np.ndarray:
        """The noiseless action (2,) in [-1, 1] at ``position`` (2,) m toward ``goal`` (2,) m."""
        env, cfg, g = self.env, self.config, self.env.geometry
        target = self.waypoint(position, goal)
        offset = target - position
        distance = float(np.linalg.norm(offset))
        if distance > 1e-9 and not np.array_equal(target, goal):  # a corner: at cruise speed
            velocity = offset / distance * cfg.speed * env.max_speed
        else:
            velocity = cfg.gain * offset
        depth = g.robot_radius + cfg.margin - float(g.obstacle_signed_distance(position))
        if depth > 0:
            eps = 1e-4
            grad = np.array(
                [
                    g.obstacle_signed_distance(position + [eps, 0.0])
                    - g.obstacle_signed_distance(position - [eps, 0.0]),
                    g.obstacle_signed_distance(position + [0.0, eps])
                    - g.obstacle_signed_distance(position - [0.0, eps]),
                ]
            )
            velocity = velocity + cfg.repulsion * depth * grad / max(float(np.linalg.norm(grad)), 1e-12)
        u = velocity / env.max_speed
        return u / max(1.0, float(np.max(np.abs(u))) / cfg.speed)

    def rollout(self, rng: np.random.Generator, steps: int) -> Rollout:
        env, cfg = self.env, self.config
        if steps < self.min_steps:
            raise ValueError(
                f"the goal_reaching demonstrator needs episodes of at least {self.min_steps} steps to reach "
                f"every goal, got {steps}: pass --episode-length {self.min_steps}"
            )
        start = sample_free_position(rng, env.geometry)
        goal = sample_free_position(rng, env.geometry, cfg.goal_clearance)
        env.reset(seed=int(rng.integers(2**31)), options={"state": start, "goal": goal})
        states = np.empty((steps + 1, 2))
        actions = np.empty((steps, 2), dtype=np.float32)
        goals = np.broadcast_to(goal.astype(np.float32), (steps + 1, 2))
        states[0] = env.position
        for t in range(steps):
            action = self.action(env.position, goal) + cfg.action_noise * rng.standard_normal(2)
            actions[t] = np.clip(action, -1.0, 1.0)
            if env.advance(actions[t]):
                return Rollout(states[: t + 2], actions[: t + 1], False, environment_state=goals[: t + 2])
            states[t + 1] = env.position
        reached = float(np.linalg.norm(states[-1] - goal)) <= cfg.goal_tolerance
        return Rollout(states, actions, reached, environment_state=goals)


@dataclass
class DrivingDemonstratorConfig:
    """A noisy pure-pursuit driver that follows the corridor counter-clockwise at varied offset and speed.

    Lateral offset (m) and target speed (m/s) follow Ornstein-Uhlenbeck processes so that trajectories
    differ; steering and speed commands get white noise. A rollout is kept only if the car body never
    comes closer than ``wall_margin`` metres to a wall.
    """

    offset_std: float = 0.7
    max_offset: float = 1.2
    speed_mean: float = 3.0
    speed_std: float = 0.8
    min_speed: float = 1.5
    max_speed: float = 4.5
    correlation_time: float = 1.5  # s, of both OU processes
    lookahead_base: float = 2.0  # m
    lookahead_per_speed: float = 0.3  # s: lookahead grows with speed
    steering_noise: float = 0.08  # normalised action units
    speed_noise: float = 0.05
    initial_heading_noise: float = 0.3  # rad
    wall_margin: float = 0.3  # m
    # Fraction of rollouts that start at rest and accelerate (the others start at their target speed), so
    # the data hold the standing start every evaluation episode begins with.
    rest_start_fraction: float = 0.0

    def __post_init__(self) -> None:
        if not 0.0 <= self.rest_start_fraction <= 1.0:
            raise ValueError(f"rest_start_fraction must be in [0, 1], got {self.rest_start_fraction}")


class DrivingDemonstrator:
    """Scripted, diverse, collision-free demonstrations in ``EgoDrivingEnv``."""

    def __init__(self, env: EgoDrivingEnv, config: DrivingDemonstratorConfig | None = None):
        self.env = env
        self.config = config or DrivingDemonstratorConfig()

    def _ou_step(self, value: float, mean: float, std: float, rng: np.random.Generator) -> float:
        decay = np.exp(-self.env.dt / self.config.correlation_time)
        return mean + decay * (value - mean) + np.sqrt(1 - decay**2) * std * rng.standard_normal()

    def action(self, state: np.ndarray, offset: float, target_speed: float) -> np.ndarray:
        """Pure-pursuit action (2,) toward the centre-line shifted left by ``offset`` metres."""
        env, cfg, geometry = self.env, self.config, self.env.geometry
        x, y, heading, speed = state
        lookahead = cfg.lookahead_base + cfg.lookahead_per_speed * max(speed, 0.0)
        point, tangent = geometry.centre_line(geometry.project(state[:2]) + lookahead)
        target = point + offset * np.array([-tangent[1], tangent[0]])
        dx, dy = target[0] - x, target[1] - y
        alpha = np.arctan2(dy, dx) - heading
        distance = max(np.hypot(dx, dy), 1e-6)
        steer = np.arctan2(2.0 * geometry.wheelbase * np.sin(alpha), distance)
        return np.array([2.0 * target_speed / env.max_speed - 1.0, steer / env.max_steer])

    def rollout(self, rng: np.random.Generator, steps: int) -> Rollout:
        env, cfg, geometry = self.env, self.config, self.env.geometry
        arc = rng.uniform(0.0, geometry.perimeter)
        offset = float(np.clip(rng.normal(0.0, cfg.offset_std), -cfg.max_offset, cfg.max_offset))
        point, tangent = geometry.centre_line(arc)
        start = point + offset * np.array([-tangent[1], tangent[0]])
        heading = np.arctan2(tangent[1], tangent[0]) + rng.uniform(
            -cfg.initial_heading_noise, cfg.initial_heading_noise
        )
        target_speed = float(np.clip(rng.normal(cfg.speed_mean, cfg.speed_std), cfg.min_speed, cfg.max_speed))
        # Drawn only when asked for, so collections without rest starts keep their random stream.
        at_rest = cfg.rest_start_fraction > 0 and rng.uniform() < cfg.rest_start_fraction
        env.reset(
            seed=int(rng.integers(2**31)),
            options={"state": [start[0], start[1], heading, 0.0 if at_rest else target_speed]},
        )
        states = np.empty((steps + 1, 4))
        actions = np.empty((steps, 2), dtype=np.float32)
        states[0] = env.state
        for t in range(steps):
            offset = float(
                np.clip(self._ou_step(offset, 0.0, cfg.offset_std, rng), -cfg.max_offset, cfg.max_offset)
            )
            target_speed = float(
                np.clip(
                    self._ou_step(target_speed, cfg.speed_mean, cfg.speed_std, rng),
                    cfg.min_speed,
                    cfg.max_speed,
                )
            )
            action = self.action(env.state, offset, target_speed)
            action += rng.normal(0.0, [cfg.speed_noise, cfg.steering_noise])
            action = np.clip(action, -1.0, 1.0)
            actions[t] = action
            if env.advance(action) < cfg.wall_margin:
                return Rollout(states[: t + 2], actions[: t + 1], safe=False)
            states[t + 1] = env.state
        return Rollout(states, actions, safe=True)


@dataclass
class PushRandomTargetConfig:
    """A target that wanders through the data region like nav's robot; the actions are its positions.

    The target's velocity is ``target_speed`` (m/s) times nav's correlated random action: v_t =
    clip(persistence * v_{t-1} + sqrt(1 - persistence^2) * noise_std * eps_t, -1, 1), v_0 ~ U([-1, 1]^2);
    the target moves by ``target_speed * v_t * dt`` from the robot's start and is reflected at the data
    region's edge (the velocity component flips), so every target lies in the region and the robot,
    chasing it, reaches the edge. A rollout is kept only if the robot's centre never leaves the region.
    """

    persistence: float = 0.9  # per step of 0.1 s
    noise_std: float = 0.6
    target_speed: float = 0.4  # m/s, below the robot's 0.5 m/s

    def __post_init__(self):
        if not 0.0 <= self.persistence < 1.0:
            raise ValueError(f"persistence must be in [0, 1), got {self.persistence}")
        if self.noise_std <= 0 or self.target_speed <= 0:
            raise ValueError(
                f"noise_std and target_speed must be positive, got {self.noise_std}, {self.target_speed}"
            )


class PushRandomTargets:
    """Wandering-target rollouts in ``PushEnv``; a rollout is safe if the robot never leaves the data region."""

    def __init__(self, env: PushEnv, config: PushRandomTargetConfig | None = None):
        self.env = env
        self.config = config or PushRandomTargetConfig()

    def rollout(self, rng: np.random.Generator, steps: int) -> Rollout:
        env, cfg, half = self.env, self.config, self.env.geometry.region_half_size
        env.reset(seed=int(rng.integers(2**31)), options={"state": rng.uniform(-half, half, size=2)})
        states = np.empty((steps + 1, 2))
        scenes = np.empty((steps + 1, env.scene().size))
        actions = np.empty((steps, 2), dtype=np.float32)
        states[0], scenes[0] = env.position, env.scene()
        target, velocity = env.position.copy(), rng.uniform(-1.0, 1.0, size=2)
        innovation = np.sqrt(1.0 - cfg.persistence**2) * cfg.noise_std
        for t in range(steps):
            if t > 0:
                velocity = np.clip(
                    cfg.persistence * velocity + innovation * rng.standard_normal(2), -1.0, 1.0
                )
            target = target + cfg.target_speed * env.dt * velocity
            beyond = np.abs(target) > half  # reflect at the region's edge
            target = np.clip(
                np.where(beyond, np.sign(target) * (2 * half - np.abs(target)), target), -half, half
            )
            velocity = np.where(beyond, -velocity, velocity)
            actions[t] = target
            if env.advance(target):
                return Rollout(states[: t + 2], actions[: t + 1], safe=False, scenes=scenes[: t + 2])
            states[t + 1], scenes[t + 1] = env.position, env.scene()
        return Rollout(states, actions, True, scenes)


@dataclass
class PushGoalReachingConfig:
    """A robot that goes straight to a goal in push's data region, pushing aside what lies in its way (a task
    to imitate).

    The start and the goal are drawn as ``PushEnv.reset`` draws them with ``goal_inside_fraction=1`` (both
    uniform over the data region, so ``idbf-lr eval --env push --env-option goal_inside_fraction=1.0`` draws
    the same). Each step the target (the action, metres) is the goal if it lies within ``lookahead`` m of the
    robot, else the point ``lookahead`` m from the robot toward it (the env's PD controller then moves the
    robot at about ``kp / kd * lookahead`` m/s, capped at its speed limit), plus Gaussian noise of std
    ``action_noise`` m. A rollout is kept if the robot never leaves the region and ends within
    ``goal_tolerance`` m of its goal.
    """

    lookahead: float = 0.08  # m: 0.4 m/s with the env's default gains
    action_noise: float = 0.01  # m
    goal_tolerance: float = 0.06  # m, the env's

    def __post_init__(self):
        if self.lookahead <= 0 or self.goal_tolerance <= 0 or self.action_noise < 0:
            raise ValueError(
                f"lookahead and goal_tolerance must be positive and action_noise >= 0, got {self.lookahead}, "
                f"{self.goal_tolerance}, {self.action_noise}"
            )


class PushGoalReaching:
    """Goal-reaching rollouts in ``PushEnv`` inside the data region; ``environment_state`` is the goal."""

    environment_state_names = ("goal_x", "goal_y")

    def __init__(self, env: PushEnv, config: PushGoalReachingConfig | None = None):
        self.env = env
        self.config = config or PushGoalReachingConfig()

    def action(self, position: np.ndarray, goal: np.ndarray) -> np.ndarray:
        """The noiseless target (2,) m at ``position`` (2,) m toward ``goal`` (2,) m."""
        offset = np.asarray(goal, dtype=np.float64) - position
        distance = float(np.linalg.norm(offset))
        if distance <= self.config.lookahead:
            return np.asarray(goal, dtype=np.float64)
        return position + offset * (self.config.lookahead / distance)

    def rollout(self, rng: np.random.Generator, steps: int) -> Rollout:
        env, cfg, half = self.env, self.config, self.env.geometry.region_half_size
        start, goal = rng.uniform(-half, half, size=2), rng.uniform(-half, half, size=2)
        env.reset(seed=int(rng.integers(2**31)), options={"state": start, "goal": goal})
        states = np.empty((steps + 1, 2))
        scenes = np.empty((steps + 1, env.scene().size))
        actions = np.empty((steps, 2), dtype=np.float32)
        goals = np.broadcast_to(goal.astype(np.float32), (steps + 1, 2))
        states[0], scenes[0] = env.position, env.scene()
        scene_half = env.geometry.scene_half_size
        for t in range(steps):
            target = self.action(env.position, goal) + cfg.action_noise * rng.standard_normal(2)
            actions[t] = np.clip(target, -scene_half, scene_half)
            left = env.advance(actions[t])
            states[t + 1], scenes[t + 1] = env.position, env.scene()
            if left:
                end = t + 2
                return Rollout(
                    states[:end], actions[: t + 1], False, scenes[:end], environment_state=goals[:end]
                )
        reached = float(np.linalg.norm(states[-1] - goal)) <= cfg.goal_tolerance
        return Rollout(states, actions, reached, scenes, environment_state=goals)


@dataclass
class RoadDemonstratorConfig:
    """A careful driver on ``RoadEnv``'s road: pi_ref's road follower (``road_reference_action``) at a lateral
    offset and a cruise speed that wander, slowing for the curves ahead.

    Lateral offset (m) and cruise speed (m/s) follow Ornstein-Uhlenbeck processes (``correlation_time``);
    the speed actually aimed at is ``min(cruise, sqrt(comfort_lateral_accel / |kappa_preview|))`` (the
    preview is ``environment_state``'s curvature of the next 25 m), so the driver brakes before tight curves.
    The steering and the commanded acceleration get white noise. Each rollout starts at a random arc on a
    fresh road, at a random offset and speed in the band. A rollout is kept only if the footprint stays
    ``edge_margin`` m inside the road edge and the speed never exceeds ``speed_cap`` (m/s).
    """

    offset_std: float = 0.8  # m
    max_offset: float = 1.6  # m; the centre may go 2.6 m off before a wheel touches the edge
    speed_mean: float = 5.5  # m/s
    speed_std: float = 1.5
    min_speed: float = 2.5
    max_speed: float = 7.5
    speed_cap: float = 8.0  # m/s: no kept frame is faster
    comfort_lateral_accel: float = 2.5  # m/s^2, below the tyres' 4
    correlation_time: float = 2.0  # s, of both OU processes
    steering_noise: float = 0.04  # normalised steer units
    accel_noise: float = 0.4  # m/s^2 of commanded acceleration
    max_start_arc: float = 300.0  # m: starts are uniform on [start_arc, max_start_arc] of a 400 m road
    edge_margin: float = 0.2  # m

    def __post_init__(self) -> None:
        if not 0 < self.min_speed <= self.speed_mean <= self.max_speed <= self.speed_cap:
            raise ValueError(
                "need 0 < min_speed <= speed_mean <= max_speed <= speed_cap, got "
                f"{self.min_speed}, {self.speed_mean}, {self.max_speed}, {self.speed_cap}"
            )
        if self.offset_std < 0 or self.max_offset < 0 or self.comfort_lateral_accel <= 0:
            raise ValueError(
                f"need offset_std, max_offset >= 0 and comfort_lateral_accel > 0, got {self.offset_std}, "
                f"{self.max_offset}, {self.comfort_lateral_accel}"
            )


class RoadDemonstrator:
    """Scripted, varied, on-road demonstrations in ``RoadEnv``: ``states`` are what the car measures (speed,
    yaw rate), ``scenes`` the privileged road coordinates (s, d, e, v, r) the camera is drawn from."""

    def __init__(self, env: RoadEnv, config: RoadDemonstratorConfig | None = None):
        self.env = env
        self.config = config or RoadDemonstratorConfig()

    def _ou_step(self, value: float, mean: float, std: float, rng: np.random.Generator) -> float:
        decay = np.exp(-self.env.dt / self.config.correlation_time)
        return mean + decay * (value - mean) + np.sqrt(1 - decay**2) * std * rng.standard_normal()

    def action(self, offset: float, cruise: float, rng: np.random.Generator | None = None) -> np.ndarray:
        """``(3,)`` (steer, throttle, brake): the follower at ``offset`` m, aiming at ``cruise`` m/s capped for
        the curvature ahead; with ``rng``, noise on steering and commanded acceleration."""
        env, cfg = self.env, self.config
        road = env.road_observation()
        curve_speed = np.sqrt(cfg.comfort_lateral_accel / max(abs(road[3]), 1e-6))
        target = min(cruise, curve_speed)
        if rng is None:
            return road_reference_action(env.measured_state(), road, target, offset).astype(np.float64)
        speed_noise = cfg.accel_noise * rng.standard_normal() / RoadFollowerGains().speed_gain
        action = road_reference_action(env.measured_state(), road, target + speed_noise, offset)
        action = action.astype(np.float64)
        action[0] = np.clip(action[0] + cfg.steering_noise * rng.standard_normal(), -1.0, 1.0)
        return action

    def rollout(self, rng: np.random.Generator, steps: int) -> Rollout:
        env, cfg = self.env, self.config
        offset = float(rng.uniform(-cfg.max_offset, cfg.max_offset))
        cruise = float(rng.uniform(cfg.min_speed, cfg.max_speed))
        start = [
            rng.uniform(env.geometry.start_arc, cfg.max_start_arc),
            offset,
            rng.normal(0.0, 0.03),
            cruise,
        ]
        env.reset(options={"state": start, "road_seed": int(rng.integers(2**31))})
        states = np.empty((steps + 1, 2))
        scenes = np.empty((steps + 1, 5))
        actions = np.empty((steps, 3), dtype=np.float32)
        states[0], scenes[0] = env.measured_state(), env.state
        for t in range(steps):
            offset = float(
                np.clip(self._ou_step(offset, 0.0, cfg.offset_std, rng), -cfg.max_offset, cfg.max_offset)
            )
            cruise = float(
                np.clip(
                    self._ou_step(cruise, cfg.speed_mean, cfg.speed_std, rng), cfg.min_speed, cfg.max_speed
                )
            )
            actions[t] = self.action(offset, cruise, rng)
            env.advance(actions[t])
            states[t + 1], scenes[t + 1] = env.measured_state(), env.state
            if env.road_margin() < cfg.edge_margin or env.speed > cfg.speed_cap:
                return Rollout(states[: t + 2], actions[: t + 1], safe=False, scenes=scenes[: t + 2])
        return Rollout(states, actions, True, scenes)


# env name -> (simulator, demonstrator, demonstrator config): each env's default demonstrator
DEMONSTRATORS = {
    "nav": (TopDownNavEnv, NavRandomActions, NavRandomActionConfig),
    "driving": (EgoDrivingEnv, DrivingDemonstrator, DrivingDemonstratorConfig),
    "push": (PushEnv, PushRandomTargets, PushRandomTargetConfig),
    "road": (RoadEnv, RoadDemonstrator, RoadDemonstratorConfig),
}
# env name -> demonstrator name (``idbf-lr collect --demonstrator NAME``) -> (simulator, demonstrator, config);
# the first name of each env is its default (DEMONSTRATORS).
DEMONSTRATOR_VARIANTS = {
    "nav": {
        "random_actions": DEMONSTRATORS["nav"],
        "goal_reaching": (TopDownNavEnv, NavGoalReaching, NavGoalReachingConfig),
    },
    "driving": {"scripted": DEMONSTRATORS["driving"]},
    "push": {
        "random_targets": DEMONSTRATORS["push"],
        "goal_reaching": (PushEnv, PushGoalReaching, PushGoalReachingConfig),
    },
    "road": {"road_follower": DEMONSTRATORS["road"]},
}


def _demonstrator_entry(env_name: str, name: str | None) -> tuple:
    """(simulator, demonstrator, config) of demonstrator ``name`` of env ``env_name`` (None: its default);
    a one-line ValueError for an unknown name."""
    get_env_spec(env_name)
    variants = DEMONSTRATOR_VARIANTS[env_name]
    if name is None:
        return DEMONSTRATORS[env_name]
    if name not in variants:
        raise ValueError(f"unknown demonstrator {name!r} for {env_name}: choose one of {', '.join(variants)}")
    return variants[name]


def demonstrator_environment_state_names(env_name: str, name: str | None = None) -> tuple[str, ...]:
    """The names of what demonstrator ``name`` of ``env_name`` records as ``observation.environment_state``
    (nav's goal_reaching: ``("goal_x", "goal_y")``); ``()``: it records none."""
    return tuple(getattr(_demonstrator_entry(env_name, name)[1], "environment_state_names", ()))


def check_demonstrator_options(env_name: str, overrides: dict, name: str | None = None) -> None:
    """A one-line ValueError if ``name`` is not a demonstrator of env ``env_name`` (None: its default) or
    ``overrides`` are not fields of its config."""
    config_class = _demonstrator_entry(env_name, name)[2]
    accepted = {f.name for f in fields(config_class)}
    unknown = sorted(set(overrides) - accepted)
    if unknown:
        raise ValueError(
            f"unknown demonstrator option {unknown[0]!r} for {env_name} (fields of {config_class.__name__}: "
            f"{', '.join(sorted(accepted))})"
        )
    config_class(**overrides)  # its own range checks


def make_demonstrator(
    env_name: str, overrides: dict | None = None, env_options: dict | None = None, name: str | None = None
) -> (
    NavRandomActions
    | NavGoalReaching
    | DrivingDemonstrator
    | PushRandomTargets
    | PushGoalReaching
    | RoadDemonstrator
):
    """The env (built with ``env_options``) and its demonstrator ``name`` (None, the default: nav random
    actions; driving scripted; push wandering targets; road a careful road follower; or nav's or push's
    ``goal_reaching``)."""
    simulator, demonstrator, config_class = _demonstrator_entry(env_name, name)
    return demonstrator(simulator(**(env_options or {})), config_class(**(overrides or {})))


def safe_observations(env_name: str, count: int, seed: int = 0) -> torch.Tensor:
    """(count, 3, H, W) float images in [0, 1] of random states the demonstrator starts from."""
    return safe_observation_batch(env_name, count, seed)["observation.image"]


def safe_observation_batch(env_name: str, count: int, seed: int = 0) -> dict[str, torch.Tensor]:
    """Observations of ``count`` random states the demonstrator starts from, as a filter receives them:
    ``observation.image`` (count, 3, H, W) in [0, 1] and ``observation.state`` (count, s) float32."""
    demonstrator = make_demonstrator(env_name)
    rng = np.random.default_rng(seed)
    rollouts = [demonstrator.rollout(rng, 2) for _ in range(count)]
    images = [demonstrator.env.render_state(rollout.scene(0)) for rollout in rollouts]
    return {
        "observation.image": images_to_tensor(np.stack(images)),
        "observation.state": torch.from_numpy(np.stack([rollout.states[0] for rollout in rollouts])).float(),
    }


def safe_episode_observations(
    env_name: str, episodes: int, steps: int, seed: int = 0
) -> list[dict[str, torch.Tensor]]:
    """``episodes`` safe demonstrator episodes of ``steps`` steps, frame by frame as a filter receives them
    in a rollout: per episode ``observation.image`` (steps, 3, H, W) in [0, 1] and ``observation.state``
    (steps, s) float32. Unsafe rollouts are drawn again."""
    demonstrator = make_demonstrator(env_name)
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < episodes:
        rollout = demonstrator.rollout(rng, steps)
        if not rollout.safe:
            continue
        images = [demonstrator.env.render_state(rollout.scene(t)) for t in range(steps)]
        out.append(
            {
                "observation.image": images_to_tensor(np.stack(images)),
                "observation.state": torch.from_numpy(rollout.states[:steps]).float(),
            }
        )
    return out
