"""LeRobot's door into idbf-lr: imported by ``lerobot.utils.import_utils.register_third_party_plugins()``.

Every LeRobot script (``lerobot-train``, ``lerobot-eval``, ``lerobot-record``, ``lerobot-replay``) calls
that function, which imports each installed distribution whose name starts with ``lerobot_policy_``.
This distribution is ``lerobot_policy_idbf``; importing it registers, with no ``--*.discover_packages_path``
flag:

- the policy types ``idbf``, ``latent_world_model``, ``bc_density``, ``idbf_reference`` and
  ``safety_filtered`` (``PreTrainedConfig``);
- the env configs ``idbf_nav``, ``idbf_driving`` and ``idbf_push`` (``EnvConfig``) and their gymnasium ids;
- the processor step ``idbf_safety_filter`` (``ProcessorStepRegistry``);
- the robot types ``idbf_nav_sim`` and ``idbf_driving_sim`` (``RobotConfig``: the simulators as robots
  for ``lerobot-record``; LeRobot finds the robot classes in ``idbf_lr.robots``).

The code itself lives in the ``idbf_lr`` package; this module only imports it.
"""

import idbf_lr.envs.configs  # noqa: F401  (idbf_nav, idbf_driving, idbf_push)
import idbf_lr.filters.configuration_safety_filtered  # noqa: F401  (safety_filtered)
import idbf_lr.filters.processor_safety_filtered  # noqa: F401  (the idbf_safety_filter step)
import idbf_lr.policies  # noqa: F401  (idbf, latent_world_model, bc_density, idbf_reference)
import idbf_lr.robots  # noqa: F401  (idbf_nav_sim, idbf_driving_sim)
from idbf_lr import __version__

__all__ = ["__version__"]
