"""BC density: log_prob against hand computations, NLL, most-likely action, normalisation, save/load."""

from __future__ import annotations

import math

import pytest
import torch
from lerobot.configs.types import FeatureType, NormalizationMode, PolicyFeature
from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata
from lerobot.processor import PolicyProcessorPipeline
from lerobot.processor.converters import policy_action_to_transition, transition_to_policy_action

from idbf_lr.policies.bc_density.configuration_bc_density import BCDensityConfig
from idbf_lr.policies.bc_density.modeling_bc_density import BCDensityPolicy, MixtureParams
from idbf_lr.policies.bc_density.processor_bc_density import make_bc_density_pre_post_processors

STATE, IMG = "observation.state", "observation.image"


def tiny_config(**overrides) -> BCDensityConfig:
    kwargs = {
        "device": "cpu",
        "input_features": {
            STATE: PolicyFeature(FeatureType.STATE, (2,)),
            IMG: PolicyFeature(FeatureType.VISUAL, (3, 16, 16)),
        },
        "output_features": {"action": PolicyFeature(FeatureType.ACTION, (2,))},
        "hidden_dims": (16, 16),
        "conv_channels": (4, 8),
        "image_feature_dim": 8,
    }
    kwargs.update(overrides)
    return BCDensityConfig(**kwargs)


def test_single_component_log_prob_is_a_diagonal_gaussian_by_hand() -> None:
    policy = BCDensityPolicy(tiny_config(num_components=1))
    batch = {STATE: torch.randn(4, 2)}
    candidates = torch.rand(4, 7, 2) * 2 - 1
    params = policy.mixture(batch)
    mu, sd = params.means[:, 0], params.stds[:, 0]  # (B, m)
    by_hand = torch.zeros(4, 7)
    for i in range(2):  # sum over the two independent action dimensions
        z = (candidates[..., i] - mu[:, None, i]) / sd[:, None, i]
        by_hand += -0.5 * z**2 - torch.log(sd[:, None, i]) - 0.5 * math.log(2 * math.pi)
    torch.testing.assert_close(policy.log_prob(batch, candidates), by_hand, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(policy.density(batch, candidates), by_hand.exp(), rtol=1e-5, atol=1e-6)


def test_mixture_log_prob_matches_torch_distributions() -> None:
    policy = BCDensityPolicy(tiny_config(num_components=3))
    batch = {STATE: torch.randn(5, 2)}
    candidates = torch.randn(5, 11, 2)
    p = policy.mixture(batch)
    dist = torch.distributions.MixtureSameFamily(
        torch.distributions.Categorical(logits=p.logits),
        torch.distributions.Independent(torch.distributions.Normal(p.means, p.stds), 1),
    )
    expected = dist.log_prob(candidates.transpose(0, 1)).transpose(0, 1)  # (B, N)
    torch.testing.assert_close(policy.log_prob(batch, candidates), expected, rtol=1e-5, atol=1e-5)


def test_density_integrates_to_one_in_raw_action_units() -> None:
    torch.manual_seed(0)
    policy = BCDensityPolicy(tiny_config(num_components=4, min_std=0.2))
    grid = torch.linspace(-6, 6, 241)
    uu = torch.stack(torch.meshgrid(grid, grid, indexing="ij"), -1).reshape(1, -1, 2)
    with torch.no_grad():
        dens = policy.density({STATE: torch.zeros(1, 2)}, uu)
    step = float(grid[1] - grid[0])
    assert float(dens.sum()) * step**2 == pytest.approx(1.0, abs=1e-3)


def test_forward_is_the_mean_negative_log_likelihood_of_the_batch_actions() -> None:
    policy = BCDensityPolicy(tiny_config())
    batch = {STATE: torch.randn(6, 2), "action": torch.rand(6, 2) * 2 - 1}
    loss, logs = policy.forward(batch)
    expected = -policy.log_prob(batch, batch["action"].unsqueeze(1)).squeeze(1).mean()
    torch.testing.assert_close(loss, expected)
    assert logs["nll"] == pytest.approx(float(expected.detach()))
    assert all(isinstance(v, float) for v in logs.values())


def test_select_action_returns_the_mean_of_the_most_likely_component() -> None:
    params = MixtureParams(
        logits=torch.tensor([[0.0, 2.0, 1.0], [3.0, 0.0, 0.0]]),
        means=torch.arange(12.0).reshape(2, 3, 2),
        stds=torch.ones(2, 3, 2),
    )
    torch.testing.assert_close(params.mode_of_best_component(), torch.tensor([[2.0, 3.0], [6.0, 7.0]]))
    policy = BCDensityPolicy(tiny_config(num_components=3))
    batch = {STATE: torch.randn(4, 2)}
    action = policy.select_action(batch)
    p = policy.mixture(batch)
    assert action.shape == (4, 2)
    torch.testing.assert_close(action, p.means[torch.arange(4), p.logits.argmax(-1)])
    assert policy.predict_action_chunk(batch).shape == (4, 1, 2)


def test_preprocessor_normalises_the_state_but_never_the_action() -> None:
    cfg = tiny_config()
    stats = {
        STATE: {"mean": torch.tensor([1.0, -2.0]), "std": torch.tensor([2.0, 4.0])},
        "action": {"mean": torch.tensor([0.3, 0.3]), "std": torch.tensor([0.1, 0.1])},
    }
    pre, post = make_bc_density_pre_post_processors(cfg, dataset_stats=stats)
    out = pre({STATE: torch.tensor([[3.0, 2.0]]), "action": torch.tensor([[0.5, -0.5]])})
    torch.testing.assert_close(out[STATE], torch.tensor([[1.0, 1.0]]))
    torch.testing.assert_close(out["action"], torch.tensor([[0.5, -0.5]]))
    torch.testing.assert_close(post(torch.tensor([[0.5, -0.5]])), torch.tensor([[0.5, -0.5]]))


@pytest.mark.parametrize("condition_on", ["state", "image"])
def test_gradients_reach_every_parameter_for_each_condition(condition_on: str) -> None:
    policy = BCDensityPolicy(tiny_config(condition_on=condition_on))
    batch = {STATE: torch.randn(8, 2), IMG: torch.rand(8, 3, 16, 16), "action": torch.rand(8, 2) * 2 - 1}
    loss, _ = policy.forward(batch)
    loss.backward()
    for name, p in policy.named_parameters():
        assert p.grad is not None and p.grad.abs().sum() > 0, name
    assert policy.config.condition_key == (STATE if condition_on == "state" else IMG)


def test_save_load_round_trip_gives_identical_outputs(tmp_path) -> None:
    cfg = tiny_config(condition_on="image")
    policy = BCDensityPolicy(cfg).eval()
    stats = {STATE: {"mean": torch.tensor([1.0, -2.0]), "std": torch.tensor([2.0, 4.0])}}
    pre, post = make_bc_density_pre_post_processors(cfg, dataset_stats=stats)
    for obj in (policy, pre, post):
        obj.save_pretrained(tmp_path)
    loaded = BCDensityPolicy.from_pretrained(tmp_path)
    pre2 = PolicyProcessorPipeline.from_pretrained(tmp_path, config_filename="policy_preprocessor.json")
    post2 = PolicyProcessorPipeline.from_pretrained(  # actions need LeRobot's action converters
        tmp_path,
        config_filename="policy_postprocessor.json",
        to_transition=policy_action_to_transition,
        to_output=transition_to_policy_action,
    )
    batch = {STATE: torch.randn(3, 2), IMG: torch.rand(3, 3, 16, 16), "action": torch.rand(3, 2)}
    b1, b2 = pre(batch), pre2(batch)
    torch.testing.assert_close(b1[STATE], b2[STATE], rtol=0, atol=0)
    candidates = torch.rand(3, 9, 2) * 2 - 1
    with torch.no_grad():
        torch.testing.assert_close(
            policy.log_prob(b1, candidates), loaded.log_prob(b2, candidates), rtol=0, atol=0
        )
        a1, a2 = post(policy.select_action(b1)), post2(loaded.select_action(b2))
    torch.testing.assert_close(a1, a2, rtol=0, atol=0)
    assert loaded.config.condition_on == "image"


@pytest.mark.parametrize(
    ("field", "value", "match"),
    [
        ("condition_on", "lidar", "condition_on"),
        ("num_components", 0, "num_components"),
        ("min_std", 0.0, "min_std"),
        ("hidden_dims", (16, 0), "hidden_dims"),
        ("activation", "sine", "activation"),
        ("normalization_mapping", {"ACTION": NormalizationMode.MEAN_STD}, "ACTION"),
    ],
)
def test_bad_config_values_raise_value_error_naming_them(field: str, value, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        tiny_config(**{field: value})


def test_missing_condition_feature_raises_one_line_error() -> None:
    cfg = tiny_config(input_features={IMG: PolicyFeature(FeatureType.VISUAL, (3, 16, 16))})
    with pytest.raises(ValueError, match="Missing input feature 'observation.state'") as info:
        BCDensityPolicy(cfg)
    assert "\n" not in str(info.value)


def test_policy_built_for_one_state_size_refuses_a_dataset_with_another(random_driving_dataset) -> None:
    meta = LeRobotDatasetMetadata(random_driving_dataset.repo_id, root=random_driving_dataset.root)
    with pytest.raises(ValueError, match=r"'observation.state' is \(4,\) in the dataset but \(2,\)") as info:
        BCDensityPolicy(
            tiny_config(input_features={STATE: PolicyFeature(FeatureType.STATE, (2,))}), dataset_meta=meta
        )
    assert "\n" not in str(info.value)
