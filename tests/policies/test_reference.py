import numpy as np
import torch

from idbf_lr.envs.ego_driving import driving_reference_action
from idbf_lr.envs.topdown_nav import nav_reference_action
from idbf_lr.policies.reference import ReferenceConfig, ReferencePolicy


def test_nav_reference_policy_matches_the_numpy_controller():
    policy = ReferencePolicy(ReferenceConfig(task="nav", device="cpu"))
    rng = np.random.default_rng(0)
    positions, goals = rng.uniform(-3, 13, (64, 2)), rng.uniform(-3, 13, (64, 2))
    batch = {
        "observation.state": torch.tensor(positions, dtype=torch.float32),
        "observation.environment_state": torch.tensor(goals, dtype=torch.float32),
    }
    actions = policy.select_action(batch).numpy()
    np.testing.assert_allclose(actions, nav_reference_action(positions, goals), atol=1e-6)
    assert np.abs(actions).max() <= 1.0


def test_driving_reference_policy_drives_straight_at_constant_speed():
    policy = ReferencePolicy(ReferenceConfig(task="driving", device="cpu"))
    states = torch.randn(5, 4)
    np.testing.assert_allclose(
        policy.select_action({"observation.state": states}).numpy(),
        driving_reference_action(states.numpy()),
        atol=1e-7,
    )


def test_reference_policy_round_trips_through_save_pretrained(tmp_path):
    policy = ReferencePolicy(ReferenceConfig(task="driving", driving_speed=2.0, device="cpu"))
    policy.save_pretrained(tmp_path)
    loaded = ReferencePolicy.from_pretrained(tmp_path)
    assert loaded.config.driving_speed == 2.0 and loaded.config.task == "driving"
