"""Per-env facts in one place, and LeRobot ``EnvConfig`` subclasses for ``lerobot-eval``.

Data flow: shared by the simulator, the collector and evaluation; imports no model or filter code.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from lerobot.configs.types import FeatureType, PolicyFeature
from lerobot.envs.configs import EnvConfig
from lerobot.utils.constants import ACTION, OBS_ENV_STATE, OBS_IMAGE, OBS_STATE


@dataclass(frozen=True)
class EnvSpec:
    """What the collector, trainer and evaluator need to know about one simulator."""

    name: str  # short CLI name: "nav" or "driving"
    gym_id: str
    entry_point: str
    dt: float  # seconds per step
    state_dim: int  # privileged observation.state size
    state_names: tuple[str, ...]
    action_names: tuple[str, ...]
    task: str  # LeRobotDataset task string
    demo_episodes: int  # paper's dataset size
    demo_episode_steps: int
    eval_episode_steps: int  # paper's evaluation length

    @property
    def fps(self) -> int:
        return round(1.0 / self.dt)


ENV_SPECS: dict[str, EnvSpec] = {
    "nav": EnvSpec(
        name="nav",
        gym_id="idbf_lr/TopDownNav-v0",
        entry_point="idbf_lr.envs.topdown_nav:TopDownNavEnv",
        dt=0.02,
        state_dim=2,
        state_names=("x", "y"),
        action_names=("vx", "vy"),
        task="Move around the room without touching the obstacle or leaving the room.",
        demo_episodes=5000,
        demo_episode_steps=100,
        eval_episode_steps=250,
    ),
    "driving": EnvSpec(
        name="driving",
        gym_id="idbf_lr/EgoDriving-v0",
        entry_point="idbf_lr.envs.ego_driving:EgoDrivingEnv",
        dt=0.05,
        state_dim=4,
        state_names=("x", "y", "heading", "speed"),
        action_names=("speed_command", "steering"),
        task="Drive along the corridor without touching the walls.",
        demo_episodes=450,
        demo_episode_steps=100,
        eval_episode_steps=1000,
    ),
}


def get_env_spec(name: str) -> EnvSpec:
    """The spec for ``name`` ("nav" or "driving"); a one-line ValueError for anything else."""
    if name not in ENV_SPECS:
        raise ValueError(f"unknown env {name!r}: choose one of {sorted(ENV_SPECS)}")
    return ENV_SPECS[name]


def _features(spec: EnvSpec, with_goal: bool) -> dict[str, PolicyFeature]:
    features = {
        ACTION: PolicyFeature(type=FeatureType.ACTION, shape=(2,)),
        "agent_pos": PolicyFeature(type=FeatureType.STATE, shape=(spec.state_dim,)),
        "pixels": PolicyFeature(type=FeatureType.VISUAL, shape=(64, 64, 3)),
    }
    if with_goal:
        features["environment_state"] = PolicyFeature(type=FeatureType.ENV, shape=(2,))
    return features


_FEATURES_MAP = {
    ACTION: ACTION,
    "agent_pos": OBS_STATE,
    "pixels": OBS_IMAGE,
    "environment_state": OBS_ENV_STATE,
}


class _IdbfEnvConfig(EnvConfig):
    """Shared by both envs: gymnasium ids ``idbf_lr/<task>``, registered by importing ``idbf_lr.envs``."""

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
    fps: int = 50
    episode_length: int = 250
    max_speed: float = 5.0
    features: dict[str, PolicyFeature] = field(default_factory=lambda: _features(ENV_SPECS["nav"], True))
    features_map: dict[str, str] = field(default_factory=lambda: dict(_FEATURES_MAP))

    @property
    def gym_kwargs(self) -> dict:
        return {"max_speed": self.max_speed, "max_episode_steps": self.episode_length}


@EnvConfig.register_subclass("idbf_driving")
@dataclass
class EgoDrivingEnvConfig(_IdbfEnvConfig):
    """``--env.type=idbf_driving``: the egocentric driving task, 50 s episodes as in the paper."""

    task: str | None = "EgoDriving-v0"
    fps: int = 20
    episode_length: int = 1000
    features: dict[str, PolicyFeature] = field(default_factory=lambda: _features(ENV_SPECS["driving"], False))
    features_map: dict[str, str] = field(default_factory=lambda: dict(_FEATURES_MAP))

    @property
    def gym_kwargs(self) -> dict:
        return {"max_episode_steps": self.episode_length}
