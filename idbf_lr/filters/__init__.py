"""Safety filters: the iDBF-QP filter, the LeRobot policy wrapper and the paper's sampling baselines.

Data flow: the ``filter`` stage of env -> dataset -> trainer -> checkpoint -> filter -> env. Filters
evaluate trained models through small protocols (``LatentBarrierModel``, callables for the baselines)
and never reach back into training, datasets or envs.

Modules, one idea each: ``barrier_filter`` (the iDBF-QP filter: one step top to bottom, its builder,
its networks as one traced graph), ``latent`` (the recursive latent state), ``qp`` (the projection),
``outcome`` (each step's status, the fallback and the diagnostics), ``baselines`` (sampling filters),
``{configuration,modeling,processor}_safety_filtered`` (the LeRobot policy type ``safety_filtered`` that
wraps any policy). The maths they enforce (gamma, Lie derivatives, the model protocols) lives in
``idbf_lr.certificate``. ``SafetyFilteredPolicy`` is not re-exported here: import it from
``idbf_lr.filters.modeling_safety_filtered`` (it imports LeRobot, which takes seconds; the rest of the
package needs only numpy, torch and piqp).
"""

from idbf_lr.filters.barrier_filter import IDBFQPFilter, TracedFilterStep, make_idbf_filter
from idbf_lr.filters.baselines import (
    BCDensityFilter,
    EnsembleVarianceFilter,
    SamplingConfig,
    closest_admissible,
)
from idbf_lr.filters.latent import LatentTracker
from idbf_lr.filters.outcome import (
    FallbackConfig,
    FilterDiagnostics,
    FilterStatus,
    OutOfDistributionConfig,
    QPSolver,
)
from idbf_lr.filters.qp import BarrierQP, QPConfig, QPResult, project_halfspace_box

__all__ = [
    "BCDensityFilter",
    "BarrierQP",
    "EnsembleVarianceFilter",
    "FallbackConfig",
    "FilterDiagnostics",
    "FilterStatus",
    "IDBFQPFilter",
    "LatentTracker",
    "OutOfDistributionConfig",
    "QPConfig",
    "QPResult",
    "QPSolver",
    "SamplingConfig",
    "TracedFilterStep",
    "closest_admissible",
    "make_idbf_filter",
    "project_halfspace_box",
]
