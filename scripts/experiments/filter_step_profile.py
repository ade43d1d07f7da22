"""Where a batch-1 filter step's time goes, and what each way of running its networks costs (one thread).

1. The one-off tracing per input shape.
2. The network half of `IDBFQPFilter.filter` (encode with the filter's latent copies, B and dB/dx, f and
   g): eagerly, as the frozen TorchScript graph `TracedFilterStep` builds, (with `--export`) as
   `torch.export`'s module and (with `--compile`) under `torch.compile`; beside the bare-network floor of `idbf-lr bench filter`
   (one recursion, and the memory's K copies).
3. The pieces of a one-env step around the graph (the one-env path, ``IDBFQPFilter._filter_one_env``),
   each timed alone on the inputs of a real step: the image check, the tracker's inputs, the weight-version
   check, the conversion to floats, the QP, the action tensor and the commit, the diagnostics; then the
   whole step, so "the rest" is what none of them accounts for (Python between them). Timed alone, each
   piece runs with warm caches, which a real step does not give it.
4. B + dB/dx by autograd vs in closed form, and the K-head `EnsembleLinear` layer against the two
   formulations it replaced (broadcasting matmul, einsum) at batch 1, 64, 1024 and 5800.

Every figure is a p50 of 1000 calls, the variants of a section interleaved call by call, so read them as
ratios. docs/BENCHMARKS.md quotes:

    python scripts/experiments/filter_step_profile.py --env nav [--compile] [--export]
    python scripts/experiments/filter_step_profile.py --env driving
"""

import argparse
import time
import warnings

import numpy as np
import torch

from idbf_lr import load_policy
from idbf_lr.data.demonstrators import safe_observation_batch
from idbf_lr.filters.bare_networks import floor_call
from idbf_lr.filters.barrier_filter import IDBFQPFilter, StepGraph, TracedFilterStep
from idbf_lr.filters.conversions import as_float64_numpy, tensor_of_floats
from idbf_lr.filters.outcome import (
    OneEnvDiagnostics,
)

parser = argparse.ArgumentParser()
parser.add_argument("--env", default="nav")
parser.add_argument("--policy", help="idbf checkpoint (default: policies/<env>/idbf)")
parser.add_argument("--calls", type=int, default=1000)
parser.add_argument("--compile", action="store_true", help="also time torch.compile (needs a C++ compiler)")
parser.add_argument("--export", action="store_true", help="also time torch.export's module")
args = parser.parse_args()
torch.set_num_threads(1)
warnings.simplefilter("ignore")


def interleaved_p50_ms(runs: dict, n: int = args.calls) -> dict[str, float]:
    """p50 (ms) of each ``runs[name](i)``, calling them in turn for i = 0 .. n-1."""
    times = {name: [] for name in runs}
    for i in range(n):
        for name, fn in runs.items():
            tic = time.perf_counter()
            fn(i)
            times[name].append(time.perf_counter() - tic)
    return {name: 1e3 * float(np.percentile(t, 50)) for name, t in times.items()}


def show(title: str, p50: dict[str, float], unit: str = "ms") -> None:
    print(title)
    for name, value in p50.items():
        print(f"  {name:44s} {value * (1e3 if unit == 'us' else 1):9.3f} {unit}")


model = load_policy(args.policy or f"policies/{args.env}/idbf", "idbf", processors=False).policy
observations = safe_observation_batch(args.env, 64)
pool, states = observations["observation.image"], observations["observation.state"]
proprio = bool(getattr(model, "uses_proprio", False))
flt = IDBFQPFilter(model)
copies, d, m = flt.latent.copies, model.latent_dim, model.action_dim
print(
    f"{args.env}: latent {d}, {copies} latent copies, state input {proprio}, traced {flt.traced_step is not None}"
)


def state_at(i: int) -> torch.Tensor | None:
    return states[i % 64][None] if proprio else None


x_prevs, u_prevs = torch.zeros(copies, 1, d), torch.zeros(copies, 1, m)
oldest = torch.zeros(1, dtype=torch.long)
graph_inputs = (pool[:1], x_prevs, u_prevs, oldest) + ((states[:1],) if proprio else ())
eager = StepGraph(model).eval()
traced = TracedFilterStep(model)
for size in (1, 8):  # 1. the one-off cost of tracing a new input shape
    tic = time.perf_counter()
    extra = (states[:size],) if proprio else ()
    traced.packed_histories(
        pool[:size],
        torch.zeros(copies, size, d),
        torch.zeros(copies, size, m),
        torch.zeros(size, dtype=torch.long),
        *extra,
    )
    print(f"first traced call at batch {size}: {time.perf_counter() - tic:.3f} s")

# 2. The network half.
with torch.no_grad():
    floor_1 = floor_call(model, pool[:1], states[:1] if proprio else None, 1, trace=True)
    runs = {
        "floor: bare networks, one recursion (traced)": lambda i: floor_1(pool[i % 64][None], state_at(i)),
        "eager StepGraph": lambda i: eager(pool[i % 64][None], x_prevs, u_prevs, oldest, state_at(i)),
        "traced StepGraph (TorchScript, frozen)": lambda i: traced.packed_histories(
            pool[i % 64][None], x_prevs, u_prevs, oldest, state_at(i)
        ),
    }
    if copies > 1:
        floor_k = floor_call(model, pool[:1], states[:1] if proprio else None, copies, trace=True)
        runs[f"memory floor: bare networks, {copies} copies (traced)"] = lambda i: floor_k(
            pool[i % 64][None], state_at(i)
        )
    if args.export:
        exported = torch.export.export(eager, graph_inputs).module()
        runs["torch.export module"] = lambda i: exported(
            pool[i % 64][None], x_prevs, u_prevs, oldest, state_at(i)
        )
    if args.compile:
        compiled = torch.compile(eager, dynamic=False)
        tic = time.perf_counter()
        compiled(*graph_inputs)
        print(f"torch.compile warm-up {time.perf_counter() - tic:.1f} s")
        runs["torch.compile"] = lambda i: compiled(pool[i % 64][None], x_prevs, u_prevs, oldest, state_at(i))
    for fn in runs.values():
        fn(0)
    show("2. network half, batch 1, p50", interleaved_p50_ms(runs))

# 3. The pieces of a step around the graph, on the inputs of a real step.
generator = torch.Generator().manual_seed(0)
batches = [{"observation.image": pool[i][None], "observation.state": states[i][None]} for i in range(64)]
u_refs = [torch.rand(1, m, generator=generator) * 2 - 1 for _ in range(64)]
flt.filter(batches[0], u_refs[0])
image, xs, us, old = flt.latent.histories(pool[:1])
latents, x_step, packed = flt.traced_step.packed_histories(image, xs, us, old, state_at(0))
values = as_float64_numpy(packed)
barrier, lie_f, lie_g = values[:, d], values[:, d + 1], values[:, d + 2 : d + 2 + m]
u_ref_np = as_float64_numpy(u_refs[0])
a, b = lie_g, -(lie_f + flt.class_k(barrier))
projection = flt.qp.solve(u_ref_np, a, b, checked=True)
row, a_row, b_row = u_ref_np[0].tolist(), a[0].tolist(), float(b[0])
u_row = projection.u[0].tolist()
pieces = {
    "whole filter step": lambda i: flt.filter(batches[i % 64], u_refs[i % 64]),
    "its traced graph alone": lambda i: flt.traced_step.packed_histories(
        pool[i % 64][None], xs, us, old, state_at(i)
    ),
    "checked_image": lambda i: flt.checked_image(batches[i % 64]),
    "observed_state + histories": lambda i: (
        flt.latent.observed_state(batches[i % 64]),
        flt.latent.histories(image),
    ),
    "weight-version check": lambda i: flt.traced_step.weights_changed(),
    "packed + u_ref to floats": lambda i: (packed.tolist(), u_refs[i % 64].tolist()),
    "BarrierQP.solve_one": lambda i: flt.qp.solve_one(row, a_row, b_row),
    "u to a tensor + LatentTracker.commit_floats": lambda i: (
        tensor_of_floats([u_row], torch.float32, torch.device("cpu")),
        flt.latent.commit_floats(latents, x_step, [u_row]),
    ),
    "OneEnvDiagnostics": lambda i: OneEnvDiagnostics(row, u_row, 0.0, 0, 0.0, 0.0, b_row, 0.0, 0.0, 0.0, 0),
}
p50 = interleaved_p50_ms(pieces)
p50["the rest (whole step - graph - the pieces)"] = p50["whole filter step"] - sum(
    v for k, v in p50.items() if k != "whole filter step"
)
show("3. one filter step and its pieces, batch 1, p50", p50, unit="us")

# 4. B + dB/dx, and the ensemble layer.
x = torch.randn(1, d)


def autograd_gradient(_):
    with torch.enable_grad():
        z = x.clone().requires_grad_(True)
        value = model.barrier(z)
        torch.autograd.grad(value.sum(), z)


show(
    "4. B + dB/dx, batch 1, p50",
    interleaved_p50_ms(
        {"autograd": autograd_gradient, "closed form": lambda _: model.barrier_with_gradient(x)}
    ),
)
# The largest of the dynamics network's ensemble layers (hidden x hidden).
ensemble_layers = [m for m in model.model.dynamics_net.f if hasattr(m, "weight")]
layer = max(ensemble_layers, key=lambda m: m.weight[0].numel())
weight, bias = layer.weight.detach(), layer.bias.detach()
heads = weight.shape[0]
with torch.no_grad():
    for n in (1, 64, 1024, 5800):
        inputs = torch.randn(n, heads, weight.shape[1])
        variants = {
            "baddbmm (now)": lambda _, v=inputs: layer(v),
            "broadcasting matmul": lambda _, v=inputs: (
                torch.matmul(v.unsqueeze(-2), weight).squeeze(-2) + bias
            ),
            "einsum": lambda _, v=inputs: torch.einsum("...ki,kio->...ko", v, weight) + bias,
        }
        reps = max(5, min(1000, 20000 // n))
        line = ", ".join(f"{k} {1e3 * v:.1f} us" for k, v in interleaved_p50_ms(variants, reps).items())
        print(f"EnsembleLinear {tuple(weight.shape)}, batch {n}: {line}")
