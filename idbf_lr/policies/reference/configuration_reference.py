"""Configuration of the paper's safety-agnostic reference controllers pi_ref.

Where this sits: a policy with no weights, used by evaluation (env -> pi_ref -> filter -> env).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from lerobot.configs.policies import PreTrainedConfig
from lerobot.configs.types import NormalizationMode

REFERENCE_TASKS = ("nav", "driving", "push", "road")


@PreTrainedConfig.register_subclass("idbf_reference")
@dataclass
class ReferenceConfig(PreTrainedConfig):
    """nav: velocity toward the goal with speed ``nav_gain * distance`` (m/s); driving: constant speed;
    push: the goal itself as the absolute target (m), clipped to the scene ``[-push_scene_half_size,
    push_scene_half_size]^2``; road: a lane follower at ``road_speed`` m/s that does not brake for curves
    (12.8 m/s, 1.6 x the demonstrations' cap of 8 m/s, leaves the road in tight curves; 6 m/s is the good
    driver, inside the data).

    nav reads the robot position from ``observation.state`` (m) and the goal from
    ``observation.environment_state`` (m), which is what ``TopDownNavEnv`` provides (a LeRobot robot has one
    state vector: without ``observation.environment_state`` nav reads ``(x, y, goal_x, goal_y)`` from
    ``observation.state``, as ``idbf_nav_sim`` presents it); push reads the goal
    from ``observation.environment_state`` (m), as ``PushEnv`` provides it; road reads the speed (m/s) from
    ``observation.state`` and (lateral offset m, heading error rad, curvature 1/m, curvature ahead 1/m) from
    ``observation.environment_state``, as ``RoadEnv`` provides them.
    """

    task: str = "nav"
    nav_gain: float = 1.0  # 1/s
    nav_max_speed: float = 5.0  # m/s, the env's action scale
    driving_speed: float = 3.5  # m/s (paper)
    driving_max_speed: float = 5.0  # m/s, the env's action scale
    push_scene_half_size: float = 1.0  # m, the env's action box
    road_speed: float = 12.8  # m/s cruise (RoadEnv: idbf_lr.envs.road.FAST_SPEED; GOOD_SPEED 6.0)
    normalization_mapping: dict[str, NormalizationMode] = field(default_factory=dict)

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.task not in REFERENCE_TASKS:
            raise ValueError(f"`task` must be one of {REFERENCE_TASKS}, got {self.task!r}")
        if self.road_speed < 0:
            raise ValueError(f"road_speed must be >= 0, got {self.road_speed}")
        if self.push_scene_half_size <= 0:
            raise ValueError(f"push_scene_half_size must be positive, got {self.push_scene_half_size}")
        if self.nav_gain <= 0 or not 0 <= self.driving_speed <= self.driving_max_speed:
            raise ValueError(
                f"need nav_gain > 0 and 0 <= driving_speed <= driving_max_speed, got {self.nav_gain}, "
                f"{self.driving_speed}, {self.driving_max_speed}"
            )

    @property
    def observation_delta_indices(self) -> None:
        return None

    @property
    def action_delta_indices(self) -> None:
        return None

    @property
    def reward_delta_indices(self) -> None:
        return None

    def get_optimizer_preset(self):
        from lerobot.optim.optimizers import AdamWConfig

        return AdamWConfig(lr=0.0)

    def get_scheduler_preset(self) -> None:
        return None

    def validate_features(self) -> None:
        return None
