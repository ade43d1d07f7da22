"""What the same small computation costs right after a batch's CNN and with warm caches, in four forms.

The computation is the QP's first exact steps for a batch (``B`` envs, ``m = 2``): the constraint offset from
``B`` and ``dB/dx f``, the clip of ``u_ref`` into the box, whether it meets the constraint, and the half-space
projection where it does not. Its forms: NumPy (as ``BarrierQP`` runs it), a loop over the envs in Python
floats, eager torch (float64) and a TorchScript function. Each is timed alone, ``--rounds`` times right after
a call of the bare networks (``idbf-lr bench filter``'s floor) and as many times back to back; medians. A form
that is cheaper cold than the others would be the one to move a filter step's work after its networks into.
Also timed: ``n`` repetitions of one NumPy addition, right after the networks, for ``n`` in 0, 5, 10, 20, 40
(what the first call costs against the next ones). docs/BENCHMARKS.md quotes:

    OMP_NUM_THREADS=1 python scripts/experiments/cold_cache_cost.py --env nav
"""

import argparse
import time

import numpy as np
import torch

from idbf_lr import load_policy
from idbf_lr.data.demonstrators import safe_observation_batch
from idbf_lr.filters.bare_networks import floor_call

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--env", default="nav")
parser.add_argument("--batch", type=int, default=64)
parser.add_argument("--rounds", type=int, default=40)
args = parser.parse_args()
torch.set_num_threads(1)
model = load_policy(f"policies/{args.env}/idbf", "idbf", processors=False).policy
observations = safe_observation_batch(args.env, args.batch, 0)
image = observations["observation.image"]
state = observations["observation.state"] if getattr(model, "uses_proprio", False) else None
floor = floor_call(model, image, state, 1, trace=True)
rng = np.random.default_rng(0)
# Columns: u_ref (2), B, dB/dx f, dB/dx g (2): the values a step reads after its networks.
values = np.concatenate([rng.uniform(-1.5, 1.5, (args.batch, 2)), rng.normal(size=(args.batch, 4))], axis=1)
values_t = torch.from_numpy(values)
ALPHA, B0 = 5.0, 0.1


def with_numpy() -> np.ndarray:
    r, barrier, lie_f, a = values[:, :2], values[:, 2], values[:, 3], values[:, 4:6]
    b = -(lie_f + ALPHA * (barrier - B0))
    u = np.minimum(np.maximum(r, -1.0), 1.0)
    admissible = (a * u).sum(axis=1) >= b
    lam = np.maximum((b - (a * r).sum(axis=1)) / (a * a).sum(axis=1), 0.0)
    half_space = r + lam[:, None] * a
    inside = ((half_space >= -1.0) & (half_space <= 1.0)).all(axis=1)
    return np.where(admissible[:, None], u, np.where(inside[:, None], half_space, u))


def with_floats() -> list[tuple[float, float]]:
    out = []
    for r0, r1, barrier, lie_f, a0, a1 in values.tolist():
        b = -(lie_f + ALPHA * (barrier - B0))
        u0, u1 = min(max(r0, -1.0), 1.0), min(max(r1, -1.0), 1.0)
        if a0 * u0 + a1 * u1 >= b:
            out.append((u0, u1))
            continue
        lam = max((b - (a0 * r0 + a1 * r1)) / (a0 * a0 + a1 * a1), 0.0)
        h0, h1 = r0 + lam * a0, r1 + lam * a1
        out.append((h0, h1) if -1.0 <= h0 <= 1.0 and -1.0 <= h1 <= 1.0 else (u0, u1))
    return out


def with_torch(v: torch.Tensor, alpha: float = ALPHA, b0: float = B0) -> torch.Tensor:
    r, barrier, lie_f, a = v[:, :2], v[:, 2], v[:, 3], v[:, 4:6]
    b = -(lie_f + alpha * (barrier - b0))
    u = torch.clamp(r, -1.0, 1.0)
    admissible = (a * u).sum(dim=1) >= b
    lam = torch.clamp_min((b - (a * r).sum(dim=1)) / (a * a).sum(dim=1), 0.0)
    half_space = r + lam[:, None] * a
    inside = ((half_space >= -1.0) & (half_space <= 1.0)).all(dim=1)
    return torch.where(admissible[:, None], u, torch.where(inside[:, None], half_space, u))


scripted = torch.jit.script(with_torch)
forms = {
    "numpy": with_numpy,
    "python_floats": with_floats,
    "torch_eager": lambda: with_torch(values_t),
    "torchscript": lambda: scripted(values_t),
}
reference = with_numpy()
for name, form in forms.items():  # the same answers in every form
    assert np.allclose(np.asarray(form(), dtype=np.float64), reference), name


def timed(call, cold: bool) -> float:
    seconds = []
    for _ in range(args.rounds):
        if cold:
            floor(image, state)
        tic = time.perf_counter()
        call()
        seconds.append(time.perf_counter() - tic)
    return float(np.median(seconds)) * 1e6


print(f"{args.env}, batch {args.batch}: median us, right after the networks / warm")
for name, form in forms.items():
    print(f"  {name:14s} {timed(form, True):8.1f} / {timed(form, False):6.1f}")
x = values[:, 0]
for n in (0, 5, 10, 20, 40):

    def additions(n: int = n) -> None:
        y = x
        for _ in range(n):
            y = y + 1.0

    print(f"  {n:2d} additions   {timed(additions, True):8.1f} / {timed(additions, False):6.1f}")
