"""A tiny, untrained iDBF checkpoint: enough to drive the filter, rollouts, plots and Rerun code paths."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="session")
def tiny_idbf_checkpoint(tmp_path_factory):
    import torch

    from idbf_lr.policies.idbf.modeling_idbf import IDBFPolicy
    from tests.tiny_models import tiny_idbf_config

    torch.manual_seed(0)
    config = tiny_idbf_config()
    path = tmp_path_factory.mktemp("ckpt") / "idbf"
    IDBFPolicy(config).save_pretrained(path)
    return path
