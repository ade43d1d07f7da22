"""The shared class-K function and the QP benchmark."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from idbf_lr.bench.qp import benchmark_qp
from idbf_lr.certificate.lie import ClassK


def test_class_k_is_linear_with_margin_for_tensors_and_arrays():
    gamma = ClassK(alpha=5.0, b0=0.05)
    torch.testing.assert_close(gamma(torch.tensor([0.05, 0.25])), torch.tensor([0.0, 1.0]))
    np.testing.assert_allclose(gamma(np.array([-0.95])), [-5.0])
    assert ClassK()(0.3) == pytest.approx(0.3)  # the paper: gamma(B) = B


@pytest.mark.parametrize("alpha", [0.0, -1.0, float("nan"), float("inf")])
def test_class_k_rejects_non_positive_or_non_finite_alpha(alpha):
    with pytest.raises(ValueError, match="alpha"):
        ClassK(alpha=alpha)


def test_benchmark_reports_latencies_and_agreement():
    result = benchmark_qp(n_instances=200)
    assert result.max_abs_diff < 1e-6
    assert 0 < result.piqp_p50_us <= result.piqp_p99_us
    assert result.closed_form_batched_us > 0
    assert "piqp_p50_us" in result.format()
