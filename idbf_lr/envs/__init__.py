"""The paper's two simulators and a third task (pushing) as gymnasium envs, registered on import.

``import idbf_lr.envs`` registers ``idbf_lr/TopDownNav-v0``, ``idbf_lr/EgoDriving-v0`` and
``idbf_lr/Push-v0`` with gymnasium; the matching LeRobot ``EnvConfig`` subclasses (``idbf_nav``,
``idbf_driving``, ``idbf_push``) register when ``idbf_lr.envs.configs`` is imported: by LeRobot's plugin
discovery (the ``lerobot_policy_idbf`` distribution), or by the first use of ``TopDownNavEnvConfig`` /
``EgoDrivingEnvConfig`` / ``PushEnvConfig`` from here. Importing this package costs neither LeRobot nor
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

_CONFIGS = ("ENV_CONFIGS", "EgoDrivingEnvConfig", "PushEnvConfig", "TopDownNavEnvConfig")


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
    "TopDownNavEnvConfig",
    "get_env_spec",
    "images_to_tensor",
    "make_sim_env",
]
