"""The paper's L_iDBF: three hinge terms on B over safe data, contrastive samples and the ascent condition.

L_iDBF = w_safe mean[eps_safe - B(x_safe)]+ + w_unsafe mean[eps_unsafe + B(x_unsafe)]+
       + w_ascent mean[eps_ascent - (dB/dx (f + g u_safe) + gamma(B(x_safe)))]+

``gamma`` is the ``ClassK`` the filter enforces at run time (without its margin), so training and
filter share one barrier condition.
"""

from __future__ import annotations

from torch import Tensor

from idbf_lr.certificate.lie import ClassK


def hinge(x: Tensor) -> Tensor:
    """[x]+ = max(0, x), elementwise."""
    return x.clamp(min=0.0)


def idbf_loss_terms(
    b_safe: Tensor,
    b_unsafe: Tensor,
    barrier_derivative: Tensor,
    eps_safe: float,
    eps_unsafe: float,
    eps_ascent: float,
    gamma: ClassK,
) -> dict[str, Tensor]:
    """The three unweighted hinge terms of L_iDBF (each a mean over its samples).

    Args:
        b_safe: (N_safe,) B(x_safe).
        b_unsafe: (N_unsafe,) B(x_unsafe); empty gives a zero term.
        barrier_derivative: (N_safe,) dB/dt = dB/dx (f(x_safe) + g(x_safe) u_safe), 1/s.
        gamma: the class-K function of the ascent condition.
    """
    unsafe = hinge(eps_unsafe + b_unsafe).mean() if b_unsafe.numel() else b_safe.new_zeros(())
    return {
        "safe": hinge(eps_safe - b_safe).mean(),
        "unsafe": unsafe,
        "ascent": hinge(eps_ascent - (barrier_derivative + gamma(b_safe))).mean(),
    }
