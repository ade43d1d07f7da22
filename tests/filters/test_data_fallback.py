"""The "data" fallback: off the data the filter applies the demonstrations' action at the nearest data latent."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from idbf_lr import FallbackConfig, FilterStatus
from idbf_lr.filters.barrier_filter import IDBFQPFilter
from idbf_lr.filters.outcome import fallback_action
from idbf_lr.policies.idbf.demonstration_bank import DemonstrationBank
from tests.filters.analytic_models import DiscBarrierModel, position_image

# Two demonstrated states on the disc's edge, each with the action that led back in.
BANK = DemonstrationBank(
    latents=np.array([[0.9, 0.0], [0.0, -0.9]]),
    actions=np.array([[-0.8, 0.1], [0.2, 0.7]]),
    scale=np.array([1.0, 1.0]),
)


class DiscWithBank(DiscBarrierModel):
    def demonstration_bank(self) -> DemonstrationBank | None:
        return BANK


def test_the_nearest_latent_is_found_in_the_banks_metric():
    rng = np.random.default_rng(0)
    latents, scale = rng.normal(size=(50, 3)), np.array([0.1, 1.0, 10.0])
    bank = DemonstrationBank(latents, rng.normal(size=(50, 2)), scale)
    query = rng.normal(size=(20, 3))
    brute = np.argmin(np.linalg.norm((query[:, None] - latents[None]) / scale, axis=2), axis=1)
    np.testing.assert_array_equal(bank.nearest(query), brute)
    # the metric matters: along a short coordinate a small step is far
    assert (bank.nearest(query) != np.argmin(np.linalg.norm(query[:, None] - latents[None], axis=2), 1)).any()
    query[3, 1] = np.nan
    actions = bank.actions_at(query)
    assert (
        bank.nearest(query)[3] == -1
        and np.isnan(actions[3]).all()
        and np.isfinite(np.delete(actions, 3, 0)).all()
    )


def test_the_data_fallback_can_average_the_actions_of_the_nearest_demonstrations():
    rng = np.random.default_rng(2)
    latents, actions = rng.normal(size=(40, 3)), rng.normal(size=(40, 2))
    bank = DemonstrationBank(latents, actions, np.ones(3))
    query = rng.normal(size=(6, 3))
    order = np.argsort(np.linalg.norm(query[:, None] - latents[None], axis=2), axis=1)
    assert FallbackConfig(mode="data").neighbours == 1
    np.testing.assert_allclose(bank.actions_at(query, 10), actions[order[:, :10]].mean(axis=1))
    np.testing.assert_allclose(bank.actions_at(query, 1), actions[order[:, 0]])
    np.testing.assert_allclose(bank.actions_at(query, 100), np.broadcast_to(actions.mean(0), (6, 2)))  # all K
    with pytest.raises(ValueError, match="neighbours must be an integer >= 1"):
        FallbackConfig(mode="data", neighbours=0)


@pytest.mark.parametrize(
    ("latents", "actions", "scale", "message"),
    [
        (np.zeros((0, 2)), np.zeros((0, 2)), np.ones(2), "K >= 1"),
        (np.zeros((3, 2)), np.zeros((2, 2)), np.ones(2), "actions must be"),
        (np.zeros((3, 2)), np.zeros((3, 2)), np.zeros(2), "scale must be"),
        (np.full((3, 2), np.nan), np.zeros((3, 2)), np.ones(2), "non-finite"),
    ],
)
def test_a_malformed_bank_is_one_line_error(latents, actions, scale, message):
    with pytest.raises(ValueError, match=message):
        DemonstrationBank(latents, actions, scale)


@pytest.mark.parametrize("n_envs", [1, 2])
def test_off_the_data_the_filter_applies_the_demonstrated_action_nearest_to_its_latent(n_envs):
    """n_envs 1 takes the one-env path, 2 the batch path: the same answers."""
    flt = IDBFQPFilter(
        DiscWithBank(), [-1.0, -1.0], [1.0, 1.0], fallback=FallbackConfig(mode="data", neighbours=1)
    )
    off = torch.tensor([[1.4, 0.2], [0.3, -1.3]])[:n_envs]  # B < 0; nearest: bank rows 0 and 1
    u, diagnostics = flt.filter({"observation.image": position_image(off)}, torch.full((n_envs, 2), 0.9))
    assert diagnostics.status.tolist() == [FilterStatus.BELOW_FLOOR] * n_envs
    torch.testing.assert_close(u, torch.tensor([[-0.8, 0.1], [0.2, 0.7]])[:n_envs])
    inside = torch.tensor([[0.1, 0.0], [0.0, 0.1]])[:n_envs]
    u_in, inside_diagnostics = flt.filter(
        {"observation.image": position_image(inside)}, torch.full((n_envs, 2), 0.3)
    )
    assert (
        inside_diagnostics.status.tolist() == [FilterStatus.UNCHANGED] * n_envs
    )  # on the data: the reference
    torch.testing.assert_close(u_in, torch.full((n_envs, 2), 0.3))


def test_an_unusable_image_gets_the_zero_action_not_the_action_at_its_meaningless_latent():
    flt = IDBFQPFilter(DiscWithBank(), [-1.0, -1.0], [1.0, 1.0], fallback=FallbackConfig(mode="data"))
    images = position_image([[1.4, 0.2], [0.3, -1.3]])
    images[1] = 0.5  # a constant image: a dead camera
    u, diagnostics = flt.filter({"observation.image": images}, torch.full((2, 2), 0.9))
    assert diagnostics.status.tolist() == [FilterStatus.BELOW_FLOOR, FilterStatus.OOD_OBSERVATION]
    torch.testing.assert_close(u, torch.tensor([[-0.8, 0.1], [0.0, 0.0]]))


def test_imagined_latents_get_the_same_fallback_and_a_lost_latent_the_zero_action():
    data = FallbackConfig(mode="data", neighbours=1)
    flt = IDBFQPFilter(DiscWithBank(), [-1.0, -1.0], [1.0, 1.0], fallback=data)
    u, _, status = flt.filter_latents(torch.tensor([[1.5, 0.0], [0.1, -2.0]]), torch.full((2, 2), 0.9))
    assert status.tolist() == [FilterStatus.BELOW_FLOOR] * 2
    torch.testing.assert_close(u, torch.tensor([[-0.8, 0.1], [0.2, 0.7]]))
    box = (np.array([-0.5, -0.5]), np.array([0.5, 0.5]))
    u = fallback_action(
        np.zeros((2, 2)),
        *box,
        data,
        latents=np.array([[1.0, 0.0], [np.nan, 0.0]]),
        bank=BANK,
    )
    np.testing.assert_allclose(u, [[-0.5, 0.1], [0.0, 0.0]])  # clipped to the box; no latent: zero


def test_the_data_fallback_without_a_bank_is_refused_when_the_filter_is_built():
    with pytest.raises(ValueError, match="needs a barrier checkpoint with a demonstration bank.*--calibrate"):
        IDBFQPFilter(DiscBarrierModel(), [-1.0, -1.0], [1.0, 1.0], fallback=FallbackConfig(mode="data"))


def test_a_bank_of_another_action_space_is_refused():
    class WrongBank(DiscBarrierModel):
        def demonstration_bank(self):
            return DemonstrationBank(np.zeros((2, 2)), np.zeros((2, 3)), np.ones(2))

    with pytest.raises(ValueError, match="3-D, the barrier's 2-D and 2-D"):
        IDBFQPFilter(WrongBank(), [-1.0, -1.0], [1.0, 1.0], fallback=FallbackConfig(mode="data"))


def test_a_bank_written_into_an_idbf_checkpoint_loads_back_and_a_checkpoint_without_one_is_unchanged(
    tmp_path,
):
    from safetensors import safe_open

    from idbf_lr.eval.demonstration_bank import bank_from_episodes, write_demonstration_bank
    from idbf_lr.policies.idbf.modeling_idbf import IDBFPolicy
    from tests.tiny_models import tiny_idbf_config

    policy = IDBFPolicy(tiny_idbf_config())
    policy.save_pretrained(tmp_path)
    with safe_open(str(tmp_path / "model.safetensors"), framework="pt") as f:
        before = set(f.keys())
    assert not any(k.startswith("bank_") for k in before)
    assert IDBFPolicy.from_pretrained(tmp_path).demonstration_bank() is None

    d = policy.config.latent_dim
    latents = [torch.randn(7, d), torch.randn(5, d)]
    actions = [torch.rand(7, 2), torch.rand(5, 2)]
    bank = bank_from_episodes(latents, actions, settle_steps=2)
    assert bank.size == 5 + 3  # the first 2 frames of each episode left out
    kept = torch.cat([latents[0][2:], latents[1][2:]]).double().numpy()
    np.testing.assert_allclose(bank.scale, kept.std(axis=0) + 1e-6)  # each coordinate in units of its spread
    write_demonstration_bank(tmp_path, bank)
    loaded = IDBFPolicy.from_pretrained(tmp_path).demonstration_bank()
    np.testing.assert_allclose(loaded.latents, np.concatenate([latents[0][2:], latents[1][2:]]), rtol=1e-6)
    np.testing.assert_allclose(loaded.actions, np.concatenate([actions[0][2:], actions[1][2:]]), rtol=1e-6)
    np.testing.assert_allclose(loaded.scale, bank.scale, rtol=1e-6)
    with safe_open(str(tmp_path / "model.safetensors"), framework="pt") as f:
        assert set(f.keys()) == before | {"bank_latents", "bank_actions", "bank_scale"}
    sub = bank_from_episodes(latents, actions, max_points=4)
    assert sub.size == 4


def test_a_bank_set_on_a_policy_is_saved_with_it_and_one_of_another_shape_is_refused(tmp_path):
    from idbf_lr.policies.idbf.modeling_idbf import IDBFPolicy
    from tests.tiny_models import tiny_idbf_config

    policy = IDBFPolicy(tiny_idbf_config())
    d = policy.config.latent_dim
    rng = np.random.default_rng(1)
    bank = DemonstrationBank(rng.normal(size=(9, d)), rng.uniform(-1, 1, size=(9, 2)), np.full(d, 0.3))
    policy.set_demonstration_bank(bank)
    policy.save_pretrained(tmp_path)
    loaded = IDBFPolicy.from_pretrained(tmp_path).demonstration_bank()
    assert loaded.size == 9
    np.testing.assert_allclose(loaded.actions, bank.actions, rtol=1e-6)
    with pytest.raises(ValueError, match="does not fit this idbf"):
        policy.set_demonstration_bank(
            DemonstrationBank(np.zeros((2, d + 1)), np.zeros((2, 2)), np.ones(d + 1))
        )
