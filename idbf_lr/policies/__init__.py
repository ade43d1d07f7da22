"""LeRobot policy plugins of idbf-lr: `latent_world_model`, `bc_density`, `idbf` and `idbf_reference`.

Where this sits: trainer -> checkpoint. LeRobot's plugin discovery imports this package through the
`lerobot_policy_idbf` distribution (so `lerobot-train --policy.type=<type>` needs no flag), which registers
the config classes with `PreTrainedConfig`; LeRobot's factory then finds `<X>Policy` in `modeling_<type>` and
`make_<type>_pre_post_processors` in `processor_<type>` by naming convention.
"""

# Registers the pipeline steps saved policies name (OneEntryFeaturesStep) before LeRobot reloads a pipeline.
import idbf_lr.policies.processors  # noqa: F401
from idbf_lr.policies.bc_density.configuration_bc_density import BCDensityConfig
from idbf_lr.policies.idbf.configuration_idbf import IDBFConfig
from idbf_lr.policies.latent_world_model.configuration_latent_world_model import LatentWorldModelConfig
from idbf_lr.policies.reference.configuration_reference import ReferenceConfig

__all__ = ["BCDensityConfig", "IDBFConfig", "LatentWorldModelConfig", "ReferenceConfig"]
