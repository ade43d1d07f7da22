"""Held-out quality of trained `latent_world_model` and `bc_density` checkpoints (`idbf-lr eval-model`).

Where this sits: checkpoint + dataset -> numbers for docs/RESULTS.md. Pure library functions the CLI
wraps: each takes a policy (or its checkpoint folder), a dataset root and repo id, and returns a
dict of floats. The held-out episodes are `idbf_lr.splits.split_episodes`'s, the split
`idbf-lr train --hold-out` trains without. Nothing here trains, writes files or touches filters and
environments.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import torch
from lerobot.datasets.factory import resolve_delta_timestamps
from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata
from lerobot.datasets.utils import DEFAULT_FEATURES
from lerobot.policies.pretrained import PreTrainedPolicy
from lerobot.processor import PolicyProcessorPipeline
from lerobot.utils.constants import ACTION, OBS_STATE
from torch import Tensor

from idbf_lr.policies.bc_density.modeling_bc_density import BCDensityPolicy
from idbf_lr.policies.latent_world_model.modeling_latent_world_model import LatentWorldModelPolicy
from idbf_lr.policies.loading import load_policy
from idbf_lr.splits import split_episodes

PolicyLike = PreTrainedPolicy | str | Path


def _resolve(
    policy: PolicyLike, preprocessor: PolicyProcessorPipeline | None, stats: dict[str, Any]
) -> tuple[PreTrainedPolicy, PolicyProcessorPipeline]:
    """A policy object and a preprocessor: loaded from a path, or built fresh from the dataset stats."""
    if isinstance(policy, str | Path):
        loaded = load_policy(policy, ("latent_world_model", "bc_density"))
        return loaded.policy, preprocessor or loaded.preprocessor
    if preprocessor is None:
        from lerobot.policies.factory import make_pre_post_processors

        preprocessor, _ = make_pre_post_processors(policy.config, dataset_stats=stats)
    return policy, preprocessor


def _columns(dataset: LeRobotDataset, keys: list[str]) -> dict[str, np.ndarray]:
    """Whole columns of the dataset's parquet data, without decoding images: (N,) for LeRobot's index
    columns, (N, *shape) for the dataset's features (a shape-(1,) feature is stored as a scalar column)."""
    table = dataset.hf_dataset.with_format(None).select_columns(keys)[:]
    columns = {k: np.asarray(table[k]) for k in keys}
    for k in keys:
        if k not in DEFAULT_FEATURES and k in dataset.meta.features:
            columns[k] = columns[k].reshape(len(columns[k]), *dataset.meta.features[k]["shape"])
    return columns


@torch.no_grad()
def evaluate_world_model(
    policy: LatentWorldModelPolicy | str | Path,
    root: str | Path,
    repo_id: str,
    *,
    holdout_fraction: float = 0.1,
    preprocessor: PolicyProcessorPipeline | None = None,
    batch_size: int = 16,
    max_sequences: int = 256,
) -> dict[str, float]:
    """Held-out quality of a latent world model on sequences of N_dyn * T_pred + 1 frames.

    Sequences start every `sequence_length - 1` frames inside the held-out episodes (evenly thinned to
    at most `max_sequences`). Image errors are per-pixel MSE on [0, 1] images; latent errors are squared
    Euclidean norms in latent units. Returns:
        ae_image_mse: ||D(x_t) - I_t||^2 (plain autoencoder), averaged over window frames;
        pred_image_mse: ||D(x~_{t+T|t}) - I_{t+T}||^2 at the horizon T = T_pred (mean over heads);
        pred_image_mse_all_k: the same averaged over k = 1..T_pred;
        latent_pred_error: ||x~_{t+T|t} - x_{t+T}||^2 (mean over heads);
        latent_constant_error: ||x_t - x_{t+T}||^2, the "latent stays constant" baseline;
        latent_error_ratio: latent_pred_error / latent_constant_error (below 1 beats the baseline);
        mean_frame_image_mse: ||mean frame - I_t||^2, the "draw the average frame" baseline for
            ae_image_mse (per pixel, at the decoder's resolution);
        state_readout_r2 (when the dataset has `observation.state`): R^2 of the privileged state
            predicted from the latent by least squares on [1, x, x x^T] (fitted on half of the held-out
            frames, scored on the other half; mean over state dimensions; only with enough frames for a
            well-posed fit). Near 1: the latent encodes the state;
        horizon_s, num_sequences, num_heldout_episodes.
    """
    meta = LeRobotDatasetMetadata(repo_id, root=root)
    policy, preprocessor = _resolve(policy, preprocessor, meta.stats)
    if not isinstance(policy, LatentWorldModelPolicy):
        raise ValueError(
            f"evaluate_world_model needs a latent_world_model policy, got '{policy.config.type}'."
        )
    policy.eval()
    cfg = policy.config
    held = split_episodes(meta.total_episodes, holdout_fraction).held_out
    dataset = LeRobotDataset(
        repo_id, root=root, episodes=held, delta_timestamps=resolve_delta_timestamps(cfg, meta)
    )
    length = cfg.sequence_length
    cols = _columns(dataset, ["episode_index", "frame_index"])
    ep_length = dict(
        zip(
            (int(e) for e in meta.episodes["episode_index"]),
            (int(n) for n in meta.episodes["length"]),
            strict=True,
        )
    )
    ends = np.array([ep_length[int(e)] for e in cols["episode_index"]])
    fi = cols["frame_index"]
    starts = np.flatnonzero((fi % (length - 1) == 0) & (fi + length <= ends))
    if len(starts) == 0:
        raise ValueError(f"No held-out episode holds a sequence of {length} frames.")
    if len(starts) > max_sequences:
        starts = starts[np.linspace(0, len(starts) - 1, max_sequences).round().astype(int)]
    loader = torch.utils.data.DataLoader(
        torch.utils.data.Subset(dataset, starts.tolist()), batch_size=batch_size, shuffle=False
    )
    sums: dict[str, float] = {}
    count = 0.0
    pixel_sum = pixel_sq_sum = 0.0
    frames = 0
    latents, states = [], []
    for raw in loader:
        batch = preprocessor(raw)
        err = policy.model.multiple_shooting_errors(
            batch[cfg.image_key], batch[ACTION], image_error="mean", states=batch.get(cfg.state_key)
        )
        target = policy.model.reconstruction_target(batch[cfg.image_key]).flatten(0, 1)  # (B * L, C, H', W')
        pixel_sum = pixel_sum + target.sum(0)
        pixel_sq_sum = pixel_sq_sum + (target**2).sum(0)
        frames += target.shape[0]
        if OBS_STATE in raw:
            latents.append(err["latents"].flatten(0, 1))
            states.append(raw[OBS_STATE].flatten(0, 1).float())
        n = float(err["rec2"].shape[0] * err["rec2"].shape[1])  # windows in this batch
        parts = {  # each (B, N_dyn): one value per window
            "ae_image_mse": err["rec2"].mean(-1),
            "pred_image_mse": err["rec1"][:, :, -1].mean(-1),
            "pred_image_mse_all_k": err["rec1"][:, :, 1:].mean(dim=(-1, -2)),
            "latent_pred_error": err["state"][:, :, -1].mean(-1),
            "latent_constant_error": err["constant"][:, :, -1],
        }
        for k, v in parts.items():
            sums[k] = sums.get(k, 0.0) + float(v.sum())
        count += n
    out = {k: v / count for k, v in sums.items()}
    out["latent_error_ratio"] = out["latent_pred_error"] / max(out["latent_constant_error"], 1e-12)
    mean_frame = pixel_sum / frames
    out["mean_frame_image_mse"] = float((pixel_sq_sum / frames - mean_frame**2).mean())
    d = cfg.latent_dim
    if latents and sum(len(x) for x in latents) >= 6 * (1 + d + d * (d + 1) // 2):  # well-posed fit
        out["state_readout_r2"] = quadratic_readout_r2(torch.cat(latents), torch.cat(states))
    out["horizon_s"] = cfg.T_pred * float(cfg.dt)
    out["num_sequences"] = float(len(starts))
    out["num_heldout_episodes"] = float(len(held))
    return out


def quadratic_readout_r2(latents: Tensor, states: Tensor) -> float:
    """R^2 of `states` (N, s) from `latents` (N, d) by least squares on [1, x, x x^T].

    Fitted on the even rows, scored on the odd rows; the mean over state dimensions.
    """
    upper = torch.triu_indices(latents.shape[1], latents.shape[1])
    outer = (latents[:, :, None] * latents[:, None, :])[:, upper[0], upper[1]]
    features = torch.cat([torch.ones_like(latents[:, :1]), latents, outer], dim=1).double()
    target = states.double()
    fit, score = slice(0, None, 2), slice(1, None, 2)
    weights = torch.linalg.lstsq(features[fit], target[fit]).solution
    residual = ((features[score] @ weights - target[score]) ** 2).mean(0)
    variance = target[score].var(0, unbiased=False).clamp_min(1e-12)
    return float((1 - residual / variance).mean())


def gaussian_nll(train_actions: np.ndarray, test_actions: np.ndarray, ridge: float = 1e-6) -> float:
    """Mean NLL (nats) of `test_actions` (N, m) under one full-covariance Gaussian fit to `train_actions`."""
    mean = train_actions.mean(axis=0)
    cov = np.cov(train_actions, rowvar=False).reshape(mean.size, mean.size) + ridge * np.eye(mean.size)
    dist = torch.distributions.MultivariateNormal(
        torch.as_tensor(mean, dtype=torch.float64),
        covariance_matrix=torch.as_tensor(cov, dtype=torch.float64),
    )
    return float(-dist.log_prob(torch.as_tensor(test_actions, dtype=torch.float64)).mean())


@torch.no_grad()
def evaluate_bc_density(
    policy: BCDensityPolicy | str | Path,
    root: str | Path,
    repo_id: str,
    *,
    holdout_fraction: float = 0.1,
    preprocessor: PolicyProcessorPipeline | None = None,
    batch_size: int = 512,
) -> dict[str, float]:
    """Held-out NLL of a BC density against a state-free single-Gaussian fit, all in raw action units.

    Returns:
        heldout_nll: mean -log pi_BC(u | s) over held-out frames (nats);
        gaussian_nll: mean -log N(u; mu, Sigma) with mu, Sigma fit to the training episodes' actions;
        uniform_nll: m log 2, the uniform density on [-1, 1]^m;
        nll_gain_vs_gaussian: gaussian_nll - heldout_nll (positive: the state helps);
        num_heldout_frames, num_heldout_episodes.
    """
    meta = LeRobotDatasetMetadata(repo_id, root=root)
    policy, preprocessor = _resolve(policy, preprocessor, meta.stats)
    if not isinstance(policy, BCDensityPolicy):
        raise ValueError(f"evaluate_bc_density needs a bc_density policy, got '{policy.config.type}'.")
    policy.eval()
    cfg = policy.config
    train, held = split_episodes(meta.total_episodes, holdout_fraction)
    if not train:
        raise ValueError(
            "evaluate_bc_density compares with a Gaussian fit to training episodes: use a fraction < 1."
        )
    full = LeRobotDataset(repo_id, root=root)
    cols = _columns(full, ["episode_index", ACTION])
    is_held = np.isin(cols["episode_index"], held)
    actions = cols[ACTION].astype(np.float64)
    baseline = gaussian_nll(actions[~is_held], actions[is_held])

    total, count = 0.0, 0
    if cfg.condition_on == "state":
        state = _columns(full, [cfg.state_key])[cfg.state_key][is_held].astype(np.float32)
        held_actions = torch.as_tensor(actions[is_held], dtype=torch.float32)
        for i in range(0, len(state), batch_size):
            batch = preprocessor({cfg.state_key: torch.as_tensor(state[i : i + batch_size])})
            u = held_actions[i : i + batch_size].to(batch[cfg.state_key].device)
            total += float(-policy.log_prob(batch, u.unsqueeze(1)).sum())
            count += u.shape[0]
    else:
        dataset = LeRobotDataset(repo_id, root=root, episodes=held)
        for raw in torch.utils.data.DataLoader(dataset, batch_size=batch_size, shuffle=False):
            batch = preprocessor(raw)
            total += float(-policy.log_prob(batch, batch[ACTION].unsqueeze(1)).sum())
            count += batch[ACTION].shape[0]
    heldout = total / count
    return {
        "heldout_nll": heldout,
        "gaussian_nll": baseline,
        "uniform_nll": actions.shape[1] * math.log(2.0),
        "nll_gain_vs_gaussian": baseline - heldout,
        "num_heldout_frames": float(count),
        "num_heldout_episodes": float(len(held)),
    }


def evaluate_checkpoint(path: str | Path, root: str | Path, repo_id: str, **kwargs: Any) -> dict[str, float]:
    """Dispatch on the checkpoint's policy type: `evaluate_world_model` (a `latent_world_model`, or the
    world model inside an `idbf`) or `evaluate_bc_density`."""
    policy, preprocessor, _ = load_policy(path, ("latent_world_model", "bc_density", "idbf"))
    if policy.config.type == "idbf":
        world_model = LatentWorldModelPolicy(policy.config)
        world_model.model = policy.model
        return evaluate_world_model(world_model, root, repo_id, preprocessor=preprocessor, **kwargs)
    if isinstance(policy, LatentWorldModelPolicy):
        return evaluate_world_model(policy, root, repo_id, preprocessor=preprocessor, **kwargs)
    return evaluate_bc_density(policy, root, repo_id, preprocessor=preprocessor, **kwargs)
