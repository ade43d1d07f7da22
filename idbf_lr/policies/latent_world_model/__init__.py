"""Latent world model policy plugin (paper Section 5): config, model and processors.

Importing this package registers the "latent_world_model" config with LeRobot; the model and
processor modules are found by LeRobot's factory naming convention and imported lazily here.
"""

from idbf_lr.policies.latent_world_model.configuration_latent_world_model import LatentWorldModelConfig

__all__ = ["LatentWorldModelConfig"]
