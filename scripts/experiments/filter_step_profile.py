"""Where a batch-1 filter step's network time goes, and what each way of running it costs (one thread).

Times the one-off tracing per input shape, then the network half of `IDBFQPFilter.filter` (encode, B and dB/dx, f and g) eagerly, as the frozen
TorchScript graph `TracedFilterStep` builds, as `torch.export`'s module and (with `--compile`) under
`torch.compile`; then B + dB/dx by autograd vs in closed form, and the K-head `EnsembleLinear` layer
against the two formulations it replaced (broadcasting matmul, einsum) at batch 1, 64, 1024 and 5800.
docs/BENCHMARKS.md quotes:

    python scripts/experiments/filter_step_profile.py --policy policies/nav/idbf [--compile]
"""

import argparse
import time
import warnings

import numpy as np
import torch

from idbf_lr import StepGraph, TracedFilterStep, load_policy, safe_observations

parser = argparse.ArgumentParser()
parser.add_argument("--policy", default="policies/nav/idbf")
parser.add_argument("--env", default="nav")
parser.add_argument("--compile", action="store_true", help="also time torch.compile (needs a C++ compiler)")
args = parser.parse_args()
torch.set_num_threads(1)
warnings.simplefilter("ignore")


def p50_ms(fn, n: int = 1000) -> float:
    times = []
    for i in range(n):
        tic = time.perf_counter()
        fn(i)
        times.append(time.perf_counter() - tic)
    return 1e3 * float(np.percentile(times, 50))


model = load_policy(args.policy, "idbf", processors=False).policy
pool = safe_observations(args.env, 64)
x_prev, u_prev = torch.zeros(1, model.latent_dim), torch.zeros(1, 2)
eager = StepGraph(model).eval()
traced = TracedFilterStep(model)
for size in (1, 8):  # the one-off cost of tracing a new input shape
    tic = time.perf_counter()
    traced(pool[:size], torch.zeros(size, model.latent_dim), torch.zeros(size, 2))
    print(f"first traced call at batch {size}: {time.perf_counter() - tic:.3f} s")
with torch.no_grad():
    exported = torch.export.export(eager, (pool[:1], x_prev, u_prev)).module()
    runs = {
        "eager": lambda i: eager(pool[i % 64][None], x_prev, u_prev),
        "traced (TorchScript, frozen)": lambda i: traced(pool[i % 64][None], x_prev, u_prev),
        "torch.export module": lambda i: exported(pool[i % 64][None], x_prev, u_prev),
    }
    if args.compile:
        compiled = torch.compile(eager, dynamic=False)
        tic = time.perf_counter()
        compiled(pool[:1], x_prev, u_prev)
        print(f"torch.compile warm-up {time.perf_counter() - tic:.1f} s")
        runs["torch.compile"] = lambda i: compiled(pool[i % 64][None], x_prev, u_prev)
    for name, fn in runs.items():
        fn(0)
        print(f"network half, {name}: p50 {p50_ms(fn):.3f} ms")

x = torch.randn(1, model.latent_dim)


def autograd_gradient(_):
    with torch.enable_grad():
        z = x.clone().requires_grad_(True)
        value = model.barrier(z)
        torch.autograd.grad(value.sum(), z)


print(f"B + dB/dx, autograd: p50 {p50_ms(autograd_gradient):.3f} ms")
print(f"B + dB/dx, closed form: p50 {p50_ms(lambda _: model.barrier_with_gradient(x)):.3f} ms")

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
        line = ", ".join(f"{k} {1e3 * p50_ms(fn, reps):.1f} us" for k, fn in variants.items())
        print(f"EnsembleLinear {tuple(weight.shape)}, batch {n}: {line}")
