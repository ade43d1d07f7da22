"""``RobotConfig`` subclasses of the simulated robots: ``--robot.type=idbf_nav_sim`` and ``idbf_driving_sim``.

Where this sits: the robot end of LeRobot's robot loop (``lerobot-record``, ``lerobot-replay``), beside a
real robot's config such as ``so101_follower``. LeRobot's ``register_third_party_plugins()`` imports the
``lerobot_policy_idbf`` distribution, which imports this module, so the types are known to every LeRobot
script without a ``--*.discover_packages_path`` flag. ``make_robot_from_config`` finds ``NavSimRobot`` /
``DrivingSimRobot`` in ``idbf_lr.robots`` by the config's class name (``NavSimRobotConfig`` -> ``NavSimRobot``).
Imports no simulator: the robot builds it on ``connect()``. Holds settings only: the clock a robot measures
its pauses on is the robot's constructor keyword (``SimRobot(config, clock=...)``), so every field parses
from the command line (``--robot.idle_reset_s=0.2``).
"""

from __future__ import annotations

from dataclasses import dataclass

from lerobot.robots.config import RobotConfig


@dataclass(kw_only=True)
class SimRobotConfig(RobotConfig):
    """What both simulated robots share.

    Attributes:
        seed: seed of the episode draws (start, goal); each new episode draws the next one. ``None``: fresh
            entropy.
        camera: the camera's name; the robot presents its frames as ``observation.images.<camera>``
            (``(H, W, 3)`` uint8), as a follower arm presents ``observation.images.front``.
        image_size: the camera's side in pixels (the shipped barriers were trained on 64).
        start: the state every episode starts from (nav: ``(x, y)`` m; driving: ``(x, y, heading, speed)``
            in m, rad, m/s); ``None``: drawn as the env draws it.
        idle_reset_s: an observation read at least this long (s) after the last action, and five times
            the loop's usual time from an action to the next read, starts a new episode: the loop paused
            between two episodes (``lerobot-record`` saving one); 0: never. Measured on the robot's clock
            (``SimRobot(config, clock=...)``, default ``time.perf_counter``), which is not a config field.
    """

    seed: int | None = 0
    camera: str = "top"
    image_size: int = 64
    start: list[float] | None = None
    idle_reset_s: float = 0.1

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.idle_reset_s < 0:
            raise ValueError(f"{type(self).__name__}.idle_reset_s must be >= 0 s, got {self.idle_reset_s}")
        if self.image_size < 8:
            raise ValueError(f"{type(self).__name__}.image_size must be >= 8 pixels, got {self.image_size}")
        if not self.camera or "/" in self.camera or "." in self.camera:
            raise ValueError(
                f"{type(self).__name__}.camera must be a plain name (no '.' or '/'), got {self.camera!r}"
            )


@RobotConfig.register_subclass("idbf_nav_sim")
@dataclass(kw_only=True)
class NavSimRobotConfig(SimRobotConfig):
    """``--robot.type=idbf_nav_sim``: the top-down navigation simulator (``TopDownNavEnv``) as a robot.

    State ``x, y`` (m, the disc's centre) and ``goal_x, goal_y`` (m, the episode's goal: the reference
    controller steers to it); action ``vx, vy`` in ``[-1, 1]`` (fractions of ``max_speed``); camera ``top``.

    Attributes:
        goal: the goal of every episode ``(x, y)`` m; ``None``: drawn as the env draws it.
        max_speed: m/s at action 1.
    """

    goal: list[float] | None = None
    max_speed: float = 5.0

    def __post_init__(self) -> None:
        super().__post_init__()
        for name in ("start", "goal"):
            value = getattr(self, name)
            if value is not None and len(value) != 2:
                raise ValueError(f"NavSimRobotConfig.{name} must be (x, y) in metres, got {value}")
        if not self.max_speed > 0:
            raise ValueError(f"NavSimRobotConfig.max_speed must be > 0 m/s, got {self.max_speed}")


@RobotConfig.register_subclass("idbf_driving_sim")
@dataclass(kw_only=True)
class DrivingSimRobotConfig(SimRobotConfig):
    """``--robot.type=idbf_driving_sim``: the egocentric driving simulator (``EgoDrivingEnv``) as a robot.

    State ``x, y`` (m), ``heading`` (rad), ``speed`` (m/s); action ``speed_command, steering`` in
    ``[-1, 1]``; camera ``front`` (on the bonnet).

    Attributes:
        initial_heading_noise: a drawn start's heading is the corridor's +- up to this (rad).
        floor_marking_spacing: light stripes across the floor every this many metres (0: plain floor).
    """

    camera: str = "front"
    initial_heading_noise: float = 0.1
    floor_marking_spacing: float = 0.0

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.start is not None and len(self.start) != 4:
            raise ValueError(
                f"DrivingSimRobotConfig.start must be (x, y, heading, speed) in m, rad, m/s, got {self.start}"
            )
