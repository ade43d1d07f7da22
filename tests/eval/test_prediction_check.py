"""The prediction check: the gate before tuning a barrier, on both envs, and its linear probes."""

from __future__ import annotations

import json

import numpy as np
import pytest

from idbf_lr.cli import main
from idbf_lr.eval.prediction_check import prediction_check
from idbf_lr.eval.prediction_check.metrics import linear_probe_r2
from idbf_lr.policies.loading import load_policy
from tests.test_golden_outputs import REPO


def test_linear_probe_r2_is_one_for_a_linear_quantity_and_low_for_noise():
    rng = np.random.default_rng(0)
    latents = rng.normal(size=(200, 3))
    targets = np.stack([latents @ np.array([1.0, -2.0, 0.5]) + 3.0, rng.normal(size=200)], axis=1)
    fit = np.arange(200) % 2 == 0
    r2 = linear_probe_r2(latents, targets, fit)
    assert r2[0] == pytest.approx(1.0) and r2[1] < 0.1


@pytest.mark.parametrize("env", ["nav", "driving"])
def test_prediction_check_reports_the_gate(env, request):
    repo_id, root = request.getfixturevalue(f"tiny_{env}_dataset")
    policy = load_policy(REPO / "policies" / env / "idbf", "idbf").policy
    report = prediction_check(policy, repo_id, root, env, drives=4, horizon=30)
    assert report["drives"] == 4 and report["tries"] >= 4
    assert set(report["ahead"]) == {"1", "5", "10"} and set(report["latent_ahead"]) == {"1", "5", "10"}
    if env == "nav":  # the nav world model passes the gate: it foresees where the latent goes
        assert report["latent_ahead"]["5"]["correlation"] > 0.8
    assert set(report["probe_r2"]) == ({"x", "y"} if env == "nav" else {"speed", "steering"})
    lie = report["lie_derivative_vs_observed"]["correlation_median"]
    assert lie is None or -1.0 <= lie <= 1.0
    assert report["gate"]["passed"] == (
        lie is not None and lie >= 0.9 and all(v >= 0.9 for v in report["probe_r2"].values())
    )


def test_eval_model_prediction_check_prints_json(tiny_nav_dataset, capsys):
    repo_id, root = tiny_nav_dataset
    argv = ["eval-model", "--policy", str(REPO / "policies" / "nav" / "idbf"), "--root", str(root)]
    main([*argv, "--repo-id", repo_id, "--holdout-fraction", "1.0", "--prediction-check", "--drives", "2"])
    report = json.loads(capsys.readouterr().out)
    assert report["env"] == "nav" and report["drives"] == 2 and "gate" in report


def test_prediction_check_of_a_bare_world_model_with_warmup(tiny_driving_dataset):
    """The world model's own gate (before any barrier): latent velocity and probes, history encoded first."""
    repo_id, root = tiny_driving_dataset
    idbf = load_policy(REPO / "policies" / "driving" / "idbf", "idbf").policy

    class WorldModelOnly:  # what a latent_world_model checkpoint offers: no barrier
        config, model = idbf.config, idbf.model

        def eval(self):
            return self

    report = prediction_check(WorldModelOnly(), repo_id, root, "driving", drives=3, horizon=30, warmup=5)
    assert report["checked"] == "world_model" and report["warmup_frames"] == 5
    assert "lie_derivative_vs_observed" not in report and "ahead" not in report
    for n in ("1", "5", "10"):
        assert (
            -1.0 <= report["latent_ahead"][n]["correlation"] <= 1.0
            and report["latent_ahead"][n]["values"] > 0
        )
    velocity = report["latent_velocity_vs_observed"]["correlation_median"]
    assert velocity is not None and -1.0 <= velocity <= 1.0
    assert report["gate"]["passed"] == (
        velocity >= 0.9 and all(v >= 0.9 for v in report["probe_r2"].values())
    )


def test_prediction_check_refuses_a_warmup_longer_than_every_episode(tiny_nav_dataset):
    repo_id, root = tiny_nav_dataset
    policy = load_policy(REPO / "policies" / "nav" / "idbf", "idbf").policy
    with pytest.raises(ValueError, match="warm-up of 10000 frames"):
        prediction_check(policy, repo_id, root, "nav", drives=1, warmup=10000)


def testpooled_correlation_of_exact_predictions_is_one_with_slope_one():
    from idbf_lr.eval.prediction_check.metrics import pooled_correlation

    observed = [np.array([0.0, 1.0, 2.0]), np.array([-1.0, 0.5])]
    exact = pooled_correlation(observed, observed)
    assert exact["correlation"] == pytest.approx(1.0) and exact["slope"] == pytest.approx(1.0)
    assert exact["values"] == 5
    halved = pooled_correlation(observed, [0.5 * o for o in observed])
    assert halved["correlation"] == pytest.approx(1.0) and halved["slope"] == pytest.approx(0.5)


def test_the_latent_velocity_test_scores_the_approach_not_the_step_into_the_wall():
    """A model that foresees the drive exactly scores 1 on the approach; the step into the wall (the car
    stopped at the contact point: a jump no smooth model follows) is reported apart."""
    from idbf_lr.eval.prediction_check.metrics import latent_velocity_correlation

    dt = 0.05
    rng = np.random.default_rng(0)
    velocity = rng.normal(size=(12, 3))  # f + g u along the drive, varying
    x_true = np.concatenate([np.zeros((1, 3)), np.cumsum(velocity * dt, axis=0)])
    x_true[-1] = x_true[-2] - 5.0 * velocity[-1] * dt  # the contact: a jump back, not f + g u
    approach, through_contact = latent_velocity_correlation(x_true, velocity, dt)
    assert approach == pytest.approx(1.0)
    assert through_contact < 0.8


def test_latent_drift_is_zero_for_stationary_latents_and_grows_with_a_wander():
    from idbf_lr.eval.prediction_check.metrics import latent_drift

    rng = np.random.default_rng(0)
    stationary = rng.normal(size=(10, 80, 4))
    assert latent_drift(stationary) < 0.2
    wandering = stationary + np.linspace(0.0, 5.0, 80)[None, :, None]  # a slow drift, 5 std by the end
    assert latent_drift(wandering) > 2.0
    with pytest.raises(ValueError, match="too short"):
        latent_drift(stationary[:, :11])


def test_prediction_check_encodes_as_a_filter_with_finite_memory(tiny_driving_dataset):
    repo_id, root = tiny_driving_dataset
    idbf = load_policy(REPO / "policies" / "driving" / "idbf", "idbf").policy
    plain = prediction_check(idbf, repo_id, root, "driving", drives=2, horizon=30, warmup=12)
    bounded = prediction_check(
        idbf, repo_id, root, "driving", drives=2, horizon=30, warmup=12, memory_frames=8
    )
    assert (plain["memory_frames"], bounded["memory_frames"]) == (0, 8)
    # the same drives (same seed), but past 8 frames the latents differ, and so does every figure
    lie = "lie_derivative_vs_observed"
    assert bounded[lie]["correlation_median"] != plain[lie]["correlation_median"]
    assert -1.0 <= bounded[lie]["correlation_median"] <= 1.0
