"""Where a filtered car is when its barrier first falls below the out-of-distribution floor.

Per validation episode: the first ``BELOW_FLOOR`` step, B before it, and the car's offset from the
centre-line (m), heading error (rad) and speed (m/s) there (docs/journal/2026-research-log.md, "Predict, then correct"):

    python scripts/experiments/driving_first_fallback.py --idbf <idbf> --seed 1000 --episodes 10
"""

import argparse

import numpy as np

from idbf_lr import EvaluationConfig, FilterStatus
from idbf_lr.envs.ego_driving import CorridorGeometry
from idbf_lr.eval.driving_progress import corridor_coordinates
from idbf_lr.eval.evaluate import build_methods, env_filter_config, reference_policy
from idbf_lr.eval.rollout import run_rollouts

parser = argparse.ArgumentParser()
parser.add_argument("--idbf", required=True)
parser.add_argument("--seed", type=int, default=1000)
parser.add_argument("--episodes", type=int, default=10)
parser.add_argument("--steps", type=int, default=80)
parser.add_argument("--b0", type=float, default=0.0)
args = parser.parse_args()

config = EvaluationConfig(
    env="driving",
    idbf_path=args.idbf,
    methods=("idbf",),
    num_episodes=args.episodes,
    seed=args.seed,
    filter=env_filter_config("driving", b0=args.b0),
)
log = run_rollouts(
    "driving",
    build_methods(config)["iDBF"],
    reference_policy("driving"),
    args.episodes,
    args.seed,
    args.steps,
    batch_size=args.episodes,
    progress=False,
)
_, offset, heading_error = corridor_coordinates(log.states, CorridorGeometry())
for e in range(args.episodes):
    below = np.flatnonzero(log.status[e] == FilterStatus.BELOW_FLOOR)
    if not below.size:
        print(f"episode {e}: never below the floor in {args.steps} steps")
        continue
    k = int(below[0])
    print(
        f"episode {e}: first below floor at step {k}, B before {log.barrier[e, max(k - 1, 0)]:.3f}, "
        f"offset {offset[e, k]:.2f} m, heading error {heading_error[e, k]:.2f} rad, speed {log.states[e, k, 3]:.2f} m/s"
    )
