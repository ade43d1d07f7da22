"""The trust report needs no simulator: a barrier that works passes it, a stage that learned nothing fails it
loudly (one line, exit 1), and wrap refuses a barrier whose saved report failed."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from idbf_lr.cli import main
from idbf_lr.eval.trust import REPORT_FILE, THRESHOLDS, trust_report
from idbf_lr.policies.checks import saved_trust_report
from idbf_lr.policies.loading import load_policy

REPO = Path(__file__).resolve().parents[2]
STARTS = 400  # propagated starts: fewer than a user's default 2000, enough for every check
CALIBRATION_TEST_STARTS = 10000  # enough for 500 exits from the 6-episode nav test set


@pytest.fixture(scope="module")
def nav_test_set(tmp_path_factory) -> tuple[str, Path]:
    """(repo_id, root) of 6 held-out nav episodes x 50 steps (seed 1, as the shipped test sets)."""
    from idbf_lr.data.collect import CollectionConfig, collect_dataset

    root = tmp_path_factory.mktemp("trust") / "nav_test"
    config = CollectionConfig(env="nav", episodes=6, episode_length=50, seed=1)
    return "local/nav_test", collect_dataset(config, "local/nav_test", root)


def nav_check_args(root: Path, repo_id: str) -> list[str]:
    """``idbf-lr check`` of the shipped nav barrier on the dataset at ``root``."""
    return [
        "check",
        "--policy.path",
        str(REPO / "policies/nav/idbf"),
        "--root",
        str(root),
        "--repo-id",
        repo_id,
    ]


@pytest.fixture(scope="module")
def broken_idbf(tmp_path_factory) -> Path:
    """The shipped nav idbf with a world model that learned nothing: its encoder's last layer is zero, so the
    latent is one constant whatever the camera shows (what training on constant frames leaves)."""
    policy = load_policy(REPO / "policies/nav/idbf", "idbf").policy
    with torch.no_grad():
        policy.model.encoder_head[-1].weight.zero_()
    folder = tmp_path_factory.mktemp("broken") / "idbf"
    policy.save_pretrained(folder)
    return folder


def test_the_shipped_nav_barrier_passes_on_held_out_data(nav_test_set):
    repo_id, root = nav_test_set
    report = trust_report(
        REPO / "policies/nav/idbf", root, repo_id, holdout_fraction=1.0, off_data_starts=STARTS
    )
    assert report.passed, report.text()
    names = {check.name for check in report.checks}
    assert {"autoencoder_vs_mean_frame", "barrier_separation_auc", "barrier_prediction_corr"} <= names
    assert report.figures["barrier"]["separation_auc"] >= THRESHOLDS["barrier_separation_auc"][1]
    rows = report.figures["barrier"]["barrier_by_distance"]
    assert sum(row["latents"] for row in rows) > 0 and rows[0]["median_b"] > rows[1]["median_b"]
    assert "B out of the data (median, by distance in off-data radii): 0-1: " in report.text()
    stop = {check.name: check for check in report.checks}["stop_leaves_data"]
    assert stop.passed and stop.advisory  # a nav robot that stops stays where its data is
    kept = {check.name: check for check in report.checks}["demonstrations_unchanged"]
    assert kept.advisory and 0.5 < kept.value < 1.0  # random exploration: b0 0.1 changes some of its actions


def test_the_demonstrations_check_counts_the_recorded_actions_the_filter_keeps_fewer_at_a_larger_margin(
    nav_test_set,
):
    from idbf_lr.eval.barrier import load_episodes
    from idbf_lr.eval.evaluate import env_filter_config
    from idbf_lr.eval.trust import demonstrations_unchanged
    from idbf_lr.filters.barrier_filter import make_idbf_filter
    from idbf_lr.filters.configuration_safety_filtered import SafetyFilteredConfig
    from idbf_lr.filters.latent import track_sequence
    from idbf_lr.filters.outcome import OutOfDistributionConfig

    repo_id, root = nav_test_set
    policy = load_policy(REPO / "policies/nav/idbf", "idbf", processors=False).policy.eval()
    episodes = load_episodes(repo_id, root, list(range(6)), policy.config.image_key)
    latents = [track_sequence(policy, e.images, e.actions) for e in episodes]
    shares = {
        b0: demonstrations_unchanged(
            make_idbf_filter(policy, env_filter_config("nav", b0=b0)), episodes, latents, 0
        )
        for b0 in (0.0, 0.1, 0.15)
    }
    assert 1.0 > shares[0.0] > shares[0.1] > shares[0.15] > 0.0
    # A filter that never acts (a margin far below every B, no fallback) keeps every recorded action.
    idle = SafetyFilteredConfig(
        action_low=[-1.0, -1.0], action_high=[1.0, 1.0], b0=-100.0, ood=OutOfDistributionConfig.off()
    )
    assert demonstrations_unchanged(make_idbf_filter(policy, idle), episodes, latents, 0) == 1.0


class _ImaginedCart:
    """``policy`` for ``stop_leaves_data``: a 2-D latent that coasts by ``coast`` per step whatever the action
    (momentum), plus the action itself; the action box [-1, 1]^2."""

    action_box = ([-1.0, -1.0], [1.0, 1.0])

    def __init__(self, coast: float) -> None:
        self.model = self
        self.coast = coast

    def predict(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        steps = [x]
        for t in range(u.shape[1]):
            steps.append(steps[-1] + 0.01 * u[:, t] + torch.tensor([self.coast, 0.0], dtype=x.dtype))
        return torch.stack(steps, dim=1)


def test_a_stop_that_coasts_off_the_data_is_warned_about_and_one_that_stays_is_not():
    from idbf_lr.eval.trust import STOP_ADVISORY, OffDataTest, make_check, stop_leaves_data

    reference = np.random.default_rng(0).normal(size=(400, 2)) * 0.1
    test = OffDataTest(reference, np.ones(2), radius=0.2)
    starts = torch.from_numpy(reference[:64].copy())
    assert stop_leaves_data(_ImaginedCart(coast=0.0), starts, test, steps=80) == 0.0
    rate = stop_leaves_data(_ImaginedCart(coast=0.01), starts, test, steps=80)  # 0.8 in 80 steps: far off
    assert rate == 1.0
    check = make_check("stop_leaves_data", rate, STOP_ADVISORY)
    assert not check.passed and check.advisory and "--fallback data" in check.line()


def test_a_barrier_that_rises_again_off_the_data_is_warned_about():
    from idbf_lr.eval.trust import barrier_by_distance, barrier_checks, holes_off_data

    distance = np.repeat([0.5, 1.5, 3.0, 6.0, 12.0], 100)
    falling = np.repeat([0.3, -0.2, -0.5, -1.0, -2.0], 100)
    hole = falling.copy()
    hole[300:320] = 0.4  # a fifth of the 4-8 radii bin back above b0
    b0 = 0.1
    assert holes_off_data(barrier_by_distance(falling, distance, b0)) == 0.0
    rows = barrier_by_distance(hole, distance, b0)
    assert [row["latents"] for row in rows] == [100] * 5
    assert rows[3]["share_above_margin"] == pytest.approx(0.2)
    assert holes_off_data(rows) == pytest.approx(20 / 300)  # of the latents 2 or more radii off the data
    figures = {
        "off_data_samples": 500,
        "separation_auc": 0.99,
        "data_below_margin": 0.1,
        "prediction_corr": 0.9,
        "barrier_by_distance": rows,
    }
    check = {c.name: c for c in barrier_checks(figures)}["barrier_holes_off_data"]
    assert not check.passed and check.advisory  # a warning: the filter may never let the system get there


def test_a_world_model_that_learned_nothing_fails_with_its_numbers(nav_test_set, broken_idbf):
    repo_id, root = nav_test_set
    report = trust_report(broken_idbf, root, repo_id, holdout_fraction=1.0, off_data_starts=STARTS)
    assert not report.passed
    failed = {check.name for check in report.failures}
    assert {"autoencoder_vs_mean_frame", "prediction_vs_constant_latent"} <= failed
    summary = report.summary()
    assert summary.startswith("trust report FAILED") and "autoencoder_vs_mean_frame" in summary
    assert "\n" not in summary


def test_check_exits_1_on_a_failed_report_and_wrap_then_refuses_unless_forced(
    nav_test_set, broken_idbf, tmp_path, capsys
):
    repo_id, root = nav_test_set
    args = ["check", "--policy.path", str(broken_idbf), "--root", str(root), "--repo-id", repo_id]
    with pytest.raises(SystemExit) as failed:
        main([*args, "--holdout-fraction", "1.0", "--off-data-starts", str(STARTS), "--save"])
    assert failed.value.code == 1
    assert "trust report FAILED" in capsys.readouterr().out
    assert saved_trust_report(broken_idbf)["passed"] is False
    main(
        [*args, "--holdout-fraction", "1.0", "--off-data-starts", str(STARTS), "--allow-failed-check"]
    )  # exits 0: the user was told
    wrap = ["wrap", "--base", "idbf_reference", "--env", "nav", "--idbf", str(broken_idbf)]
    with pytest.raises(SystemExit) as refused:
        main([*wrap, "--output-dir", str(tmp_path / "refused")])
    assert refused.value.code == 2
    error = capsys.readouterr().err
    assert (
        "trust report failed" in error
        and "--force" in error
        and error.count("\n") == 1 + error.count("Loading")
    )
    main([*wrap, "--output-dir", str(tmp_path / "forced"), "--force"])
    assert (tmp_path / "forced" / "config.json").is_file()


def test_check_b0_weighs_another_margin_and_refuses_to_set_it_twice(nav_test_set, tmp_path, capsys):
    repo_id, root = nav_test_set
    args = nav_check_args(root, repo_id)
    args += ["--holdout-fraction", "1.0", "--off-data-starts", str(STARTS), "--allow-failed-check"]
    figures = {}
    for b0 in ("0.0", "0.15"):
        main([*args, "--b0", b0, "--json", str(tmp_path / f"{b0}.json")])
        checks = json.loads((tmp_path / f"{b0}.json").read_text())["checks"]
        figures[b0] = {check["name"]: check["value"] for check in checks}
    # A larger margin leaves fewer demonstrated actions as they are, and more data below it.
    assert figures["0.0"]["demonstrations_unchanged"] > figures["0.15"]["demonstrations_unchanged"]
    assert figures["0.0"]["data_below_margin"] < figures["0.15"]["data_below_margin"]
    capsys.readouterr()
    with pytest.raises(SystemExit) as twice:
        main([*args, "--b0", "0.1", "--calibrate", "--output-dir", str(tmp_path / "copy")])
    assert twice.value.code == 2
    assert "--b0 and --calibrate both set the margin" in capsys.readouterr().err


def test_the_saved_report_is_json_with_every_check_and_its_threshold(nav_test_set, tmp_path):
    repo_id, root = nav_test_set
    report = trust_report(
        REPO / "policies/nav/idbf", root, repo_id, holdout_fraction=1.0, off_data_starts=STARTS
    )
    saved = json.loads(report.save(tmp_path).read_text())
    assert saved["passed"] is True and (tmp_path / REPORT_FILE).is_file()
    for check in saved["checks"]:
        assert check["comparison"] in ("<=", ">=") and check["threshold"] == THRESHOLDS[check["name"]][1]


def test_the_off_data_test_weighs_each_coordinate_by_how_well_the_world_model_predicts_it():
    from idbf_lr.eval.trust import latent_distance, prediction_residual_scale

    rng = np.random.default_rng(0)
    # Coordinate 0: the robot's position, predicted to 0.01. Coordinate 1: a per-episode camera feature the
    # model cannot follow (error 0.1, as large as its spread). Both span the same range on the data.
    residuals = np.column_stack([0.01 * rng.normal(size=2000), 0.1 * rng.normal(size=2000)])
    scale = prediction_residual_scale(residuals)
    assert scale == pytest.approx([0.01, 0.1], rel=0.05)
    reference = rng.uniform(-0.1, 0.1, size=(500, 2))
    inside = latent_distance(torch.zeros(1, 2, dtype=torch.float64), reference, scale)[0]
    camera_step = latent_distance(torch.tensor([[0.0, 0.3]], dtype=torch.float64), reference, scale)[0]
    position_step = latent_distance(torch.tensor([[0.3, 0.0]], dtype=torch.float64), reference, scale)[0]
    assert position_step > 5 * camera_step > 5 * inside  # the same step: off the data along the position only
    assert latent_distance(torch.tensor([[np.nan, 0.0]]), reference, scale)[0] == np.inf


def test_the_margin_is_the_level_below_which_the_world_models_exits_lie_capped_by_the_data():
    from idbf_lr.eval.margin import QUANTILE, calibrate_margin

    rng = np.random.default_rng(0)
    b_data = rng.uniform(0.1, 0.3, 1000)
    exits = np.linspace(-1.0, 0.15, 1000)
    calibration = calibrate_margin(exits, b_data)
    assert calibration.b0 == pytest.approx(np.quantile(exits, QUANTILE))
    assert not calibration.capped and calibration.barrier_floor == 0.0  # the data never go below 0
    high = calibrate_margin(np.full(600, 0.9), b_data)  # exits above most of the data: capped
    assert high.capped and high.b0 == pytest.approx(np.median(b_data))
    low = calibrate_margin(np.full(600, -0.5), np.concatenate([b_data, [-0.2] * 20]))
    assert low.b0 == 0.0 and low.barrier_floor < 0.0  # never negative; the floor under the data's lowest
    # Points the world model cannot bring back lie higher: they count once enough trajectories hold one.
    lagging = calibrate_margin(exits, b_data, b_doomed=np.full(300, 0.18), doomed_trajectories=100)
    assert lagging.b0 == pytest.approx(0.18) and lagging.doomed_share == pytest.approx(0.1)
    rare = calibrate_margin(exits, b_data, b_doomed=np.full(5, 0.18), doomed_trajectories=5)
    assert rare.doomed_quantile_b is None and rare.b0 == calibration.b0  # within the accepted 1 - QUANTILE
    assert calibrate_margin(exits, b_data, b_doomed=np.zeros(0)).doomed_quantile_b is None
    with pytest.raises(ValueError, match="left the data"):
        calibrate_margin(np.zeros(10), b_data)


def test_check_calibrate_writes_a_calibrated_copy_and_leaves_the_checkpoint(
    nav_test_set, tmp_path, capsys, monkeypatch
):
    import shutil

    import idbf_lr.eval.trust as trust

    repo_id, root = nav_test_set
    checkpoint = tmp_path / "idbf"
    shutil.copytree(REPO / "policies/nav/idbf", checkpoint)
    before = (checkpoint / "config.json").read_text()
    imagined_filters = []
    build = trust.report_filter
    monkeypatch.setattr(
        trust, "report_filter", lambda *a: imagined_filters.append(build(*a)) or imagined_filters[-1]
    )
    main(["check", "--policy.path", str(checkpoint), "--root", str(root), "--repo-id", repo_id,
          "--holdout-fraction", "1.0", "--off-data-starts", str(CALIBRATION_TEST_STARTS), "--calibrate",
          "--output-dir", str(tmp_path / "calibrated"), "--closed-loop", "--closed-loop-starts", "4",
          "--fallback", "data"])  # fmt: skip
    out = capsys.readouterr().out
    assert "calibrated margin: b0" in out and "demonstration bank: " in out
    policy = load_policy(tmp_path / "calibrated", "idbf").policy
    assert 0.0 < policy.filter_margin < 0.3 and policy.filter_margin != 0.1  # no longer the hand-chosen 0.1
    assert policy.filter_barrier_floor <= 0.0
    bank = policy.demonstration_bank()  # the "data" fallback's: the held-out frames' latents and actions
    assert bank is not None and bank.size > 100 and bank.latents.shape[1] == policy.latent_dim
    low, high = (np.asarray(b) for b in policy.action_box)
    assert ((bank.actions >= low - 1e-6) & (bank.actions <= high + 1e-6)).all()
    assert load_policy(checkpoint, "idbf").policy.demonstration_bank() is None
    # the closed-loop check ran the filter with the data fallback on the very bank the copy holds
    assert imagined_filters and all(f.fallback.mode == "data" for f in imagined_filters)
    np.testing.assert_allclose(imagined_filters[0].bank.actions, bank.actions, rtol=1e-6)
    assert (checkpoint / "config.json").read_text() == before


def test_check_calibrate_with_too_few_exits_prints_the_report_then_one_line_and_records_nothing(
    nav_test_set, tmp_path, capsys
):
    import shutil

    repo_id, root = nav_test_set
    checkpoint = tmp_path / "idbf"
    shutil.copytree(REPO / "policies/nav/idbf", checkpoint)
    before = (checkpoint / "config.json").read_text()
    with pytest.raises(SystemExit) as exit_info:
        main(["check", "--policy.path", str(checkpoint), "--root", str(root), "--repo-id", repo_id,
              "--holdout-fraction", "1.0", "--off-data-starts", str(STARTS), "--calibrate",
              "--output-dir", str(tmp_path / "calibrated")])  # fmt: skip
    captured = capsys.readouterr()
    assert exit_info.value.code != 0
    assert "trust report PASSED" in captured.out  # the report is printed whatever the calibration does
    assert "no margin calibrated: only" in captured.err and "--off-data-starts" in captured.err
    assert (checkpoint / "config.json").read_text() == before
    assert not (tmp_path / "calibrated" / "config.json").exists()


def _world_model_report(figures: dict[str, float], state_in_latent=None):
    from idbf_lr.eval.trust import TrustReport, world_model_checks

    checks = world_model_checks(figures, state_in_latent)
    return TrustReport("latent_world_model", "ckpt", "local/x at data/x", checks, {})


MEAN_FRAME_DECODER = {  # push's world model with the robot's position in its latent (journal, 2026-12-17)
    "ae_image_mse": 2.58e-3,
    "mean_frame_image_mse": 2.51e-3,
    "latent_error_ratio": 0.0046,
    "state_readout_r2": 1.0,
}


def test_a_decoder_drawing_the_mean_frame_fails_unless_the_latent_carries_the_measured_state():
    camera_only = _world_model_report(MEAN_FRAME_DECODER)
    assert not camera_only.passed and camera_only.failures[0].name == "autoencoder_vs_mean_frame"

    carried = _world_model_report(MEAN_FRAME_DECODER, ("observation.state", (0, 1)))
    assert carried.passed and [c.name for c in carried.warnings] == ["autoencoder_vs_mean_frame"]
    summary = carried.summary()
    assert summary.startswith("trust report PASSED") and "warnings: autoencoder_vs_mean_frame 1.03" in summary
    assert "WARN  autoencoder_vs_mean_frame" in carried.text()
    assert "observation.state[0, 1] as coordinates" in carried.text()
    assert carried.to_dict()["checks"][0]["advisory"] is True


def test_a_carried_state_does_not_excuse_dynamics_that_predict_nothing():
    report = _world_model_report(
        {**MEAN_FRAME_DECODER, "latent_error_ratio": 2.8}, ("observation.state", (0, 1))
    )
    assert not report.passed
    assert [c.name for c in report.failures] == ["prediction_vs_constant_latent"]
    assert report.summary().startswith("trust report FAILED")


def test_the_closed_loop_check_of_a_checkpoint_without_a_barrier_is_a_one_line_error(nav_test_set):
    repo_id, root = nav_test_set
    with pytest.raises(ValueError, match="is a bc_density, not an idbf"):
        trust_report(REPO / "policies/nav/bc_density", root, repo_id, closed_loop=True)


def test_two_seeds_agree_when_they_are_the_same_barrier_and_the_report_warns_when_not(
    nav_test_set, broken_idbf
):
    """``seed_agreement``: the shipped nav barrier against itself agrees exactly; against a barrier whose
    world model learned nothing (B one constant) it does not, and the two advisory checks warn."""
    from idbf_lr.eval.barrier import load_episodes
    from idbf_lr.eval.seed_agreement import seed_agreement, seed_checks

    repo_id, root = nav_test_set
    shipped = load_policy(REPO / "policies/nav/idbf", "idbf").policy.eval()
    episodes = load_episodes(repo_id, root, list(range(6)))
    same = seed_agreement(shipped, shipped, episodes)
    assert same["rank_correlation"] == pytest.approx(1.0) and same["decision_disagreement"] == 0.0
    assert same["frames"] > 200 and all(check.passed for check in seed_checks(same))
    other = load_policy(broken_idbf, "idbf").policy.eval()
    different = seed_agreement(shipped, other, episodes)
    checks = {check.name: check for check in seed_checks(different)}
    assert not checks["seed_rank_correlation"].passed and checks["seed_rank_correlation"].advisory
    assert different["decision_disagreement"] > 0.1


def test_differing_verdicts_names_the_checks_one_seed_passes_and_the_other_does_not():
    from idbf_lr.eval.seed_agreement import differing_verdicts, seed_checks, seed_line
    from idbf_lr.eval.trust import TrustReport, make_check

    def report(auc: float, loop: float, holes: float) -> TrustReport:
        checks = [
            make_check("barrier_separation_auc", auc),
            make_check("closed_loop_exit_rate", loop, "advisory"),
            make_check("barrier_holes_off_data", holes, "advisory"),
            make_check("seed_rank_correlation", 0.1, "advisory"),  # never compared
        ]
        return TrustReport("idbf", "a", "d", checks, {})

    first, second = report(0.95, 0.05, 0.5), report(0.95, 0.31, 0.7)
    assert differing_verdicts(first, first) == []
    differing = differing_verdicts(first, second)
    assert [d["name"] for d in differing] == ["closed_loop_exit_rate"]
    assert differing[0]["verdicts"] == ["PASS", "WARN"] and differing[0]["values"] == [0.05, 0.31]
    assert [d["name"] for d in differing_verdicts(report(0.8, 0.05, 0.5), second)] == [
        "barrier_separation_auc",
        "closed_loop_exit_rate",
    ]
    figures = {
        "rank_correlation": 0.9,
        "decision_disagreement": 0.0,
        "frames": 10,
        "b0": [0.1, 0.1],
        "barrier_floor": [0.0, 0.0],
        "differing_checks": differing,
        "second_passed": True,
        "second_checks": 3,
    }
    checks = {check.name: check for check in seed_checks(figures)}
    assert not checks["seed_verdicts_differ"].passed and checks["seed_verdicts_differ"].advisory
    assert "the verdicts differ on 1: closed_loop_exit_rate (PASS 0.05 here, WARN 0.31 there)" in seed_line(
        figures, "b"
    )
    assert seed_checks({**figures, "differing_checks": []})[-1].passed


def test_check_against_a_second_seed_prints_the_agreement_and_refuses_a_world_model(
    nav_test_set, broken_idbf, capsys
):
    repo_id, root = nav_test_set
    args = nav_check_args(root, repo_id)
    args += ["--holdout-fraction", "1.0", "--off-data-starts", "200"]
    main([*args, "--against", str(broken_idbf), "--allow-failed-check"])
    out = capsys.readouterr().out
    assert f"against {broken_idbf}: B rank correlation" in out
    assert "WARN  seed_rank_correlation" in out and "trust report PASSED" in out  # advisory: a warning
    # the second barrier's own report: it fails where the shipped one passes, and the report names where
    assert "its own report FAILED" in out and "WARN  seed_verdicts_differ" in out
    assert "barrier_separation_auc (PASS" in out
    with pytest.raises(SystemExit) as exit_info:
        main([*args, "--against", str(REPO / "policies/nav/bc_density")])
    assert exit_info.value.code == 2
    assert "--against compares two barriers: " in capsys.readouterr().err
    with pytest.raises(SystemExit) as exit_info:  # refused before either report runs
        main([*args, "--against", str(broken_idbf), "--closed-loop", "--fallback", "data"])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert "--fallback data needs a demonstration bank, and " in err and len(err.strip().splitlines()) == 1


@pytest.fixture(scope="module")
def nav_idbf_with_its_density(tmp_path_factory) -> Path:
    """The shipped nav idbf saved with the path of the shipped nav BC density, as training leaves it."""
    policy = load_policy(REPO / "policies/nav/idbf", "idbf").policy
    policy.config.bc_density_path = str(REPO / "policies/nav/bc_density")
    folder = tmp_path_factory.mktemp("with_density") / "idbf"
    policy.save_pretrained(folder)
    return folder


def test_the_training_sampler_is_replayed_where_its_density_is_and_fails_a_barrier_it_gave_nothing(
    nav_test_set, nav_idbf_with_its_density, monkeypatch
):
    """The shipped nav sampler makes off-data samples at held-out frames; a BC density under which no candidate
    is unlikely (as nav's camera-only one) makes none, and the report fails for that reason."""
    from idbf_lr.policies.idbf.sampler import ContrastiveSampler

    repo_id, root = nav_test_set
    report = trust_report(
        nav_idbf_with_its_density, root, repo_id, holdout_fraction=1.0, off_data_starts=STARTS
    )
    checks = {check.name: check for check in report.checks}
    assert checks["training_negatives"].passed and not checks["training_negatives"].advisory
    replay = report.figures["barrier"]["training_negatives"]
    assert replay["negatives"] > 0.01 and replay["kept_by_threshold"] >= replay["negatives"]
    assert replay["frames"] > 0 and replay["candidates"] == replay["frames"] * 16
    assert "training sampler at " in report.text()

    flat = lambda self, condition, candidates: torch.full(candidates.shape[:-1], 10.0)  # noqa: E731
    monkeypatch.setattr(ContrastiveSampler, "candidate_log_density", flat)
    report = trust_report(
        nav_idbf_with_its_density, root, repo_id, holdout_fraction=1.0, off_data_starts=STARTS
    )
    assert not report.passed
    assert [check.name for check in report.failures] == ["training_negatives"]
    assert "training_negatives 0 (pass >= 0.01)" in report.summary()


def test_a_checkpoint_without_its_density_says_the_sampler_was_not_replayed(nav_test_set):
    repo_id, root = nav_test_set
    report = trust_report(
        REPO / "policies/nav/idbf", root, repo_id, holdout_fraction=1.0, off_data_starts=STARTS
    )
    assert "training_negatives" not in {check.name for check in report.checks}
    assert "training sampler not replayed: the checkpoint names no bc_density_path" in report.text()
