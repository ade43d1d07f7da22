"""LeRobot ``EnvConfig`` subclasses for ``lerobot-eval``, derived from the ``EnvSpec`` of each env.

Data flow: shared by the simulator, the collector and evaluation; imports no model or filter code.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from lerobot.configs.types import FeatureType, PolicyFeature
from lerobot.envs.configs import EnvConfig
from lerobot.utils.constants import ACTION, OBS_ENV_STATE, OBS_IMAGE, OBS_STATE

from idbf_lr.envs.spec import ENV_SPECS, EnvSpec


def _features(
    spec: EnvSpec, with_goal: bool, env_state_shape: tuple[int, ...] = (2,)
) -> dict[str, PolicyFeature]:
    features = {
        ACTION: PolicyFeature(type=FeatureType.ACTION, shape=(spec.action_dim,)),
        "agent_pos": PolicyFeature(type=FeatureType.STATE, shape=(spec.state_dim,)),
        "pixels": PolicyFeature(type=FeatureType.VISUAL, shape=spec.image_shape),
    }
    if with_goal:
        features["environment_state"] = PolicyFeature(type=FeatureType.ENV, shape=env_state_shape)
    return features


_FEATURES_MAP = {
    ACTION: ACTION,
    "agent_pos": OBS_STATE,
    "pixels": OBS_IMAGE,
    "environment_state": OBS_ENV_STATE,
}


class _IdbfEnvConfig(EnvConfig):
    """Shared by every env: gymnasium ids ``idbf_lr/<task>``, registered by importing ``idbf_lr.envs``."""

    @property
    def package_name(self) -> str:
        return "idbf_lr.envs"

    @property
    def gym_id(self) -> str:
        return f"idbf_lr/{self.task}"


@EnvConfig.register_subclass("idbf_nav")
@dataclass
class TopDownNavEnvConfig(_IdbfEnvConfig):
    """``--env.type=idbf_nav``: the top-down navigation task, 5 s episodes as in the paper."""

    task: str | None = "TopDownNav-v0"
    fps: int = ENV_SPECS["nav"].fps
    episode_length: int = ENV_SPECS["nav"].eval_episode_steps
    max_speed: float = 5.0
    # None: goals uniform in [-3, 13]^2 as in the paper; a clearance (m): goals in the collision-free region
    # shrunk by it, as the goal-reaching demonstrations draw them (TopDownNavEnv).
    goal_clearance: float | None = None
    features: dict[str, PolicyFeature] = field(default_factory=lambda: _features(ENV_SPECS["nav"], True))
    features_map: dict[str, str] = field(default_factory=lambda: dict(_FEATURES_MAP))

    @property
    def gym_kwargs(self) -> dict:
        kwargs = {"max_speed": self.max_speed, "max_episode_steps": self.episode_length}
        if self.goal_clearance is not None:
            kwargs["goal_clearance"] = self.goal_clearance
        return kwargs


@EnvConfig.register_subclass("idbf_driving")
@dataclass
class EgoDrivingEnvConfig(_IdbfEnvConfig):
    """``--env.type=idbf_driving``: the egocentric driving task, 50 s episodes as in the paper."""

    task: str | None = "EgoDriving-v0"
    fps: int = ENV_SPECS["driving"].fps
    episode_length: int = ENV_SPECS["driving"].eval_episode_steps
    # Light stripes across the floor every this many metres (0: the plain floor); see EgoDrivingEnv.
    floor_marking_spacing: float = 0.0
    # Each episode starts with the heading drawn uniformly within +- this many rad of the corridor's (the
    # paper's protocol: 0.1; larger values are a stress test).
    initial_heading_noise: float = 0.1
    features: dict[str, PolicyFeature] = field(default_factory=lambda: _features(ENV_SPECS["driving"], False))
    features_map: dict[str, str] = field(default_factory=lambda: dict(_FEATURES_MAP))

    @property
    def gym_kwargs(self) -> dict:
        return {
            "max_episode_steps": self.episode_length,
            "floor_marking_spacing": self.floor_marking_spacing,
            "initial_heading_noise": self.initial_heading_noise,
        }


@EnvConfig.register_subclass("idbf_push")
@dataclass
class PushEnvConfig(_IdbfEnvConfig):
    """``--env.type=idbf_push``: the top-down pushing task, 10 s episodes, goals half inside the data region."""

    task: str | None = "Push-v0"
    fps: int = ENV_SPECS["push"].fps
    episode_length: int = ENV_SPECS["push"].eval_episode_steps
    # Fraction of episodes whose goal lies in the data region (the others lie outside it); see PushEnv.
    goal_inside_fraction: float = 0.5
    features: dict[str, PolicyFeature] = field(default_factory=lambda: _features(ENV_SPECS["push"], True))
    features_map: dict[str, str] = field(default_factory=lambda: dict(_FEATURES_MAP))

    @property
    def gym_kwargs(self) -> dict:
        return {"max_episode_steps": self.episode_length, "goal_inside_fraction": self.goal_inside_fraction}


@EnvConfig.register_subclass("idbf_road")
@dataclass
class RoadEnvConfig(_IdbfEnvConfig):
    """``--env.type=idbf_road``: a car with throttle and brake on a winding road, 15 s episodes; its
    ``environment_state`` (4,) is what pi_ref reads (lateral offset, heading error, curvature here and ahead)."""

    task: str | None = "Road-v0"
    fps: int = ENV_SPECS["road"].fps
    episode_length: int = ENV_SPECS["road"].eval_episode_steps
    # Share of the curves that are tight (radius 12-25 m); see RoadGeometry.
    tight_fraction: float = 0.3
    features: dict[str, PolicyFeature] = field(
        default_factory=lambda: _features(ENV_SPECS["road"], True, env_state_shape=(4,))
    )
    features_map: dict[str, str] = field(default_factory=lambda: dict(_FEATURES_MAP))

    @property
    def gym_kwargs(self) -> dict:
        return {"max_episode_steps": self.episode_length, "tight_fraction": self.tight_fraction}


ENV_CONFIGS: dict[str, type[EnvConfig]] = {
    "nav": TopDownNavEnvConfig,
    "driving": EgoDrivingEnvConfig,
    "push": PushEnvConfig,
    "road": RoadEnvConfig,
}
