"""The prediction check: the gate before tuning a barrier, on both envs, and its linear probes."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from idbf_lr.cli import main
from idbf_lr.eval.prediction_check import prediction_check
from idbf_lr.eval.prediction_check.gate import gate
from idbf_lr.eval.prediction_check.metrics import linear_probe_r2, prediction_figures
from idbf_lr.eval.prediction_check.sampler import Drive
from idbf_lr.policies.loading import load_policy
from tests.test_golden_outputs import REPO


def test_linear_probe_r2_is_one_for_a_linear_quantity_and_low_for_noise():
    rng = np.random.default_rng(0)
    latents = rng.normal(size=(200, 3))
    targets = np.stack([latents @ np.array([1.0, -2.0, 0.5]) + 3.0, rng.normal(size=200)], axis=1)
    fit = np.arange(200) % 2 == 0
    r2 = linear_probe_r2(latents, targets, fit)
    assert r2[0] == pytest.approx(1.0) and r2[1] < 0.1


# What the shipped world models foresee of 4 drives from the tiny datasets (seed 0): nav's Lie derivative
# and latent velocity correlate 0.99 with the observed changes, driving's 0.89 and 0.86; a model that does
# not foresee the drives scores near 0 (``test_the_gate_passes_a_perfect_predictor_and_fails_wrong_ones``).
FORESIGHT_MIN = {"nav": 0.95, "driving": 0.7}


@pytest.mark.parametrize("env", ["nav", "driving"])
def test_prediction_check_of_the_shipped_idbf_finds_its_foresight_and_fails_on_two_probe_drives(env, request):
    repo_id, root = request.getfixturevalue(f"tiny_{env}_dataset")
    policy = load_policy(REPO / "policies" / env / "idbf", "idbf").policy
    report = prediction_check(policy, repo_id, root, env, drives=4, horizon=30)
    assert report["drives"] == 4 and report["tries"] >= 4
    assert set(report["ahead"]) == {"1", "5", "10"} and set(report["latent_ahead"]) == {"1", "5", "10"}
    assert report["lie_derivative_vs_observed"]["correlation_median"] > FORESIGHT_MIN[env]
    assert report["latent_velocity_vs_observed"]["correlation_median"] > FORESIGHT_MIN[env]
    if env == "nav":  # the nav world model foresees where the latent goes over 5 steps too
        assert report["latent_ahead"]["5"]["correlation"] > 0.95
    assert set(report["probe_r2"]) == ({"x", "y"} if env == "nav" else {"speed", "steering"})
    # Probes fitted on 2 drives and scored on the other 2 do not carry over (one probe R^2 far below 0.9),
    # so the gate fails whatever the world model foresees.
    assert min(report["probe_r2"].values()) < 0.5
    assert report["gate"]["passed"] is False


def test_eval_model_prediction_check_prints_json(tiny_nav_dataset, capsys):
    repo_id, root = tiny_nav_dataset
    argv = ["eval-model", "--policy", str(REPO / "policies" / "nav" / "idbf"), "--root", str(root)]
    main([*argv, "--repo-id", repo_id, "--holdout-fraction", "1.0", "--prediction-check", "--drives", "2"])
    report = json.loads(capsys.readouterr().out)
    assert report["env"] == "nav" and report["drives"] == 2 and "gate" in report


def test_prediction_check_of_a_bare_world_model_reports_the_idbf_s_world_model_figures(tiny_driving_dataset):
    """The world model's own gate (before any barrier): latent velocity and probes, history encoded first;
    on the same drives (same seed) they are the figures the iDBF built on that world model gets."""
    repo_id, root = tiny_driving_dataset
    idbf = load_policy(REPO / "policies" / "driving" / "idbf", "idbf").policy

    class WorldModelOnly:  # what a latent_world_model checkpoint offers: no barrier
        config, model = idbf.config, idbf.model

        def eval(self):
            return self

    report = prediction_check(WorldModelOnly(), repo_id, root, "driving", drives=3, horizon=30, warmup=5)
    with_barrier = prediction_check(idbf, repo_id, root, "driving", drives=3, horizon=30, warmup=5)
    assert report["checked"] == "world_model" and report["warmup_frames"] == 5
    assert "lie_derivative_vs_observed" not in report and "ahead" not in report
    for figure in ("tries", "latent_velocity_vs_observed", "latent_ahead", "probe_r2", "latent_drift"):
        assert report[figure] == with_barrier[figure], figure
    assert report["latent_velocity_vs_observed"]["correlation_median"] > 0.7  # foreseen, not by chance
    assert all(report["latent_ahead"][n]["values"] > 0 for n in ("1", "5", "10"))
    # its gate reads the latent velocity (0.87 < 0.9): it fails even where every probe and the drift pass
    passing_otherwise = {
        **report,
        "probe_r2": {"speed": 1.0, "steering": 1.0},
        "latent_drift": {"shift_std": None},
    }
    assert report["latent_velocity_vs_observed"]["correlation_median"] < 0.9
    assert gate(passing_otherwise)["passed"] is False and report["gate"]["passed"] is False


def test_prediction_check_refuses_a_warmup_longer_than_every_episode(tiny_nav_dataset):
    repo_id, root = tiny_nav_dataset
    policy = load_policy(REPO / "policies" / "nav" / "idbf", "idbf").policy
    with pytest.raises(ValueError, match="warm-up of 10000 frames"):
        prediction_check(policy, repo_id, root, "nav", drives=1, warmup=10000)


def test_pooled_correlation_of_exact_predictions_is_one_with_slope_one():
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
    # the drift is measured on whole episodes encoded with the same memory (here: it wanders less)
    assert bounded["latent_drift"]["shift_std"] < plain["latent_drift"]["shift_std"]


# --- the gate on made-up reports and on drives whose dynamics are known --------------------------------


def report_passing_the_gate(checked: str = "idbf") -> dict:
    return {
        "checked": checked,
        "lie_derivative_vs_observed": {"correlation_median": 0.95},
        "latent_velocity_vs_observed": {"correlation_median": 0.95},
        "probe_r2": {"x": 0.95, "y": 0.92},
        "latent_drift": {"shift_std": 0.5},
    }


@pytest.mark.parametrize(
    "checked,figure,key,value,passed",
    [
        ("idbf", None, None, None, True),
        ("idbf", "lie_derivative_vs_observed", "correlation_median", 0.9, True),  # the threshold passes
        ("idbf", "lie_derivative_vs_observed", "correlation_median", 0.89, False),
        ("idbf", "lie_derivative_vs_observed", "correlation_median", None, False),  # no drive measured it
        ("idbf", "latent_velocity_vs_observed", "correlation_median", 0.2, True),  # not the iDBF's figure
        ("idbf", "probe_r2", "y", 0.9, True),
        ("idbf", "probe_r2", "y", 0.89, False),  # one probe is enough to fail
        ("idbf", "latent_drift", "shift_std", 1.0, True),
        ("idbf", "latent_drift", "shift_std", 1.01, False),
        ("idbf", "latent_drift", "shift_std", None, True),  # episodes too short to measure: no test
        ("world_model", "latent_velocity_vs_observed", "correlation_median", 0.89, False),
        ("world_model", "lie_derivative_vs_observed", "correlation_median", 0.2, True),  # no barrier
    ],
)
def test_the_gate_holds_each_threshold(checked, figure, key, value, passed):
    report = report_passing_the_gate(checked)
    if figure is not None:
        report[figure][key] = value
    assert gate(report)["passed"] is passed


DT = 0.05
A = torch.tensor([[-0.5, -2.0], [2.0, -0.5]])  # a decaying rotation: the latent spirals
G = torch.tensor([[1.0, 0.0], [0.3, 1.0]])  # how a 2-D action pushes the latent
C = torch.tensor([1.0, -0.5])  # B(x) = 1 - C . x


class LinearModel:
    """An iDBF with ``dx/dt = A x + G u`` and a linear B, or one of two wrong models of those dynamics:
    ``constant`` (f a constant, g = 0: it foresees nothing) or ``shuffled`` (the right f + g u, at other
    states of the batch)."""

    latent_dim, action_dim = 2, 2

    def __init__(self, wrong: str | None = None) -> None:
        self.wrong = wrong
        self.model = self  # the world model the prediction check reads

    def dynamics(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        n = len(x)
        f, g = x @ A.T, G.expand(n, 2, 2).clone()
        if self.wrong == "constant":
            return torch.full_like(f, 0.3), torch.zeros_like(g)
        if self.wrong == "shuffled":
            return f[torch.randperm(n, generator=torch.Generator().manual_seed(0))], g
        return f, g

    def velocity(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        f, g = self.dynamics(x)
        return f + (g @ u[..., None])[..., 0]

    def ensemble_velocity(self, x: torch.Tensor, u: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """x (B, d), u (B, N, m) -> mean (B, N, d), var (B, N), as ``LatentWorldModel`` answers."""
        b, n = u.shape[:2]
        x_rows = x[:, None].expand(b, n, x.shape[-1]).reshape(b * n, -1)
        return self.velocity(x_rows, u.reshape(b * n, -1)).reshape(b, n, -1), torch.zeros(b, n)

    def predict(self, x0: torch.Tensor, u_seq: torch.Tensor) -> torch.Tensor:
        """x0 (B, d), u_seq (B, T, m) -> (B, T + 1, d): Euler steps of the model's own velocity."""
        states = [x0]
        for k in range(u_seq.shape[1]):
            states.append(states[-1] + DT * self.velocity(states[-1], u_seq[:, k]))
        return torch.stack(states, dim=1)

    def barrier(self, x: torch.Tensor) -> torch.Tensor:
        return 1.0 - x @ C


def drives_of_the_true_dynamics(probes_in_the_latent: bool = True) -> list[Drive]:
    """6 drives of 24 frames, each from a random latent under one held random action, stepped (Euler) by
    the true ``A x + G u``; probe targets linear in the latent, or noise."""
    rng = np.random.default_rng(0)
    drives = []
    for _ in range(6):
        u = torch.from_numpy(rng.uniform(-1.0, 1.0, size=2)).float().expand(24, 2)
        x = [torch.from_numpy(rng.normal(size=2)).float()]
        for k in range(23):
            x.append(x[-1] + DT * (A @ x[-1] + G @ u[k]))
        latents = torch.stack(x)
        targets = latents.numpy() @ np.array([[2.0, 0.0], [-1.0, 1.0]]) + 0.5
        if not probes_in_the_latent:
            targets = rng.normal(size=targets.shape)
        drives.append(Drive(latents=latents, actions=u, probe_targets=targets))
    return drives


def gated(policy: LinearModel, drives: list[Drive]) -> dict:
    report = {"checked": "idbf", **prediction_figures(policy, drives, DT, ["p", "q"])}
    report["latent_drift"] = {"shift_std": None}
    return {**report, "gate": gate(report)}


# the constant model's float32 rates are constant up to rounding: np.corrcoef divides 0 by 0 (NaN, no figure)
@pytest.mark.filterwarnings("ignore:invalid value encountered in divide:RuntimeWarning")
def test_the_gate_passes_a_perfect_predictor_and_fails_wrong_ones():
    perfect = gated(LinearModel(), drives_of_the_true_dynamics())
    assert perfect["lie_derivative_vs_observed"]["correlation_median"] == pytest.approx(1.0, abs=1e-4)
    assert perfect["lie_derivative_vs_observed"]["slope_median"] == pytest.approx(1.0, abs=1e-3)
    assert perfect["latent_velocity_vs_observed"]["correlation_median"] == pytest.approx(1.0, abs=1e-4)
    for n in ("1", "5", "10"):  # Euler predictions of the Euler drives: exact n steps ahead
        assert perfect["latent_ahead"][n]["correlation"] == pytest.approx(1.0, abs=1e-4)
        assert perfect["latent_ahead"][n]["slope"] == pytest.approx(1.0, abs=1e-3)
        assert perfect["ahead"][n]["correlation"] == pytest.approx(1.0, abs=1e-4)
    assert perfect["probe_r2"] == {"p": pytest.approx(1.0, abs=1e-4), "q": pytest.approx(1.0, abs=1e-4)}
    assert perfect["gate"]["passed"] is True

    constant = gated(LinearModel("constant"), drives_of_the_true_dynamics())
    assert constant["lie_derivative_vs_observed"]["correlation_median"] is None  # nothing to correlate
    assert constant["latent_velocity_vs_observed"]["correlation_median"] is None
    assert constant["gate"]["passed"] is False

    shuffled = gated(LinearModel("shuffled"), drives_of_the_true_dynamics())
    assert abs(shuffled["lie_derivative_vs_observed"]["correlation_median"]) < 0.5
    assert abs(shuffled["latent_velocity_vs_observed"]["correlation_median"]) < 0.5
    assert shuffled["gate"]["passed"] is False

    unprobed = gated(LinearModel(), drives_of_the_true_dynamics(probes_in_the_latent=False))
    assert unprobed["lie_derivative_vs_observed"]["correlation_median"] == pytest.approx(1.0, abs=1e-4)
    assert max(unprobed["probe_r2"].values()) < 0.5 and unprobed["gate"]["passed"] is False
