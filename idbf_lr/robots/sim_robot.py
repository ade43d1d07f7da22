"""The nav and driving simulators as LeRobot ``Robot`` objects, for LeRobot's own robot loop.

Where this sits: the robot end of ``lerobot-record`` (robot -> policy -> robot -> LeRobotDataset), in
place of a real follower arm::

    lerobot-record --robot.type=idbf_nav_sim --policy.path=policies/nav/filtered_reference \
        --dataset.repo_id=me/eval_nav --dataset.single_task="reach the goal" --display_data=true

A robot presents what a follower arm presents: named float state entries (``observation.state`` in the
dataset, in the order of ``observation_features``), one camera (``observation.images.<camera>``,
``(H, W, 3)`` uint8) read through ``robot.cameras`` and named float actions (``action``). The simulator
advances one env step (nav 0.02 s, driving 0.05 s) per ``send_action``, whatever the loop's fps: run the
loop at the env's rate (``--dataset.fps=50`` nav, ``20`` driving) for real time.

Episodes: ``connect()`` starts the first. A real robot is put back by a person between two episodes,
while the loop pauses; a simulated robot starts its next episode (a new start, and for nav a new goal)
when it sees such a pause: an observation read ``idle_reset_s`` (0.1 s) or more after its last action
and five times later than the loop's usual (``lerobot-record`` saving the episode, 0.2 s for a short
one), or a second observation read without an action in between (LeRobot's reset phase reads the robot
without acting). ``new_episode()`` starts one directly.

Time: the pause is measured on the robot's ``clock`` (s; default ``time.perf_counter``), a constructor
keyword and attribute, not a config field: LeRobot's ``make_robot_from_config`` builds the robot from its
config alone, so ``lerobot-record`` always runs it on real time. Tests pass a fake clock they advance
(``SimRobot(config, clock=...)`` or ``robot.clock = ...``) and so see a pause exactly when they make one.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from functools import cached_property
from typing import Any

import numpy as np
from lerobot.robots.robot import Robot
from lerobot.utils.errors import DeviceAlreadyConnectedError, DeviceNotConnectedError

from idbf_lr.envs.spec import ENV_SPECS, EnvSpec
from idbf_lr.robots.config_sim import DrivingSimRobotConfig, NavSimRobotConfig, SimRobotConfig

logger = logging.getLogger(__name__)


class SimCamera:
    """A camera that renders the simulator: ``read()`` / ``async_read()`` give ``(H, W, 3)`` uint8 frames,
    as a LeRobot ``Camera`` does."""

    def __init__(self, render: Callable[[], np.ndarray], width: int, height: int, fps: int) -> None:
        self._render = render
        self.width, self.height, self.fps = width, height, fps
        self._connected = False

    @property
    def is_connected(self) -> bool:
        return self._connected

    def connect(self, warmup: bool = True) -> None:
        self._connected = True

    def read(self) -> np.ndarray:
        if not self._connected:
            raise DeviceNotConnectedError("the simulated camera is not connected: connect the robot first")
        return self._render()

    def async_read(self, timeout_ms: float = 200.0) -> np.ndarray:
        return self.read()

    def disconnect(self) -> None:
        self._connected = False


class SimRobot(Robot):
    """Base of the simulated robots: one env, one camera, episodes drawn from ``config.seed``.

    Subclasses name the env (``spec``), build it (``_make_env``) and say which state it presents
    (``_state``) and how an episode starts (``_reset_options``).

    Attributes:
        episode: index of the current episode (0 after ``connect()``).
        episode_steps: actions sent in the current episode.
        collision_steps: of those, the steps that ended in collision (the env's ``in collision``).
        last_sent: the action applied by the last ``send_action`` (clipped to the box), ``(m,)``.
        clock: what the pause between two episodes is measured with: a call gives the time in seconds
            (any origin, never decreasing); ``time.perf_counter`` unless the constructor was given another.
    """

    config_class = SimRobotConfig
    spec: EnvSpec
    state_names: tuple[str, ...]

    def __init__(self, config: SimRobotConfig, clock: Callable[[], float] = time.perf_counter) -> None:
        """Build the robot (no simulator yet: ``connect()`` makes it).

        Args:
            config: the robot's settings (``--robot.*``).
            clock: gives the time in seconds (any origin, never decreasing); the pause that starts a new
                episode is measured on it. LeRobot's factory passes none: real time.
        """
        super().__init__(config)
        self.clock = clock
        self.config = config
        self.env = None
        self.cameras = {
            config.camera: SimCamera(self._render, config.image_size, config.image_size, self.spec.fps)
        }
        self.episode = -1
        self.episode_steps = 0
        self.collision_steps = 0
        self.last_sent: np.ndarray | None = None
        self._reads_without_action = 0
        self._last_action_t = 0.0  # self.clock() at the last send_action (s)
        self._gap_sum, self._gaps = 0.0, 0  # times from an action to the next read, this episode (s)
        self._rng = np.random.default_rng(config.seed)
        self._frame: np.ndarray | None = None  # the render of the current state (None: not drawn yet)

    # ------------------------------------------------------------------ what the robot presents
    @cached_property
    def action_names(self) -> tuple[str, ...]:
        return self.spec.action_names

    @property
    def action_box(self) -> tuple[np.ndarray, np.ndarray]:
        """``(low, high)`` of the action, ``(m,)`` each, in the env's action units."""
        return np.asarray(self.spec.action_low), np.asarray(self.spec.action_high)

    @property
    def observation_features(self) -> dict[str, Any]:
        size = self.config.image_size
        return {**dict.fromkeys(self.state_names, float), self.config.camera: (size, size, 3)}

    @property
    def action_features(self) -> dict[str, type]:
        return dict.fromkeys(self.action_names, float)

    # ------------------------------------------------------------------ connection
    @property
    def is_connected(self) -> bool:
        return self.env is not None

    def connect(self, calibrate: bool = True) -> None:
        if self.is_connected:
            raise DeviceAlreadyConnectedError(f"{self} is already connected")
        self.env = self._make_env()
        for camera in self.cameras.values():
            camera.connect()
        self.configure()
        self.new_episode()
        logger.info("%s connected", self)

    @property
    def is_calibrated(self) -> bool:
        return True

    def calibrate(self) -> None:
        return None

    def configure(self) -> None:
        return None

    def disconnect(self) -> None:
        if not self.is_connected:
            raise DeviceNotConnectedError(f"{self} is not connected")
        self._log_episode()
        for camera in self.cameras.values():
            camera.disconnect()
        self.env.close()
        self.env = None

    # ------------------------------------------------------------------ the loop's calls
    def get_observation(self) -> dict[str, Any]:
        """The state entries (floats, ``state_names``) and the camera frame ``(H, W, 3)`` uint8.

        A read after a pause (``idle_reset_s`` on ``clock`` since the last action, or a second read without an
        action in between) starts a new episode first (module docstring).
        """
        if not self.is_connected:
            raise DeviceNotConnectedError(f"{self} is not connected: call connect() first")
        self._reads_without_action += 1
        if self.episode_steps:  # a fresh episode (no action yet) is not started again
            idle = self.clock() - self._last_action_t
            if self._reads_without_action >= 2 or self._is_pause(idle):
                logger.info("%s: a new episode after %.2f s without an action", self.name, idle)
                self.new_episode()
            elif self._reads_without_action == 1:
                self._gap_sum += idle
                self._gaps += 1
        state = self._state()
        observation: dict[str, Any] = {
            name: float(value) for name, value in zip(self.state_names, state, strict=True)
        }
        for name, camera in self.cameras.items():
            observation[name] = camera.async_read()
        return observation

    def send_action(self, action: dict[str, Any]) -> dict[str, float]:
        """Apply ``action`` (one float per ``action_names`` entry, env units) clipped to the box for one env
        step; returns the action applied."""
        if not self.is_connected:
            raise DeviceNotConnectedError(f"{self} is not connected: call connect() first")
        missing = [name for name in self.action_names if name not in action]
        if missing:
            raise ValueError(
                f"{self.name} needs the action entries {list(self.action_names)}, got {sorted(action)}"
            )
        low, high = self.action_box
        values = np.array([float(action[name]) for name in self.action_names], dtype=np.float64)
        if not np.isfinite(values).all():
            raise ValueError(f"{self.name} got a non-finite action {values.tolist()}")
        sent = np.clip(values, low, high)
        self.collision_steps += int(self._advance(sent))
        self.episode_steps += 1
        self.last_sent = sent
        self._frame = None
        self._reads_without_action = 0
        self._last_action_t = self.clock()
        return {name: float(value) for name, value in zip(self.action_names, sent, strict=True)}

    def new_episode(self) -> None:
        """Put the robot at the next episode's start (drawn from ``config.seed``, or ``config.start``)."""
        if not self.is_connected:
            raise DeviceNotConnectedError(f"{self} is not connected: call connect() first")
        if self.episode >= 0:
            self._log_episode()
        self.episode += 1
        self.episode_steps = self.collision_steps = 0
        self._gap_sum, self._gaps = 0.0, 0
        self.env.reset(seed=int(self._rng.integers(2**31)), options=self._reset_options())
        self._frame = None

    def _is_pause(self, idle: float) -> bool:
        """``idle`` s since the last action is a pause between episodes: at least ``idle_reset_s`` and five
        times the loop's usual time from an action to the next read (within this episode)."""
        usual = self._gap_sum / self._gaps if self._gaps else 0.0
        return 0 < self.config.idle_reset_s <= idle and idle >= 5.0 * usual

    def _log_episode(self) -> None:
        if self.episode_steps:
            logger.info(
                "%s episode %d: %d steps, in collision on %d",
                self.name,
                self.episode,
                self.episode_steps,
                self.collision_steps,
            )

    def _render(self) -> np.ndarray:
        if self._frame is None:
            self._frame = self.env.render()
        return self._frame

    # ------------------------------------------------------------------ per simulator
    def _make_env(self):
        raise NotImplementedError

    def _state(self) -> np.ndarray:
        raise NotImplementedError

    def _reset_options(self) -> dict:
        return {"state": self.config.start}

    def _advance(self, action: np.ndarray) -> bool:
        """One env step of ``action`` ``(m,)``; True when it ends in collision."""
        raise NotImplementedError


class NavSimRobot(SimRobot):
    """``idbf_nav_sim``: ``TopDownNavEnv`` as a robot (state ``x, y, goal_x, goal_y`` m; action ``vx, vy``)."""

    config_class = NavSimRobotConfig
    name = "idbf_nav_sim"
    spec = ENV_SPECS["nav"]
    state_names = ("x", "y", "goal_x", "goal_y")

    def _make_env(self):
        from idbf_lr.envs.topdown_nav import TopDownNavEnv

        return TopDownNavEnv(max_speed=self.config.max_speed, image_size=self.config.image_size)

    def _state(self) -> np.ndarray:
        return np.concatenate([self.env.position, self.env.goal])

    def _reset_options(self) -> dict:
        return {"state": self.config.start, "goal": self.config.goal}

    def _advance(self, action: np.ndarray) -> bool:
        return bool(self.env.advance(action))


class DrivingSimRobot(SimRobot):
    """``idbf_driving_sim``: ``EgoDrivingEnv`` as a robot (state ``x, y, heading, speed``; action
    ``speed_command, steering``)."""

    config_class = DrivingSimRobotConfig
    name = "idbf_driving_sim"
    spec = ENV_SPECS["driving"]
    state_names = ENV_SPECS["driving"].state_names

    def _make_env(self):
        from idbf_lr.envs.ego_driving import EgoDrivingEnv

        return EgoDrivingEnv(
            image_size=self.config.image_size,
            initial_heading_noise=self.config.initial_heading_noise,
            floor_marking_spacing=self.config.floor_marking_spacing,
        )

    def _state(self) -> np.ndarray:
        return np.asarray(self.env.state, dtype=np.float64)

    def _advance(self, action: np.ndarray) -> bool:
        return bool(self.env.advance(action) <= self.env.contact_tolerance)
