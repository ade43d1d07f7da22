"""``idbf-lr serve``: LeRobot's asynchronous policy server loads a filtered policy with the robot client's
features and answers its observations with filtered chunks; LeRobot's servicer methods are called as gRPC calls
them (no network)."""

from __future__ import annotations

import pickle
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch

REPO = Path(__file__).resolve().parents[2]
FILTERED_NAV = REPO / "policies/nav/filtered_reference"


class Context:
    """The gRPC call context the servicer reads (only ``peer``)."""

    def peer(self) -> str:
        return "ipv4:127.0.0.1:0"


def instructions(robot, path: Path, actions_per_chunk: int = 5) -> SimpleNamespace:
    """What LeRobot's robot client sends first: the policy to load and the robot's features, pickled."""
    from lerobot.async_inference.helpers import RemotePolicyConfig, map_robot_keys_to_lerobot_features

    specs = RemotePolicyConfig(
        policy_type="safety_filtered",
        pretrained_name_or_path=str(path),
        lerobot_features=map_robot_keys_to_lerobot_features(robot),
        actions_per_chunk=actions_per_chunk,
        device="cpu",
    )
    return SimpleNamespace(data=pickle.dumps(specs))


@pytest.fixture
def nav_robot(tmp_path):
    from lerobot.robots import make_robot_from_config

    from idbf_lr.robots import NavSimRobotConfig

    robot = make_robot_from_config(
        NavSimRobotConfig(calibration_dir=tmp_path, start=[1.0, 5.0], goal=[9.0, 5.0])
    )
    robot.connect()
    yield robot
    robot.disconnect()


@pytest.fixture(scope="module")
def filtered_act(tmp_path_factory) -> Path:
    """A random-init ACT on the nav robot's keys (its top camera, (x, y, goal_x, goal_y)), chunks of 8,
    saved with its processors and wrapped with the shipped nav barrier by ``idbf-lr wrap``."""
    from lerobot.configs.types import FeatureType, PolicyFeature
    from lerobot.policies.act.modeling_act import ACTPolicy
    from lerobot.policies.factory import make_pre_post_processors

    from idbf_lr.wrap import wrap_policy
    from tests.tiny_models import tiny_act_config

    config = tiny_act_config(image_side=64, chunk_size=8, n_action_steps=8)
    config.input_features = {
        "observation.images.top": PolicyFeature(FeatureType.VISUAL, (3, 64, 64)),
        "observation.state": PolicyFeature(FeatureType.STATE, (4,)),
    }
    torch.manual_seed(0)
    act = ACTPolicy(config).eval()
    stats = {
        "observation.images.top": {"mean": torch.full((3, 1, 1), 0.5), "std": torch.full((3, 1, 1), 0.2)},
        "observation.state": {"mean": torch.full((4,), 5.0), "std": torch.full((4,), 3.0)},
        "action": {"mean": torch.tensor([0.9, 0.0]), "std": torch.full((2,), 0.3)},  # leans right, fast
    }
    pre, post = make_pre_post_processors(config, dataset_stats=stats)
    root = tmp_path_factory.mktemp("served")
    for saved in (act, pre, post):
        saved.save_pretrained(root / "act")
    return wrap_policy(str(root / "act"), str(REPO / "policies/nav/idbf"), root / "act_filtered", env="nav")


def served(robot, path: Path = FILTERED_NAV, actions_per_chunk: int = 5):
    from lerobot.async_inference.configs import PolicyServerConfig

    from idbf_lr.serve import filtered_policy_server_class

    server = filtered_policy_server_class()(PolicyServerConfig())
    server.Ready(None, Context())
    server.SendPolicyInstructions(instructions(robot, path, actions_per_chunk), Context())
    return server


def test_lerobots_server_lists_the_filtered_type_and_loads_it_on_the_robots_camera(nav_robot):
    from lerobot.async_inference.constants import SUPPORTED_POLICIES

    from idbf_lr.filters.modeling_safety_filtered import SafetyFilteredPolicy
    from idbf_lr.serve import allow_filtered_policies

    assert allow_filtered_policies() is SUPPORTED_POLICIES and "safety_filtered" in SUPPORTED_POLICIES
    allow_filtered_policies()
    assert SUPPORTED_POLICIES.count("safety_filtered") == 1
    server = served(nav_robot)
    assert isinstance(server.policy, SafetyFilteredPolicy)
    assert server.policy.config.image_key == "observation.images.top"  # the robot's camera, not the env's key
    assert set(server.policy_image_features) == {"observation.images.top"}


def test_a_connection_loads_the_filtered_policy_once(nav_robot, monkeypatch):
    from idbf_lr.filters.modeling_safety_filtered import SafetyFilteredPolicy

    built = []
    build = SafetyFilteredPolicy.from_barrier_model.__func__

    def counted(cls, *args, **kwargs):
        built.append(args[-1])  # the robot it was matched to
        return build(cls, *args, **kwargs)

    monkeypatch.setattr(SafetyFilteredPolicy, "from_barrier_model", classmethod(counted))
    served(nav_robot)
    assert len(built) == 1 and built[0] is not None  # LeRobot's own load, with the robot's features


def test_each_observation_gets_a_filtered_chunk_of_actions_per_chunk_in_the_robots_units(
    nav_robot, filtered_act
):
    from lerobot.async_inference.helpers import TimedObservation

    server = served(nav_robot, filtered_act, actions_per_chunk=5)
    for step in range(3):
        observation = TimedObservation(
            timestamp=0.1 * step, observation=nav_robot.get_observation(), timestep=step
        )
        chunk = server._predict_action_chunk(observation)
        assert [a.get_timestep() for a in chunk] == list(range(step, step + 5))  # actions_per_chunk of 8
        diagnostics = server.policy.last_chunk_diagnostics
        assert diagnostics.u.shape == (1, 8, 2) and np.isfinite(diagnostics.barrier[0, 0].item())
        sent = torch.stack([a.get_action() for a in chunk])
        torch.testing.assert_close(sent, diagnostics.u[0, :5].float())  # the filtered chunk is what is sent
        assert sent.abs().max() <= 1.0  # in the robot's action box
        nav_robot.send_action({"vx": float(sent[0, 0]), "vy": float(sent[0, 1])})
    assert server.policy.action_filter.latent.steps.tolist() == [3]  # one committed step per observation
    assert server.policy.episode_statistics["chunks"] == 3


def test_the_filtered_reference_is_served_as_a_chunk_of_one(nav_robot):
    from lerobot.async_inference.helpers import TimedObservation

    server = served(nav_robot)
    observation = TimedObservation(timestamp=0.0, observation=nav_robot.get_observation(), timestep=0)
    (action,) = server._predict_action_chunk(observation)
    assert float(action.get_action()[0]) > 0  # pi_ref heads for the goal at (9, 5) from (1, 5)


def test_a_robot_whose_camera_the_barrier_was_not_trained_on_is_one_line_error(tmp_path):
    from lerobot.robots import make_robot_from_config

    from idbf_lr.robots import NavSimRobotConfig

    robot = make_robot_from_config(NavSimRobotConfig(calibration_dir=tmp_path, image_size=32))
    with pytest.raises(ValueError, match="gives 32x32x3 frames, the barrier was trained on 64x64x3"):
        served(robot)


def test_serve_flags_are_lerobots_and_a_bad_one_is_refused(capsys):
    from idbf_lr.cli import main

    with pytest.raises(SystemExit) as exit_info:
        main(["serve", "--port=70000"])
    assert exit_info.value.code == 2
    assert capsys.readouterr().err.strip().splitlines()[-1] == (
        "idbf-lr: error: Port must be between 1 and 65535, got 70000"
    )
