"""Does the driving filter keep driving? Collisions, distance driven and time parked of Table 1's episodes.

Runs the iDBF-QP of a driving checkpoint on Table 1's episodes (seed 0, 20 episodes of 50 s) with the
out-of-distribution fallback on and off, and prints per setting: the collision rate, the distance driven
(along the centre-line), parked episodes, the reference kept on straight stretches, the fraction of the time below 0.5 m/s, and the filter's status counts.
docs/journal quotes it:

    python scripts/experiments/driving_progress.py --idbf policies/driving/idbf
"""

import argparse

import numpy as np
import torch

from idbf_lr import EvaluationConfig, FilterStatus
from idbf_lr.envs.spec import get_env_spec
from idbf_lr.eval.driving_progress import driving_progress
from idbf_lr.eval.evaluate import build_methods, env_filter_config, reference_policy
from idbf_lr.eval.rollout import run_rollouts

parser = argparse.ArgumentParser()
parser.add_argument("--idbf", default="policies/driving/idbf")
parser.add_argument("--episodes", type=int, default=20)
parser.add_argument("--seed", type=int, default=0)
parser.add_argument("--b0", type=float, help="run-time margin (default: the checkpoint's)")
parser.add_argument("--alpha", type=float, help="run-time gamma slope (default: the checkpoint's)")
parser.add_argument("--fallback", choices=["both", "on", "off"], default="both")
parser.add_argument(
    "--memory-frames", type=int, help="frames the latent remembers (default: the checkpoint's)"
)
parser.add_argument("--settle-steps", type=int, help="steps without the B fallback after a reset")
parser.add_argument("--barrier-floor", type=float, default=0.0, help="B below it: the fallback (when on)")
args = parser.parse_args()
dt = get_env_spec("driving").dt

for ood in {"both": (True, False), "on": (True,), "off": (False,)}[args.fallback]:
    config = EvaluationConfig(
        env="driving",
        idbf_path=args.idbf,
        methods=("idbf",),
        num_episodes=args.episodes,
        seed=args.seed,
        filter=env_filter_config(
            "driving",
            ood=ood,
            b0=args.b0,
            alpha=args.alpha,
            memory_frames=args.memory_frames,
            settle_steps=args.settle_steps,
            barrier_floor=args.barrier_floor,
        ),
    )
    torch.manual_seed(args.seed)
    policy = build_methods(config)["iDBF"]
    log = run_rollouts(
        "driving",
        policy,
        reference_policy("driving"),
        args.episodes,
        args.seed,
        batch_size=args.episodes,
        progress=False,
    )
    speed = log.states[..., 3]
    figures = driving_progress(log.states, log.actions, log.reference, dt)
    driven = figures.distance_m
    counts = np.bincount(log.status.ravel(), minlength=len(FilterStatus))
    statuses = {FilterStatus(i).name: int(n) for i, n in enumerate(counts) if n}
    intervention = log.intervention
    print(
        f"b0 {args.b0}, alpha {args.alpha}, memory {args.memory_frames}, "
        f"settle {args.settle_steps}, floor {args.barrier_floor}, fallback {'on ' if ood else 'off'}: "
        f"intervention {intervention.mean():.1f}, collisions {log.collision_rate.mean():.2f} %, distance driven "
        f"{driven.mean():.1f} m along the centre-line (min {driven.min():.1f}), time below 0.5 m/s "
        f"{(speed < 0.5).mean():.0%}, parked {int(figures.parked.sum())} of {len(driven)}, u_ref kept on "
        f"straights {100 * np.nanmean(figures.straight_unchanged):.1f} %, {statuses}"
    )
