"""Where a batch-64 filter step's time goes beyond its networks (one thread), in alternating blocks of 10 calls:

- ``floor``: the bare networks (``idbf-lr bench filter``'s floor);
- ``graph``: the filter's own traced graph alone (``TracedFilterStep.packed_histories``: the networks, the image
  bounds, the packed float64 values);
- ``graph_minimal``: the graph, then the least a step must do after it (the values and the reference as float64
  NumPy, the action back as a tensor);
- ``filter``: ``IDBFQPFilter.filter``, the whole step;
- ``qp_warm``: the QP alone on the problems of the filter's steps, back to back (what the same NumPy calls cost
  when the CNN has not just run);
- ``qp_after_floor``: the same QP calls, each timed alone right after a call of the floor (what they cost with
  the caches as the CNN leaves them, as in a filter step).

Each figure is the median block's time per call and the floor's over it; docs/BENCHMARKS.md quotes:

    OMP_NUM_THREADS=1 python scripts/experiments/filter_batch_profile.py --env nav
"""

import argparse
import time

import numpy as np
import torch

from idbf_lr import load_policy
from idbf_lr.data.demonstrators import safe_observation_batch
from idbf_lr.envs.spec import get_env_spec
from idbf_lr.filters.bare_networks import floor_call
from idbf_lr.filters.barrier_filter import IDBFQPFilter

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--env", default="nav")
parser.add_argument("--batch", type=int, default=64)
parser.add_argument("--rounds", type=int, default=30)
args = parser.parse_args()
torch.set_num_threads(1)
model = load_policy(f"policies/{args.env}/idbf", "idbf", processors=False).policy
spec = get_env_spec(args.env)
observations = safe_observation_batch(args.env, 64, 0)
generator = torch.Generator().manual_seed(0)
index = torch.randint(64, (args.batch,), generator=generator)
batch = {key: value[index] for key, value in observations.items()}
image = batch["observation.image"]
state = batch["observation.state"] if getattr(model, "uses_proprio", False) else None
action_filter = IDBFQPFilter(model, list(spec.action_low), list(spec.action_high))
m = model.action_dim
action_filter.filter(batch, torch.zeros(args.batch, m))
floor = floor_call(model, image, state, action_filter.latent.copies, trace=True)
graph_inputs = (*action_filter.latent.histories(image), state)
graph = action_filter.traced_step
references = [torch.rand(args.batch, m, generator=generator) * 2 - 1 for _ in range(10 * args.rounds)]
problems = []  # the QP's inputs at 50 filter steps, recorded as the filter hands them over
solve = action_filter.qp.solve
action_filter.qp.solve = lambda r, a, b, **kw: (
    problems.append((r.copy(), a.copy(), b.copy())) or solve(r, a, b, **kw)
)
for u_ref in references[:50]:
    action_filter.filter(batch, u_ref)
action_filter.qp.solve = solve


def graph_minimal(u_ref: torch.Tensor) -> torch.Tensor:
    _, _, packed = graph.packed_histories(*graph_inputs)
    packed.numpy()
    u = np.clip(u_ref.numpy().astype(np.float64), action_filter.qp.low, action_filter.qp.high)
    return torch.from_numpy(u).float()


calls = {
    "floor": lambda u: floor(image, state),
    "graph": lambda u: graph.packed_histories(*graph_inputs),
    "graph_minimal": graph_minimal,
    "filter": lambda u: action_filter.filter(batch, u),
}
blocks: dict[str, list[float]] = {name: [] for name in [*calls, "qp_warm", "qp_after_floor"]}
for round_index in range(args.rounds):
    block = references[10 * round_index : 10 * (round_index + 1)]
    for name, call in calls.items():
        tic = time.perf_counter()
        for u_ref in block:
            call(u_ref)
        blocks[name].append((time.perf_counter() - tic) / len(block))
    tic = time.perf_counter()
    for r, a, b in problems[:10]:
        action_filter.qp.solve(r, a, b, checked=True)
    blocks["qp_warm"].append((time.perf_counter() - tic) / 10)
    seconds = 0.0
    for r, a, b in problems[:10]:
        floor(image, state)
        tic = time.perf_counter()
        action_filter.qp.solve(r, a, b, checked=True)
        seconds += time.perf_counter() - tic
    blocks["qp_after_floor"].append(seconds / 10)
floor_blocks = np.asarray(blocks["floor"])
for name, seconds in blocks.items():
    ratio = (
        "" if name.startswith("qp_") else f"  floor / it {np.median(floor_blocks / np.asarray(seconds)):.3f}"
    )
    print(f"{name:14s} {np.median(seconds) * 1e3:7.3f} ms{ratio}")
