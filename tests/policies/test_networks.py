"""The closed-form input gradient of a scalar MLP (the filter's fast dB/dx) against autograd."""

from __future__ import annotations

import pytest
import torch

from idbf_lr.policies.networks import ACTIVATIONS, mlp, scalar_mlp_value_and_gradient


@pytest.mark.parametrize("activation", sorted(ACTIVATIONS))
@pytest.mark.parametrize("hidden_dims", [(), (16,), (32, 16, 8)])
def test_closed_form_gradient_matches_autograd(activation, hidden_dims):
    torch.manual_seed(0)
    net = mlp(5, hidden_dims, 1, activation).double()
    x = torch.randn(64, 5, dtype=torch.float64, requires_grad=True)
    value = net(x).squeeze(-1)
    (expected,) = torch.autograd.grad(value.sum(), x)
    closed_value, closed_grad = scalar_mlp_value_and_gradient(net, x.detach())
    torch.testing.assert_close(closed_value, value.detach())
    torch.testing.assert_close(closed_grad, expected)


def test_vector_output_mlp_is_refused():
    with pytest.raises(ValueError, match="Linear\\(..., 1\\)"):
        scalar_mlp_value_and_gradient(mlp(3, (4,), 2), torch.zeros(1, 3))
