"""Re-record the outputs in ``shipped_outputs.npz`` for the policies shipped now (inputs are kept).

Run only when a shipped policy changes on purpose, for that env, and say so in the commit:

    python -m tests.golden.record nav

It computes exactly what ``tests/test_golden_outputs.py`` compares: the iDBF filter (traced and eager,
no out-of-distribution fallback; and with its fallback on, on inputs with faults), the two sampling
baselines and the idbf loss on the fixed batch.
"""

from __future__ import annotations

import sys

import numpy as np
import torch

from idbf_lr import OutOfDistributionConfig
from idbf_lr.filters.barrier_filter import IDBFQPFilter
from tests.test_golden_outputs import (
    GOLDEN,
    REPO,
    STEPS,
    baseline_filters,
    fallback_filter,
    faulty_inputs,
    loss_batch,
    observations,
    shipped,
    states_by_step,
)


def record(env: str) -> dict[str, np.ndarray]:
    out: dict[str, np.ndarray] = {}
    images, u_ref = observations(env), torch.from_numpy(GOLDEN[f"{env}_u_ref"])
    states = states_by_step(env)
    for trace in (True, False):
        idbf = shipped(env, "idbf").policy
        flt = IDBFQPFilter(idbf, [-1, -1], [1, 1], trace=trace, ood=OutOfDistributionConfig.off())
        rows = {"u": [], "B": [], "status": [], "residual": []}
        for t in range(STEPS):
            u, d = flt.filter({"observation.image": images[t], "observation.state": states[t]}, u_ref[t])
            rows["u"].append(u.numpy())
            rows["B"].append(d.barrier.numpy())
            rows["status"].append(d.status.numpy())
            rows["residual"].append(d.residual_before.numpy())
        for name, values in rows.items():
            out[f"{env}_filter_{name}_trace{int(trace)}"] = np.stack(values)
    for floor in (0.0, 0.3):
        flt = fallback_filter(env, floor)
        faulty_images, faulty_states, faulty_u_ref = faulty_inputs(env)
        rows = {"u": [], "B": [], "status": []}
        for t in range(STEPS):
            observation = {"observation.image": faulty_images[t], "observation.state": faulty_states[t]}
            u, d = flt.filter(observation, faulty_u_ref[t])
            rows["u"].append(u.numpy())
            rows["B"].append(d.barrier.numpy())
            rows["status"].append(d.status.numpy())
        for name, values in rows.items():
            out[f"{env}_fallback_floor{floor:g}_{name}"] = np.stack(values)
    ensemble, density = baseline_filters(env)
    u_ens, u_bc = [], []
    for t in range(STEPS):
        observation = {"observation.image": images[t], "observation.state": states[t]}
        u_ens.append(ensemble.filter(observation, u_ref[t])[0].numpy())
        u_bc.append(density.filter({"observation.state": states[t]}, u_ref[t])[0].numpy())
    out[f"{env}_ensemble_u"], out[f"{env}_bc_u"] = np.stack(u_ens), np.stack(u_bc)
    batch = loss_batch(env)
    for frozen, active in ((True, False), (False, False), (True, True)):
        idbf = shipped(env, "idbf").policy
        idbf.config.bc_density_path = str(REPO / "policies" / env / "bc_density")
        idbf.config.freeze_world_model = frozen
        idbf.config.warmup_frames = 0  # the fixed batch holds 9-frame sequences
        if active:
            idbf.config.eps_safe, idbf.config.eps_ascent = 1.0, 10.0
        idbf.train()
        torch.manual_seed(0)
        loss, logs = idbf.forward(batch)
        tag = f"{env}_loss_frozen{int(frozen)}_active{int(active)}"
        out[tag] = np.array(float(loss.detach()))
        for key, value in logs.items():
            out[f"{tag}_log_{key}"] = np.array(value)
    return out


if __name__ == "__main__":
    torch.set_num_threads(1)
    data = {key: GOLDEN[key] for key in GOLDEN.files}
    for env in sys.argv[1:]:
        stale = [key for key in data if key.startswith(f"{env}_loss_")]
        for key in stale:
            del data[key]
        data.update(record(env))
    np.savez_compressed(REPO / "tests" / "golden" / "shipped_outputs.npz", **data)
    print("re-recorded", sys.argv[1:])
