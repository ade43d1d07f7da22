"""idbf-lr: In-Distribution Barrier Functions as a LeRobot-compatible safety-filter toolkit.

The public API, importable from the top level (loaded on first use, so ``import idbf_lr`` stays cheap)::

    from idbf_lr import SafetyFilteredPolicy, SafetyFilteredConfig, IDBFPolicy, load_policy

Everything not listed in ``__all__`` may move between releases.
"""

from __future__ import annotations

import importlib
from typing import Any

__version__ = "0.2.0"

_EXPORTS: dict[str, str] = {
    # filtering a policy
    "SafetyFilteredPolicy": "idbf_lr.filters.modeling_safety_filtered",
    "SafetyFilteredConfig": "idbf_lr.filters.configuration_safety_filtered",
    "identity_processors": "idbf_lr.filters.processor_safety_filtered",
    "IDBFSafetyFilterStep": "idbf_lr.filters.processor_safety_filtered",
    "with_safety_filter": "idbf_lr.filters.processor_safety_filtered",
    "wrap_policy": "idbf_lr.wrap",
    "IDBFQPFilter": "idbf_lr.filters.barrier_filter",
    "TracedFilterStep": "idbf_lr.filters.barrier_filter",
    "StepGraph": "idbf_lr.filters.barrier_filter",
    "BCDensityFilter": "idbf_lr.filters.baselines",
    "EnsembleVarianceFilter": "idbf_lr.filters.baselines",
    "SamplingConfig": "idbf_lr.filters.baselines",
    "BarrierQP": "idbf_lr.filters.qp",
    "QPConfig": "idbf_lr.filters.qp",
    "FallbackConfig": "idbf_lr.filters.outcome",
    "OutOfDistributionConfig": "idbf_lr.filters.outcome",
    "FilterDiagnostics": "idbf_lr.filters.outcome",
    "FilterStatus": "idbf_lr.filters.outcome",
    # the barrier maths
    "ClassK": "idbf_lr.certificate.lie",
    "LatentBarrierModel": "idbf_lr.certificate.protocol",
    "LatentEncoder": "idbf_lr.certificate.protocol",
    "evaluate_lie_derivatives": "idbf_lr.certificate.lie",
    "barrier_derivative": "idbf_lr.certificate.lie",
    "qp_constraint": "idbf_lr.certificate.lie",
    # the LeRobot policy plugins and their loader
    "IDBFPolicy": "idbf_lr.policies.idbf.modeling_idbf",
    "IDBFConfig": "idbf_lr.policies.idbf.configuration_idbf",
    "LatentWorldModelPolicy": "idbf_lr.policies.latent_world_model.modeling_latent_world_model",
    "LatentWorldModelConfig": "idbf_lr.policies.latent_world_model.configuration_latent_world_model",
    "BCDensityPolicy": "idbf_lr.policies.bc_density.modeling_bc_density",
    "BCDensityConfig": "idbf_lr.policies.bc_density.configuration_bc_density",
    "ReferencePolicy": "idbf_lr.policies.reference.modeling_reference",
    "ReferenceConfig": "idbf_lr.policies.reference.configuration_reference",
    "load_policy": "idbf_lr.policies.loading",
    "LoadedPolicy": "idbf_lr.policies.loading",
    # envs, data and recipes
    "get_env_spec": "idbf_lr.envs.spec",
    "make_sim_env": "idbf_lr.envs.spec",
    "get_judge": "idbf_lr.envs.judge",
    "images_to_tensor": "idbf_lr.envs.spec",
    "split_episodes": "idbf_lr.splits",
    "FrameCachedDataset": "idbf_lr.data.frame_cache",
    "make_demonstrator": "idbf_lr.data.demonstrators",
    "safe_observations": "idbf_lr.data.demonstrators",
    "recipe": "idbf_lr.recipes",
    # evaluation
    "EvaluationConfig": "idbf_lr.eval.evaluate",
    "evaluate": "idbf_lr.eval.evaluate",
    "run_rollouts": "idbf_lr.eval.rollout",
    "barrier_report": "idbf_lr.eval.barrier",
    "load_episodes": "idbf_lr.eval.barrier",
    "roc_auc": "idbf_lr.eval.barrier",
    "evaluate_world_model": "idbf_lr.eval.model_report",
    "evaluate_bc_density": "idbf_lr.eval.model_report",
    # trusting a checkpoint without a simulator
    "TrustReport": "idbf_lr.eval.trust",
    "trust_report": "idbf_lr.eval.trust",
    "calibrate_margin": "idbf_lr.eval.margin",
    "make_idbf_filter": "idbf_lr.filters.barrier_filter",
    "LatentTracker": "idbf_lr.filters.latent",
}

__all__ = sorted([*_EXPORTS, "__version__"])


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        value = getattr(importlib.import_module(_EXPORTS[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'idbf_lr' has no attribute {name!r}")


def __dir__() -> list[str]:
    return __all__
