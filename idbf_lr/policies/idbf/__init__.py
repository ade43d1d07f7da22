"""The in-distribution barrier function `idbf`: B(x) trained jointly with the latent world model."""

from idbf_lr.policies.idbf.configuration_idbf import IDBFConfig

__all__ = ["IDBFConfig"]
