"""The discrete-time k-step barrier condition: exact for a linear model, and a filter option that works."""

from __future__ import annotations

import pytest
import torch

from idbf_lr.certificate.class_k import ClassK
from idbf_lr.certificate.k_step import k_step_constraint


class LinearWorld(torch.nn.Module):
    """x' = u (d = m = 2) with B(x) = 1 - x_0: predict is exact, B is linear, so the linearisation is exact."""

    latent_dim = action_dim = 2
    dt = 0.05

    def predict(self, x0, u_seq, per_head=False):
        steps = torch.cumsum(u_seq, dim=1) * self.dt
        return torch.cat([x0[:, None], x0[:, None] + steps], dim=1)

    def barrier(self, x):
        return 1.0 - x[:, 0]


def test_the_k_step_row_is_the_exact_condition_for_a_linear_world():
    model, k, gamma = LinearWorld(), 10, ClassK(alpha=5.0, b0=0.1)
    x = torch.tensor([[0.2, 0.0], [0.8, -0.3]])
    u_ref = torch.tensor([[1.0, 0.0], [0.5, 0.5]])
    a, b, barrier = k_step_constraint(model, x, u_ref, k, model.dt, gamma)
    torch.testing.assert_close(a, torch.tensor([[-k * model.dt, 0.0]] * 2))  # dB_k/du = -k dt e_0
    for u in (u_ref, torch.zeros(2, 2), torch.tensor([[-1.0, 1.0], [1.0, -1.0]])):
        b_k = model.barrier(model.predict(x, u[:, None].expand(-1, k, -1))[:, -1])
        target = (1 - gamma.alpha * model.dt) ** k * (barrier - gamma.b0) + gamma.b0
        torch.testing.assert_close((a * u).sum(-1) - b, b_k - target)  # a^T u >= b  <=>  condition holds


def test_bad_settings_are_named():
    with pytest.raises(ValueError, match="steps >= 1"):
        k_step_constraint(LinearWorld(), torch.zeros(1, 2), torch.zeros(1, 2), 0, 0.05, ClassK(5.0))
    with pytest.raises(ValueError, match="alpha \\* dt"):
        k_step_constraint(LinearWorld(), torch.zeros(1, 2), torch.zeros(1, 2), 3, 0.5, ClassK(5.0))


def test_the_shipped_driving_filter_runs_with_the_k_step_constraint():
    from idbf_lr.filters.barrier_filter import IDBFQPFilter
    from idbf_lr.filters.diagnostics import FilterStatus
    from idbf_lr.policies.loading import load_policy
    from tests.test_golden_outputs import REPO, observations, states_by_step

    idbf = load_policy(REPO / "policies" / "driving" / "idbf", "idbf").policy
    k_step = IDBFQPFilter(idbf, [-1, -1], [1, 1], constraint="k_step", horizon_steps=5)
    assert k_step.traced_step is None  # eager: the gradient goes through the world model's rollout
    images, states = observations("driving"), states_by_step("driving")
    for t in range(3):
        u, diagnostics = k_step.filter(
            {"observation.image": images[t], "observation.state": states[t]},
            torch.tensor([[0.4, 0.0]] * len(images[t])),
        )
        assert u.shape == (len(images[t]), 2) and torch.isfinite(u).all()
        assert set(diagnostics.status.tolist()) <= {int(s) for s in FilterStatus}
    with pytest.raises(ValueError, match="constraint must be one of"):
        IDBFQPFilter(idbf, [-1, -1], [1, 1], constraint="future")
