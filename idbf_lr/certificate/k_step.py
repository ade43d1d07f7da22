"""The discrete-time barrier condition on the world model's k-step prediction, linearised in u.

The paper's condition is continuous-time: ``dB/dx (f + g u) >= -gamma(B)``, one instant ahead. For a system
with lags (the car's speed and steering follow their commands with time constants of several steps) an
action changes B only some steps later, so the instantaneous condition barely sees it. The k-step form asks
the world model where holding ``u`` for ``k`` steps of ``dt`` leads::

    B(x_{t+k}(u)) - b0 >= (1 - alpha dt)^k (B(x_t) - b0)

(the discrete analogue of ``dB/dt >= -alpha (B - b0)``), linearised at ``u_ref`` so that the filter stays one
QP with one constraint ``a^T u >= b``::

    B_k(u) ~ B_k(u_ref) + J (u - u_ref),   J = dB(x_{t+k}(u)) / du at u_ref      (N, m)
    a = J,   b = (1 - alpha dt)^k (B(x_t) - b0) + b0 - B_k(u_ref) + J u_ref

Shapes: x (N, d), u_ref (N, m); returns a (N, m), b (N,), B(x_t) (N,), all detached.
"""

from __future__ import annotations

import torch

from idbf_lr.certificate.class_k import ClassK


def k_step_constraint(
    model, x: torch.Tensor, u_ref: torch.Tensor, steps: int, dt: float, class_k: ClassK
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``a (N, m)``, ``b (N,)`` of the linearised k-step condition and ``B(x_t) (N,)`` (see the module doc).

    ``model`` needs ``barrier(x)`` and ``predict(x0 (N, d), u_seq (N, T, m)) -> (N, T + 1, d)``; ``dt`` is
    its step in seconds. Works under ``torch.inference_mode`` (the gradient is taken in a local graph).
    """
    if steps < 1:
        raise ValueError(f"the k-step constraint needs steps >= 1, got {steps}")
    decay = 1.0 - class_k.alpha * dt
    if not 0.0 <= decay < 1.0:
        raise ValueError(
            f"alpha * dt must lie in (0, 1] for the discrete condition, got {class_k.alpha * dt}"
        )
    with torch.inference_mode(False), torch.enable_grad():
        x0 = x.detach().clone()
        u = u_ref.detach().clone().to(x0.dtype).requires_grad_(True)
        predicted = model.predict(x0, u.unsqueeze(1).expand(-1, steps, -1))[:, -1]
        barrier_k = model.barrier(predicted).reshape(-1)
        (jacobian,) = torch.autograd.grad(barrier_k.sum(), u)
        barrier_now = model.barrier(x0).reshape(-1)
    b0 = class_k.b0
    rhs = decay**steps * (barrier_now - b0) + b0 - barrier_k + (jacobian * u).sum(-1)
    return jacobian.detach(), rhs.detach(), barrier_now.detach()
