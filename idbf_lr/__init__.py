"""idbf-lr: In-Distribution Barrier Functions as a LeRobot-compatible safety-filter toolkit.

The public API is what a user of the README needs, importable from the top level (loaded on first use, so
``import idbf_lr`` stays cheap)::

    from idbf_lr import IDBFPolicy, SafetyFilteredConfig, SafetyFilteredPolicy

``__all__`` lists it; docs/api.md describes each name (``tests/test_public_api.py`` checks that the two
agree). Everything else is imported from its module (``from idbf_lr.filters.qp import BarrierQP``) and may
move between releases. Names that were top-level in 0.2.0 still resolve here, with a ``DeprecationWarning``
that names their module.
"""

from __future__ import annotations

import importlib
import warnings
from typing import Any

__version__ = "0.2.0"

# The public API: name -> the module that defines it (the order docs/api.md lists them in).
_EXPORTS: dict[str, str] = {
    # filter a policy
    "SafetyFilteredPolicy": "idbf_lr.filters.modeling_safety_filtered",
    "SafetyFilteredConfig": "idbf_lr.filters.configuration_safety_filtered",
    "FallbackConfig": "idbf_lr.filters.outcome",
    "OutOfDistributionConfig": "idbf_lr.filters.outcome",
    "FilterStatus": "idbf_lr.filters.outcome",
    "FilterDiagnostics": "idbf_lr.filters.outcome",
    "IDBFSafetyFilterStep": "idbf_lr.filters.processor_safety_filtered",
    "with_safety_filter": "idbf_lr.filters.processor_safety_filtered",
    "identity_processors": "idbf_lr.filters.processor_safety_filtered",
    "wrap_policy": "idbf_lr.wrap",
    # checkpoints
    "load_policy": "idbf_lr.policies.loading",
    "IDBFPolicy": "idbf_lr.policies.idbf.modeling_idbf",
    "ReferencePolicy": "idbf_lr.policies.reference.modeling_reference",
    "ReferenceConfig": "idbf_lr.policies.reference.configuration_reference",
    "LatentBarrierModel": "idbf_lr.certificate.protocol",
    # trust a checkpoint, evaluate a filter
    "trust_report": "idbf_lr.eval.trust",
    "TrustReport": "idbf_lr.eval.trust",
    "EvaluationConfig": "idbf_lr.eval.evaluate",
    "evaluate": "idbf_lr.eval.evaluate",
}

# Top-level in 0.2.0, now imported from their modules: still resolved, with a DeprecationWarning.
_MOVED: dict[str, str] = {
    "IDBFQPFilter": "idbf_lr.filters.barrier_filter",
    "TracedFilterStep": "idbf_lr.filters.barrier_filter",
    "StepGraph": "idbf_lr.filters.barrier_filter",
    "make_idbf_filter": "idbf_lr.filters.barrier_filter",
    "BCDensityFilter": "idbf_lr.filters.baselines",
    "EnsembleVarianceFilter": "idbf_lr.filters.baselines",
    "SamplingConfig": "idbf_lr.filters.baselines",
    "BarrierQP": "idbf_lr.filters.qp",
    "QPConfig": "idbf_lr.filters.qp",
    "LatentTracker": "idbf_lr.filters.latent",
    "ClassK": "idbf_lr.certificate.lie",
    "evaluate_lie_derivatives": "idbf_lr.certificate.lie",
    "barrier_derivative": "idbf_lr.certificate.lie",
    "qp_constraint": "idbf_lr.certificate.lie",
    "LatentEncoder": "idbf_lr.certificate.protocol",
    "IDBFConfig": "idbf_lr.policies.idbf.configuration_idbf",
    "LatentWorldModelPolicy": "idbf_lr.policies.latent_world_model.modeling_latent_world_model",
    "LatentWorldModelConfig": "idbf_lr.policies.latent_world_model.configuration_latent_world_model",
    "BCDensityPolicy": "idbf_lr.policies.bc_density.modeling_bc_density",
    "BCDensityConfig": "idbf_lr.policies.bc_density.configuration_bc_density",
    "LoadedPolicy": "idbf_lr.policies.loading",
    "get_env_spec": "idbf_lr.envs.spec",
    "make_sim_env": "idbf_lr.envs.spec",
    "images_to_tensor": "idbf_lr.envs.spec",
    "get_judge": "idbf_lr.envs.judge",
    "split_episodes": "idbf_lr.splits",
    "FrameCachedDataset": "idbf_lr.data.frame_cache",
    "make_demonstrator": "idbf_lr.data.demonstrators",
    "safe_observations": "idbf_lr.data.demonstrators",
    "recipe": "idbf_lr.recipes",
    "run_rollouts": "idbf_lr.eval.rollout",
    "barrier_report": "idbf_lr.eval.barrier",
    "load_episodes": "idbf_lr.eval.barrier",
    "roc_auc": "idbf_lr.eval.barrier",
    "evaluate_world_model": "idbf_lr.eval.model_report",
    "evaluate_bc_density": "idbf_lr.eval.model_report",
    "calibrate_margin": "idbf_lr.eval.margin",
}

__all__ = [*_EXPORTS, "__version__"]


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        value = getattr(importlib.import_module(_EXPORTS[name]), name)
        globals()[name] = value
        return value
    if name in _MOVED:
        warnings.warn(
            f"idbf_lr.{name} is no longer part of the top-level API: import it from {_MOVED[name]}",
            DeprecationWarning,
            stacklevel=2,
        )
        return getattr(importlib.import_module(_MOVED[name]), name)
    raise AttributeError(f"module 'idbf_lr' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(__all__)
