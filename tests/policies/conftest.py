"""Fixtures for the policy tests: tiny LeRobotDatasets written once per test run.

Where this sits: dataset -> trainer. The datasets mimic what the project's collector writes
(`observation.image` 64x64 RGB stored as `image`, privileged `observation.state`, `action` in
[-1, 1]) but hold random content, so tests run in seconds. Named `random_*` so they do not shadow the
collector-made `tiny_*_dataset` fixtures of `tests/conftest.py`.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

os.environ.setdefault("HF_HUB_OFFLINE", "1")


@dataclass(frozen=True)
class TinyDataset:
    """A tiny local LeRobotDataset: where it lives and how it was made."""

    repo_id: str
    root: Path
    fps: int
    num_episodes: int
    frames_per_episode: int
    state_dim: int
    action_dim: int = 2


def _write_tiny_dataset(
    root: Path, repo_id: str, fps: int, num_episodes: int, frames: int, state_dim: int, seed: int
) -> TinyDataset:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    features = {
        "observation.image": {
            "dtype": "image",
            "shape": (64, 64, 3),
            "names": ["height", "width", "channels"],
        },
        "observation.state": {"dtype": "float32", "shape": (state_dim,), "names": None},
        "action": {"dtype": "float32", "shape": (2,), "names": None},
    }
    dataset = LeRobotDataset.create(repo_id, fps, features, root=root, use_videos=False)
    rng = np.random.default_rng(seed)
    for _ in range(num_episodes):
        state = rng.uniform(-1.0, 1.0, size=state_dim).astype(np.float32)
        for _ in range(frames):
            action = rng.uniform(-1.0, 1.0, size=2).astype(np.float32)
            image = rng.integers(0, 256, size=(64, 64, 3), dtype=np.uint8)
            dataset.add_frame(
                {
                    "observation.image": image,
                    "observation.state": state.copy(),
                    "action": action,
                    "task": "nav",
                }
            )
            state[:2] += 0.02 * action
        dataset.save_episode()
    dataset.finalize()
    return TinyDataset(repo_id, root, fps, num_episodes, frames, state_dim)


@pytest.fixture(scope="session")
def random_nav_dataset(tmp_path_factory: pytest.TempPathFactory) -> TinyDataset:
    """3 episodes x 20 frames, fps 50, state (2,), random 64x64 images and actions in [-1, 1]."""
    root = tmp_path_factory.mktemp("datasets") / "tiny_nav"
    return _write_tiny_dataset(root, "local/tiny_nav", 50, 3, 20, 2, seed=0)


@pytest.fixture(scope="session")
def random_driving_dataset(tmp_path_factory: pytest.TempPathFactory) -> TinyDataset:
    """2 episodes x 12 frames, fps 20, state (4,): a second env shape for mismatch tests."""
    root = tmp_path_factory.mktemp("datasets") / "tiny_driving"
    return _write_tiny_dataset(root, "local/tiny_driving", 20, 2, 12, 4, seed=1)


# --- lerobot-train runs ---------------------------------------------------------------------------

REPO_ROOT = Path(__file__).resolve().parents[2]

# Runs LeRobot's own `lerobot-train` entry point (lerobot.scripts.lerobot_train:main, what the console
# script calls) once per argv list in ONE fresh process, with no plugin flag (LeRobot's own discovery finds the
# lerobot_policy_idbf distribution), so a train run and its resume pay for the
# ~10 s of imports once. Each run's output starts with a "=== run i" marker line.
_DRIVER = """
import json, sys
from lerobot.scripts.lerobot_train import main
for i, argv in enumerate(json.loads(sys.argv[1])):
    print(f"=== run {i}", flush=True)
    sys.argv = ["lerobot-train", *argv]
    main()
"""


def offline_env() -> dict[str, str]:
    """Environment for subprocesses: no hub, no wandb, and this checkout importable."""
    env = dict(os.environ, HF_HUB_OFFLINE="1", WANDB_MODE="disabled")
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(REPO_ROOT), env.get("PYTHONPATH", "")) if p)
    return env


def run_lerobot_train_sequences(sequences: list[list[list[str]]], timeout: float = 600.0) -> list[list[str]]:
    """Run each sequence of `lerobot-train` argv lists in its own process, the processes side by side.

    Returns, per sequence, the captured output of each run; fails the test with the log on error.
    """
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", _DRIVER, json.dumps(seq)],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            env=offline_env(),
        )
        for seq in sequences
    ]
    logs = []
    for seq, proc in zip(sequences, procs, strict=True):
        out, _ = proc.communicate(timeout=timeout)
        assert proc.returncode == 0, f"lerobot-train {seq} failed:\n{out[-4000:]}"
        logs.append(re.split(r"^=== run \d+$", out, flags=re.M)[1:])
    return logs


TRAIN_ARGS = {
    "latent_world_model": [
        "--policy.type=latent_world_model",
        "--policy.T_pred=2",
        "--policy.N_dyn=2",
        "--policy.ensemble_size=2",
        "--batch_size=4",
    ],
    "bc_density": ["--policy.type=bc_density", "--policy.num_components=3", "--batch_size=8"],
}


@dataclass(frozen=True)
class TrainRun:
    """A `lerobot-train` run of 2 steps (checkpoint at 2) resumed to 4 steps (checkpoint at 4)."""

    policy_type: str
    output_dir: Path
    train_log: str
    resume_log: str

    def checkpoint(self, step: int) -> Path:
        return self.output_dir / "checkpoints" / f"{step:06d}" / "pretrained_model"


@pytest.fixture(scope="session")
def trained_runs(
    random_nav_dataset: TinyDataset, tmp_path_factory: pytest.TempPathFactory
) -> dict[str, TrainRun]:
    """Per policy type: `lerobot-train` for 2 steps on the tiny nav dataset, then `--resume=true` to 4."""
    base = tmp_path_factory.mktemp("runs")
    sequences = []
    for name, args in TRAIN_ARGS.items():
        out = base / name
        train = [
            *args,
            f"--dataset.repo_id={random_nav_dataset.repo_id}",
            f"--dataset.root={random_nav_dataset.root}",
            "--policy.push_to_hub=false",
            "--policy.device=cpu",
            "--steps=2",
            "--save_freq=2",
            "--log_freq=1",
            f"--output_dir={out}",
            "--wandb.enable=false",
            "--num_workers=0",
        ]
        config = out / "checkpoints" / "000002" / "pretrained_model" / "train_config.json"
        resume = [f"--config_path={config}", "--resume=true", "--steps=4"]
        sequences.append([train, resume])
    logs = run_lerobot_train_sequences(sequences)
    return {
        name: TrainRun(name, base / name, log[0], log[1]) for name, log in zip(TRAIN_ARGS, logs, strict=True)
    }
