"""Bring your own dataset: a LeRobotDataset with another camera key, image size and action dimension goes
through train (no --env) -> wrap -> a filtered rollout on a toy env built here."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from idbf_lr.cli import main

IMAGE_KEY, SIZE, ACTION_DIM, BOX = "observation.images.front", 96, 4, 2.0


def render(position: np.ndarray) -> np.ndarray:
    """(96, 96, 3) uint8: a bright square at ``position`` (2,) in [0, 1]^2 on a dark floor."""
    image = np.full((SIZE, SIZE, 3), 30, dtype=np.uint8)
    row, col = (np.clip(position, 0.0, 1.0) * (SIZE - 12)).astype(int)
    image[row : row + 12, col : col + 12] = (250, 200, 40)
    return image


def step(position: np.ndarray, action: np.ndarray) -> np.ndarray:
    """The toy env's dynamics: dimensions 0-1 push, 2-3 pull, 0.01 per unit of action per frame."""
    return np.clip(position + 0.01 * (action[:2] - action[2:]), 0.0, 1.0)


@pytest.fixture(scope="module")
def own_dataset(tmp_path_factory):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root = tmp_path_factory.mktemp("own") / "front_camera"
    features = {
        IMAGE_KEY: {"dtype": "image", "shape": (SIZE, SIZE, 3), "names": ["height", "width", "channels"]},
        "action": {"dtype": "float32", "shape": (ACTION_DIM,), "names": None},
    }
    dataset = LeRobotDataset.create("me/front_camera", 20, features, root=root, use_videos=False)
    rng = np.random.default_rng(0)
    for _ in range(3):
        position = rng.uniform(0.3, 0.7, size=2)
        for _ in range(24):
            action = rng.uniform(-BOX, BOX, size=ACTION_DIM).astype(np.float32)
            dataset.add_frame({IMAGE_KEY: render(position), "action": action, "task": "toy"})
            position = step(position, action)
        dataset.save_episode()
    dataset.finalize()
    return root


def train(policy: str, root, out, *extra: str) -> str:
    main(
        [
            "train",
            "--policy.type",
            policy,
            "--root",
            str(root),
            "--repo-id",
            "me/front_camera",
            "--output-dir",
            str(out),
            "--allow-failed-check",  # two training steps learn nothing: the report says so, the test goes on
            "--",
            "--steps=2",
            "--save_freq=2",
            "--batch_size=4",
            "--policy.device=cpu",
            *extra,
        ]
    )
    return str(out / "checkpoints" / "000002" / "pretrained_model")


def test_train_wrap_and_filter_on_a_dataset_of_your_own(own_dataset, tmp_path, capsys):
    from lerobot.configs.types import FeatureType, PolicyFeature

    from idbf_lr import ReferenceConfig, ReferencePolicy, SafetyFilteredPolicy, load_policy

    world_model = train("latent_world_model", own_dataset, tmp_path / "wm")
    assert "trust report FAILED: latent_world_model" in capsys.readouterr().out  # 2 steps learn nothing
    bc = train("bc_density", own_dataset, tmp_path / "bc")
    idbf = train(
        "idbf",
        own_dataset,
        tmp_path / "idbf",
        f"--policy.world_model_path={world_model}",
        f"--policy.bc_density_path={bc}",
        "--policy.T_pred=2",
        "--policy.N_dyn=1",
    )
    barrier = load_policy(idbf, "idbf").policy
    assert barrier.config.image_key == IMAGE_KEY
    assert barrier.config.image_shape == (3, SIZE, SIZE) and barrier.config.action_dim == ACTION_DIM
    low, high = barrier.config.action_box  # the dataset's action min and max
    assert all(-BOX <= lo < -1.5 for lo in low) and all(1.5 < hi <= BOX for hi in high)

    # Any saved LeRobot policy acting in 4 dims can be wrapped; here a fixed controller.
    base_config = ReferenceConfig(task="nav", device="cpu")
    base_config.output_features = {"action": PolicyFeature(FeatureType.ACTION, (ACTION_DIM,))}
    base = ReferencePolicy(base_config)
    base.save_pretrained(tmp_path / "base")
    assert json.loads((Path(idbf) / "trust_report.json").read_text())["passed"] is False  # saved by train
    wrap = [
        "wrap",
        "--policy.path",
        str(tmp_path / "base"),
        "--idbf",
        idbf,
        "--output-dir",
        str(tmp_path / "safe"),
    ]
    with pytest.raises(SystemExit):  # wrap refuses a barrier whose trust report failed ...
        main(wrap)
    assert "trust report failed" in capsys.readouterr().err
    main([*wrap, "--force"])  # ... unless the user insists
    policy = SafetyFilteredPolicy.from_pretrained(tmp_path / "safe")
    assert policy.config.action_low == list(low) and policy.config.action_high == list(high)

    # The rollout's reference pushes beyond the box on purpose; the loaded filter is kept as it is.
    policy = SafetyFilteredPolicy(
        policy.config, lambda batch: torch.full((1, ACTION_DIM), 5.0), policy.action_filter
    )
    position = np.array([0.5, 0.5])
    policy.reset()
    for _ in range(10):
        image = torch.from_numpy(render(position)).permute(2, 0, 1).float().div(255.0)[None]
        action = policy.select_action({IMAGE_KEY: image})
        assert action.shape == (1, ACTION_DIM)
        assert (action >= torch.tensor(low) - 1e-6).all() and (action <= torch.tensor(high) + 1e-6).all()
        position = step(position, action[0].numpy())
    assert policy.episode_statistics["env_steps"] == 10 and policy.last_diagnostics.barrier.shape == (1,)


def test_an_unknown_image_key_is_refused_and_the_only_camera_is_the_default(own_dataset, tmp_path, capsys):
    with pytest.raises(SystemExit):
        main(
            [
                "train",
                "--policy.type",
                "latent_world_model",
                "--root",
                str(own_dataset),
                "--image-key",
                "observation.images.wrist",
                "--print-only",
            ]
        )
    assert "has no camera 'observation.images.wrist'" in capsys.readouterr().err
    main(
        [
            "train",
            "--policy.type",
            "idbf",
            "--root",
            str(own_dataset),
            "--print-only",
            "--",
            "--policy.world_model_path=x",
        ]
    )
    command = capsys.readouterr().out
    assert f"--policy.image_key={IMAGE_KEY}" in command and "--policy.action_low=[" in command


@pytest.fixture(scope="module")
def two_camera_dataset(tmp_path_factory) -> Path:
    """2 episodes x 6 frames with a front and a wrist camera (the same toy scene, the wrist's darker)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root = tmp_path_factory.mktemp("own") / "two_cameras"
    image = {"dtype": "image", "shape": (SIZE, SIZE, 3), "names": ["height", "width", "channels"]}
    features = {
        IMAGE_KEY: image,
        "observation.images.wrist": image,
        "action": {"dtype": "float32", "shape": (ACTION_DIM,), "names": None},
    }
    dataset = LeRobotDataset.create("me/two_cameras", 20, features, root=root, use_videos=False)
    rng = np.random.default_rng(1)
    for _ in range(2):
        position = rng.uniform(0.3, 0.7, size=2)
        for _ in range(6):
            action = rng.uniform(-BOX, BOX, size=ACTION_DIM).astype(np.float32)
            front = render(position)
            frame = {
                IMAGE_KEY: front,
                "observation.images.wrist": front // 2,
                "action": action,
                "task": "toy",
            }
            dataset.add_frame(frame)
            position = step(position, action)
        dataset.save_episode()
    dataset.finalize()
    return root


def test_a_dataset_with_several_cameras_needs_image_key(two_camera_dataset, capsys):
    train = [
        "train",
        "--policy.type",
        "latent_world_model",
        "--root",
        str(two_camera_dataset),
        "--print-only",
    ]
    with pytest.raises(SystemExit):
        main(train)
    assert f"has 2 cameras ({IMAGE_KEY}, observation.images.wrist): choose one with --image-key" in (
        capsys.readouterr().err
    )
    main([*train, "--image-key", "observation.images.wrist"])
    command = capsys.readouterr().out
    assert "--policy.image_key=observation.images.wrist" in command and IMAGE_KEY not in command


def test_the_recipe_pools_the_toy_s_12_px_square_as_far_as_it_stays_3_px(own_dataset, capsys):
    main(["train", "--policy.type", "latent_world_model", "--root", str(own_dataset), "--print-only"])
    out = capsys.readouterr().out
    # The square is 12 px (13.5 px equivalent diameter); 96 px / 3 = 32 px leaves it 4.5 px.
    assert "# recipe: moving blobs ~13.5 px: image pooled 3x to 32 px (blobs ~4.5 px)" in out
    assert "8-D latent (no observation.state)" in out
    assert "--policy.image_downsample=3" in out and "--policy.T_pred=1" in out


@pytest.fixture(scope="module")
def one_entry_dataset(tmp_path_factory) -> Path:
    """A cart on a rail: a 1-entry ``observation.state`` (its speed) and a 1-entry ``action``, which LeRobot
    stores as scalar columns."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root = tmp_path_factory.mktemp("own") / "cart"
    features = {
        "observation.image": {
            "dtype": "image",
            "shape": (64, 64, 3),
            "names": ["height", "width", "channels"],
        },
        "observation.state": {"dtype": "float32", "shape": (1,), "names": ["speed"]},
        "action": {"dtype": "float32", "shape": (1,), "names": ["force"]},
    }
    dataset = LeRobotDataset.create("me/cart", 20, features, root=root, use_videos=False)
    rng = np.random.default_rng(1)
    for _ in range(3):
        x, v = rng.uniform(0.3, 0.7), 0.0
        for _ in range(24):
            force = np.float32(rng.uniform(-1.0, 1.0))
            image = np.full((64, 64, 3), 30, dtype=np.uint8)
            col = int(np.clip(x, 0.0, 1.0) * 52)
            image[26:38, col : col + 12] = (250, 200, 40)
            frame = {"observation.image": image, "observation.state": np.array([v], np.float32)}
            dataset.add_frame({**frame, "action": np.array([force], np.float32), "task": "cart"})
            v = 0.9 * v + 0.05 * float(force)
            x = float(np.clip(x + 0.05 * v, 0.0, 1.0))
        dataset.save_episode()
    dataset.finalize()
    return root


def test_a_one_entry_state_and_action_train_through_every_stage_and_filter(one_entry_dataset, tmp_path):
    """The scalar columns come back as (B,) / (B, L) batches; every stage trains on them and the filter
    steps on a (1, 1) state."""
    from idbf_lr import SafetyFilteredConfig, SafetyFilteredPolicy, load_policy

    def stage(policy: str, out: str, *extra: str) -> str:
        main(
            [
                "train", "--policy.type", policy, "--root", str(one_entry_dataset), "--repo-id", "me/cart",
                "--output-dir", str(tmp_path / out), "--allow-failed-check", "--",
                "--steps=2", "--save_freq=2", "--batch_size=4", "--policy.device=cpu", *extra,
            ]
        )  # fmt: skip
        return str(tmp_path / out / "checkpoints" / "000002" / "pretrained_model")

    world_model = stage("latent_world_model", "wm")
    bc = stage("bc_density", "bc")
    idbf = stage(
        "idbf", "idbf", f"--policy.world_model_path={world_model}", f"--policy.bc_density_path={bc}",
        "--policy.T_pred=2", "--policy.N_dyn=1",
    )  # fmt: skip
    barrier = load_policy(idbf, "idbf").policy
    assert barrier.config.action_dim == 1 and barrier.model.proprio_dim == 1
    config = SafetyFilteredConfig(action_low=[-1.0], action_high=[1.0])
    policy = SafetyFilteredPolicy.from_barrier_model(lambda batch: torch.full((1, 1), 3.0), barrier, config)
    policy.reset()
    image = torch.full((1, 3, 64, 64), 0.2)
    for _ in range(3):
        action = policy.select_action(
            {"observation.image": image, "observation.state": torch.tensor([[0.1]])}
        )
        assert action.shape == (1, 1) and -1.0 - 1e-6 <= float(action) <= 1.0 + 1e-6


def test_one_entry_features_get_their_entry_dimension_back():
    """(B,) and (B, L) batches of a shape-(1,) feature get a trailing 1; (B, 1), (1,) and other keys pass."""
    from lerobot.processor.converters import batch_to_transition, transition_to_batch

    from idbf_lr.policies.processors import OneEntryFeaturesStep

    step = OneEntryFeaturesStep(keys=["observation.state", "action"])
    batch = {
        "observation.state": torch.zeros(8),
        "observation.image": torch.zeros(8, 3, 4, 4),
        "action": torch.zeros(8, 5),
    }
    out = transition_to_batch(step(batch_to_transition(batch)))
    assert out["observation.state"].shape == (8, 1) and out["action"].shape == (8, 5, 1)
    assert out["observation.image"].shape == (8, 3, 4, 4)
    for shape in [(8, 1), (1,)]:
        out = transition_to_batch(step(batch_to_transition({"observation.state": torch.zeros(shape)})))
        assert out["observation.state"].shape == shape


def test_lerobots_plugin_import_registers_the_saved_pipeline_steps():
    """A fresh process that imports only the plugin package (as LeRobot's discovery does) can rebuild a
    saved preprocessor that names ``idbf_lr_one_entry_features``."""
    import subprocess
    import sys

    code = (
        "import idbf_lr.policies\n"
        "from lerobot.processor import ProcessorStepRegistry\n"
        "print(ProcessorStepRegistry.get('idbf_lr_one_entry_features').__name__)\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert done.stdout.strip() == "OneEntryFeaturesStep"
