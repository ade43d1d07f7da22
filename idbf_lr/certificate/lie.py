"""The barrier condition: gamma, the Lie derivatives and the QP row they give; the one home of this maths.

For ``dx/dt = f(x) + g(x) u`` and a barrier ``B``::

    L_f B = dB/dx f(x)            (B,)
    L_g B = dB/dx g(x)            (B, m)
    dB/dt = L_f B + L_g B u
    condition:  L_f B + L_g B u + gamma(B) >= 0   <=>   a^T u >= b,  a = L_g B,  b = -(L_f B + gamma(B))

``gamma(B) = alpha (B - b0)`` (``ClassK``) is one value shared by training and filter: the iDBF trainer uses
it with ``b0 = 0`` in its ascent term ``dB/dx (f + g u) + gamma(B) >= eps_ascent``, the checkpoint carries
``alpha``, and the filter builds its ``ClassK`` from it. The margin has one name, ``b0``: it keeps
``B >= b0``; a checkpoint recommends one as its config's ``filter_margin``.

Training's ascent term, the eager filter, the traced filter graph and the diagnostics all call these
functions, so the condition that is trained is the condition that is enforced. Imports only numpy and torch.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TypeVar

import numpy as np
import torch

from idbf_lr.certificate.protocol import LatentBarrierModel

ArrayT = TypeVar("ArrayT", torch.Tensor, np.ndarray)
ScalarOrArrayT = TypeVar("ScalarOrArrayT", torch.Tensor, np.ndarray, float)


@dataclass(frozen=True)
class ClassK:
    """Linear extended class-K function with an optional margin: ``gamma(B) = alpha * (B - b0)``.

    Attributes:
        alpha: slope, 1/s (the barrier condition reads ``dB/dt >= -alpha (B - b0)``); > 0.
        b0: margin in units of B. The constraint then keeps ``B >= b0`` rather than ``B >= 0``
            (``b0 = 0`` is the paper). Training keeps 0.
    """

    alpha: float = 1.0
    b0: float = 0.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.alpha) and self.alpha > 0.0):
            raise ValueError(f"ClassK.alpha must be a finite positive number, got {self.alpha!r}")
        if not math.isfinite(self.b0):
            raise ValueError(f"ClassK.b0 must be finite, got {self.b0!r}")

    def __call__(self, barrier: ScalarOrArrayT) -> ScalarOrArrayT:
        """``gamma(B)`` elementwise, same type and shape as ``barrier``."""
        return self.alpha * (barrier - self.b0)


def lie_derivatives(
    grad: torch.Tensor, f: torch.Tensor, g: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """``L_f B (N,)`` and ``L_g B (N, m)`` from ``dB/dx (N, d)``, ``f (N, d)`` and ``g (N, d, m)``."""
    lie_f = (grad * f).sum(dim=-1)
    lie_g = torch.bmm(grad.unsqueeze(1), g).squeeze(1)  # (N, 1, d) @ (N, d, m)
    return lie_f, lie_g


def barrier_derivative(lie_f: ArrayT, lie_g: ArrayT, u: ArrayT) -> ArrayT:
    """``dB/dt = L_f B + L_g B u`` (N,) for actions ``u (N, m)``; tensors or NumPy arrays."""
    return lie_f + (lie_g * u).sum(-1)


def qp_constraint(barrier: ArrayT, lie_f: ArrayT, lie_g: ArrayT, class_k: ClassK) -> tuple[ArrayT, ArrayT]:
    """The row ``a (N, m)`` and offset ``b (N,)`` of ``a^T u >= b``, the barrier condition in ``u``."""
    return lie_g, -(lie_f + class_k(barrier))


def barrier_and_gradient(model: LatentBarrierModel, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``B (N,)`` and ``dB/dx (N, d)`` at ``x (N, d)``, detached; works under ``torch.inference_mode``.

    The model's closed form ``barrier_with_gradient`` where it has one, else autograd.
    """
    closed_form = getattr(model, "barrier_with_gradient", None)
    if closed_form is not None:
        with torch.no_grad():
            barrier, grad = closed_form(x.detach())
        return barrier.detach(), grad.detach()
    with torch.inference_mode(False), torch.enable_grad():
        x = x.detach().clone().requires_grad_(True)
        barrier = model.barrier(x)
        grad = None
        if barrier.requires_grad:
            (grad,) = torch.autograd.grad(barrier.sum(), x, allow_unused=True)
        if grad is None:  # B does not depend on x
            grad = torch.zeros_like(x)
    return barrier.detach(), grad


def evaluate_lie_derivatives(
    model: LatentBarrierModel, x: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``B (N,)``, ``L_f B (N,)`` and ``L_g B (N, m)`` of ``model`` at ``x (N, d)``, detached.

    Raises a one-line ``ValueError`` when the model's barrier or dynamics return the wrong shapes.
    """
    barrier, grad = barrier_and_gradient(model, x)
    with torch.no_grad():
        f, g = model.dynamics(x.detach())
    n, d = grad.shape
    if barrier.shape not in ((n,), (n, 1)):
        raise ValueError(f"barrier returned shape {tuple(barrier.shape)}, expected ({n},)")
    m = model.action_dim
    if f.shape != (n, d) or g.shape != (n, d, m):
        raise ValueError(
            f"dynamics returned f {tuple(f.shape)}, g {tuple(g.shape)}; expected ({n}, {d}) and ({n}, {d}, {m})"
        )
    lie_f, lie_g = lie_derivatives(grad, f, g)
    return barrier.reshape(n), lie_f, lie_g
