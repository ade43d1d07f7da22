"""The filter inside LeRobot's own tools: plugin discovery, one filtered checkpoint for lerobot-eval, the hub,
and the ``idbf_safety_filter`` processor step in a LeRobot policy pipeline."""

from __future__ import annotations

import functools
import json
import os
import subprocess
import sys

import pytest
import torch
from lerobot.processor import PolicyProcessorPipeline, ProcessorStepRegistry
from lerobot.processor.converters import transition_to_policy_action

from idbf_lr import ReferenceConfig, ReferencePolicy, SafetyFilteredPolicy, load_policy
from idbf_lr.cli import main
from idbf_lr.eval.evaluate import env_filter_config
from idbf_lr.filters.processor_safety_filtered import (
    IDBFSafetyFilterStep,
    policy_action_observation_to_transition,
    with_safety_filter,
)
from idbf_lr.policies.reference.processor_reference import make_idbf_reference_pre_post_processors
from tests.fake_hub import FakeHub
from tests.test_golden_outputs import GOLDEN, REPO, observations

SHIPPED = sorted(p.parent for p in (REPO / "policies").glob("*/*/config.json"))


@functools.cache
def recorded_images(env: str) -> torch.Tensor:
    """(T, B, 3, 64, 64) recorded camera images of ``env``, converted once per test run."""
    return observations(env)


def nav_batch(t: int) -> dict[str, torch.Tensor]:
    return {
        "observation.image": recorded_images("nav")[t].clone(),
        "observation.state": torch.from_numpy(GOLDEN["nav_states"][:2, t]),
        "observation.environment_state": torch.tensor([[9.0, 9.0], [1.0, 1.0]]),
    }


def driving_batch(t: int) -> dict[str, torch.Tensor]:
    """Step ``t`` of the two recorded driving rollouts: the camera and the privileged state pi_ref reads."""
    return {
        "observation.image": recorded_images("driving")[t].clone(),
        "observation.state": torch.from_numpy(GOLDEN["driving_states"][:2, t]),
    }


def test_register_third_party_plugins_alone_finds_every_type_env_and_step():
    """A fresh interpreter that never imports idbf_lr itself: LeRobot's plugin discovery is enough."""
    script = f"""
import json
from lerobot.utils.import_utils import register_third_party_plugins
register_third_party_plugins()
from lerobot.configs.policies import PreTrainedConfig
from lerobot.envs.configs import EnvConfig
from lerobot.processor import ProcessorStepRegistry
print(json.dumps({{
    "policies": sorted(PreTrainedConfig.get_known_choices()),
    "envs": sorted(EnvConfig.get_known_choices()),
    "steps": ProcessorStepRegistry.list(),
    "shipped": [PreTrainedConfig.from_pretrained(p).type for p in {[str(p) for p in SHIPPED]!r}],
}}))
"""
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, cwd="/", check=True)
    found = json.loads(out.stdout.strip().splitlines()[-1])
    assert {"idbf", "latent_world_model", "bc_density", "idbf_reference", "safety_filtered"} <= set(
        found["policies"]
    )
    assert {"idbf_nav", "idbf_driving"} <= set(found["envs"])
    assert "idbf_safety_filter" in found["steps"]
    assert len(found["shipped"]) == len(SHIPPED) >= 6 and "safety_filtered" in found["shipped"]


@pytest.mark.parametrize("env", ["nav", "driving"])
def test_the_shipped_filtered_reference_acts_as_the_filter_built_in_python(env):
    saved = SafetyFilteredPolicy.from_pretrained(REPO / "policies" / env / "filtered_reference")
    idbf = load_policy(REPO / "policies" / env / "idbf", "idbf").policy
    reference = ReferencePolicy(ReferenceConfig(task=env, device="cpu"))
    built = SafetyFilteredPolicy.from_barrier_model(
        ReferencePolicy(ReferenceConfig(task=env, device="cpu")),
        idbf,
        env_filter_config(env),
    )
    assert saved.config.action_low == built.config.action_low
    assert repr(saved.config.qp) == repr(built.config.qp)  # the env's fallback (driving: brake, NaN = hold)
    batch = nav_batch if env == "nav" else driving_batch
    changed = 0
    for t in range(4):  # the recorded latents carry over from step to step in both filters
        action = saved.select_action(batch(t))
        torch.testing.assert_close(action, built.select_action(batch(t)))
        changed += int(not torch.allclose(action, reference.select_action(batch(t)), atol=1e-3))
    # On these steps the barrier changes pi_ref's action (nav env 0, driving env 1), so the two filters
    # agree on what the barrier does, not only on passing pi_ref through.
    assert changed == 4


def test_wrap_writes_one_checkpoint_that_loads_back(tmp_path, capsys):
    out = tmp_path / "filtered"
    main(
        [
            "wrap",
            "--base",
            "idbf_reference",
            "--idbf",
            str(REPO / "policies/nav/idbf"),
            "--env",
            "nav",
            "--output-dir",
            str(out),
            "--b0",
            "0.1",
        ]
    )
    assert "lerobot-eval --policy.path" in capsys.readouterr().out
    assert {p.name for p in out.iterdir()} >= {
        "config.json",
        "policy_preprocessor.json",
        "policy_postprocessor.json",
        "base_policy",
        "barrier",
    }
    loaded = SafetyFilteredPolicy.from_pretrained(out)
    assert loaded.config.b0 == 0.1 and isinstance(loaded.base_policy, ReferencePolicy)
    action = loaded.select_action(nav_batch(0))
    assert action.shape == (2, 2) and loaded.episode_statistics["env_steps"] == 2
    # A wrapped wrapper is a LeRobot policy too: the filtered policy can be the base of another.
    main(
        [
            "wrap",
            "--base",
            str(out),
            "--idbf",
            str(REPO / "policies/nav/idbf"),
            "--output-dir",
            str(tmp_path / "twice"),
        ]
    )
    twice = SafetyFilteredPolicy.from_pretrained(tmp_path / "twice")
    assert twice.select_action(nav_batch(0)).shape == (2, 2)


def test_wrap_with_the_data_fallback_carries_the_barriers_bank_into_the_filtered_checkpoint(tmp_path, capsys):
    import shutil

    import numpy as np

    from idbf_lr.eval.demonstration_bank import write_demonstration_bank
    from idbf_lr.policies.idbf.demonstration_bank import DemonstrationBank

    idbf = tmp_path / "idbf"
    shutil.copytree(REPO / "policies/nav/idbf", idbf)
    d = load_policy(idbf, "idbf").policy.latent_dim
    rng = np.random.default_rng(0)
    bank = DemonstrationBank(rng.normal(size=(64, d)), rng.uniform(-0.5, 0.5, size=(64, 2)), np.ones(d))
    write_demonstration_bank(idbf, bank)
    out = tmp_path / "filtered"
    main(["wrap", "--base", "idbf_reference", "--idbf", str(idbf), "--env", "nav", "--fallback", "data",
          "--output-dir", str(out)])  # fmt: skip
    loaded = SafetyFilteredPolicy.from_pretrained(out)
    assert loaded.config.fallback.mode == "data"
    np.testing.assert_allclose(loaded.action_filter.bank.actions, bank.actions, rtol=1e-6)
    assert loaded.select_action(nav_batch(0)).shape == (2, 2)


@pytest.mark.parametrize(
    "argv,message",
    [
        (["--base", "idbf_reference", "--idbf", "policies/nav/idbf"], "pass --env"),
        (["--base", "idbf_reference", "--idbf", "policies/nav/idbf", "--env", "moon"], "moon"),
        (["--base", "no/such_repo_here", "--idbf", "policies/nav/idbf"], "no/such_repo_here"),
        (["--base", "policies/nav/idbf_missing", "--idbf", "policies/nav/idbf"], "no checkpoint at"),
        (["--base", "idbf_reference", "--idbf", "policies/nav/bc_density", "--env", "nav"], "bc_density"),
        (
            ["--base", "idbf_reference", "--idbf", "policies/nav/idbf", "--env", "nav", "--fallback", "data"],
            "needs a barrier checkpoint with a demonstration bank",
        ),
    ],
)
def test_wrap_bad_input_is_one_line(argv, message, tmp_path, capsys, monkeypatch):
    FakeHub(tmp_path / "hub").install(monkeypatch)  # an unknown repo id is asked of the (fake) hub
    monkeypatch.chdir(REPO)
    with pytest.raises(SystemExit) as exit_info:
        main(["wrap", *argv, "--output-dir", str(tmp_path / "out")])
    last = capsys.readouterr().err.strip().splitlines()[-1]  # (LeRobot's loaders print "Loading weights...")
    assert exit_info.value.code == 2 and last.startswith("idbf-lr: error:") and message in last, last


def test_wrap_refuses_a_base_acting_in_other_dims(tmp_path, capsys):
    from lerobot.configs.types import FeatureType, PolicyFeature

    config = ReferenceConfig(task="nav", device="cpu")
    config.output_features = {"action": PolicyFeature(FeatureType.ACTION, (3,))}
    ReferencePolicy(config).save_pretrained(tmp_path / "base3")
    with pytest.raises(SystemExit):
        main(
            [
                "wrap",
                "--base",
                str(tmp_path / "base3"),
                "--idbf",
                str(REPO / "policies/nav/idbf"),
                "--output-dir",
                str(tmp_path / "out"),
            ]
        )
    assert "the base policy has 3-dim actions, the barrier model 2" in capsys.readouterr().err


def test_push_to_hub_uploads_every_part_and_the_repo_loads_back(tmp_path, monkeypatch):
    hub = FakeHub(tmp_path / "hub").install(monkeypatch)
    policy = SafetyFilteredPolicy.from_pretrained(REPO / "policies/nav/filtered_reference")
    policy.push_to_hub("me/nav_filtered_reference")
    files = {
        p.relative_to(hub.repo_dir("me/nav_filtered_reference")).as_posix()
        for p in hub.repo_dir("me/nav_filtered_reference").rglob("*")
        if p.is_file()
    }
    assert {
        "config.json",
        "policy_preprocessor.json",
        "policy_postprocessor.json",
        "barrier/config.json",
        "barrier/model.safetensors",
        "base_policy/config.json",
    } <= files
    pulled = SafetyFilteredPolicy.from_pretrained("me/nav_filtered_reference")
    torch.testing.assert_close(pulled.select_action(nav_batch(0)), policy.select_action(nav_batch(0)))


def test_lerobot_eval_runs_the_shipped_filtered_reference(tmp_path):
    """The README's command, as a user types it (LeRobot finds our types and env by itself)."""
    command = [
        "lerobot-eval",
        f"--policy.path={REPO / 'policies/nav/filtered_reference'}",
        "--env.type=idbf_nav",
        "--env.episode_length=40",
        "--eval.n_episodes=2",
        "--eval.batch_size=2",
        "--policy.device=cpu",
        f"--output_dir={tmp_path / 'eval'}",
    ]
    env = {**os.environ, "MUJOCO_GL": "egl", "OMP_NUM_THREADS": "1"}
    done = subprocess.run(command, capture_output=True, text=True, cwd=tmp_path, env=env, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    assert "'pc_success'" in done.stdout and "'n_episodes': 2" in done.stdout
    assert "safety filter: 80 env steps" in done.stdout + done.stderr  # its statistics, one line per batch


def test_the_processor_step_filters_a_lerobot_policy_pipeline_and_saves_with_it(tmp_path):
    """pi_ref's own LeRobot pipelines, with the step appended to the postprocessor, act as the wrapper."""
    config = ReferenceConfig(task="nav", device="cpu")
    policy = ReferencePolicy(config)
    pre, post = make_idbf_reference_pre_post_processors(config)
    step = IDBFSafetyFilterStep(barrier_path=str(REPO / "policies/nav/idbf"))
    filtered_post = with_safety_filter(post, step)
    wrapper = SafetyFilteredPolicy.from_barrier_model(
        ReferencePolicy(config),
        load_policy(REPO / "policies/nav/idbf", "idbf").policy,
        env_filter_config("nav"),
    )
    filtered_post.save_pretrained(tmp_path, config_filename="policy_postprocessor.json")
    saved = json.loads((tmp_path / "policy_postprocessor.json").read_text())
    assert saved["steps"][-1]["registry_name"] == "idbf_safety_filter"
    assert ProcessorStepRegistry.get("idbf_safety_filter") is IDBFSafetyFilterStep
    reloaded = PolicyProcessorPipeline.from_pretrained(
        tmp_path,
        config_filename="policy_postprocessor.json",
        to_transition=policy_action_observation_to_transition,
        to_output=transition_to_policy_action,
    )
    for pipeline in (filtered_post, reloaded):
        pipeline.reset()
        wrapper.reset()
        for t in range(4):
            observation = nav_batch(t)
            action = pipeline((policy.select_action(pre(dict(observation))), observation))
            torch.testing.assert_close(action, wrapper.select_action(observation))
    assert step.last_diagnostics is not None and step.last_diagnostics.barrier.shape == (2,)
    with pytest.raises(ValueError, match="needs the observation"):
        filtered_post((torch.zeros(2, 2), {}))
    with pytest.raises(ValueError, match="barrier_path"):
        IDBFSafetyFilterStep()


@pytest.mark.parametrize("folder", ["nav/filtered_reference", "nav/idbf"])
def test_push_policy_uploads_what_from_pretrained_reads_back_and_the_card(
    folder, tmp_path, capsys, monkeypatch
):
    from huggingface_hub import ModelCard

    hub = FakeHub(tmp_path / "hub").install(monkeypatch)
    main(["push-policy", "--policy.path", str(REPO / "policies" / folder), "--repo-id", "me/pushed"])
    assert capsys.readouterr().out.strip() == "https://huggingface.co/me/pushed"
    repo = hub.repo_dir("me/pushed")
    assert ModelCard.load(repo / "README.md").data.library_name == "lerobot"
    assert (repo / "config.json").is_file() and (repo / "policy_preprocessor.json").is_file()
    if folder.endswith("filtered_reference"):  # the linked iDBF is uploaded as a copy
        assert (repo / "barrier" / "model.safetensors").is_file()
        loaded = SafetyFilteredPolicy.from_pretrained("me/pushed")
        local = SafetyFilteredPolicy.from_pretrained(REPO / "policies" / folder)
        torch.testing.assert_close(loaded.select_action(nav_batch(0)), local.select_action(nav_batch(0)))
    else:
        assert (
            load_policy(repo, "idbf").policy.filter_margin
            == load_policy(REPO / "policies" / folder, "idbf").policy.filter_margin
        )


def test_a_base_policy_or_barrier_of_another_action_dimension_is_refused():
    from lerobot.configs.types import FeatureType, PolicyFeature

    idbf = load_policy(REPO / "policies/nav/idbf", "idbf").policy
    config = ReferenceConfig(task="nav", device="cpu")
    config.output_features = {"action": PolicyFeature(FeatureType.ACTION, (3,))}
    with pytest.raises(ValueError, match="the base policy has 3-dim actions, the barrier model 2"):
        SafetyFilteredPolicy.from_barrier_model(ReferencePolicy(config), idbf, env_filter_config("nav"))
    box = env_filter_config("nav")
    box.action_low, box.action_high = [-1.0] * 3, [1.0] * 3
    with pytest.raises(ValueError, match="the action box has 3-dim actions, the barrier model 2"):
        SafetyFilteredPolicy.from_barrier_model(lambda b: torch.zeros(1, 3), idbf, box)
