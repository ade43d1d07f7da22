"""The driving filter with its camera dead (black frames) for a while: does the car stop, and drive on after?

Runs the iDBF-QP of a driving checkpoint on validation episodes with every image zeroed for steps
``[start, start + length)`` and prints collisions, the distance driven along the centre-line, parked
episodes and the filter's status counts (docs/journal/2026-research-log.md, "A tracker with finite memory"):

    python scripts/experiments/driving_dead_camera.py --idbf policies/driving/idbf --start 200 --length 20
"""

import argparse

import numpy as np

from idbf_lr import EvaluationConfig, FilterStatus
from idbf_lr.envs.spec import get_env_spec
from idbf_lr.eval.driving_progress import driving_progress
from idbf_lr.eval.evaluate import build_methods, env_filter_config, reference_policy
from idbf_lr.eval.rollout import run_rollouts

parser = argparse.ArgumentParser()
parser.add_argument("--idbf", default="policies/driving/idbf")
parser.add_argument("--seed", type=int, default=1000)
parser.add_argument("--episodes", type=int, default=10)
parser.add_argument("--start", type=int, default=200, help="first dead step")
parser.add_argument("--length", type=int, default=20, help="dead steps (0.05 s each)")
parser.add_argument("--settle-steps", type=int, help="override the checkpoint's")
args = parser.parse_args()


class DeadCamera:
    """The filtered policy, fed black images for the dead steps."""

    def __init__(self, policy) -> None:
        self.policy, self.step = policy, 0

    def reset(self) -> None:
        self.step = 0
        self.policy.reset()

    def select_action(self, batch):
        if args.start <= self.step < args.start + args.length:
            batch = {**batch, "observation.image": batch["observation.image"] * 0.0}
        self.step += 1
        return self.policy.select_action(batch)

    @property
    def last_diagnostics(self):
        return self.policy.last_diagnostics


config = EvaluationConfig(
    env="driving",
    idbf_path=args.idbf,
    methods=("idbf",),
    num_episodes=args.episodes,
    seed=args.seed,
    filter=env_filter_config("driving", settle_steps=args.settle_steps),
)
policy = DeadCamera(build_methods(config)["iDBF"])
log = run_rollouts(
    "driving",
    policy,
    reference_policy("driving"),
    args.episodes,
    args.seed,
    batch_size=args.episodes,
    progress=False,
)
figures = driving_progress(log.states, log.actions, log.reference, get_env_spec("driving").dt)
counts = np.bincount(log.status.ravel(), minlength=len(FilterStatus))
print(
    f"camera dead on steps {args.start}-{args.start + args.length - 1}: collisions "
    f"{log.collision_rate.mean():.2f} %, driven {figures.distance_m.mean():.1f} m (min "
    f"{figures.distance_m.min():.1f}), parked {int(figures.parked.sum())} of {args.episodes}, statuses "
    f"{ {FilterStatus(i).name: int(c) for i, c in enumerate(counts) if c} }"
)
