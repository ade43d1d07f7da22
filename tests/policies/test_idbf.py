"""iDBF: each L_iDBF term by hand, the contrastive sampler, gradients, and training through lerobot-train."""

from __future__ import annotations

import math

import pytest
import torch

from idbf_lr.certificate import ClassK
from idbf_lr.policies.idbf.configuration_idbf import IDBFConfig
from idbf_lr.policies.idbf.loss import idbf_loss_terms
from idbf_lr.policies.idbf.modeling_idbf import IDBFPolicy
from idbf_lr.policies.loading import LoadedPolicy
from tests.policies.conftest import run_lerobot_train_sequences
from tests.tiny_models import tiny_idbf_config

IMG, STATE = "observation.image", "observation.state"


def tiny_config(**overrides) -> IDBFConfig:
    return tiny_idbf_config(**{"T_pred": 2, "N_dyn": 2, **overrides})


def test_each_idbf_term_matches_a_hand_computation():
    b_safe = torch.tensor([0.3, 0.05, -0.2])
    b_unsafe = torch.tensor([-0.5, 0.0])
    lie = torch.tensor([0.0, 0.1, -0.4])
    terms = idbf_loss_terms(
        b_safe, b_unsafe, lie, eps_safe=0.1, eps_unsafe=0.2, eps_ascent=0.05, gamma=ClassK(alpha=2.0)
    )
    # safe: [0.1 - B]+ = 0, 0.05, 0.3 -> mean 0.35 / 3
    assert terms["safe"].item() == pytest.approx(0.35 / 3)
    # unsafe: [0.2 + B]+ = 0, 0.2 -> mean 0.1
    assert terms["unsafe"].item() == pytest.approx(0.1)
    # ascent: [0.05 - (lie + 2 B)]+ = [0.05 - 0.6]+, [0.05 - 0.2]+, [0.05 - (-0.8)]+ = 0, 0, 0.85
    assert terms["ascent"].item() == pytest.approx(0.85 / 3)


def test_no_kept_candidates_gives_a_zero_unsafe_term():
    terms = idbf_loss_terms(torch.ones(2), torch.zeros(0), torch.zeros(2), 0.1, 0.1, 0.1, ClassK())
    assert terms["unsafe"].item() == 0.0


def record_rand(monkeypatch) -> dict:
    """Patch torch.rand to keep its last draw under ``["u"]`` (the sampler's uniform candidates in [0, 1))."""
    captured = {}
    original_rand = torch.rand

    def recording_rand(*shape, **kwargs):
        captured["u"] = original_rand(*shape, **kwargs)
        return captured["u"]

    monkeypatch.setattr(torch, "rand", recording_rand)
    return captured


def test_contrastive_sampler_keeps_exactly_the_low_density_candidates(monkeypatch):
    torch.manual_seed(0)
    policy = IDBFPolicy(tiny_config(num_candidates=32, density_threshold=0.25, contrastive_steps=3))
    # A fake BC density: pi(u | s) = 1 where u_0 > 0, else 0.01 (only the sign of u_0 matters).
    fake = lambda condition, candidates: torch.where(candidates[..., 0] > 0, 0.0, math.log(0.01))  # noqa: E731
    monkeypatch.setattr(policy.sampler, "candidate_log_density", fake)
    captured = record_rand(monkeypatch)
    x_safe = torch.randn(5, policy.latent_dim)
    x_unsafe, kept_fraction, *_ = policy.sampler.sample(x_safe, torch.zeros(5, 2))
    candidates = captured["u"] * 2 - 1
    low = candidates[..., 0] <= 0
    assert x_unsafe.shape == (int(low.sum()), policy.latent_dim)
    assert kept_fraction.item() == pytest.approx(low.float().mean().item())
    rows, cols = low.nonzero(as_tuple=True)
    expected = policy.model.predict(x_safe[rows], candidates[rows, cols].unsqueeze(1).expand(-1, 3, -1))[
        :, -1
    ]
    torch.testing.assert_close(x_unsafe, expected)
    assert not x_unsafe.requires_grad  # samples are data for B, not a path into the world model


def leave_where_u0_is_positive(x0: torch.Tensor, u_seq: torch.Tensor) -> torch.Tensor:
    """A fake ``predict``: u_0 > 0 leaves the data by 100 latent units over the horizon, u_0 <= 0 stays put."""
    away = (u_seq[:, :1, :1] > 0).float() * 100.0
    steps = torch.arange(u_seq.shape[1] + 1, dtype=x0.dtype).view(1, -1, 1)
    return x0.unsqueeze(1) + away * steps / u_seq.shape[1]


def test_support_test_drops_candidates_that_land_back_on_the_data(monkeypatch):
    torch.manual_seed(0)
    policy = IDBFPolicy(tiny_config(num_candidates=16, support_margin=0.5, contrastive_steps=2))
    monkeypatch.setattr(policy.sampler, "candidate_log_density", lambda c, u: torch.full(u.shape[:-1], -50.0))
    monkeypatch.setattr(policy.sampler.world_model, "predict", leave_where_u0_is_positive)
    captured = record_rand(monkeypatch)
    x_safe = torch.randn(6, policy.latent_dim)
    samples = policy.sampler.sample(x_safe, torch.zeros(6, 2))
    leaves = captured["u"][..., 0] * 2 - 1 > 0
    assert samples.x_unsafe.shape[0] == int(leaves.sum())
    assert (samples.x_unsafe - x_safe.mean(0)).norm(dim=1).min() > 50  # only the far ones
    assert samples.kept_fraction.item() == 1.0
    assert samples.support_fraction.item() == pytest.approx(leaves.float().mean().item())
    # Off by default (the paper): every kept candidate is an x_unsafe.
    plain = IDBFPolicy(tiny_config(num_candidates=16, contrastive_steps=2))
    monkeypatch.setattr(plain.sampler, "candidate_log_density", lambda c, u: torch.full(u.shape[:-1], -50.0))
    assert plain.sampler.sample(x_safe, torch.zeros(6, 2)).x_unsafe.shape[0] == 6 * 16


def test_density_quantile_keeps_the_least_likely_candidates_that_land_off_the_data(monkeypatch):
    """A BC density that keeps nothing under its threshold (nav's camera-only density is flat): with
    density_quantile the batch's least likely quarter is kept, and only those landing off the data stay."""
    torch.manual_seed(0)
    policy = IDBFPolicy(tiny_config(num_candidates=16, contrastive_steps=2, density_quantile=0.25))
    # log density above the threshold everywhere, lowest where u_1 is lowest.
    monkeypatch.setattr(policy.sampler, "candidate_log_density", lambda c, u: 5.0 + u[..., 1])
    monkeypatch.setattr(policy.sampler.world_model, "predict", leave_where_u0_is_positive)
    condition = torch.zeros(8, 2)
    first = policy.sampler.sample(torch.randn(8, policy.latent_dim), condition)
    assert first.x_unsafe.shape[0] == 0  # an empty support bank: nothing to test rank-kept candidates against
    captured = record_rand(monkeypatch)
    x_safe = torch.randn(8, policy.latent_dim)
    samples = policy.sampler.sample(x_safe, condition)
    u = captured["u"] * 2 - 1
    least_likely = u[..., 1] <= u[..., 1].flatten().kthvalue(32).values  # 0.25 of 8 x 16
    expected = least_likely & (u[..., 0] > 0)
    assert samples.kept_fraction.item() == 0.0
    assert samples.x_unsafe.shape[0] == int(expected.sum()) > 0
    assert samples.rank_fraction.item() == pytest.approx(expected.float().mean().item())
    assert (samples.x_unsafe - x_safe.mean(0)).norm(dim=1).min() > 50  # only the ones that left


def test_density_quantile_changes_nothing_where_the_threshold_keeps_enough(monkeypatch):
    """Where the threshold keeps at least density_quantile of the batch, the samples are the threshold's."""
    fake = lambda condition, candidates: torch.where(candidates[..., 0] > -0.5, math.log(0.01), 0.0)  # noqa: E731
    x_safe, runs = torch.randn(6, 6), []
    for quantile in (0.0, 0.5):
        torch.manual_seed(0)
        policy = IDBFPolicy(tiny_config(num_candidates=16, density_quantile=quantile, density_threshold=0.25))
        monkeypatch.setattr(policy.sampler, "candidate_log_density", fake)
        runs.append(
            [policy.sampler.sample(x_safe[:, : policy.latent_dim], torch.zeros(6, 2)) for _ in range(2)]
        )
    for plain, ranked in zip(*runs, strict=True):
        torch.testing.assert_close(plain.x_unsafe, ranked.x_unsafe)
        assert ranked.rank_fraction.item() == 0.0 and ranked.kept_fraction.item() > 0.5
    with pytest.raises(ValueError, match="density_quantile"):
        tiny_config(density_quantile=1.0)


def test_support_bank_keeps_the_latest_latents_and_scales_by_their_spread():
    from idbf_lr.policies.idbf.sampler import LatentSupportBank

    bank = LatentSupportBank(size=4)
    bank.add(torch.tensor([[0.0, 0.0], [100.0, 0.0]]))
    bank.add(torch.tensor([[0.0, 2.0], [0.0, -2.0], [2.0, 0.0]]))
    latest = torch.tensor([[100.0, 0.0], [0.0, 2.0], [0.0, -2.0], [2.0, 0.0]])
    torch.testing.assert_close(bank.latents, latest)  # the oldest (0, 0) was dropped
    query = torch.tensor([[0.0, 2.0], [0.0, 6.0]])
    mean, std = latest.mean(0), latest.std(0)
    expected = torch.cdist((query - mean) / std, (latest - mean) / std).min(1).values
    torch.testing.assert_close(bank.distance(query), expected)
    assert bank.distance(query)[0].item() == pytest.approx(0.0, abs=1e-6)
    with pytest.raises(ValueError, match="support_margin"):
        tiny_config(support_margin=-1.0)


def test_uniform_horizon_puts_each_sample_on_its_candidates_path(monkeypatch):
    torch.manual_seed(0)
    policy = IDBFPolicy(
        tiny_config(
            num_candidates=8, contrastive_steps=6, contrastive_horizon="uniform", dynamics_hidden_dims=()
        )
    )
    monkeypatch.setattr(policy.sampler, "candidate_log_density", lambda c, u: torch.full(u.shape[:-1], -10.0))
    x_safe = torch.randn(4, policy.latent_dim)
    rng_state = torch.get_rng_state()
    x_unsafe, *_ = policy.sampler.sample(x_safe, torch.zeros(4, 2))
    assert x_unsafe.shape == (32, policy.latent_dim)
    # Every sample is some 1..6-step prediction from its own start; not all share one horizon.
    torch.set_rng_state(rng_state)  # the sampler's first draw: the candidates
    candidates = torch.rand(4, 8, 2) * 2 - 1
    paths = policy.model.predict(
        x_safe.repeat_interleave(8, 0), candidates.reshape(32, 1, 2).expand(-1, 6, -1)
    )  # (32, 7, d)
    distance = (paths[:, 1:] - x_unsafe[:, None]).norm(dim=-1)  # (32, 6)
    assert torch.all(distance.min(dim=1).values < 1e-5)
    assert len(set(distance.argmin(dim=1).tolist())) > 1


def keep_every_candidate_batch(policy: IDBFPolicy, monkeypatch) -> dict[str, torch.Tensor]:
    """Make the BC density keep every candidate (state-conditioned) and return a random sequence batch."""
    monkeypatch.setattr(policy.sampler, "candidate_log_density", lambda c, u: torch.full(u.shape[:-1], -10.0))

    class _FakeBC:
        class config:  # noqa: N801
            condition_on = "state"

    monkeypatch.setattr(policy.sampler, "bc_density", lambda: LoadedPolicy(_FakeBC, None, None))
    length = policy.config.sequence_length
    return {
        IMG: torch.rand(2, length, 3, 64, 64),
        "action": torch.rand(2, length, 2) * 2 - 1,
        STATE: torch.rand(2, length, 2),
    }


def test_joint_loss_reaches_the_barrier_and_every_world_model_part(monkeypatch):
    torch.manual_seed(0)
    policy = IDBFPolicy(tiny_config(num_candidates=4))
    batch = keep_every_candidate_batch(policy, monkeypatch)
    loss, logs = policy(batch)
    loss.backward()
    assert logs["kept_fraction"] == 1.0
    for name, parameter in policy.named_parameters():
        assert parameter.grad is not None and parameter.grad.abs().sum() > 0, name
    assert {"loss_safe", "loss_unsafe", "loss_ascent", "loss_dyn", "kept_fraction"} <= set(logs)


def test_training_warns_once_when_the_density_threshold_keeps_no_candidate(monkeypatch, caplog):
    """A BC density under which no candidate is unlikely (nav's camera-only data) gives the barrier no off-data
    samples: the first logged batch that keeps none says so, once; a batch that keeps some does not."""
    import logging

    torch.manual_seed(0)
    policy = IDBFPolicy(tiny_config(num_candidates=4, log_terms_freq=1, freeze_world_model=True)).train()
    batch = keep_every_candidate_batch(policy, monkeypatch)
    with caplog.at_level(logging.WARNING):
        policy(batch)
    assert not [r for r in caplog.records if "kept no candidate" in r.getMessage()]
    monkeypatch.setattr(policy.sampler, "candidate_log_density", lambda c, u: torch.full(u.shape[:-1], 10.0))
    with caplog.at_level(logging.WARNING):
        for _ in range(3):
            _, logs = policy(batch)
    assert logs["kept_fraction"] == 0.0
    warnings = [r.getMessage() for r in caplog.records if "kept no candidate" in r.getMessage()]
    assert warnings == [
        "idbf batch 2: the density threshold kept no candidate action (kept_fraction 0, rank_fraction 0), so the "
        "barrier got no off-data samples; if that lasts it learns nothing of what lies off the data (a BC density "
        "that is the same at every frame does this; --policy.density_quantile keeps the least likely candidates "
        "anyway: docs/own-dataset.md)"
    ]


def test_frozen_world_model_trains_only_the_barrier(monkeypatch):
    torch.manual_seed(0)
    policy = IDBFPolicy(tiny_config(num_candidates=4, freeze_world_model=True))
    batch = keep_every_candidate_batch(policy, monkeypatch)
    before = {k: v.clone() for k, v in policy.model.state_dict().items()}
    policy.train()
    assert not policy.model.training and policy.barrier_net.training
    loss, logs = policy(batch)
    loss.backward()
    assert logs["loss_dyn"] == 0.0
    assert {id(p) for p in policy.get_optim_params()} == {id(p) for p in policy.barrier_net.parameters()}
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in policy.barrier_net.parameters())
    assert all(p.grad is None for p in policy.model.parameters())
    for k, v in policy.model.state_dict().items():
        torch.testing.assert_close(v, before[k])


def test_closed_form_barrier_gradient_matches_autograd_on_tiny_latents():
    torch.manual_seed(0)
    policy = IDBFPolicy(tiny_config())
    x = torch.randn(7, policy.latent_dim) * 0.05 + 1.0
    value, grad = policy.barrier_with_gradient(x)
    auto_value, auto_grad = policy.barrier_net.value_and_gradient(x, create_graph=True)
    torch.testing.assert_close(value, auto_value.detach())
    torch.testing.assert_close(grad, auto_grad.detach())


def test_an_older_checkpoint_with_an_identity_input_standardisation_loads_and_any_other_is_refused(tmp_path):
    """Older checkpoints saved the buffers of a removed barrier-input standardisation: dropped when they are
    the identity (B unchanged), a one-line ValueError naming the variant otherwise."""
    from safetensors.torch import load_file, save_file

    torch.manual_seed(0)
    policy = IDBFPolicy(tiny_config()).eval()
    policy.save_pretrained(tmp_path)
    weights = tmp_path / "model.safetensors"
    d = policy.latent_dim
    state = load_file(weights)
    state |= {
        "barrier_net.input_mean": torch.zeros(d),
        "barrier_net.input_std": torch.ones(d),
        "barrier_net.input_normalization_fitted": torch.ones((), dtype=torch.bool),
    }
    save_file(state, weights)
    loaded = IDBFPolicy.from_pretrained(tmp_path)
    assert not any(k.startswith("barrier_net.input_") for k in loaded.state_dict())
    x = torch.randn(5, d)
    torch.testing.assert_close(loaded.barrier(x), policy.barrier(x), rtol=0, atol=0)
    state["barrier_net.input_std"] = torch.full((d,), 2.0)
    save_file(state, weights)
    with pytest.raises(ValueError, match="normalize_barrier_input.*removed") as info:
        IDBFPolicy.from_pretrained(tmp_path)
    assert "\n" not in str(info.value)


def test_barrier_envelope_tracks_the_training_latents_and_bounds_the_safe_set(monkeypatch, tmp_path):
    torch.manual_seed(0)
    config = tiny_config(
        num_candidates=4, freeze_world_model=True, barrier_envelope_weight=0.5, barrier_envelope_momentum=0.5
    )
    policy = IDBFPolicy(config).train()
    barrier = policy.barrier_net
    first = keep_every_candidate_batch(policy, monkeypatch)
    policy(first)
    with torch.no_grad():
        latents = policy.model.encode_sequence(first[IMG], first["action"]).flatten(0, 1)
    torch.testing.assert_close(barrier.envelope_mean, latents.mean(0))  # the first batch sets them
    torch.testing.assert_close(barrier.envelope_covariance, torch.cov(latents.T))
    barrier.observe(latents + 1.0)  # later batches move them by the momentum
    torch.testing.assert_close(barrier.envelope_mean, latents.mean(0) + 0.5)
    torch.testing.assert_close(  # the inverse, up to its small relative ridge
        barrier.envelope_precision @ barrier.envelope_covariance,
        torch.eye(policy.latent_dim),
        atol=1e-2,
        rtol=0,
    )
    # The envelope averages the weight over the latents it was fitted on ...
    fresh = IDBFPolicy(config).barrier_net
    fresh.observe(latents)
    penalty, _ = fresh.envelope(latents)
    assert penalty.mean().item() == pytest.approx(0.5 * (len(latents) - 1) / len(latents), rel=1e-2)
    # ... and dominates the MLP far from them: B < 0 in every direction.
    directions = torch.nn.functional.normalize(torch.randn(64, policy.latent_dim), dim=-1)
    far = barrier.envelope_mean + 1e3 * directions * barrier.envelope_covariance.diagonal().sqrt()
    assert (policy.barrier(far) < 0).all()
    value, grad = policy.barrier_with_gradient(far[:5] * 1e-3)  # closed form == autograd, envelope included
    auto_value, auto_grad = barrier.value_and_gradient(far[:5] * 1e-3, create_graph=True)
    torch.testing.assert_close(value, auto_value.detach())
    torch.testing.assert_close(grad, auto_grad.detach())
    policy.save_pretrained(tmp_path)  # the statistics are saved with the weights
    reloaded = IDBFPolicy.from_pretrained(tmp_path)
    torch.testing.assert_close(reloaded.barrier_net.envelope_precision, barrier.envelope_precision)
    torch.testing.assert_close(reloaded.barrier(far[:5]), policy.barrier(far[:5]))
    assert "barrier_net.envelope_mean" not in IDBFPolicy(tiny_config()).state_dict()  # default: none
    torch.testing.assert_close(barrier.envelope_precision, barrier.envelope_precision.T)
    before = barrier.envelope_mean.clone()
    poisoned = latents.clone()
    poisoned[0] = float("nan")
    barrier.observe(poisoned)  # non-finite rows are skipped, the statistics stay finite
    assert torch.isfinite(barrier.envelope_precision).all() and not torch.equal(barrier.envelope_mean, before)


def test_an_envelope_config_on_a_checkpoint_without_one_warns(tmp_path, caplog):
    IDBFPolicy(tiny_config()).save_pretrained(tmp_path)
    from lerobot.configs.policies import PreTrainedConfig

    config = PreTrainedConfig.from_pretrained(tmp_path)
    config.barrier_envelope_weight = 0.1
    with caplog.at_level("WARNING"):
        IDBFPolicy.from_pretrained(tmp_path, config=config)
    assert "no fitted envelope statistics" in caplog.text


def test_bad_idbf_values_raise_value_errors_naming_them():
    with pytest.raises(ValueError, match="contrastive_horizon"):
        tiny_config(contrastive_horizon="random")
    with pytest.raises(ValueError, match="threshold_mode"):
        tiny_config(threshold_mode="magic")
    with pytest.raises(ValueError, match="density_threshold"):
        tiny_config(density_threshold=0.0)
    with pytest.raises(ValueError, match="eps_unsafe"):
        tiny_config(eps_unsafe=-1.0)
    with pytest.raises(ValueError, match="barrier_envelope_weight"):
        tiny_config(barrier_envelope_weight=-0.1)
    with pytest.raises(ValueError, match="barrier_envelope_momentum"):
        tiny_config(barrier_envelope_momentum=0.0)
    with pytest.raises(ValueError, match="candidate_box_scale"):
        tiny_config(candidate_box_scale=0.5)


def test_candidates_come_from_the_action_box_widened_about_its_centre():
    config = tiny_config(action_low=[-0.6, 0.0], action_high=[0.6, 1.0], candidate_box_scale=2.0)
    assert config.candidate_box == ([-1.2, -0.5], [1.2, 1.5])
    assert config.action_box == ([-0.6, 0.0], [0.6, 1.0])  # the filter's box stays the data's
    policy = IDBFPolicy(config)
    candidates = policy.sampler.draw_candidates(4000)
    low, high = candidates.flatten(0, 1).amin(0), candidates.flatten(0, 1).amax(0)
    assert torch.all(low >= torch.tensor([-1.2, -0.5])) and torch.all(high <= torch.tensor([1.2, 1.5]))
    assert low[0] < -1.1 and high[1] > 1.4  # beyond the data's own range


def test_training_without_a_bc_checkpoint_names_the_missing_flag():
    policy = IDBFPolicy(tiny_config())
    with pytest.raises(ValueError, match="bc_density_path"):
        policy.sampler.bc_density()


def test_lerobot_train_trains_idbf_warm_started_and_it_reloads(trained_runs, random_nav_dataset, tmp_path):
    bc = trained_runs["bc_density"].checkpoint(4)
    world_model = trained_runs["latent_world_model"].checkpoint(4)
    out = tmp_path / "idbf"
    argv = [
        "--policy.type=idbf",
        f"--policy.bc_density_path={bc}",
        f"--policy.world_model_path={world_model}",
        "--policy.T_pred=2",
        "--policy.N_dyn=2",
        "--policy.num_candidates=4",
        "--policy.log_terms_freq=1",
        f"--dataset.repo_id={random_nav_dataset.repo_id}",
        f"--dataset.root={random_nav_dataset.root}",
        "--policy.push_to_hub=false",
        "--policy.device=cpu",
        "--steps=2",
        "--save_freq=2",
        "--log_freq=1",
        "--batch_size=4",
        f"--output_dir={out}",
        "--wandb.enable=false",
        "--num_workers=0",
    ]
    (log,) = run_lerobot_train_sequences([[argv]])[0]
    # Each L_iDBF term and the kept fraction reach the console (lerobot-train itself prints only the total).
    assert "idbf batch 2:" in log
    terms = ("loss_safe", "loss_unsafe", "loss_ascent", "kept_fraction", "rank_fraction", "rank_batches")
    assert all(f"{term}:" in log for term in terms)
    checkpoint = out / "checkpoints" / "000002" / "pretrained_model"
    policy = IDBFPolicy.from_pretrained(checkpoint)
    assert policy.config.ensemble_size == 2  # the warm start's architecture was adopted
    assert policy.config.world_model_path is None
    x = policy.encode_still(torch.rand(3, 3, 64, 64))
    assert policy.barrier(x).shape == (3,)


@pytest.mark.parametrize("threshold_mode", ["density", "ratio"])
def test_eval_barrier_report_on_held_out_episodes(trained_runs, random_nav_dataset, threshold_mode):
    """`idbf-lr eval-barrier`'s report: every figure present and in range, with the real BC checkpoint."""
    import numpy as np

    from idbf_lr.eval.barrier import barrier_report

    torch.manual_seed(0)
    policy = IDBFPolicy(
        tiny_config(
            bc_density_path=str(trained_runs["bc_density"].checkpoint(4)),
            threshold_mode=threshold_mode,
            density_threshold=0.5,
            num_candidates=8,
        )
    )
    report = barrier_report(
        policy,
        random_nav_dataset.repo_id,
        random_nav_dataset.root,
        "nav",
        num_collision=16,
        holdout_fraction=1.0,
    )
    assert report["episodes"] == 3
    assert report["b_data"]["n"] == 60 and report["b_still_collision"]["n"] == 16
    assert report["b_still_reached_collision"]["n"] == 16
    for key in ("b_data", "b_still_safe", "b_still_collision", "b_still_reached_collision"):
        q = report[key]
        assert q["q5"] <= q["q25"] <= q["q50"] <= q["q75"] <= q["q95"], key
    for key in ("auc_safe_vs_collision", "auc_safe_vs_reached_collision", "kept_fraction"):
        assert 0.0 <= report[key] <= 1.0, key
    # One contrastive sample per kept candidate (60 frames x 8 candidates drawn).
    assert report["b_contrastive"]["n"] == 0 or np.isfinite(report["b_contrastive"]["mean"])
    assert report["b_contrastive"].get("n", 0) <= 60 * 8
    assert report["frames_near"] + report["frames_far"] <= 60


def test_eval_barrier_tells_the_env_from_the_dataset(random_nav_dataset, random_driving_dataset, tmp_path):
    from idbf_lr.data.collect import env_of_dataset

    assert env_of_dataset(str(random_nav_dataset.root)) == "nav"
    assert env_of_dataset(str(random_driving_dataset.root)) == "driving"
    with pytest.raises(FileNotFoundError, match="meta/info.json"):
        env_of_dataset(str(tmp_path))


def test_an_idbf_on_a_world_model_checkpoint_adopts_how_its_encoder_reads_and_recurses(tmp_path):
    """world_model_path: the barrier's policy takes the world model's encoder variant (proprioception, the
    dynamics prior) and weights, so it encodes exactly as the world model does."""
    from idbf_lr.policies.latent_world_model.modeling_latent_world_model import LatentWorldModelPolicy
    from tests.policies.test_latent_world_model import tiny_config as tiny_world_model_config

    torch.manual_seed(0)
    variant = {
        "proprio_state_indices": (1,),
        "proprio_in_latent": True,
        "encoder_prior": "dynamics",
        "latent_dim": 3,
        "dt": 0.02,
    }
    world_model = LatentWorldModelPolicy(tiny_world_model_config(**variant)).eval()
    world_model.save_pretrained(tmp_path)
    features = dict(world_model.config.input_features)
    idbf = IDBFPolicy(
        tiny_config(
            world_model_path=str(tmp_path),
            input_features=features,
            conv_channels=world_model.config.conv_channels,
            decoder_channels=world_model.config.decoder_channels,
        )
    ).eval()
    for name, value in variant.items():
        assert getattr(idbf.config, name) == value
    images = torch.rand(2, 4, 3, 8, 8)
    actions = torch.rand(2, 4, 2) * 2 - 1
    states = torch.randn(2, 4, 2)
    torch.testing.assert_close(
        idbf.model.encode_sequence(images, actions, states),
        world_model.model.encode_sequence(images, actions, states),
    )
