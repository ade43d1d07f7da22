"""BC density policy plugin (paper Section 4): a mixture-density network pi_BC(u | s).

Importing this package registers the "bc_density" config with LeRobot; the model and processor
modules are found by LeRobot's factory naming convention.
"""

from idbf_lr.policies.bc_density.configuration_bc_density import BCDensityConfig

__all__ = ["BCDensityConfig"]
