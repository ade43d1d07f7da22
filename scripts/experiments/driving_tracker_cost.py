"""What the finite-memory latent costs per filtered step, and where the time of a driving encoder step goes.

Times, on one torch thread, 100 single-env steps of the iDBF filter with the unbounded recursion
(``memory_frames=0``), with a ``LatentTracker`` with ``memory_frames`` of 40 frames whose four copies share one CNN pass
(``encode_histories``), and with four separate encoder calls; then one encoder step split into the CNN and
the recursion (one RK4 step of the latent ODE for a dynamics-prior model), alone and for four histories
batched (docs/BENCHMARKS.md, "The shipped driving filter"):

    python scripts/experiments/driving_tracker_cost.py --idbf policies/driving/idbf --repeats 2
"""

import argparse
import time

import numpy as np
import torch

from idbf_lr.data.demonstrators import safe_observation_batch
from idbf_lr.filters.barrier_filter import IDBFQPFilter
from idbf_lr.filters.latent import LatentTracker
from idbf_lr.policies.loading import load_policy

parser = argparse.ArgumentParser()
parser.add_argument("--idbf", default="policies/driving/idbf")
parser.add_argument("--steps", type=int, default=100)
parser.add_argument("--repeats", type=int, default=2)
args = parser.parse_args()
torch.set_num_threads(1)

policy = load_policy(args.idbf, "idbf", processors=False).policy
observations = safe_observation_batch("driving", 16, 0)


class OneCallPerCopy:
    """The policy without ``encode_histories``: a ``LatentTracker`` with ``memory_frames`` then calls ``encode`` per copy."""

    latent_dim, action_dim, uses_proprio, config = policy.latent_dim, policy.action_dim, True, policy.config

    def encode(self, *args, **kwargs):
        return policy.encode(*args, **kwargs)


def step_ms(flt: IDBFQPFilter) -> float:
    """p50 (ms) of single-env filtered steps over the observation pool (the first 5 steps left out)."""
    times = []
    for t in range(args.steps):
        k = t % 16
        batch = {key: value[k : k + 1] for key, value in observations.items()}
        tic = time.perf_counter()
        flt.filter(batch, torch.zeros(1, 2))
        times.append(time.perf_counter() - tic)
    return 1000 * float(np.median(times[5:]))


for repeat in range(args.repeats):
    unbounded = IDBFQPFilter(policy, [-1, -1], [1, 1], memory_frames=0)
    batched = IDBFQPFilter(policy, [-1, -1], [1, 1], memory_frames=40)
    per_copy = IDBFQPFilter(policy, [-1, -1], [1, 1], memory_frames=40)
    per_copy.latent = LatentTracker(OneCallPerCopy(), 40)
    print(
        f"run {repeat}: filtered step p50: unbounded {step_ms(unbounded):.2f} ms, memory 40 batched "
        f"{step_ms(batched):.2f} ms, memory 40 one encoder call per copy {step_ms(per_copy):.2f} ms"
    )

model = policy.model
image, state = observations["observation.image"][:1], observations["observation.state"][:1]
x, u = torch.zeros(1, policy.latent_dim), torch.zeros(1, policy.action_dim)
with torch.no_grad():
    features = model.image_features(image)
    parts = {
        "CNN": lambda: model.image_features(image),
        "recursion": lambda: model.encode_from_features(features, x, u, model.proprio(state, 1)),
        "encode_histories (CNN once, 4 recursions batched)": lambda: model.encode_histories(
            image, x.expand(4, 1, -1), u.expand(4, 1, -1), state
        ),
    }
    for name, part in parts.items():
        part()
        tic = time.perf_counter()
        for _ in range(50):
            part()
        print(f"{name}: {1000 * (time.perf_counter() - tic) / 50:.2f} ms")
