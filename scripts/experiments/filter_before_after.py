"""One filter step (p50) and its floor (the bare networks, p50) for one env fed three safe demonstrator episodes
frame by frame with a uniform random reference, and the batch-64 throughput against the floor's, for the
shipped nav and driving idbf policies: the same measurement for any version of the code, so two commits
can be compared back to back on one machine (it uses only API both sides have). The code measured is
whichever ``idbf_lr`` comes first on the path; the policies are this checkout's. docs/BENCHMARKS.md:

    git worktree add /tmp/before <commit>
    PYTHONPATH=/tmp/before python scripts/experiments/filter_before_after.py
    PYTHONPATH=. python scripts/experiments/filter_before_after.py
"""

import json
import pathlib
import time
import warnings

import numpy as np
import torch

import idbf_lr
from idbf_lr import load_policy
from idbf_lr.data.demonstrators import images_to_tensor, make_demonstrator, safe_observation_batch
from idbf_lr.envs.spec import get_env_spec
from idbf_lr.filters.bare_networks import floor_call
from idbf_lr.filters.barrier_filter import IDBFQPFilter

warnings.simplefilter("ignore")
torch.set_num_threads(1)
POLICIES = pathlib.Path(__file__).resolve().parents[2] / "policies"


def episodes(env: str, count: int = 3, steps: int = 100) -> list[dict[str, torch.Tensor]]:
    """``count`` safe demonstrator episodes as observation dicts of ``steps`` frames (seed 0)."""
    demo, rng, out = make_demonstrator(env), np.random.default_rng(0), []
    while len(out) < count:
        rollout = demo.rollout(rng, steps)
        if rollout.safe:
            images = np.stack([demo.env.render_state(rollout.scene(t)) for t in range(steps)])
            states = torch.from_numpy(rollout.states[:steps]).float()
            out.append({"observation.image": images_to_tensor(images), "observation.state": states})
    return out


def measure(env: str) -> dict[str, float]:
    model = load_policy(POLICIES / env / "idbf", "idbf", processors=False).policy
    spec = get_env_spec(env)
    low, high = list(spec.action_low), list(spec.action_high)
    proprio = bool(getattr(model, "uses_proprio", False))

    def state_of(batch: dict) -> torch.Tensor | None:
        return batch["observation.state"] if proprio else None

    stream = episodes(env)
    flt = IDBFQPFilter(model, low, high)
    first = {key: value[0:1] for key, value in stream[0].items()}
    floor = floor_call(model, first["observation.image"], state_of(first), 1, True)
    flt.filter(first, torch.zeros(1, 2))
    generator = torch.Generator().manual_seed(0)
    floor_s, step_s = [], []
    for t in range(300):
        episode, k = divmod(t, 100)
        if k == 0:
            flt.reset()
        batch = {key: value[k : k + 1] for key, value in stream[episode].items()}
        u_ref = torch.rand(1, 2, generator=generator) * 2 - 1
        tic = time.perf_counter()
        floor(batch["observation.image"], state_of(batch))
        floor_s.append(time.perf_counter() - tic)
        tic = time.perf_counter()
        flt.filter(batch, u_ref)
        step_s.append(time.perf_counter() - tic)

    pool = safe_observation_batch(env, 64, 0)
    batched = IDBFQPFilter(model, low, high)
    batched.filter(pool, torch.zeros(64, 2))
    floor_64 = floor_call(model, pool["observation.image"], state_of(pool), 1, True)
    floor_total = filter_total = 0.0
    for _ in range(3):  # alternating blocks of 10 calls
        tic = time.perf_counter()
        for _ in range(10):
            floor_64(pool["observation.image"], state_of(pool))
        floor_total += time.perf_counter() - tic
        tic = time.perf_counter()
        for _ in range(10):
            batched.filter(pool, torch.rand(64, 2, generator=generator) * 2 - 1)
        filter_total += time.perf_counter() - tic
    return {
        "step_ms_p50": 1e3 * float(np.median(step_s)),
        "floor_ms_p50": 1e3 * float(np.median(floor_s)),
        "ratio": float(np.median(step_s) / np.median(floor_s)),
        "batch64_throughput_ratio": floor_total / filter_total,
    }


print(json.dumps({"code": idbf_lr.__file__, **{env: measure(env) for env in ("nav", "driving")}}))
