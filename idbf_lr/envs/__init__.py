"""The paper's two simulators and two more tasks (pushing, a car on a road) as gymnasium envs, registered
on import.

``import idbf_lr.envs`` registers ``idbf_lr/TopDownNav-v0``, ``idbf_lr/EgoDriving-v0``, ``idbf_lr/Push-v0``
and ``idbf_lr/Road-v0`` with gymnasium; the matching LeRobot ``EnvConfig`` subclasses (``idbf_nav``,
``idbf_driving``, ``idbf_push``, ``idbf_road``) register when ``idbf_lr.envs.configs`` is imported: by
LeRobot's plugin discovery (the ``lerobot_policy_idbf`` distribution), or by the first use of
``TopDownNavEnvConfig`` / ``EgoDrivingEnvConfig`` / ``PushEnvConfig`` / ``RoadEnvConfig`` from here. Importing this package costs neither LeRobot nor
torch (the CLI's ``--help`` reads the specs).
"""

from __future__ import annotations

import importlib
from typing import Any

from gymnasium.envs.registration import register, registry

from idbf_lr.envs.spec import ENV_SPECS, EnvSpec, get_env_spec, images_to_tensor, make_sim_env

for _spec in ENV_SPECS.values():
    if _spec.gym_id not in registry:
        register(id=_spec.gym_id, entry_point=_spec.entry_point, max_episode_steps=_spec.eval_episode_steps)

_CONFIGS = ("ENV_CONFIGS", "EgoDrivingEnvConfig", "PushEnvConfig", "RoadEnvConfig", "TopDownNavEnvConfig")


def __getattr__(name: str) -> Any:
    if name in _CONFIGS:
        return getattr(importlib.import_module("idbf_lr.envs.configs"), name)
    raise AttributeError(f"module 'idbf_lr.envs' has no attribute {name!r}")


__all__ = [
    "ENV_CONFIGS",
    "ENV_SPECS",
    "EgoDrivingEnvConfig",
    "EnvSpec",
    "PushEnvConfig",
    "RoadEnvConfig",
    "TopDownNavEnvConfig",
    "get_env_spec",
    "images_to_tensor",
    "make_sim_env",
]
