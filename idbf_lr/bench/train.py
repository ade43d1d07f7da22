"""Training throughput: real LeRobot data pipeline vs the bare forward+backward on random tensors.

Data flow: LeRobotDataset -> DataLoader -> preprocessor -> policy.forward/backward/step, timed
against the same networks fed random tensors of the same shapes in the same run, so the ratio is the
data pipeline's overhead.
"""

from __future__ import annotations

import time

import torch


def _policy_and_loader(policy_type: str, repo_id: str, root: str, batch_size: int, overrides: dict):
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
    loader = torch.utils.data.DataLoader(
        dataset, batch_size=batch_size, shuffle=True, num_workers=1, drop_last=True
    )
    return policy, preprocessor, loader


def benchmark_training(
    policy_type: str,
    repo_id: str,
    root: str,
    batch_size: int = 8,
    steps: int = 20,
    overrides: dict | None = None,
) -> dict:
    """Samples/s through the real pipeline and on random tensors, and the pipeline's overhead."""
    policy, preprocessor, loader = _policy_and_loader(policy_type, repo_id, root, batch_size, overrides or {})
    optimizer = torch.optim.AdamW(policy.get_optim_params(), lr=1e-4)

    def update(batch):
        loss, _ = policy.forward(batch)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()

    iterator = iter(loader)
    template = preprocessor(next(iterator))
    update(template)  # warm-up
    start = time.perf_counter()
    for _ in range(steps):
        update(preprocessor(next(iterator)))
    real = time.perf_counter() - start

    def random_like(value):
        if not torch.is_tensor(value) or not value.is_floating_point():
            return value
        return torch.rand_like(value) * 2 - 1 if value.shape[-1] == 2 else torch.rand_like(value)

    start = time.perf_counter()
    for _ in range(steps):
        update({k: random_like(v) for k, v in template.items()})
    bare = time.perf_counter() - start
    return {
        "policy": policy_type,
        "batch_size": batch_size,
        "real_samples_per_s": round(steps * batch_size / real, 1),
        "bare_samples_per_s": round(steps * batch_size / bare, 1),
        "real_s_per_step": round(real / steps, 3),
        "bare_s_per_step": round(bare / steps, 3),
        "pipeline_overhead": round(1.0 - bare / real, 3),
    }


def benchmark_recipes(env: str, repo_id: str, root: str, steps: int = 20) -> list[dict]:
    """``benchmark_training`` of the three policy types with the shipped recipes of ``env``.

    The idbf run warm-starts from the shipped ``policies/<env>/idbf`` world model and samples with the
    shipped ``bc_density``, as ``idbf-lr train`` would on a fresh dataset.
    """
    from idbf_lr.policies.shipped import shipped_checkpoint
    from idbf_lr.recipes import recipe

    extra = {
        "idbf": {
            "bc_density_path": str(shipped_checkpoint(env, "bc_density")),
            "world_model_path": str(shipped_checkpoint(env, "idbf")),
        }
    }
    results = []
    for policy_type in ("bc_density", "latent_world_model", "idbf"):
        shipped = recipe(policy_type, env)
        overrides = {**shipped.policy, **extra.get(policy_type, {})}
        batch = int(shipped.trainer["batch_size"])
        results.append(benchmark_training(policy_type, repo_id, root, batch, steps, overrides))
    return results
