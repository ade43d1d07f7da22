"""Latent world model: ZOH integration, each L_dyn term, gradients, save/load, config errors."""

from __future__ import annotations

import dataclasses

import pytest
import torch
from lerobot.configs.types import FeatureType, NormalizationMode, PolicyFeature
from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata
from lerobot.processor import PolicyProcessorPipeline
from torch import nn

from idbf_lr.policies.latent_world_model.configuration_latent_world_model import LatentWorldModelConfig
from idbf_lr.policies.latent_world_model.modeling_latent_world_model import (
    EnsembleLinear,
    LatentWorldModel,
    LatentWorldModelPolicy,
    zoh_step,
)
from idbf_lr.policies.latent_world_model.processor_latent_world_model import (
    make_latent_world_model_pre_post_processors,
)
from idbf_lr.policies.networks import SpatialSoftmaxImageEncoder

IMG = "observation.image"


def tiny_config(**overrides) -> LatentWorldModelConfig:
    """A world model on 3x8x8 images small enough to check by hand (L = N_dyn * T_pred + 1 = 5)."""
    kwargs = {
        "device": "cpu",
        "input_features": {
            IMG: PolicyFeature(FeatureType.VISUAL, (3, 8, 8)),
            "observation.state": PolicyFeature(FeatureType.STATE, (2,)),
        },
        "output_features": {"action": PolicyFeature(FeatureType.ACTION, (2,))},
        "dt": 0.1,
        "latent_dim": 2,
        "conv_channels": (4,),
        "decoder_channels": (4,),
        "image_feature_dim": 8,
        "encoder_hidden_dims": (8,),
        "decoder_hidden_dim": 8,
        "dynamics_hidden_dims": (8,),
        "T_pred": 2,
        "N_dyn": 2,
    }
    kwargs.update(overrides)
    return LatentWorldModelConfig(**kwargs)


def random_sequences(
    config: LatentWorldModelConfig, batch: int = 3, seed: int = 0
) -> tuple[torch.Tensor, torch.Tensor]:
    gen = torch.Generator().manual_seed(seed)
    c, h, w = config.image_shape
    images = torch.rand(batch, config.sequence_length, c, h, w, generator=gen)
    actions = torch.rand(batch, config.sequence_length, config.action_dim, generator=gen) * 2 - 1
    return images, actions


def set_linear_dynamics(model: LatentWorldModel, a: torch.Tensor, g: torch.Tensor) -> None:
    """Make every head f(x) = A x and g(x) = G (constant), with dynamics_hidden_dims = ()."""
    f_layer, g_layer = model.dynamics_net.f[0], model.dynamics_net.g[0]
    assert isinstance(f_layer, EnsembleLinear) and len(model.dynamics_net.f) == 1
    with torch.no_grad():
        f_layer.weight.copy_(a.T.expand_as(f_layer.weight))  # x @ W = A x
        f_layer.bias.zero_()
        g_layer.weight.zero_()
        g_layer.bias.copy_(g.flatten().expand_as(g_layer.bias))


def closed_form_step(
    a: torch.Tensor, g: torch.Tensor, x0: torch.Tensor, u: torch.Tensor, dt: float
) -> torch.Tensor:
    """x(dt) = e^{A dt} x0 + A^{-1} (e^{A dt} - I) G u for x' = A x + G u, u constant."""
    expm = torch.linalg.matrix_exp(a * dt)
    eye = torch.eye(a.shape[0], dtype=a.dtype)
    return x0 @ expm.T + (torch.linalg.solve(a, expm - eye) @ g @ u.T).T


LINEAR_A = torch.tensor([[-1.0, 2.0, 0.0], [-2.0, -0.5, 0.3], [0.1, 0.0, -3.0]], dtype=torch.float64)
LINEAR_G = torch.tensor([[1.0, 0.0], [0.5, -1.0], [0.0, 2.0]], dtype=torch.float64)


@pytest.mark.parametrize(
    ("method", "substeps", "tol"), [("rk4", 1, 1e-4), ("rk4", 4, 1e-6), ("dopri5", 1, 1e-8)]
)
def test_zoh_step_matches_matrix_exponential_for_linear_dynamics(
    method: str, substeps: int, tol: float
) -> None:
    cfg = tiny_config(
        latent_dim=3,
        dynamics_hidden_dims=(),
        ode_method=method,
        ode_substeps=substeps,
        ode_rtol=1e-10,
        ode_atol=1e-12,
    )
    model = LatentWorldModel(cfg).double()
    set_linear_dynamics(model, LINEAR_A, LINEAR_G)
    x0 = torch.tensor([[1.0, -0.5, 2.0], [0.0, 0.3, -1.0]], dtype=torch.float64)
    u = torch.tensor([[0.7, -0.2], [-1.0, 1.0]], dtype=torch.float64)
    got = zoh_step(model.dynamics_net, x0.unsqueeze(1), u, 0.1, method, substeps, 1e-10, 1e-12).squeeze(1)
    torch.testing.assert_close(got, closed_form_step(LINEAR_A, LINEAR_G, x0, u, 0.1), atol=tol, rtol=0)


def test_predict_holds_each_action_for_one_dt_and_starts_at_x0() -> None:
    cfg = tiny_config(latent_dim=3, dynamics_hidden_dims=(), dt=0.05)
    model = LatentWorldModel(cfg).double()
    set_linear_dynamics(model, LINEAR_A, LINEAR_G)
    x0 = torch.tensor([[0.5, 1.0, -1.0]], dtype=torch.float64)
    u_seq = torch.tensor([[[1.0, 0.0], [0.0, -1.0], [0.5, 0.5]]], dtype=torch.float64)
    traj = model.predict(x0, u_seq)
    assert traj.shape == (1, 4, 3)
    expected = [x0]
    for k in range(3):
        expected.append(closed_form_step(LINEAR_A, LINEAR_G, expected[-1], u_seq[:, k], 0.05))
    torch.testing.assert_close(traj, torch.stack(expected, dim=1), atol=1e-5, rtol=0)  # RK4: O((|A| dt)^5)


def test_dynamics_heads_end_without_activation_and_can_go_negative() -> None:
    model = LatentWorldModel(tiny_config(ensemble_size=3))
    assert isinstance(model.dynamics_net.f[-1], EnsembleLinear)
    assert isinstance(model.dynamics_net.g[-1], EnsembleLinear)
    f, g = model.head_dynamics(torch.randn(64, 2))
    assert f.shape == (64, 3, 2) and g.shape == (64, 3, 2, 2)
    assert (f < 0).any() and (f > 0).any() and (g < 0).any()


def test_frozen_dynamics_make_state_error_equal_the_constant_baseline() -> None:
    """With f = g = 0 the prediction is x_{t_j} for every k: check all three terms by hand."""
    cfg = tiny_config()
    model = LatentWorldModel(cfg)
    with torch.no_grad():
        for net in (model.dynamics_net.f, model.dynamics_net.g):
            net[-1].weight.zero_()
            net[-1].bias.zero_()
    images, actions = random_sequences(cfg)
    _, terms = model.loss(images, actions)
    with torch.no_grad():
        x = model.encode_sequence(images, actions)  # (B, 5, d)
        recon = model.decode(x)
    windows = [(0, [0, 1, 2]), (2, [2, 3, 4])]  # t_j = j * T_pred, k = 0..T_pred
    state = torch.stack(
        [((x[:, t0] - x[:, t0 + k]) ** 2).sum(-1) for t0, ks in windows for k in range(len(ks))]
    )
    rec1 = torch.stack(
        [((recon[:, t0] - images[:, t]) ** 2).mean((-1, -2, -3)) for t0, ks in windows for t in ks]
    )
    rec2 = torch.stack(
        [((recon[:, t] - images[:, t]) ** 2).mean((-1, -2, -3)) for _, ks in windows for t in ks]
    )
    torch.testing.assert_close(terms["state"], state.mean(), rtol=1e-5, atol=1e-8)
    torch.testing.assert_close(terms["state"], terms["constant_baseline"], rtol=1e-5, atol=1e-8)
    torch.testing.assert_close(terms["rec1"], rec1.mean(), rtol=1e-5, atol=1e-8)
    torch.testing.assert_close(terms["rec2"], rec2.mean(), rtol=1e-5, atol=1e-8)


def test_loss_terms_match_a_literal_reading_of_the_dynamics_loss() -> None:
    """eq. dynamics-loss term by term, looping over windows j and steps k with the public API; image errors
    are per-pixel means."""
    cfg = tiny_config(ensemble_size=3, T_pred=3, N_dyn=2)
    model = LatentWorldModel(cfg)
    images, actions = random_sequences(cfg, batch=2)
    _, terms = model.loss(images, actions)
    pix = float(images[0, 0].numel())
    with torch.no_grad():
        x_prev, u_prev, xs = torch.zeros(2, 2), torch.zeros(2, 2), []
        for t in range(cfg.sequence_length):  # x_t = E(I_t, x_{t-1}, u_{t-1}), zeros before the start
            x_prev = model.encode(images[:, t], x_prev, u_prev)
            u_prev = actions[:, t]
            xs.append(x_prev)
        state, rec1, rec2 = [], [], []
        for j in range(cfg.N_dyn):
            t0 = j * cfg.T_pred
            pred = model.predict(xs[t0], actions[:, t0 : t0 + cfg.T_pred], per_head=True)  # (B, T+1, K, d)
            for k in range(cfg.T_pred + 1):
                target = images[:, t0 + k]
                state.append(((pred[:, k] - xs[t0 + k].unsqueeze(1)) ** 2).sum(-1).mean(-1))
                rec1.append(
                    ((model.decode(pred[:, k]) - target.unsqueeze(1)) ** 2).sum((-1, -2, -3)).mean(-1) / pix
                )
                rec2.append(((model.decode(xs[t0 + k]) - target) ** 2).sum((-1, -2, -3)) / pix)
    torch.testing.assert_close(terms["state"], torch.stack(state).mean(), rtol=1e-4, atol=1e-7)
    torch.testing.assert_close(terms["rec1"], torch.stack(rec1).mean(), rtol=1e-4, atol=1e-7)
    torch.testing.assert_close(terms["rec2"], torch.stack(rec2).mean(), rtol=1e-4, atol=1e-7)
    assert terms["state"] > 0


def test_loss_weights_combine_the_three_terms() -> None:
    cfg = tiny_config(w_state=2.0, w_rec1=3.0, w_rec2=5.0)
    model = LatentWorldModel(cfg)
    images, actions = random_sequences(cfg)
    total, terms = model.loss(images, actions)
    torch.testing.assert_close(total, 2.0 * terms["state"] + 3.0 * terms["rec1"] + 5.0 * terms["rec2"])


def test_padded_frames_are_left_out_of_the_loss() -> None:
    cfg = tiny_config()
    model = LatentWorldModel(cfg)
    images, actions = random_sequences(cfg, batch=2)
    valid = torch.ones(2, cfg.sequence_length, dtype=torch.bool)
    valid[1, 3:] = False  # sample 1: frames 3, 4 are padding
    _, masked = model.loss(images, actions, valid)
    err = model.multiple_shooting_errors(images, actions)
    keep = valid[:, model.window_index()]  # (B, N, T+1)
    for name in ("state", "rec1"):
        torch.testing.assert_close(masked[name], err[name].mean(-1)[keep].mean())
    torch.testing.assert_close(masked["rec2"], err["rec2"][keep].mean())
    # Corrupting padded frames changes nothing.
    images2 = images.clone()
    images2[1, 3:] = 0.5
    _, again = model.loss(images2, actions, valid)
    torch.testing.assert_close(again["rec2"], masked["rec2"])


def test_ensemble_velocity_is_mean_and_total_variance_over_heads() -> None:
    model = LatentWorldModel(tiny_config(ensemble_size=4))
    x, u = torch.randn(3, 2), torch.rand(3, 5, 2) * 2 - 1
    mean, var = model.ensemble_velocity(x, u)
    f, g = model.head_dynamics(x)
    per_head = torch.stack([f[:, k, None] + torch.einsum("bdm,bnm->bnd", g[:, k], u) for k in range(4)])
    torch.testing.assert_close(mean, per_head.mean(0))
    torch.testing.assert_close(var, ((per_head - per_head.mean(0)) ** 2).mean(0).sum(-1))
    single = LatentWorldModel(tiny_config(ensemble_size=1))
    assert torch.all(single.ensemble_velocity(x, u)[1] == 0)


def test_gradients_reach_every_parameter_with_default_architecture() -> None:
    cfg = LatentWorldModelConfig(  # the shipped architecture on 64x64 images, short sequences
        device="cpu",
        input_features={IMG: PolicyFeature(FeatureType.VISUAL, (3, 64, 64))},
        output_features={"action": PolicyFeature(FeatureType.ACTION, (2,))},
        dt=0.02,
        T_pred=2,
        N_dyn=2,
        ensemble_size=2,
    )
    policy = LatentWorldModelPolicy(cfg)
    images, actions = random_sequences(cfg, batch=2)
    loss, logs = policy.forward({IMG: images, "action": actions})
    loss.backward()
    assert set(logs) == {"loss_state", "loss_rec1", "loss_rec2", "state_constant_baseline"}
    assert all(isinstance(v, float) for v in logs.values())
    for name, p in policy.named_parameters():
        assert p.grad is not None and torch.isfinite(p.grad).all(), name
        assert p.grad.abs().sum() > 0, name


def test_save_load_round_trip_gives_identical_outputs(tmp_path) -> None:
    cfg = tiny_config(ensemble_size=2)
    policy = LatentWorldModelPolicy(cfg).eval()
    stats = {"observation.state": {"mean": torch.tensor([0.5, -1.0]), "std": torch.tensor([2.0, 0.5])}}
    pre, post = make_latent_world_model_pre_post_processors(cfg, dataset_stats=stats)
    policy.save_pretrained(tmp_path)
    pre.save_pretrained(tmp_path)
    post.save_pretrained(tmp_path)
    loaded = LatentWorldModelPolicy.from_pretrained(tmp_path)
    pre2 = PolicyProcessorPipeline.from_pretrained(tmp_path, config_filename="policy_preprocessor.json")
    assert (tmp_path / "model.safetensors").is_file()
    images, actions = random_sequences(cfg)
    batch = {IMG: images, "action": actions, "observation.state": torch.randn(3, 5, 2)}
    b1, b2 = pre(batch), pre2(batch)
    for key in batch:
        torch.testing.assert_close(b1[key], b2[key], rtol=0, atol=0)
    with torch.no_grad():
        torch.testing.assert_close(policy.forward(b1)[0], loaded.forward(b2)[0], rtol=0, atol=0)
        x = policy.encode(images[:, 0], torch.zeros(3, 2), torch.zeros(3, 2))
        torch.testing.assert_close(
            x, loaded.encode(images[:, 0], torch.zeros(3, 2), torch.zeros(3, 2)), rtol=0, atol=0
        )
        torch.testing.assert_close(
            policy.predict(x, actions[:, :3]), loaded.predict(x, actions[:, :3]), rtol=0, atol=0
        )
    assert loaded.config.dt == cfg.dt and loaded.config.ensemble_size == 2


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("latent_dim", 0),
        ("ensemble_size", 0),
        ("T_pred", 0),
        ("N_dyn", 0),
        ("dt", -0.02),
        ("ode_method", "leapfrog"),
        ("ode_substeps", 0),
        ("w_state", -1.0),
        ("w_one_step", -0.5),
        ("encoder_prior", "kalman"),
        ("activation", "swish2"),
        ("conv_channels", ()),
        ("encoder_type", "resnet"),
        ("num_keypoints", 0),
        ("image_downsample", 0),
        ("normalization_mapping", {"VISUAL": NormalizationMode.MEAN_STD}),
    ],
)
def test_bad_config_values_raise_value_error_naming_them(field: str, value) -> None:
    with pytest.raises(
        ValueError, match=field.split("_")[0] if field != "normalization_mapping" else "VISUAL"
    ):
        tiny_config(**{field: value})


@pytest.mark.parametrize(
    ("inputs", "outputs", "match"),
    [
        (
            {},
            {"action": PolicyFeature(FeatureType.ACTION, (2,))},
            "Missing input feature 'observation.image'",
        ),
        (
            {IMG: PolicyFeature(FeatureType.VISUAL, (3, 9, 8))},
            {"action": PolicyFeature(FeatureType.ACTION, (2,))},
            "divisible",
        ),
        ({IMG: PolicyFeature(FeatureType.VISUAL, (3, 8, 8))}, {}, "Missing output feature 'action'"),
        (
            {IMG: PolicyFeature(FeatureType.VISUAL, (3, 8, 8))},
            {"action": PolicyFeature(FeatureType.ACTION, (2, 1))},
            "'action' must have 1 dims",
        ),
    ],
)
def test_validate_features_names_the_missing_or_misshaped_feature(inputs, outputs, match: str) -> None:
    cfg = tiny_config(input_features=inputs, output_features=outputs)
    with pytest.raises(ValueError, match=match) as info:
        cfg.validate_features()
    assert "\n" not in str(info.value)


def test_dt_comes_from_the_dataset_and_must_match_it(random_nav_dataset) -> None:
    meta = LeRobotDatasetMetadata(random_nav_dataset.repo_id, root=random_nav_dataset.root)
    cfg = tiny_config(
        dt=None,
        input_features={IMG: PolicyFeature(FeatureType.VISUAL, (3, 64, 64))},
        conv_channels=(4, 4),
        decoder_channels=(4, 4),
    )
    policy = LatentWorldModelPolicy(cfg, dataset_meta=meta)
    assert policy.config.dt == pytest.approx(1 / 50) and policy.model.dt == pytest.approx(0.02)
    with pytest.raises(ValueError, match="does not match the dataset's fps 50"):
        LatentWorldModelPolicy(dataclasses.replace(cfg, dt=0.05), dataset_meta=meta)
    with pytest.raises(ValueError, match="cannot hold a sequence of 21 frames"):
        LatentWorldModelPolicy(dataclasses.replace(cfg, dt=None, T_pred=5, N_dyn=4), dataset_meta=meta)
    with pytest.raises(ValueError, match="needs `dt`"):
        LatentWorldModelPolicy(dataclasses.replace(cfg, dt=None))


def test_it_is_not_an_action_policy_and_rejects_single_frames() -> None:
    policy = LatentWorldModelPolicy(tiny_config())
    with pytest.raises(NotImplementedError, match="not an action policy"):
        policy.select_action({IMG: torch.rand(1, 3, 8, 8)})
    with pytest.raises(ValueError, match="delta indices"):
        policy.forward({IMG: torch.rand(2, 3, 8, 8), "action": torch.rand(2, 2)})
    cfg = policy.config
    assert cfg.observation_delta_indices == cfg.action_delta_indices == list(range(5))
    assert cfg.drop_n_last_frames == 4 and cfg.reward_delta_indices is None


def test_policy_rejects_a_config_of_another_type() -> None:
    from idbf_lr.policies.bc_density.configuration_bc_density import BCDensityConfig

    with pytest.raises(ValueError, match="got 'bc_density'"):
        LatentWorldModelPolicy(BCDensityConfig(device="cpu"))


def test_optimizer_preset_is_adamw_at_1e_3() -> None:
    preset = tiny_config().get_optimizer_preset()
    assert type(preset).__name__ == "AdamWConfig" and preset.lr == 1e-3
    assert tiny_config().get_scheduler_preset() is None
    assert isinstance(LatentWorldModel(tiny_config()).decoder.deconv[-1], nn.Sigmoid)


class Constant(nn.Module):
    """Stands in for a conv stack: always returns the same heat maps."""

    def __init__(self, value: torch.Tensor) -> None:
        super().__init__()
        self.value = value

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        return self.value


def test_spatial_softmax_keypoint_is_the_expected_position_of_its_heat_map() -> None:
    enc = SpatialSoftmaxImageEncoder((3, 8, 8), (4,), feature_dim=5, num_keypoints=2)
    heat = torch.full((1, 2, 4, 4), -1e4)
    heat[0, 0, 1, 3] = 0.0  # keypoint 0 at row 1, column 3 of the 4x4 map
    heat[0, 1, 0, 0] = heat[0, 1, 3, 3] = 0.0  # keypoint 1 split between two corners: their mean
    enc.conv = Constant(heat)
    grid = torch.linspace(-1, 1, 4)
    torch.testing.assert_close(
        enc.keypoints(torch.zeros(1, 3, 8, 8)), torch.tensor([[[grid[3], grid[1]], [0.0, 0.0]]])
    )


def test_spatial_softmax_world_model_trains_and_round_trips(tmp_path) -> None:
    cfg = tiny_config(encoder_type="spatial_softmax", conv_channels=(4, 4), num_keypoints=3)
    policy = LatentWorldModelPolicy(cfg)
    images, actions = random_sequences(cfg)
    loss, _ = policy.forward({IMG: images, "action": actions})
    loss.backward()
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in policy.parameters())
    policy.save_pretrained(tmp_path)
    loaded = LatentWorldModelPolicy.from_pretrained(tmp_path)
    with torch.no_grad():
        torch.testing.assert_close(
            policy.eval().forward({IMG: images, "action": actions})[0],
            loaded.forward({IMG: images, "action": actions})[0],
        )


def test_image_downsample_pools_the_encoder_input_and_the_reconstruction_target() -> None:
    cfg = tiny_config(
        input_features={IMG: PolicyFeature(FeatureType.VISUAL, (3, 16, 16))}, image_downsample=2
    )
    assert cfg.image_shape == (3, 16, 16) and cfg.model_image_shape == (3, 8, 8)
    model = LatentWorldModel(cfg)
    images, actions = random_sequences(cfg)
    pooled = torch.nn.functional.avg_pool2d(images.flatten(0, 1), 2).unflatten(0, images.shape[:2])
    torch.testing.assert_close(model.reconstruction_target(images), pooled)
    x = model.encode_sequence(images, actions)
    assert model.decode(x).shape == pooled.shape
    # The encoder sees the pooled image: a full-resolution image with the same pooled values encodes alike.
    jittered = images + 0.01 * torch.tensor([[1.0, -1.0], [-1.0, 1.0]]).repeat(8, 8)
    torch.testing.assert_close(model.encode_sequence(jittered, actions), x)
    err = model.multiple_shooting_errors(images, actions)
    expected_rec2 = ((model.decode(x) - pooled) ** 2).flatten(-3).mean(-1)
    idx = model.window_index()
    torch.testing.assert_close(err["rec2"], expected_rec2[:, idx])


def test_image_downsample_must_divide_the_image_size() -> None:
    cfg = tiny_config(
        input_features={IMG: PolicyFeature(FeatureType.VISUAL, (3, 12, 12))}, image_downsample=4
    )
    with pytest.raises(ValueError, match="divisible by 8"):
        _ = cfg.image_shape


@pytest.mark.parametrize("lead", [(1,), (7,), (3, 5)])
def test_ensemble_linear_applies_each_head_to_its_own_slice(lead):
    layer = EnsembleLinear(ensemble_size=3, in_features=4, out_features=6)
    x = torch.randn(*lead, 3, 4)
    out = layer(x)
    assert out.shape == (*lead, 3, 6)
    for k in range(3):
        expected = torch.nn.functional.linear(x[..., k, :], layer.weight[k].T, layer.bias[k])
        torch.testing.assert_close(out[..., k, :], expected)


def test_warmup_frames_are_encoded_but_left_out_of_the_loss():
    """With warmup_frames w the windows start at frame w; frames before it only shape the encoder's history."""
    torch.manual_seed(0)
    config = tiny_config(warmup_frames=3)
    assert config.sequence_length == 3 + 2 * 2 + 1 and config.observation_delta_indices == list(range(8))
    model = LatentWorldModel(config)
    assert model.window_index()[:, 0].tolist() == [3, 5]
    images, actions = random_sequences(config)
    errors = model.multiple_shooting_errors(images, actions)
    latents = errors["latents"]
    # The loss's targets are the encodings of the window frames, which carry the warm-up's history.
    reference = model.encode_sequence(images, actions)
    assert torch.allclose(errors["constant"][:, 0, 1], ((reference[:, 3] - reference[:, 4]) ** 2).sum(-1))
    assert latents.shape[1] == 8
    # A shorter sequence (no warm-up) is refused with the expected length named.
    with pytest.raises(ValueError, match="Expected sequences of 8 frames"):
        model.multiple_shooting_errors(images[:, 3:], actions[:, 3:])
    with pytest.raises(ValueError, match="warmup_frames"):
        tiny_config(warmup_frames=-1)


def test_proprio_encoder_reads_only_the_chosen_state_entries_and_a_tracker_reproduces_training():
    """proprio_state_indices=(1,): the encoder reads state[..., 1] (a speedometer), not state[..., 0]
    (the pose); training's encode_sequence and the filter's tracker give the same latents."""
    from idbf_lr.filters.latent import LatentTracker

    torch.manual_seed(0)
    config = tiny_config(proprio_state_indices=(1,))
    policy = LatentWorldModelPolicy(config).eval()
    assert policy.uses_proprio and config.batch_keys == (IMG, "observation.state", "action")
    images, actions = random_sequences(config, batch=2)
    states = torch.randn(2, config.sequence_length, 2)
    expected = policy.model.encode_sequence(images, actions, states)
    other_pose = states.clone()
    other_pose[..., 0] += 5.0
    torch.testing.assert_close(policy.model.encode_sequence(images, actions, other_pose), expected)
    other_speed = states.clone()
    other_speed[..., 1] += 5.0
    assert not torch.allclose(policy.model.encode_sequence(images, actions, other_speed), expected)

    tracker = LatentTracker(policy.model)
    for k in range(images.shape[1]):
        state = tracker.observed_state({IMG: images[:, k], "observation.state": states[:, k]})
        x = tracker.encode(images[:, k], state)
        torch.testing.assert_close(x, expected[:, k])
        tracker.commit(x, actions[:, k])
    with pytest.raises(ValueError, match="observation.state.*proprio_state_indices"):
        tracker.observed_state({IMG: images[:, 0]})
    with pytest.raises(ValueError, match="proprio_state_indices"):
        policy.model.encode_sequence(images, actions)
    with pytest.raises(ValueError, match=r"shape \(B=2, s > 1\)"):
        policy.model.encode_sequence(images, actions, states[..., :1])


def test_proprio_world_model_trains_on_the_batch_state_and_round_trips(tmp_path) -> None:
    torch.manual_seed(0)
    config = tiny_config(proprio_state_indices=(0, 1))
    policy = LatentWorldModelPolicy(config)
    images, actions = random_sequences(config)
    states = torch.randn(images.shape[0], config.sequence_length, 2)
    loss, _ = policy.forward({IMG: images, "action": actions, "observation.state": states})
    loss.backward()
    grads = policy.model.encoder_head[0].weight.grad  # columns: [features | proprio | x_prev | u_prev]
    width = config.image_feature_dim
    assert grads[:, width : width + 2].abs().sum() > 0  # the state reaches the encoder
    policy.save_pretrained(tmp_path)
    loaded = LatentWorldModelPolicy.from_pretrained(tmp_path).eval()
    policy.eval()
    assert loaded.config.proprio_state_indices == (0, 1)
    torch.testing.assert_close(
        loaded.model.encode_sequence(images, actions, states),
        policy.model.encode_sequence(images, actions, states),
    )


@pytest.mark.parametrize(
    ("indices", "match"),
    [
        ((2,), r"out of range for 'observation.state' of shape \(2,\)"),
        ((1, 1), "distinct"),
        ((-1,), "distinct"),
    ],
)
def test_bad_proprio_indices_raise_one_line(indices, match) -> None:
    with pytest.raises(ValueError, match=match):
        LatentWorldModelPolicy(tiny_config(proprio_state_indices=indices))


def test_dynamics_prior_encoder_adds_its_correction_to_one_ode_step_and_a_tracker_reproduces_training():
    """encoder_prior "dynamics": x_k = Phi(x_{k-1}, u_{k-1}) + E(I_k, Phi(...), u_{k-1}); the one-step error
    it reports is exactly the size of each correction, and the filter's tracker gets the same latents."""
    from idbf_lr.filters.latent import LatentTracker

    torch.manual_seed(0)
    config = tiny_config(encoder_prior="dynamics", dynamics_hidden_dims=(), ensemble_size=2)
    policy = LatentWorldModelPolicy(config).eval()
    model = policy.model
    set_linear_dynamics(model, torch.tensor([[0.0, 1.0], [-1.0, 0.0]]), torch.eye(2))
    images, actions = random_sequences(config, batch=2)
    latents, priors = model.encode_sequence_and_priors(images, actions)
    features = model.image_features(images.flatten(0, 1)).unflatten(0, images.shape[:2])
    for k in range(1, images.shape[1]):
        phi = closed_form_step(
            torch.tensor([[0.0, 1.0], [-1.0, 0.0]]), torch.eye(2), latents[:, k - 1], actions[:, k - 1], 0.1
        )
        torch.testing.assert_close(priors[:, k], phi, atol=1e-5, rtol=1e-4)  # rk4 step of the ODE
        correction = model.encoder_head(torch.cat([features[:, k], priors[:, k], actions[:, k - 1]], dim=-1))
        torch.testing.assert_close(latents[:, k], priors[:, k] + correction)
    errors = model.multiple_shooting_errors(images, actions)
    torch.testing.assert_close(errors["one_step"], ((latents - priors) ** 2).sum(-1))
    assert not errors["one_step_mask"][:, 0].any() and errors["one_step_mask"][:, 1:].all()
    tracker = LatentTracker(model)
    for k in range(images.shape[1]):
        x = tracker.encode(images[:, k])
        torch.testing.assert_close(x, latents[:, k])
        tracker.commit(x, actions[:, k])


def test_one_step_weight_adds_the_one_step_error_after_the_warmup_and_trains_the_dynamics():
    """w_one_step > 0 adds w * mean ||x_k - Phi(x_{k-1}, u_{k-1})||^2 over frames after the warm-up; its
    gradient reaches the dynamics (also with the paper's free encoder) and the term is logged."""
    torch.manual_seed(0)
    images, actions = None, None
    for prior in ("none", "dynamics"):
        base = LatentWorldModelPolicy(tiny_config(encoder_prior=prior, warmup_frames=2))
        weighted = LatentWorldModelPolicy(tiny_config(encoder_prior=prior, warmup_frames=2, w_one_step=3.0))
        weighted.load_state_dict(base.state_dict())
        if images is None:
            images, actions = random_sequences(base.config)
        errors = weighted.model.multiple_shooting_errors(images, actions)
        mask = errors["one_step_mask"]
        assert not mask[:, :3].any() and mask[:, 3:].all()  # frames 0..warmup are not predicted steps
        expected = errors["one_step"][:, 3:].mean()
        loss_base, _ = base.model.loss(images, actions)
        loss, terms = weighted.model.loss(images, actions)
        torch.testing.assert_close(terms["one_step"], expected)
        torch.testing.assert_close(loss, loss_base + 3.0 * expected)
        _, logs = weighted.forward({IMG: images, "action": actions})
        assert logs["loss_one_step"] == pytest.approx(float(expected.detach()))
    weighted.zero_grad()
    terms["one_step"].backward()
    assert weighted.model.dynamics_net.f[0].weight.grad.abs().sum() > 0


def test_dynamics_prior_world_model_round_trips(tmp_path) -> None:
    torch.manual_seed(0)
    policy = LatentWorldModelPolicy(tiny_config(encoder_prior="dynamics", w_one_step=1.0))
    images, actions = random_sequences(policy.config)
    policy.save_pretrained(tmp_path)
    loaded = LatentWorldModelPolicy.from_pretrained(tmp_path).eval()
    policy.eval()
    assert loaded.config.encoder_prior == "dynamics" and loaded.config.w_one_step == 1.0
    torch.testing.assert_close(
        loaded.model.encode_sequence(images, actions), policy.model.encode_sequence(images, actions)
    )


@pytest.mark.parametrize("encoder_prior", ["none", "dynamics"])
def test_proprio_in_latent_makes_the_first_coordinates_the_measured_state(encoder_prior) -> None:
    """With proprio_in_latent, x_k[:, :p] is the chosen state entries as measured, the rest is encoded, and
    the filter's tracker and a saved copy give the same latents."""
    from idbf_lr.filters.latent import LatentTracker

    torch.manual_seed(0)
    config = tiny_config(
        latent_dim=3, proprio_state_indices=(1,), proprio_in_latent=True, encoder_prior=encoder_prior
    )
    policy = LatentWorldModelPolicy(config).eval()
    images, actions = random_sequences(config, batch=2)
    states = torch.randn(2, config.sequence_length, 2)
    latents = policy.model.encode_sequence(images, actions, states)
    assert latents.shape == (2, config.sequence_length, 3)
    torch.testing.assert_close(latents[..., 0], states[..., 1])
    other = states.clone()
    other[..., 1] += 1.0
    assert not torch.allclose(policy.model.encode_sequence(images, actions, other)[..., 1:], latents[..., 1:])
    tracker = LatentTracker(policy.model)
    for k in range(images.shape[1]):
        x = tracker.encode(images[:, k], states[:, k])
        torch.testing.assert_close(x, latents[:, k])
        tracker.commit(x, actions[:, k])
    loss, _ = policy.model.loss(images, actions, states=states)
    assert torch.isfinite(loss)


@pytest.mark.parametrize(
    ("overrides", "match"),
    [
        ({"proprio_in_latent": True}, "proprio_in_latent"),
        ({"proprio_in_latent": True, "proprio_state_indices": (0, 1)}, "latent_dim 2"),
    ],
)
def test_proprio_in_latent_needs_state_entries_and_room_in_the_latent(overrides, match) -> None:
    with pytest.raises(ValueError, match=match):
        tiny_config(**overrides)


def test_a_world_model_in_the_datas_units_is_the_same_model_as_one_on_normalised_data() -> None:
    """With action_offset / action_scale and state_offset / state_scale (pixels here), the model on data in
    those units equals, weight for weight, the model without them on the normalised data: latents, the
    loss, f and g (for u in the data's units), predictions; and measured_state converts back."""
    torch.manual_seed(0)
    common = {
        "latent_dim": 3,
        "proprio_state_indices": (0, 1),
        "proprio_in_latent": False,
        "ensemble_size": 2,
    }
    plain = LatentWorldModelPolicy(tiny_config(**common)).eval()
    # A first frame's u_prev is 0 in the data's units (as a tracker's reset), so the sequences compare with
    # no action offset; f, g and predictions below take one.
    units = {"action_offset": (0.0, 0.0), "action_scale": (48.0, 0.25)}
    units |= {"state_offset": (30.0, -2.0), "state_scale": (10.0, 0.1)}
    scaled = LatentWorldModelPolicy(tiny_config(**common, **units)).eval()
    scaled.load_state_dict(plain.state_dict())  # the units are no weights: the same keys load
    images, actions = random_sequences(plain.config, batch=2)
    states = torch.randn(2, plain.config.sequence_length, 2)
    a_off, a_scale = torch.tensor(units["action_offset"]), torch.tensor(units["action_scale"])
    s_off, s_scale = torch.tensor(units["state_offset"]), torch.tensor(units["state_scale"])
    actions_px, states_px = a_off + a_scale * actions, s_off + s_scale * states
    with torch.no_grad():
        latents = plain.model.encode_sequence(images, actions, states)
        torch.testing.assert_close(scaled.model.encode_sequence(images, actions_px, states_px), latents)
        torch.testing.assert_close(
            scaled.model.loss(images, actions_px, states=states_px)[0],
            plain.model.loss(images, actions, states=states)[0],
        )
        x = latents[:, 0]
        units["action_offset"] = (48.0, 0.5)
        scaled = LatentWorldModelPolicy(tiny_config(**common, **units)).eval()
        scaled.load_state_dict(plain.state_dict())
        a_off = torch.tensor(units["action_offset"])
        actions_px = a_off + a_scale * actions
        f, g = plain.model.dynamics(x)
        f_px, g_px = scaled.model.dynamics(x)
        u = actions[:, 0]
        torch.testing.assert_close(
            f_px + (g_px @ (a_off + a_scale * u).unsqueeze(-1)).squeeze(-1),
            f + (g @ u.unsqueeze(-1)).squeeze(-1),
        )
        torch.testing.assert_close(g_px, g / a_scale)
        torch.testing.assert_close(scaled.predict(x, actions_px[:, :3]), plain.predict(x, actions[:, :3]))
        assert not torch.allclose(plain.predict(x, actions_px[:, :3]), plain.predict(x, actions[:, :3]))

    in_latent = LatentWorldModelPolicy(tiny_config(**{**common, "proprio_in_latent": True, **units})).eval()
    x = in_latent.model.encode(images[:, 0], torch.zeros(2, 3), torch.zeros(2, 2), states_px[:, 0])
    torch.testing.assert_close(x[:, :2], states[:, 0])  # the measured coordinates, normalised
    torch.testing.assert_close(in_latent.model.measured_state(x), states_px[:, 0])


@pytest.mark.parametrize(
    ("overrides", "match"),
    [
        ({"action_offset": (0.0,), "action_scale": (1.0, 1.0)}, "one entry each"),
        ({"action_offset": (0.0, 0.0), "action_scale": (1.0, 0.0)}, "action_scale.*> 0"),
        ({"action_offset": (0.0, 0.0, 0.0), "action_scale": (1.0, 1.0, 1.0)}, "action.*has 2"),
        ({"state_offset": (0.0,), "state_scale": (1.0,)}, "proprio_state_indices"),
    ],
)
def test_units_that_do_not_fit_the_data_are_a_one_line_error(overrides, match) -> None:
    with pytest.raises(ValueError, match=match):
        LatentWorldModelPolicy(tiny_config(**overrides))
