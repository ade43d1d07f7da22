"""Fixtures of tests/filters: the analytic disc model (see analytic_models.py)."""

from __future__ import annotations

import pytest
from analytic_models import DiscBarrierModel


@pytest.fixture
def disc_model() -> DiscBarrierModel:
    return DiscBarrierModel()
