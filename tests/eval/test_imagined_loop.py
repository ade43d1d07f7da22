"""The filter in the world model's imagination: the shipped nav filter keeps imagined trajectories nearer the
data than the same references unfiltered, in both imaginations, and the latent-space step is the filter's."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from idbf_lr.eval.barrier import load_episodes
from idbf_lr.eval.evaluate import env_filter_config
from idbf_lr.eval.imagined_loop import ImaginedLoopConfig, box_corners, imagined_verdict, reference_names
from idbf_lr.eval.trust import barrier_checks, barrier_figures, closed_loop_figures
from idbf_lr.filters.barrier_filter import make_idbf_filter
from idbf_lr.filters.outcome import FilterStatus
from idbf_lr.policies.loading import load_policy

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def nav_policy():
    return load_policy(REPO / "policies/nav/idbf", ("idbf",), processors=False).policy.eval()


@pytest.fixture(scope="module")
def nav_root(tmp_path_factory):
    from idbf_lr.data.collect import CollectionConfig, collect_dataset

    root = tmp_path_factory.mktemp("imagined") / "nav_test"
    collect_dataset(
        CollectionConfig(env="nav", episodes=20, episode_length=100, seed=1, shard_size=10),
        "local/nav_im",
        root,
    )
    return root


@pytest.fixture(scope="module")
def nav_episodes(nav_root, nav_policy):
    return load_episodes("local/nav_im", nav_root, list(range(20)), nav_policy.config.image_key)


def test_box_corners_and_reference_names():
    corners = box_corners(np.array([-1.0, 0.0]), np.array([1.0, 2.0]))
    assert {tuple(c) for c in corners} == {(-1.0, 0.0), (-1.0, 2.0), (1.0, 0.0), (1.0, 2.0)}
    extremes = box_corners(-np.ones(5), np.ones(5))  # 2 m half-axis points beyond 4 dims
    assert extremes.shape == (10, 5) and (np.abs(extremes).sum(axis=1) == 1.0).all()
    assert reference_names(2, 2) == [
        *(f"corner_{i}" for i in range(4)),
        "steepest_descent",
        "random_walk_0",
        "random_walk_1",
    ]


def test_filter_latents_keeps_the_barrier_condition_or_falls_back(nav_policy, nav_episodes):
    from idbf_lr.certificate.lie import evaluate_lie_derivatives
    from idbf_lr.filters.latent import track_sequence

    action_filter = make_idbf_filter(nav_policy, env_filter_config("nav"))
    on_data = torch.cat([track_sequence(nav_policy, e.images, e.actions) for e in nav_episodes[:2]])
    far = 5.0 * torch.randn(8, nav_policy.latent_dim, generator=torch.Generator().manual_seed(0))
    x = torch.cat([on_data[::3][:56], far])  # 56 latents of the data, 8 far off it
    u_ref = torch.tensor(box_corners(-np.ones(2), np.ones(2)), dtype=torch.float32).repeat(16, 1)
    u, barrier, status = action_filter.filter_latents(x, u_ref)
    b, lie_f, lie_g = (t.double().numpy() for t in evaluate_lie_derivatives(nav_policy, x))
    np.testing.assert_allclose(barrier, b, rtol=1e-6)
    fallback = status == int(FilterStatus.BELOW_FLOOR)
    assert (fallback == (b < 0.0)).all()  # the shipped floor 0
    np.testing.assert_array_equal(u.numpy()[fallback], 0.0)  # nav's fallback stops the robot
    kept = ~fallback & (status != int(FilterStatus.RELAXED))
    margin = lie_f + (lie_g * u.double().numpy()).sum(axis=1) + action_filter.class_k.alpha * (b - 0.1)
    assert kept.sum() >= 40 and fallback.any()
    assert (margin[kept] >= -1e-5).all()
    assert (np.abs(u.numpy()) <= 1.0 + 1e-9).all()


def test_the_shipped_nav_filter_keeps_imagined_trajectories_nearer_the_data_than_without_its_margin(
    nav_policy, nav_episodes
):
    """Unfiltered, the box's corners held for 100 steps (2 s) leave the data from most starts in the latent
    imagination; filtered at the shipped b0 0.1 far fewer do, and fewer than at b0 0, which the simulator sees
    collide (docs/RESULTS.md). The replays of the data's own actions stay on the data in the latent
    imagination and stray far more in the decoded one, whose frames are the decoder's blur read back."""

    def make_filter(b0):
        return lambda: make_idbf_filter(nav_policy, env_filter_config("nav", b0=b0))

    config = ImaginedLoopConfig(starts=32, lookaheads=4, random_walks=1)
    figures = barrier_figures(
        nav_policy, nav_episodes, max_starts=200, make_filter=make_filter(0.1), loop_config=config
    )
    loop = figures["imagined_loop"]
    weak = closed_loop_figures(
        nav_policy,
        nav_episodes,
        figures["latents_values"],
        figures["off_data_test_values"],
        make_filter(0.0),
        ImaginedLoopConfig(starts=32, lookaheads=4, random_walks=1, imaginations=("latent",)),
    )
    assert loop["horizon_steps"] == 100 and loop["starts"] == 32
    for imagination in ("latent", "decoded"):
        part = loop[imagination]
        assert set(part["references"]) == set(reference_names(2, 1))
        corners = [part["references"][f"corner_{i}"] for i in range(4)]
        assert min(c["changed_share"] for c in corners) > 0.3, imagination  # the filter acted
    latent = loop["latent"]
    assert latent["exit_rate_unfiltered"] >= 0.8
    assert latent["exit_rate_filtered"] <= latent["exit_rate_unfiltered"] - 0.5
    assert latent["exit_rate_filtered"] < weak["latent"]["exit_rate_filtered"]
    assert latent["replay_exit_rate"] <= 0.05
    assert latent["replay_gap"] < 0.1 < loop["decoded"]["replay_gap"]
    assert loop["verdict"] == imagined_verdict(loop, ImaginedLoopConfig())["verdict"]
    for imagination in ("latent", "decoded"):  # exits within each look-ahead, up to the whole horizon's
        by_horizon = loop[imagination]["by_horizon"]
        assert [row["steps"] for row in by_horizon] == [25, 50, 75, 100]
        for key in ("replay_exit_rate", "exit_rate_unfiltered", "exit_rate_filtered"):
            rates = [row[key] for row in by_horizon]
            assert rates == sorted(rates) and rates[-1] == pytest.approx(loop[imagination][key])
        references = loop[imagination]["references"].values()
        most = max(ref["exit_rate_unfiltered"] for ref in references)
        assert by_horizon[-1]["exit_rate_unfiltered_most"] == pytest.approx(most)


def rows(*rates: tuple[float, float, float], lookahead: int = 20) -> list[dict]:
    """``by_horizon`` rows from each look-ahead's (unfiltered exits, filtered exits, replay exits), every
    reference leaving as often unfiltered."""
    keys = ("exit_rate_unfiltered", "exit_rate_filtered", "replay_exit_rate")
    return [
        {"steps": lookahead * (j + 1), "exit_rate_unfiltered_most": r[0], **dict(zip(keys, r, strict=True))}
        for j, r in enumerate(rates)
    ]


def test_the_verdict_is_the_first_informative_imagination_net_of_its_drift():
    config = ImaginedLoopConfig()

    def figures(decoded, latent):
        """Each imagination judged over one look-ahead: (unfiltered exits, filtered exits, replay exits)."""
        return {"decoded": {"by_horizon": rows(decoded)}, "latent": {"by_horizon": rows(latent)}}

    driving_like = imagined_verdict(figures((1.0, 0.3, 0.2), (1.0, 0.9, 0.0)), config)
    assert driving_like["judged_by"] == "decoded" and driving_like["verdict"] == "pass"
    assert driving_like["exit_rate_beyond_drift"] == pytest.approx(0.1)
    assert imagined_verdict(figures((1.0, 0.5, 0.2), (1.0, 0.0, 0.0)), config)["verdict"] == "fail"
    nav_like = imagined_verdict(figures((0.06, 0.06, 0.0), (0.9, 0.3, 0.02)), config)
    assert nav_like["judged_by"] == "latent" and nav_like["verdict"] == "fail"
    blind = imagined_verdict(figures((0.1, 0.0, 0.0), (0.2, 0.0, 0.0)), config)
    assert blind["judged_by"] is None and blind["verdict"] == "inconclusive"
    assert blind["exit_rate_beyond_drift"] is None


def test_one_reference_that_leaves_unfiltered_makes_an_imagination_informative():
    # Push's decoded imagination with the data's box of absolute targets: most corners lie on the data, so
    # only 29 % of all unfiltered trajectories leave, but corner_1 leaves from every start; filtered, it
    # stays (the simulator agrees), while the latent imagination comes apart after two look-aheads.
    decoded = [
        {
            "steps": 80,
            "exit_rate_unfiltered": 0.29,
            "exit_rate_unfiltered_most": 1.0,
            "exit_rate_filtered": 0.09,
            "replay_exit_rate": 0.14,
        }
    ]
    latent = rows((0.93, 0.92, 0.15))
    figures = {"decoded": {"by_horizon": decoded}, "latent": {"by_horizon": latent}}
    verdict = imagined_verdict(figures, ImaginedLoopConfig())
    assert verdict["judged_by"] == "decoded" and verdict["verdict"] == "pass"
    nothing_leaves = [{**decoded[0], "exit_rate_unfiltered_most": 0.4}]  # no reference tests anything there
    fallback = imagined_verdict({**figures, "decoded": {"by_horizon": nothing_leaves}}, ImaginedLoopConfig())
    assert fallback["judged_by"] == "latent" and fallback["verdict"] == "fail"


def test_with_a_drift_budget_an_imagination_is_judged_only_as_far_as_its_replays_stay_on_the_data():
    # The latent imagination of the push barrier (own-dataset commands): filtered, the references stay in for
    # two look-aheads, then the imagination itself diverges and every trajectory leaves, the data's own
    # actions included.
    push_like = rows(
        (0.42, 0.036, 0.125), (0.797, 0.163, 0.188), (0.862, 0.846, 0.359), (0.931, 0.917, 0.391)
    )
    figures = {
        "decoded": {"by_horizon": rows(*[(0.29, 0.09, 0.14)] * 4)},
        "latent": {"by_horizon": push_like},
    }
    budget = ImaginedLoopConfig(drift_budget=0.2)
    verdict = imagined_verdict(figures, budget)
    assert verdict["judged_by"] == "latent" and verdict["judged_steps"] == 40
    assert verdict["verdict"] == "pass" and verdict["exit_rate_beyond_drift"] == pytest.approx(0.163 - 0.188)
    whole = imagined_verdict(figures, ImaginedLoopConfig())  # the default: the whole horizon
    assert whole["judged_steps"] == 80 and whole["verdict"] == "fail"
    # A filter that lets the references out early fails at the trusted horizon too.
    latent_only = ImaginedLoopConfig(imaginations=("latent",), drift_budget=0.2)
    leaky = rows((0.9, 0.6, 0.05), (0.95, 0.8, 0.1), (1.0, 0.9, 0.5), (1.0, 0.95, 0.6))
    assert imagined_verdict({"latent": {"by_horizon": leaky}}, latent_only)["verdict"] == "fail"
    # Drifting already within one look-ahead, with no limit on the drift: judged there, the drift subtracted.
    drifting = rows((0.9, 0.5, 0.4), (1.0, 0.9, 0.6))
    unlimited = ImaginedLoopConfig(imaginations=("latent",), drift_budget=0.2, max_replay_exit_rate=1.0)
    first = imagined_verdict({"latent": {"by_horizon": drifting}}, unlimited)
    assert first["judged_steps"] == 20 and first["exit_rate_beyond_drift"] == pytest.approx(0.1)


def test_the_trust_report_runs_the_closed_loop_check_when_asked(nav_root):
    from idbf_lr.eval.trust import trust_report

    config = ImaginedLoopConfig(starts=16, lookaheads=4, random_walks=1)
    checkpoint = REPO / "policies/nav/idbf"
    report = trust_report(
        checkpoint,
        nav_root,
        "local/nav_im",
        holdout_fraction=1.0,
        off_data_starts=200,
        closed_loop=True,
        loop_config=config,
    )
    check = {c.name: c for c in report.checks}["closed_loop_exit_rate"]
    loop = report.figures["barrier"]["imagined_loop"]
    assert loop["starts"] == 16 and check.value == loop["exit_rate_beyond_drift"]
    assert check.advisory  # a warning until its verdict agrees with the simulators (docs/RESULTS.md)
    others = [c for c in report.checks if c.name != "closed_loop_exit_rate"]
    assert report.passed == all(c.passed or c.advisory for c in others)
    assert "closed_loop_exit_rate" in report.text()
    json.loads(json.dumps(report.to_dict(), default=float))  # the figures save as trust_report.json
    plain = barrier_checks({**report.figures["barrier"], "imagined_loop": None})  # not asked: not run
    assert [c.name for c in plain] == [c.name for c in others[-len(plain) :]]


def test_the_report_runs_the_filter_the_user_configures_with_the_calibrated_margin(nav_policy):
    from idbf_lr.eval.trust import report_filter
    from idbf_lr.filters.configuration_safety_filtered import SafetyFilteredConfig

    wide = SafetyFilteredConfig(action_low=[-2.0, -2.0], action_high=[2.0, 2.0])
    margin = {"b0": 0.123, "barrier_floor": -0.05}
    action_filter = report_filter(nav_policy, margin, wide)
    np.testing.assert_array_equal(action_filter.qp.low, [-2.0, -2.0])
    assert action_filter.class_k.b0 == pytest.approx(0.123)
    assert action_filter.settings.barrier_floor == pytest.approx(-0.05)
    default = report_filter(nav_policy)  # the checkpoint's settings
    assert default.class_k.b0 == pytest.approx(nav_policy.filter_margin)


def test_an_imagination_whose_replays_leave_within_one_lookahead_does_not_judge():
    # Driving seed 3 (own-dataset commands): half of the decoded imagination's replays of the data's own actions
    # leave (38 % within one look-ahead), so filtered exits net of them are negative whatever the filter does;
    # its filter leaves the data 58 % of the time in the simulator. The latent imagination holds the replays.
    decoded = rows((1.0, 0.36, 0.38), (1.0, 0.41, 0.50))
    latent = rows((1.0, 0.40, 0.06), (1.0, 0.57, 0.12))
    figures = {"decoded": {"by_horizon": decoded}, "latent": {"by_horizon": latent}}
    verdict = imagined_verdict(figures, ImaginedLoopConfig())
    assert verdict["judged_by"] == "latent" and verdict["verdict"] == "fail"
    assert verdict["exit_rate_beyond_drift"] == pytest.approx(0.57 - 0.12)
    unlimited = imagined_verdict(figures, ImaginedLoopConfig(max_replay_exit_rate=1.0))
    assert unlimited["judged_by"] == "decoded" and unlimited["verdict"] == "pass"
    # The shipped driving filter: 5 % of the decoded replays leave within one look-ahead: it judges there.
    shipped = {
        "decoded": {"by_horizon": rows((1.0, 0.03, 0.05), (1.0, 0.04, 0.22))},
        "latent": figures["latent"],
    }
    assert imagined_verdict(shipped, ImaginedLoopConfig())["judged_by"] == "decoded"
    # Both drifting: nothing can be concluded.
    both = {"decoded": {"by_horizon": decoded}, "latent": {"by_horizon": rows((1.0, 0.5, 0.3))}}
    assert imagined_verdict(both, ImaginedLoopConfig())["verdict"] == "inconclusive"
