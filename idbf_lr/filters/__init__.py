"""Safety filters: the iDBF-QP projection, the LeRobot policy wrapper and the paper's sampling baselines.

Data flow: the ``filter`` stage of env -> dataset -> trainer -> checkpoint -> filter -> env. Filters
evaluate trained models through small protocols (``LatentBarrierModel``, callables for the baselines)
and never reach back into training, datasets or envs.

Modules, one idea each: ``class_k`` (gamma), ``qp`` (the projection), ``latent`` (model protocol and
recursive latent), ``barrier_filter`` (iDBF-QP filter), ``traced_step`` (its networks as one TorchScript
graph), ``baselines`` (sampling filters),
``safety_filtered_policy`` (LeRobot ``PreTrainedPolicy`` wrapper), ``diagnostics``, ``fallback``, ``bench``.
``SafetyFilteredPolicy`` is not re-exported here: import it from ``idbf_lr.filters.safety_filtered_policy``
(it imports LeRobot, which takes seconds; the rest of the package needs only numpy, torch and piqp).
"""

from idbf_lr.filters.barrier_filter import BarrierConstraint, IDBFQPFilter, barrier_constraint
from idbf_lr.filters.baselines import (
    BCDensityFilter,
    EnsembleVarianceFilter,
    SamplingConfig,
    closest_admissible,
    ensemble_dynamics_variance,
)
from idbf_lr.filters.class_k import ClassK
from idbf_lr.filters.diagnostics import FilterDiagnostics, FilterStatus
from idbf_lr.filters.fallback import FallbackConfig
from idbf_lr.filters.latent import LatentBarrierModel, LatentEncoder, LatentTracker
from idbf_lr.filters.qp import BarrierQP, QPConfig, QPResult, project_halfspace_box

__all__ = [
    "BCDensityFilter",
    "BarrierConstraint",
    "BarrierQP",
    "ClassK",
    "EnsembleVarianceFilter",
    "FallbackConfig",
    "FilterDiagnostics",
    "FilterStatus",
    "IDBFQPFilter",
    "LatentBarrierModel",
    "LatentEncoder",
    "LatentTracker",
    "QPConfig",
    "QPResult",
    "SamplingConfig",
    "barrier_constraint",
    "closest_admissible",
    "ensemble_dynamics_variance",
    "project_halfspace_box",
]
