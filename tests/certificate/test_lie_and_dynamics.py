"""The barrier maths every stage shares: Lie derivatives, the QP constraint, the ensemble spread."""

from __future__ import annotations

import numpy as np
import torch

from idbf_lr.certificate import (
    ClassK,
    barrier_derivative,
    control_affine_velocity,
    ensemble_velocity,
    evaluate_lie_derivatives,
    lie_derivatives,
    qp_constraint,
)
from tests.filters.analytic_models import DiscBarrierModel


def test_lie_derivatives_and_constraint_match_the_analytic_disc():
    # B = 1 - ||x||^2, f = 0, g = I: dB/dx = -2x, L_f B = 0, L_g B = -2x.
    x = torch.tensor([[0.5, 0.0], [0.3, -0.4]])
    barrier, lie_f, lie_g = evaluate_lie_derivatives(DiscBarrierModel(), x)
    torch.testing.assert_close(barrier, 1 - (x**2).sum(-1))
    torch.testing.assert_close(lie_f, torch.zeros(2))
    torch.testing.assert_close(lie_g, -2 * x)
    a, b = qp_constraint(barrier, lie_f, lie_g, ClassK(alpha=2.0, b0=0.1))
    torch.testing.assert_close(a, -2 * x)
    torch.testing.assert_close(b, -2.0 * (1 - (x**2).sum(-1) - 0.1))


def test_qp_constraint_and_barrier_derivative_take_numpy_arrays():
    barrier, lie_f, lie_g = np.array([0.2]), np.array([0.5]), np.array([[1.0, -2.0]])
    a, b = qp_constraint(barrier, lie_f, lie_g, ClassK(alpha=3.0))
    np.testing.assert_allclose(b, [-(0.5 + 0.6)])
    np.testing.assert_allclose(barrier_derivative(lie_f, a, np.array([[1.0, 1.0]])), [0.5 - 1.0])


def test_barrier_derivative_equals_the_gradient_dotted_with_the_velocity():
    generator = torch.Generator().manual_seed(0)
    grad, f = torch.randn(5, 3, generator=generator), torch.randn(5, 3, generator=generator)
    g, u = torch.randn(5, 3, 2, generator=generator), torch.randn(5, 2, generator=generator)
    lie_f, lie_g = lie_derivatives(grad, f, g)
    expected = (grad * control_affine_velocity(f, g, u)).sum(-1)
    torch.testing.assert_close(barrier_derivative(lie_f, lie_g, u), expected)


def test_ensemble_velocity_mean_and_population_variance_over_heads():
    f = torch.tensor([[[0.0, 0.0], [2.0, 0.0]]])  # (B=1, K=2, d=2)
    g = torch.eye(2).expand(1, 2, 2, 2)
    candidates = torch.tensor([[[0.0, 0.0], [1.0, 1.0]]])  # (B=1, N=2, m=2)
    mean, var = ensemble_velocity(f, g, candidates)
    # heads differ only in f[0]: variance of (0, 2) is 1 in dim 0, 0 in dim 1 -> total 1 for every u.
    torch.testing.assert_close(var, torch.full((1, 2), 1.0))
    torch.testing.assert_close(mean, torch.tensor([[[1.0, 0.0], [2.0, 1.0]]]))
    g2 = torch.stack([torch.eye(2), 3 * torch.eye(2)]).unsqueeze(0)  # g_1 = I, g_2 = 3 I
    _, var = ensemble_velocity(torch.zeros(1, 2, 2), g2, candidates)
    torch.testing.assert_close(var, torch.tensor([[0.0, 2.0]]))  # (u - 3u)^2 / 4 = u^2 per dim
