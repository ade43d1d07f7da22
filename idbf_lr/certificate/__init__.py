"""The barrier certificate's maths, on the ground floor: every stage that needs it imports it from here.

Modules, one idea each: ``lie`` (gamma and the margin b0, Lie derivatives, dB/dt and the QP constraint),
``protocol`` (what a filter needs of a trained model), ``dynamics`` (control-affine velocity and its
ensemble spread). Imports only numpy and torch.
"""

from idbf_lr.certificate.dynamics import control_affine_velocity, ensemble_velocity
from idbf_lr.certificate.lie import (
    ClassK,
    barrier_and_gradient,
    barrier_derivative,
    evaluate_lie_derivatives,
    lie_derivatives,
    qp_constraint,
)
from idbf_lr.certificate.protocol import LatentBarrierModel, LatentEncoder

__all__ = [
    "ClassK",
    "LatentBarrierModel",
    "LatentEncoder",
    "barrier_and_gradient",
    "barrier_derivative",
    "control_affine_velocity",
    "ensemble_velocity",
    "evaluate_lie_derivatives",
    "lie_derivatives",
    "qp_constraint",
]
