import json

import numpy as np
import pytest

from idbf_lr.eval.barrier import roc_auc
from idbf_lr.eval.evaluate import EvaluationConfig, evaluate, markdown_table, reference_policy, save_results
from idbf_lr.eval.rollout import run_rollouts


def test_reference_rollouts_report_collisions_and_zero_intervention():
    reference = reference_policy("nav")
    log = run_rollouts("nav", reference, reference, num_episodes=3, seed=0, episode_steps=30, progress=False)
    assert log.states.shape == (3, 30, 2) and log.collision.shape == (3, 30)
    assert np.all(log.intervention == 0.0)
    # the collision flags agree with the geometry of the logged states (one step later)
    from idbf_lr.envs.topdown_nav import NavGeometry

    assert np.array_equal(log.collision[:, :-1], NavGeometry().in_collision(log.states[:, 1:]))


def test_same_seed_gives_the_same_episodes_for_every_method():
    reference = reference_policy("nav")
    a = run_rollouts("nav", reference, reference, 2, seed=5, episode_steps=10, progress=False)
    b = run_rollouts("nav", reference, reference, 2, seed=5, episode_steps=10, progress=False)
    np.testing.assert_array_equal(a.states, b.states)
    np.testing.assert_array_equal(a.goals, b.goals)


def test_evaluate_runs_every_method_and_writes_the_table(tiny_idbf_checkpoint, tmp_path):
    config = EvaluationConfig(
        env="nav",
        idbf_path=str(tiny_idbf_checkpoint),
        methods=("pi_ref", "idbf", "ensemble"),
        num_episodes=2,
        episode_steps=8,
        ensemble_thresholds=(1e9, 0.0),
        n_candidates=16,
    )
    results, logs = evaluate(config, progress=False)
    assert list(results) == ["pi_ref", "iDBF", "Ens d=1e+09", "Ens d=0"]
    assert results["pi_ref"].intervention_mean == 0.0
    assert logs["iDBF"].barrier.shape == (2, 8)
    # delta = 0 admits no candidate (variance > 0): u_ref applied unfiltered, as the paper says
    assert results["Ens d=0"].intervention_mean == 0.0
    # an infinite delta admits every candidate: the closest random one is applied, so it intervenes
    assert results["Ens d=1e+09"].intervention_mean > 0.0
    table = markdown_table("nav", results)
    assert table.splitlines()[0].startswith("| nav | pi_ref | iDBF |") and "collision rate (%)" in table
    assert (
        f"{config.num_episodes} episodes per method, mean +- std" in table
    )  # the caption says what it shows
    out = save_results(tmp_path, config, results)
    payload = json.loads((out / "results_nav.json").read_text())
    assert payload["results"]["iDBF"]["collision_rate"] == results["iDBF"].collision_rate
    settings = payload["results"]["iDBF"]["filter_settings"]  # as it ran: the checkpoint's margin, no memory
    from idbf_lr.policies.loading import load_policy

    idbf = load_policy(tiny_idbf_checkpoint, "idbf").policy
    assert settings["b0"] == idbf.filter_margin and settings["alpha"] == idbf.alpha
    assert (settings["memory_frames"], settings["settle_steps"]) == (0, 0)
    assert payload["results"]["pi_ref"]["filter_settings"] is None


def test_missing_checkpoint_is_a_one_line_error(capsys, tmp_path):
    from idbf_lr.cli import main

    with pytest.raises(SystemExit) as exit_info:
        main(
            ["eval", "--env", "nav", "--idbf", str(tmp_path / "nope"), "--methods", "idbf", "--episodes", "1"]
        )
    assert exit_info.value.code == 2
    message = capsys.readouterr().err.strip()
    assert "no idbf checkpoint" in message and len(message.splitlines()) == 1


def test_roc_auc_matches_the_pairwise_definition():
    rng = np.random.default_rng(0)
    pos, neg = rng.normal(1, 1, 50), rng.normal(0, 1, 40)
    pairwise = np.mean([(p > n) + 0.5 * (p == n) for p in pos for n in neg])
    assert roc_auc(pos, neg) == pytest.approx(pairwise)
    assert roc_auc([1, 1], [1, 1]) == pytest.approx(0.5)


def test_evaluation_tracker_settings_reach_the_filter(tiny_idbf_checkpoint):
    from idbf_lr.eval.evaluate import build_methods, env_filter_config

    def built(**overrides):
        config = EvaluationConfig(
            env="nav",
            idbf_path=str(tiny_idbf_checkpoint),
            methods=("idbf",),
            filter=env_filter_config("nav", **overrides),
        )
        return build_methods(config)["iDBF"].action_filter

    default = built()  # the checkpoint recommends neither: the paper's unbounded recursion, no settling
    assert default.latent.copies == 1 and default.settle_steps == 0
    assert default.settings.barrier_floor == 0.0  # the checkpoint's
    tuned = built(memory_frames=12, settle_steps=3, barrier_floor=-0.5)
    assert tuned.latent.copies > 1 and tuned.latent.memory_frames == 12
    assert tuned.settle_steps == 3 and tuned.settings.barrier_floor == -0.5
