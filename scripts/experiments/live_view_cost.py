"""What the filter's live view (``SafetyFilteredPolicy``'s ``config.rerun``) costs a batch-1 step.

Times ``select_action`` of a shipped filtered policy (one thread) in three settings, interleaved call by
call (each first in turn) on the same observations, so read the figures as ratios to the first:

1. ``rerun.mode="off"``: the step never looks for a recording;
2. ``"auto"`` with no active recording (``lerobot-eval``, a user's loop): the default;
3. ``"auto"`` logging into an active recording whose data go to memory (``lerobot-record
   --display_data=true``): B, b0, u_ref and u per dimension, intervention, status.

docs/journal/2026-12-17-robot-loop.md quotes:

    python scripts/experiments/live_view_cost.py --env nav
"""

import argparse
import dataclasses
import time
from pathlib import Path

import numpy as np
import torch

from idbf_lr.envs.spec import images_to_tensor, make_sim_env
from idbf_lr.filters.modeling_safety_filtered import SafetyFilteredPolicy

parser = argparse.ArgumentParser()
parser.add_argument("--env", default="nav", choices=["nav", "driving"])
parser.add_argument("--calls", type=int, default=2000)
args = parser.parse_args()
torch.set_num_threads(1)

path = Path("policies") / args.env / "filtered_reference"
policies = {}
for mode in ("off", "auto", "auto_recording"):
    policy = SafetyFilteredPolicy.from_pretrained(path)
    config = dataclasses.replace(policy.config.rerun, mode="off" if mode == "off" else "auto")
    policy = SafetyFilteredPolicy.from_pretrained(
        path, config=dataclasses.replace(policy.config, rerun=config, log_statistics=False)
    )
    policy.reset()
    policies[mode] = policy

env = make_sim_env(args.env)
observation, _ = env.reset(seed=0)
batches = []
for _ in range(200):  # a rollout of the unfiltered reference's observations, replayed to every policy
    batch = {
        "observation.image": images_to_tensor(observation["pixels"])[None],
        "observation.state": torch.from_numpy(observation["agent_pos"])[None],
    }
    if "environment_state" in observation:
        batch["observation.environment_state"] = torch.from_numpy(observation["environment_state"])[None]
    batches.append(batch)
    observation, *_ = env.step(policies["off"].reference_action(batch)[0].numpy())

import rerun as rr  # noqa: E402  (after the first two are built: "auto" must find no recording there)

recording = rr.RecordingStream("live_view_cost")
memory = recording.memory_recording()
times = {mode: [] for mode in policies}
for call in range(args.calls + 50):
    batch = batches[call % len(batches)]
    modes = list(policies)
    for mode in modes[call % 3 :] + modes[: call % 3]:  # each setting first in turn
        policy = policies[mode]
        if call % len(batches) == 0:
            policy.reset()
        if mode == "auto_recording":
            with recording:
                start = time.perf_counter()
                policy.select_action(batch)
                elapsed = time.perf_counter() - start
        else:
            start = time.perf_counter()
            policy.select_action(batch)
            elapsed = time.perf_counter() - start
        if call >= 50:  # the first calls trace the networks
            times[mode].append(elapsed)
    if call % 500 == 0:
        memory.drain_as_bytes()

base = np.median(times["off"])
for mode, values in times.items():
    p50 = np.median(values)
    print(f"{args.env} {mode:15s} p50 {1e6 * p50:8.1f} us   ratio to off {p50 / base:.3f}")
del policies, memory, recording  # before the interpreter's shutdown tears Rerun down
