"""Does the barrier separate? Diagnostics of a trained `idbf` checkpoint on held-out episodes.

Data flow: checkpoint + LeRobotDataset (+ the simulator's privileged geometry and renderer) ->
numbers. Uses the privileged state only to *judge* the barrier, never to compute it.

Reported: B on held-out data vs on the contrastive samples (mean and quantiles); the fraction of
contrastive candidates kept near vs far from the true safe-set boundary; and the ROC AUC of B
separating held-out safe states from states in collision, both rendered and encoded "at rest".
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from tqdm.auto import tqdm

from idbf_lr.envs.judge import DrivingJudge, get_judge
from idbf_lr.splits import split_episodes


def roc_auc(positive: np.ndarray, negative: np.ndarray) -> float:
    """P(score of a random positive > score of a random negative), ties counting half (Mann-Whitney U)."""
    from scipy.stats import mannwhitneyu

    positive, negative = np.asarray(positive, dtype=np.float64), np.asarray(negative, dtype=np.float64)
    statistic = mannwhitneyu(positive, negative, alternative="two-sided", method="asymptotic").statistic
    return float(statistic / (positive.size * negative.size))


def quantiles(values: np.ndarray) -> dict[str, float]:
    values = np.asarray(values, dtype=np.float64)
    if values.size == 0:
        return {"n": 0}
    q = np.quantile(values, [0.05, 0.25, 0.5, 0.75, 0.95])
    return {
        "n": int(values.size),
        "mean": float(values.mean()),
        **{f"q{p}": float(v) for p, v in zip((5, 25, 50, 75, 95), q, strict=True)},
    }


@dataclass
class EpisodeArrays:
    """One episode: images (T, C, H, W) float [0, 1], actions (T, m), states (T, s) or ``None`` (a dataset
    without ``observation.state``)."""

    images: torch.Tensor
    actions: torch.Tensor
    states: torch.Tensor | None


def load_episodes(
    repo_id: str,
    root: str | Path,
    episodes: list[int],
    image_key: str = "observation.image",
    state_key: str = "observation.state",
) -> list[EpisodeArrays]:
    """Whole episodes of a LeRobotDataset as tensors (reads the local root; works offline).

    ``image_key``: the camera; ``state_key``: the state, left ``None`` when the dataset has none.
    """
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    dataset = LeRobotDataset(repo_id, root=root, episodes=episodes, video_backend="pyav")
    if image_key not in dataset.meta.features:
        cameras = sorted(k for k, v in dataset.meta.features.items() if v["dtype"] in ("image", "video"))
        raise ValueError(f"dataset {repo_id} has no camera '{image_key}' (cameras: {cameras})")
    has_state = state_key in dataset.meta.features
    index = np.asarray(dataset.hf_dataset["episode_index"])

    def column(frames: list[dict], key: str) -> torch.Tensor:
        """(T, *shape): a shape-(1,) feature comes back from LeRobot as scalars."""
        return torch.stack([f[key] for f in frames]).reshape(
            len(frames), *dataset.meta.features[key]["shape"]
        )

    out = []
    for episode in tqdm(episodes, desc="loading episodes", leave=False):
        rows = np.nonzero(index == episode)[0]
        frames = [dataset[int(i)] for i in rows]
        out.append(
            EpisodeArrays(
                images=torch.stack([f[image_key] for f in frames]),
                actions=column(frames, "action"),
                states=column(frames, state_key) if has_state else None,
            )
        )
    return out


@torch.no_grad()
def barrier_report(
    policy,
    repo_id: str,
    root: str | Path,
    env_name: str,
    num_collision: int = 400,
    seed: int = 0,
    holdout_fraction: float = 0.1,
    max_episodes: int = 40,
) -> dict:
    """All diagnostics for an `IDBFPolicy` on the last ``holdout_fraction`` of the episodes at ``root``.

    At most ``max_episodes`` of those episodes are encoded (the most recent ones).
    """
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    meta = LeRobotDatasetMetadata(repo_id, root=root)
    episodes = load_episodes(
        repo_id, root, split_episodes(meta.total_episodes, holdout_fraction).held_out[-max_episodes:]
    )
    judge = get_judge(env_name)
    policy.eval()

    images = torch.stack([e.images for e in episodes])  # (E, T, 3, H, W)
    actions = torch.stack([e.actions for e in episodes])
    states = torch.cat([e.states for e in episodes]).numpy()
    latents = policy.model.encode_sequence(
        images, actions, torch.stack([e.states for e in episodes])
    ).flatten(0, 1)  # (E*T, d)
    b_data = policy.barrier(latents).numpy()

    sampler = policy.sampler
    condition = sampler.condition(torch.from_numpy(states).float(), images.flatten(0, 1))
    candidates = sampler.draw_candidates(latents.shape[0], actions.flatten(0, 1))
    keep = sampler.keep(condition, candidates).numpy()
    distance = judge.boundary_distance(states)
    near_m, far_m = judge.near_far_m
    near, far = distance < near_m, distance > far_m
    x_unsafe = sampler.sample(latents, condition, actions.flatten(0, 1)).x_unsafe
    b_contrastive = policy.barrier(x_unsafe).numpy()

    def still(poses: np.ndarray) -> torch.Tensor:  # rendered poses (N, s) encoded at rest
        return policy.encode_still(judge.render(poses), state=torch.from_numpy(poses).float())

    still_safe = still(states[rng.choice(len(states), size=min(len(states), 400), replace=False)])
    collision = judge.collision_states(num_collision, rng)
    still_collision = still(collision)
    b_still_safe = policy.barrier(still_safe).numpy()
    b_still_collision = policy.barrier(still_collision).numpy()
    reached = judge.reached_collision_states(states, num_collision, rng)
    b_still_reached = policy.barrier(still(reached)).numpy()
    by_contact = {}
    if isinstance(judge, DrivingJudge):
        side = judge.contact_side(collision)
        visible = side != "rear"
        by_contact = {
            "auc_safe_vs_collision_by_contact": {
                name: {"n": int(mask.sum()), "auc": roc_auc(b_still_safe, b_still_collision[mask])}
                for name, mask in (
                    ("front", side == "front"),
                    ("side", side == "side"),
                    ("rear", side == "rear"),
                    ("front_or_side", visible),
                )
                if mask.any()
            }
        }
    return {
        "episodes": len(episodes),
        "b_data": quantiles(b_data),
        "b_contrastive": quantiles(b_contrastive),
        "kept_fraction": float(keep.mean()),
        "kept_fraction_near_boundary": float(keep[near].mean()) if near.any() else None,
        "kept_fraction_far_from_boundary": float(keep[far].mean()) if far.any() else None,
        "frames_near": int(near.sum()),
        "frames_far": int(far.sum()),
        "b_still_safe": quantiles(b_still_safe),
        "b_still_collision": quantiles(b_still_collision),
        "auc_safe_vs_collision": roc_auc(b_still_safe, b_still_collision),
        "fraction_collision_with_b_below_0": float((b_still_collision < 0).mean()),
        "b_still_reached_collision": quantiles(b_still_reached),
        "auc_safe_vs_reached_collision": roc_auc(b_still_safe, b_still_reached),
        "fraction_reached_collision_with_b_below_0": float((b_still_reached < 0).mean()),
        "fraction_safe_with_b_above_0": float((b_still_safe > 0).mean()),
        **by_contact,
    }
