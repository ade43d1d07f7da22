"""Training throughput: LeRobot's data pipeline, plain and frame-cached, against the bare networks.

Data flow: LeRobotDataset -> DataLoader -> preprocessor -> policy.forward/backward/step, timed three
ways in the same run: through a plain ``LeRobotDataset`` (what ``lerobot-train`` does), through the
``FrameCachedDataset`` that ``idbf-lr train`` uses, and with the same networks fed random tensors of the
same shapes (no data at all). ``pipeline_overhead`` is the share of a step not spent in the networks.
"""

from __future__ import annotations

import time
from typing import Any

import torch


def _policy_and_dataset(policy_type: str, repo_id: str, root: str, overrides: dict):
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.datasets.factory import resolve_delta_timestamps
    from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata
    from lerobot.datasets.utils import dataset_to_policy_features
    from lerobot.policies.factory import get_policy_class, make_pre_post_processors

    import idbf_lr.policies  # noqa: F401  (registers the plugins)

    meta = LeRobotDatasetMetadata(repo_id, root=root)
    config = PreTrainedConfig.get_choice_class(policy_type)(device="cpu", **overrides)
    features = dataset_to_policy_features(meta.features)
    config.output_features = {k: f for k, f in features.items() if k == "action"}
    config.input_features = {k: f for k, f in features.items() if k != "action"}
    dataset = LeRobotDataset(repo_id, root=root, delta_timestamps=resolve_delta_timestamps(config, meta))
    policy = get_policy_class(policy_type)(config, dataset_meta=meta)
    preprocessor, _ = make_pre_post_processors(config, dataset_stats=meta.stats)
    return policy, preprocessor, dataset


def benchmark_training(
    policy_type: str,
    repo_id: str,
    root: str,
    batch_size: int = 8,
    steps: int = 20,
    overrides: dict | None = None,
    plain_workers: int = 1,
    cached_workers: tuple[int, ...] = (0, 1),
    cache_dir: str | None = None,
    min_seconds: float = 3.0,
) -> dict[str, Any]:
    """Samples/s of one policy type through the plain and the frame-cached pipeline and on random tensors.

    Each pipeline gets a fresh shuffled DataLoader and one warm-up step; then at least ``steps`` timed
    updates and at least ``min_seconds`` (a bc_density step takes ~3 ms: 20 of them are noise).
    The plain pipeline runs with ``plain_workers`` DataLoader workers (what ``idbf-lr train`` gave
    lerobot-train before the frame store), the cached one with each of ``cached_workers`` (0, its
    default now: on 2 cores a worker process competing with the trainer's threads costs more than the
    ~10 ms a cached batch takes in-process). The bare networks get the cached pipeline's batch shapes. The frame store is opened (built the first time) before
    timing; ``frame_store_build_s`` is how long its build took, whenever that was.
    """
    from idbf_lr.data.frame_cache import FrameCachedDataset

    policy, preprocessor, dataset = _policy_and_dataset(policy_type, repo_id, root, overrides or {})
    optimizer = torch.optim.AdamW(policy.get_optim_params(), lr=1e-4)

    def update(batch):
        loss, _ = policy.forward(batch)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()

    def seconds_per_step(next_batch) -> float:
        """Mean wall time of ``update(next_batch())`` over at least ``steps`` calls and ``min_seconds``."""
        count, start = 0, time.perf_counter()
        while count < steps or time.perf_counter() - start < min_seconds:
            update(next_batch())
            count += 1
        return (time.perf_counter() - start) / count

    def time_pipeline(source, num_workers: int) -> tuple[float, dict]:
        loader = torch.utils.data.DataLoader(
            source, batch_size=batch_size, shuffle=True, num_workers=num_workers, drop_last=True
        )
        iterator = iter(loader)
        template = preprocessor(next(iterator))
        update(template)  # warm-up

        def next_batch() -> dict:
            nonlocal iterator
            batch = next(iterator, None)
            if batch is None:  # a fast pipeline on a small dataset: start another epoch
                iterator = iter(loader)
                batch = next(iterator)
            return preprocessor(batch)

        return seconds_per_step(next_batch), template

    tic = time.perf_counter()
    cached = FrameCachedDataset(
        dataset, cache_dir=cache_dir, keys=policy.config.batch_keys
    )  # as idbf-lr train
    open_s = time.perf_counter() - tic
    plain_s, _ = time_pipeline(dataset, plain_workers)
    cached_s = {}
    for workers in cached_workers:
        cached_s[workers], template = time_pipeline(cached, workers)

    def random_like(value):
        if not torch.is_tensor(value) or not value.is_floating_point():
            return value
        return torch.rand_like(value) * 2 - 1 if value.shape[-1] == 2 else torch.rand_like(value)

    bare_s = seconds_per_step(lambda: {k: random_like(v) for k, v in template.items()})
    default = cached_workers[0]
    out: dict[str, Any] = {
        "policy": policy_type,
        "batch_size": batch_size,
        "steps": steps,
        "bare_ms_per_step": round(1e3 * bare_s, 2),
        "plain_ms_per_step": round(1e3 * plain_s, 2),
        "bare_samples_per_s": round(batch_size / bare_s, 1),
        "plain_samples_per_s": round(batch_size / plain_s, 1),
        "plain_workers": plain_workers,
        "plain_pipeline_overhead": round(1.0 - bare_s / plain_s, 3),
    }
    for workers, seconds in cached_s.items():
        out[f"cached_w{workers}_ms_per_step"] = round(1e3 * seconds, 2)
        out[f"cached_w{workers}_samples_per_s"] = round(batch_size / seconds, 1)
        out[f"cached_w{workers}_pipeline_overhead"] = round(1.0 - bare_s / seconds, 3)
    out["cached_workers"] = default
    out["cached_pipeline_overhead"] = out[f"cached_w{default}_pipeline_overhead"]
    out["cached_over_plain_speedup"] = round(plain_s / cached_s[default], 2)
    out["frame_store_open_s"] = round(open_s, 2)  # includes the build when the store did not exist
    out["frame_store_build_s"] = cached.store.header.build_seconds
    return out


# The world model's second stage fine-tunes the first on 9-frame sequences (README, idbf_lr/recipes.py).
STAGE_2 = {"T_pred": 4, "N_dyn": 2}
STAGE_2_BATCH = 16


def benchmark_recipes(
    env: str, repo_id: str, root: str, steps: int = 20, cache_dir: str | None = None
) -> list[dict]:
    """``benchmark_training`` of bc_density, the world model (stage 1 and 2) and the idbf with the shipped
    recipes of ``env``.

    The idbf run warm-starts from the shipped ``policies/<env>/idbf`` world model and samples with the
    shipped ``bc_density``, as ``idbf-lr train`` would on a fresh dataset.
    """
    from idbf_lr.policies.shipped import shipped_checkpoint
    from idbf_lr.recipes import recipe

    runs: list[tuple[str, str, dict, int]] = []
    for policy_type in ("bc_density", "latent_world_model", "idbf"):
        shipped = recipe(policy_type, env)
        overrides, batch = dict(shipped.policy), int(shipped.trainer["batch_size"])
        if policy_type == "idbf":
            overrides["bc_density_path"] = str(shipped_checkpoint(env, "bc_density"))
            overrides["world_model_path"] = str(shipped_checkpoint(env, "idbf"))
        runs.append((policy_type, policy_type, overrides, batch))
        if policy_type == "latent_world_model":
            runs.append(
                ("latent_world_model (stage 2)", policy_type, {**overrides, **STAGE_2}, STAGE_2_BATCH)
            )
    results = []
    for name, policy_type, overrides, batch in runs:
        result = benchmark_training(policy_type, repo_id, root, batch, steps, overrides, cache_dir=cache_dir)
        results.append({"env": env, "run": name, **result})
    return results
