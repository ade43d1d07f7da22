"""The paper's reference controllers pi_ref as a LeRobot policy (`--policy.type=idbf_reference`)."""

from idbf_lr.policies.reference.configuration_reference import ReferenceConfig
from idbf_lr.policies.reference.modeling_reference import ReferencePolicy

__all__ = ["ReferenceConfig", "ReferencePolicy"]
