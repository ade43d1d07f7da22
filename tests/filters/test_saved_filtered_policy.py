"""A filtered policy saves as one checkpoint (config + base policy + barrier) and loads back the same."""

from __future__ import annotations

import json

import pytest
import torch
from lerobot.configs.policies import PreTrainedConfig

from idbf_lr import ReferenceConfig, ReferencePolicy, SafetyFilteredConfig, SafetyFilteredPolicy, load_policy
from idbf_lr.eval.evaluate import env_filter_config
from tests.test_golden_outputs import GOLDEN, REPO, observations


def filtered(config: SafetyFilteredConfig | None = None) -> SafetyFilteredPolicy:
    idbf = load_policy(REPO / "policies" / "nav" / "idbf", "idbf").policy
    base = ReferencePolicy(ReferenceConfig(task="nav", device="cpu"))
    return SafetyFilteredPolicy.from_barrier_model(base, idbf, config or env_filter_config("nav", b0=0.1))


def batch(t: int) -> dict[str, torch.Tensor]:
    states = torch.from_numpy(GOLDEN["nav_states"][:2, t])
    return {
        "observation.image": observations("nav")[t],
        "observation.state": states,
        "observation.environment_state": torch.tensor([[9.0, 9.0], [1.0, 1.0]]),
    }


def test_save_and_load_round_trip(tmp_path):
    policy = filtered()
    policy.save_pretrained(tmp_path)
    saved = json.loads((tmp_path / "config.json").read_text())
    assert saved["type"] == "safety_filtered" and saved["b0"] == 0.1
    assert saved["base_policy_path"] == "base_policy" and saved["barrier_model_path"] == "barrier"
    assert (tmp_path / "barrier" / "model.safetensors").is_file()
    assert isinstance(PreTrainedConfig.from_pretrained(tmp_path), SafetyFilteredConfig)
    loaded = SafetyFilteredPolicy.from_pretrained(tmp_path)
    assert loaded.config.fallback == policy.config.fallback and loaded.config.ood == policy.config.ood
    for t in range(5):
        torch.testing.assert_close(loaded.select_action(batch(t)), policy.select_action(batch(t)))
        assert torch.equal(loaded.last_diagnostics.status, policy.last_diagnostics.status)


def test_what_cannot_be_saved_or_loaded_says_so(tmp_path):
    idbf = load_policy(REPO / "policies" / "nav" / "idbf", "idbf").policy
    plain = SafetyFilteredPolicy.from_barrier_model(
        lambda b: torch.zeros(1, 2), idbf, SafetyFilteredConfig(action_low=[-1, -1], action_high=[1, 1])
    )
    with pytest.raises(ValueError, match="plain callable"):
        plain.save_pretrained(tmp_path / "plain")
    SafetyFilteredConfig(action_low=[-1, -1], action_high=[1, 1]).save_pretrained(tmp_path)
    with pytest.raises(ValueError, match="save it with save_pretrained"):
        SafetyFilteredPolicy.from_pretrained(tmp_path)
