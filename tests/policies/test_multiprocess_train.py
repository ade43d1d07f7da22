"""`idbf-lr train` as two processes (`torchrun --nproc_per_node=2`, gloo on CPU), for each policy type.

What several ranks must do (docs/training.md): train on an effective batch of `--batch_size` x 2; share one
frame store, built once; leave one checkpoint and one trust report, both written by rank 0; never crash
or race on the files. bc_density and latent_world_model run side by side (four processes reach one frame
store together), then an idbf on their checkpoints. Each run is 2 steps of batch 4 on the 60-frame
`random_nav_dataset`; the file's time is mostly the six processes' imports.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

from idbf_lr.data.frame_cache import HEADER_FILE, dataset_fingerprint
from tests.policies.conftest import TinyDataset, offline_env

pytestmark = pytest.mark.slow

PROCESSES = 2
STEPS = 2
BATCH = 4  # per process
TRAIN_FLAGS = [f"--steps={STEPS}", f"--save_freq={STEPS}", f"--batch_size={BATCH}", "--policy.device=cpu"]
# Fewer horizons and candidates than the nav recipe: only the code paths are under test.
IDBF_FLAGS = [
    "--policy.T_pred=2",
    "--policy.N_dyn=1",
    "--policy.num_candidates=4",
    "--policy.contrastive_steps=5",
]
# One line per frame store build: its progress bar starts at 0 % once (tqdm writes it whatever the rank,
# where LeRobot silences the logging of every rank but 0).
BUILD_STARTS = re.compile(r"decoding observation\.image:\s+0%")


@dataclass(frozen=True)
class Run:
    """One `torchrun ... idbf-lr train` run: its output folder and the combined output of its processes."""

    policy_type: str
    output_dir: Path
    log: str

    @property
    def checkpoint(self) -> Path:
        return self.output_dir / "checkpoints" / f"{STEPS:06d}" / "pretrained_model"


def _launch(
    policy_type: str, dataset: TinyDataset, output_dir: Path, cache: Path, *front: str
) -> subprocess.Popen:
    """Start `torchrun --standalone --nproc_per_node=2 -m idbf_lr.cli train --env nav ...` on CPU."""
    command = [
        sys.executable, "-m", "torch.distributed.run", "--standalone", f"--nproc_per_node={PROCESSES}",
        "-m", "idbf_lr.cli", "train", "--env", "nav", "--policy.type", policy_type,
        "--root", str(dataset.root), "--repo-id", dataset.repo_id, "--output-dir", str(output_dir),
        "--frame-cache-dir", str(cache), "--allow-failed-check",  # 2 steps learn nothing; the report says so
        *front, "--", *TRAIN_FLAGS, *(IDBF_FLAGS if policy_type == "idbf" else []),
    ]  # fmt: skip
    env = offline_env() | {
        "OMP_NUM_THREADS": "1",
        "CUDA_VISIBLE_DEVICES": "",  # gloo on CPU, also on a machine with GPUs
        "ACCELERATE_USE_CPU": "true",
    }
    env.pop("RANK", None)  # torchrun sets the ranks of its processes
    return subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)


def _finish(policy_type: str, process: subprocess.Popen, output_dir: Path) -> Run:
    log, _ = process.communicate(timeout=300)
    assert process.returncode == 0, f"torchrun idbf-lr train --policy {policy_type} failed:\n{log[-6000:]}"
    return Run(policy_type, output_dir, log)


@pytest.fixture(scope="module")
def runs(
    random_nav_dataset: TinyDataset, tmp_path_factory: pytest.TempPathFactory
) -> tuple[dict[str, Run], Path]:
    """Each policy type trained by two processes; and the frame-store folder they all shared."""
    base = tmp_path_factory.mktemp("torchrun")
    cache = base / "frames"
    started = {
        name: _launch(name, random_nav_dataset, base / name, cache)
        for name in ("bc_density", "latent_world_model")
    }
    done = {name: _finish(name, process, base / name) for name, process in started.items()}
    front = [
        "--init-from", str(done["latent_world_model"].checkpoint),
        "--bc-density", str(done["bc_density"].checkpoint),
    ]  # fmt: skip
    done["idbf"] = _finish(
        "idbf", _launch("idbf", random_nav_dataset, base / "idbf", cache, *front), base / "idbf"
    )
    return done, cache


POLICY_TYPES = ("bc_density", "latent_world_model", "idbf")


@pytest.mark.parametrize("policy_type", POLICY_TYPES)
def test_two_ranks_train_on_twice_the_batch_and_rank_0_writes_one_checkpoint(runs, policy_type) -> None:
    from idbf_lr.policies.bc_density.modeling_bc_density import BCDensityPolicy
    from idbf_lr.policies.idbf.modeling_idbf import IDBFPolicy
    from idbf_lr.policies.latent_world_model.modeling_latent_world_model import LatentWorldModelPolicy

    run = runs[0][policy_type]
    assert f"Effective batch size: {BATCH} x {PROCESSES} = {BATCH * PROCESSES}" in run.log
    assert run.log.count(f"Checkpoint policy after step {STEPS}") == 1
    checkpoints = run.output_dir / "checkpoints"
    assert sorted(p.name for p in checkpoints.iterdir()) == [f"{STEPS:06d}", "last"]
    assert (checkpoints / "last").resolve() == run.checkpoint.parent.resolve()
    state = json.loads((run.checkpoint.parent / "training_state" / "training_step.json").read_text())
    assert state["step"] == STEPS
    cls = {"bc_density": BCDensityPolicy, "latent_world_model": LatentWorldModelPolicy, "idbf": IDBFPolicy}
    policy = cls[policy_type].from_pretrained(run.checkpoint)
    assert policy.config.type == policy_type
    if policy_type == "idbf":  # B on the world model and sampler density the first two runs wrote
        saved = json.loads((run.checkpoint / "config.json").read_text())
        assert saved["world_model_path"] == str(runs[0]["latent_world_model"].checkpoint)
        assert saved["bc_density_path"] == str(runs[0]["bc_density"].checkpoint)


@pytest.mark.parametrize("policy_type", POLICY_TYPES)
def test_only_rank_0_writes_the_trust_report(runs, policy_type) -> None:
    run = runs[0][policy_type]
    assert run.log.count("(idbf-lr check)") == 1  # the other rank returned after training
    last = run.output_dir / "checkpoints" / "last" / "pretrained_model"
    assert run.log.count(f"saved {last / 'trust_report.json'}") == 1
    written = sorted(p.relative_to(run.output_dir) for p in run.output_dir.rglob("trust_report.json*"))
    assert written == [run.checkpoint.relative_to(run.output_dir) / "trust_report.json"]  # no .tmp left
    report = json.loads((run.checkpoint / "trust_report.json").read_text())
    assert report["policy_type"] == policy_type


def test_the_frame_store_is_built_once_for_every_rank_of_every_run(runs, random_nav_dataset) -> None:
    done, cache = runs
    fingerprint = dataset_fingerprint(random_nav_dataset.root)
    assert sum(len(BUILD_STARTS.findall(run.log)) for run in done.values()) == 1
    # ... by a rank 0: LeRobot's trainer builds the dataset there first, and logs from no other rank.
    assert sum(run.log.count(f"frame store {cache / fingerprint} built in") for run in done.values()) == 1
    # One store and its lock; no staging folder of a second build left behind.
    assert sorted(os.listdir(cache)) == [fingerprint, f"{fingerprint}.lock"]
    assert (cache / fingerprint / HEADER_FILE).is_file()
