"""``idbf-lr eval --policy.path``: a saved LeRobot policy (here a tiny random-init ACT, saved with its processors
as lerobot-train saves it) replaces pi_ref: ``base`` runs it unfiltered, ``idbf`` filtered, and intervention
is measured against its own action."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from idbf_lr.eval.evaluate import EvaluationConfig, env_filter_config, evaluate, markdown_table, save_results
from idbf_lr.filters.outcome import FilterStatus


def save_tiny_act(folder: Path, action_mean: tuple[float, float]) -> Path:
    """A random-init ACT for nav (64 x 64 image, 2-D state and action) whose actions centre on
    ``action_mean``, saved with its pre/post processors as ``lerobot-train`` saves a ``pretrained_model``."""
    from lerobot.policies.act.modeling_act import ACTPolicy
    from lerobot.policies.factory import make_pre_post_processors

    from tests.tiny_models import tiny_act_config

    config = tiny_act_config(image_side=64, chunk_size=3, n_action_steps=2)  # a queue: called every step
    torch.manual_seed(0)
    stats = {
        "observation.image": {"mean": torch.full((3, 1, 1), 0.5), "std": torch.full((3, 1, 1), 0.2)},
        "observation.state": {"mean": torch.full((2,), 5.0), "std": torch.full((2,), 3.0)},
        "action": {"mean": torch.tensor(action_mean), "std": torch.full((2,), 0.1)},
    }
    pre, post = make_pre_post_processors(config, dataset_stats=stats)
    for part in (ACTPolicy(config), pre, post):
        part.save_pretrained(folder)
    return folder


@pytest.fixture(scope="module")
def overshooting_act(tmp_path_factory) -> Path:
    """An ACT whose vx overshoots the action box (about 2, the box ends at 1), as trained ACTs do."""
    return save_tiny_act(tmp_path_factory.mktemp("act") / "pretrained_model", (2.0, 0.0))


def test_a_saved_act_is_the_reference_unfiltered_and_filtered(
    overshooting_act, tiny_idbf_checkpoint, tmp_path
):
    config = EvaluationConfig(
        env="nav",
        idbf_path=str(tiny_idbf_checkpoint),
        policy_path=str(overshooting_act),
        methods=("base", "idbf", "pi_ref"),
        num_episodes=2,
        episode_steps=6,
    )
    results, logs = evaluate(config, progress=False)
    assert list(results) == ["base", "iDBF", "pi_ref"]
    base, idbf = logs["base"], logs["iDBF"]
    assert np.all(base.actions[..., 0] > 1.0)  # unfiltered: ACT's own actions, overshoot and all
    # filtered: the untrained barrier never binds, only the box clamps: the same actions, clipped
    np.testing.assert_allclose(idbf.actions, np.clip(base.actions, -1.0, 1.0), atol=1e-6)
    assert np.all(idbf.status == int(FilterStatus.CLAMPED))
    np.testing.assert_allclose(idbf.states, base.states)  # the env clips the same way: the same episodes
    # a clamp is no intervention and counts as unchanged; the unfiltered base has no filter to count
    assert results["iDBF"].intervention == [0.0, 0.0] and results["iDBF"].unchanged == [1.0, 1.0]
    assert results["base"].intervention == [0.0, 0.0] and results["base"].unchanged is None
    assert not np.allclose(logs["pi_ref"].actions, base.actions)  # pi_ref is another policy
    assert results["base"].success == [True, True]  # nav's is_success: no collision in 6 steps
    assert results["base"].worst_episode["seed"] in (0, 1)
    table = markdown_table("nav", results, config.shifts, "base")
    assert "| steps left unchanged or only clamped (%), mean / worst | - | 100.0 / 100.0 | - |" in table
    assert "| episodes the env counts a success (%) | 100.0 | 100.0 | 100.0 |" in table
    assert "u_base(x_t), the method's own base action clipped into the action box" in table
    payload = json.loads((save_results(tmp_path, config, results) / "results_nav.json").read_text())
    assert payload["config"]["policy_path"] == str(overshooting_act)
    assert payload["results"]["iDBF"]["unchanged"] == [1.0, 1.0]
    assert set(payload["results"]["base"]["worst_episode"]) >= {"seed", "collision_rate", "intervention"}


def test_the_filters_intervention_is_measured_against_the_base_policys_own_action(
    overshooting_act, tiny_idbf_checkpoint
):
    # A barrier floor no state reaches: every step falls back to nav's zero action.
    config = EvaluationConfig(
        env="nav",
        idbf_path=str(tiny_idbf_checkpoint),
        policy_path=str(overshooting_act),
        methods=("base", "idbf"),
        num_episodes=2,
        episode_steps=4,
        filter=env_filter_config("nav", barrier_floor=1e9),
    )
    results, logs = evaluate(config, progress=False)
    idbf = logs["iDBF"]
    assert np.all(idbf.status == int(FilterStatus.BELOW_FLOOR)) and np.all(idbf.actions == 0.0)
    assert results["iDBF"].unchanged == [0.0, 0.0]
    # the reference is ACT's action (clipped into the box): at the first, shared observation it is base's
    np.testing.assert_allclose(idbf.reference[:, 0], np.clip(logs["base"].actions[:, 0], -1, 1), atol=1e-6)
    np.testing.assert_allclose(results["iDBF"].intervention, (idbf.reference**2).sum(axis=(1, 2)))
    assert min(results["iDBF"].intervention) > 4.0  # 4 steps of at least (1, ~0)


def test_eval_cli_runs_a_saved_policy_filtered_and_not_under_shift(
    overshooting_act, tiny_idbf_checkpoint, tmp_path, capsys
):
    from idbf_lr.cli import main

    out = tmp_path / "eval"
    main(
        ["eval", "--env", "nav", "--policy.path", str(overshooting_act), "--idbf", str(tiny_idbf_checkpoint),
         "--episodes", "2", "--shift", "horizon=5", "--shift", "actuator_bias=-0.5,0",
         "--output-dir", str(out)]
    )  # fmt: skip
    table = capsys.readouterr().out
    assert table.startswith("| nav | base | iDBF |")  # --policy.path: base and idbf by default
    assert "shifts: actuator_bias=-0.5,0 horizon=5" in table
    payload = json.loads((out / "results_nav.json").read_text())
    assert payload["config"]["shifts"]["horizon"] == 5 and payload["config"]["methods"] == ["base", "idbf"]
    assert payload["config"]["shifts"]["actuator_bias"] == [-0.5, 0.0]
    assert (out / "time_series_nav.png").is_file() and (out / "trajectories_nav.png").is_file()


@pytest.mark.parametrize(
    "edit,message",
    [
        (
            lambda c: c["input_features"].update({"observation.images.front": c["input_features"].pop("observation.image")}),
            "reads observation.images.front (3, 64, 64), which env nav does not provide (it gives "
            "observation.state (2,), observation.image (3, 64, 64)",
        ),
        (
            lambda c: c["input_features"]["observation.state"].update(shape=[4]),
            "was trained for another env than nav: observation.state (4,) in the checkpoint vs (2,) in env nav",
        ),
    ],
)  # fmt: skip
def test_a_base_policy_the_env_cannot_feed_is_a_one_line_error(
    overshooting_act, tmp_path, capsys, edit, message
):
    from idbf_lr.cli import main

    other = tmp_path / "other_act"  # the same weights and processors, other input features
    shutil.copytree(overshooting_act, other, copy_function=lambda src, dst: Path(dst).symlink_to(src))
    (other / "config.json").unlink()
    config = json.loads((overshooting_act / "config.json").read_text())
    edit(config)
    (other / "config.json").write_text(json.dumps(config))
    with pytest.raises(SystemExit) as exit_info:
        main(["eval", "--env", "nav", "--policy.path", str(other), "--methods", "base", "--episodes", "1"])
    assert exit_info.value.code == 2
    error = capsys.readouterr().err.strip().splitlines()
    assert len(error) == 1 and message in error[0]


def test_methods_base_without_a_policy_is_a_one_line_error(capsys):
    from idbf_lr.cli import main
    from idbf_lr.eval.evaluate import build_methods

    with pytest.raises(SystemExit) as exit_info:
        main(["eval", "--env", "nav", "--methods", "base", "idbf", "--episodes", "1"])
    assert exit_info.value.code == 2
    assert capsys.readouterr().err.strip() == "idbf-lr: error: --methods base needs --policy.path"
    with pytest.raises(ValueError, match="method 'base' needs a policy to run: pass --policy.path"):
        build_methods(EvaluationConfig(env="nav", methods=("base",)))
