"""Safety filters: the iDBF-QP projection, the LeRobot policy wrapper and the paper's sampling baselines.

Data flow: the ``filter`` stage of env -> dataset -> trainer -> checkpoint -> filter -> env. Filters
evaluate trained models through small protocols (``LatentBarrierModel``, callables for the baselines)
and never reach back into training, datasets or envs.

Modules, one idea each: ``qp`` (the projection), ``latent`` (the recursive latent state), ``barrier_filter``
(iDBF-QP filter), ``traced_step`` (its networks as one TorchScript graph), ``baselines`` (sampling filters),
``{configuration,modeling,processor}_safety_filtered`` (the LeRobot policy type ``safety_filtered`` that
wraps any policy), ``diagnostics``, ``fallback``. The maths
they enforce (gamma, Lie derivatives, the model protocols) lives in ``idbf_lr.certificate``.
``SafetyFilteredPolicy`` is not re-exported here: import it from ``idbf_lr.filters.modeling_safety_filtered``
(it imports LeRobot, which takes seconds; the rest of the package needs only numpy, torch and piqp).
"""

from idbf_lr.filters.barrier_filter import IDBFQPFilter
from idbf_lr.filters.baselines import (
    BCDensityFilter,
    EnsembleVarianceFilter,
    SamplingConfig,
    closest_admissible,
)
from idbf_lr.filters.diagnostics import FilterDiagnostics, FilterStatus
from idbf_lr.filters.fallback import FallbackConfig
from idbf_lr.filters.latent import FiniteMemoryTracker, LatentTracker
from idbf_lr.filters.qp import BarrierQP, QPConfig, QPResult, project_halfspace_box

__all__ = [
    "BCDensityFilter",
    "BarrierQP",
    "EnsembleVarianceFilter",
    "FallbackConfig",
    "FilterDiagnostics",
    "FilterStatus",
    "FiniteMemoryTracker",
    "IDBFQPFilter",
    "LatentTracker",
    "QPConfig",
    "QPResult",
    "SamplingConfig",
    "closest_admissible",
    "project_halfspace_box",
]
