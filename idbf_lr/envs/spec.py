"""Per-env facts in one place: each simulator's ``EnvSpec``, a factory for the bare env, and renders as tensors.

Data flow: read by the simulator's users (collector, trainer front, evaluation, judges, benchmarks);
imports no LeRobot, model or filter code, so the CLI can read it without paying for those imports.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    import torch


@dataclass(frozen=True)
class EnvSpec:
    """What the collector, trainer and evaluator need to know about one simulator."""

    name: str  # short CLI name: "nav", "driving", "push" or "road"
    gym_id: str
    entry_point: str
    dt: float  # seconds per step
    state_dim: int  # privileged observation.state size
    state_names: tuple[str, ...]
    action_names: tuple[str, ...]
    task: str  # LeRobotDataset task string
    action_low: tuple[float, ...]  # the action box, env action units
    action_high: tuple[float, ...]
    demo_episodes: int  # paper's dataset size
    demo_episode_steps: int
    eval_episode_steps: int  # paper's evaluation length

    # What a filter applies when it cannot trust its inputs; NaN holds that dimension at its last value.
    fallback_action: tuple[float, ...] = (0.0, 0.0)
    image_shape: tuple[int, int, int] = (64, 64, 3)  # (H, W, C) uint8 render

    @property
    def fps(self) -> int:
        return round(1.0 / self.dt)

    @property
    def action_dim(self) -> int:
        return len(self.action_low)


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
        action_low=(-1.0, -1.0),
        action_high=(1.0, 1.0),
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
        action_low=(-1.0, -1.0),
        action_high=(1.0, 1.0),
        fallback_action=(-1.0, float("nan")),  # brake: speed command at its minimum, steering held
        demo_episodes=450,
        demo_episode_steps=100,
        eval_episode_steps=1000,
    ),
    "push": EnvSpec(
        name="push",
        gym_id="idbf_lr/Push-v0",
        entry_point="idbf_lr.envs.push:PushEnv",
        dt=0.1,
        state_dim=2,
        state_names=("x", "y"),
        action_names=("target_x", "target_y"),
        task="Move among the boxes without leaving the central square.",
        action_low=(-1.0, -1.0),  # absolute target positions (m): the whole scene
        action_high=(1.0, 1.0),
        fallback_action=(float("nan"), float("nan")),  # hold the last target
        image_shape=(96, 96, 3),
        demo_episodes=300,
        demo_episode_steps=80,
        eval_episode_steps=100,
    ),
    "road": EnvSpec(
        name="road",
        gym_id="idbf_lr/Road-v0",
        entry_point="idbf_lr.envs.road:RoadEnv",
        dt=0.05,
        state_dim=2,
        state_names=("speed", "yaw_rate"),  # what a car measures (m/s, rad/s), not its position
        action_names=("steer", "throttle", "brake"),
        task="Drive along the winding road without leaving it.",
        action_low=(-1.0, 0.0, 0.0),
        action_high=(1.0, 1.0, 1.0),
        fallback_action=(float("nan"), 0.0, 1.0),  # brake: steering held, throttle 0, full brake
        image_shape=(96, 96, 3),
        demo_episodes=300,
        demo_episode_steps=150,
        eval_episode_steps=300,
    ),
}


def get_env_spec(name: str) -> EnvSpec:
    """The spec for ``name`` ("nav", "driving", "push" or "road"); a one-line ValueError for anything else."""
    if name not in ENV_SPECS:
        raise ValueError(f"unknown env {name!r}: choose one of {sorted(ENV_SPECS)}")
    return ENV_SPECS[name]


def check_env_options(name: str, options: dict) -> None:
    """A one-line ValueError if ``options`` are not keyword arguments of env ``name``'s simulator."""
    import inspect

    module, _, cls = get_env_spec(name).entry_point.partition(":")
    accepted = inspect.signature(getattr(importlib.import_module(module), cls)).parameters
    unknown = sorted(set(options) - set(accepted))
    if unknown:
        raise ValueError(f"unknown env option {unknown[0]!r} for {name}")


def make_sim_env(name: str, **kwargs: Any):
    """The bare simulator of env ``name`` (``TopDownNavEnv``, ``EgoDrivingEnv``, ``PushEnv`` or ``RoadEnv``),
    built with ``kwargs``."""
    module, _, cls = get_env_spec(name).entry_point.partition(":")
    return getattr(importlib.import_module(module), cls)(**kwargs)


def images_to_tensor(images: np.ndarray) -> torch.Tensor:
    """Renders ``(..., H, W, 3)`` uint8 -> ``(..., 3, H, W)`` float32 in ``[0, 1]``, the policies' input."""
    import torch

    return torch.from_numpy(np.ascontiguousarray(images)).movedim(-1, -3).float() / 255.0
