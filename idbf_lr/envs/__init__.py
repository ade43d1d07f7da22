"""The paper's two simulators as gymnasium envs, registered on import.

``import idbf_lr.envs`` registers ``idbf_lr/TopDownNav-v0`` and ``idbf_lr/EgoDriving-v0`` with
gymnasium and the matching ``EnvConfig`` subclasses (``idbf_nav``, ``idbf_driving``) with LeRobot,
so ``lerobot-eval --env.discover_packages_path=idbf_lr.envs --env.type=idbf_nav`` can build them.
"""

from gymnasium.envs.registration import register, registry

from idbf_lr.envs.configs import EgoDrivingEnvConfig, TopDownNavEnvConfig
from idbf_lr.envs.spec import ENV_SPECS, EnvSpec, get_env_spec, images_to_tensor, make_sim_env

for _spec in ENV_SPECS.values():
    if _spec.gym_id not in registry:
        register(id=_spec.gym_id, entry_point=_spec.entry_point, max_episode_steps=_spec.eval_episode_steps)

__all__ = [
    "ENV_SPECS",
    "EgoDrivingEnvConfig",
    "EnvSpec",
    "TopDownNavEnvConfig",
    "get_env_spec",
    "images_to_tensor",
    "make_sim_env",
]
