"""B, filter status and the car's state step by step along driving episodes of a filter.

Prints every ``--every``-th step from ``--from`` to ``--to`` of each episode: B, the filter status, speed,
offset from the centre-line (m, + = left, towards the inner wall), heading error (rad), the applied action
and whether the car is in collision. ``--monitor`` lets pi_ref drive and only logs B (b0 = -1e6, no
fallback). docs/journal/2026-research-log.md, "A tracker with finite memory", quotes:

    python scripts/experiments/driving_barrier_trace.py --idbf policies/driving/idbf --memory-frames 0 --monitor \\
        --episodes 6 --to 120 --every 10
    python scripts/experiments/driving_barrier_trace.py --idbf policies/driving/idbf --b0 0.15 --seed 1018 \\
        --episodes 1 --from 100 --to 160 --every 4
"""

import argparse

import numpy as np

from idbf_lr import EvaluationConfig, FilterStatus
from idbf_lr.envs.ego_driving import CorridorGeometry
from idbf_lr.eval.driving_progress import corridor_coordinates
from idbf_lr.eval.evaluate import build_methods, env_filter_config, reference_policy
from idbf_lr.eval.rollout import run_rollouts

parser = argparse.ArgumentParser()
parser.add_argument("--idbf", default="policies/driving/idbf")
parser.add_argument("--seed", type=int, default=1000)
parser.add_argument("--episodes", type=int, default=1)
parser.add_argument("--from", dest="first", type=int, default=0)
parser.add_argument("--to", type=int, default=200)
parser.add_argument("--every", type=int, default=10)
parser.add_argument("--b0", type=float, help="run-time margin (default: the checkpoint's)")
parser.add_argument("--memory-frames", type=int, help="default: the checkpoint's")
parser.add_argument("--monitor", action="store_true", help="pi_ref drives; the filter only logs B")
args = parser.parse_args()

config = EvaluationConfig(
    env="driving",
    idbf_path=args.idbf,
    methods=("idbf",),
    num_episodes=args.episodes,
    seed=args.seed,
    filter=env_filter_config(
        "driving",
        b0=-1e6 if args.monitor else args.b0,
        ood=not args.monitor,
        memory_frames=args.memory_frames,
    ),
)
log = run_rollouts(
    "driving",
    build_methods(config)["iDBF"],
    reference_policy("driving"),
    args.episodes,
    args.seed,
    args.to,
    batch_size=args.episodes,
    progress=False,
)
_, offset, heading_error = corridor_coordinates(log.states, CorridorGeometry())
for e in range(args.episodes):
    print(f"episode {e} (seed {args.seed + e}): collision {log.collision_rate[e]:.1f} % of these steps")
    for k in range(args.first, args.to, args.every):
        print(
            f"  step {k}: B {log.barrier[e, k]:+.2f} {FilterStatus(log.status[e, k]).name}, speed "
            f"{log.states[e, k, 3]:.2f} m/s, offset {offset[e, k]:+.2f} m, heading error "
            f"{heading_error[e, k]:+.2f} rad, u {np.round(log.actions[e, k], 2)}, "
            f"{'in collision' if log.collision[e, k] else 'clear'}"
        )
