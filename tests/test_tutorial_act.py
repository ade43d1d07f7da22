"""docs/tutorial-filter-your-act.md runs as printed, at tiny scale: collect 2 goal-reaching episodes, 5 steps of
lerobot-train's ACT, wrap, and each evaluation 1 episode of 10 steps, the recording included."""

from __future__ import annotations

import json
import os
import re
import subprocess
from pathlib import Path

import pytest
import torch

from tests.test_docs_commands import code_blocks

REPO = Path(__file__).resolve().parents[1]
PAGE = REPO / "docs" / "tutorial-filter-your-act.md"
TARGET = "tests/test_tutorial_act.py::test_the_tutorial_runs_at_tiny_scale"

# (command the logical line starts with, flag pattern, tiny replacement): the scale of each command
TINY = [
    ("idbf-lr collect", r"--episodes \d+", "--episodes 2"),
    ("lerobot-train", r"--steps=\d+", "--steps=5"),
    ("lerobot-train", r"--batch_size=\d+", "--batch_size=2"),
    ("lerobot-train", r"--save_freq=\d+", "--save_freq=5"),
    ("lerobot-train", r"--log_freq=\d+", "--log_freq=1"),
    ("lerobot-train", r"--num_workers=\d+", "--num_workers=0"),
    ("idbf-lr eval", r"--episodes \d+", "--episodes 1 --steps 10"),
]


def _command(line: str) -> str:
    """The program and subcommand of a logical shell line, leading ``NAME=value`` assignments dropped."""
    words = [w for w in line.split() if not re.match(r"^[A-Za-z_]\w*=", w)]
    return " ".join(words[:2])


def shrink(block: str) -> tuple[str, set[tuple[str, str]]]:
    """``block`` with every command at tiny scale (``TINY``), and the (command, pattern) pairs it applied."""
    lines, applied = [], set()
    for line in block.replace("\\\n", " ").splitlines():
        for command, pattern, tiny in TINY:
            if _command(line).startswith(command) and re.search(pattern, line):
                line, applied = re.sub(pattern, tiny, line), applied | {(command, pattern)}
        lines.append(line)
    return "\n".join(lines), applied


def test_shrink_rescales_each_command_and_leaves_the_rest():
    text, applied = shrink(
        "OMP_NUM_THREADS=1 idbf-lr collect --env nav --episodes 300 \\\n  --root d\n"
        "idbf-lr eval --env nav --episodes 50 --seed 0\nidbf-lr wrap --episodes 7\n"
    )
    assert text.splitlines() == [
        "OMP_NUM_THREADS=1 idbf-lr collect --env nav --episodes 2    --root d",
        "idbf-lr eval --env nav --episodes 1 --steps 10 --seed 0",
        "idbf-lr wrap --episodes 7",
    ]
    assert applied == {("idbf-lr collect", r"--episodes \d+"), ("idbf-lr eval", r"--episodes \d+")}


@pytest.mark.slow
def test_the_tutorial_runs_at_tiny_scale(tmp_path, monkeypatch):
    blocks = [b for b in code_blocks(PAGE) if b.marker == ("tested", TARGET)]
    assert len(blocks) == 7  # collect, train ACT, train Diffusion, wrap, step in Python, evaluate, record
    (tmp_path / "policies").symlink_to(REPO / "policies")
    env = {
        **os.environ,
        "OMP_NUM_THREADS": "1",
        "HF_HUB_OFFLINE": "1",
        "HF_LEROBOT_HOME": str(tmp_path / "lerobot_home"),
    }
    applied, namespace = set(), {}
    for block in blocks:
        if block.lang == "python":
            monkeypatch.chdir(tmp_path)
            for name in ("HF_HUB_OFFLINE", "HF_LEROBOT_HOME"):
                monkeypatch.setenv(name, env[name])
            exec(compile(block.text, block.where, "exec"), namespace)
            continue
        script, used = shrink(block.text)
        applied |= used
        script = 'rerun() { test -f "$1" || { echo "no recording $1" >&2; exit 1; }; }\n' + script
        done = subprocess.run(
            ["bash", "-e", "-c", script], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300
        )
        assert done.returncode == 0, f"{block.where} failed:\n{done.stdout[-1500:]}\n{done.stderr[-3000:]}"
    assert applied == {(command, pattern) for command, pattern, _ in TINY}  # every command ran tiny

    info = json.loads((tmp_path / "data" / "idbf_nav_goal_reaching" / "meta" / "info.json").read_text())
    assert info["total_episodes"] == 2 and "observation.environment_state" in info["features"]
    act = tmp_path / "outputs" / "train" / "act_nav_goal" / "checkpoints" / "last" / "pretrained_model"
    config = json.loads((act / "config.json").read_text())
    assert config["type"] == "act" and "observation.environment_state" in config["input_features"]
    for policy in ("act", "diffusion"):
        wrapped = json.loads(
            (tmp_path / "outputs" / f"{policy}_nav_goal_filtered" / "config.json").read_text()
        )
        assert wrapped["type"] == "safety_filtered"
    # The Python block stepped both trained, wrapped policies and asked each for a chunk: Diffusion's last.
    safe, chunk = namespace["safe"], namespace["chunk"]
    assert safe.base_policy.name == "diffusion" and tuple(chunk.shape) == (1, 8, 2)
    assert safe.episode_statistics["chunks"] == 1 and safe.action_filter.latent.steps.tolist() == [21]
    assert bool(torch.isfinite(safe.last_chunk_diagnostics.barrier).all()) and chunk.abs().max() <= 1.0
    evals = tmp_path / "outputs" / "eval" / "act_nav_goal"
    for run in ("in_distribution", "actuator_bias", "goal_shift", "observation_noise", "recording"):
        table = (evals / run / "table_nav.md").read_text()
        assert table.startswith("| nav | base | iDBF |") and "goals reached" in table
        results = json.loads((evals / run / "results_nav.json").read_text())
        assert len(results["results"]["base"]["collision_rate"]) == 1
    assert (evals / "recording" / "eval_nav.rrd").is_file()
