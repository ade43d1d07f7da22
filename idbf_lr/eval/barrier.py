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

# A state this close (m) to the collision boundary counts as "near", this far as "far". nav: the free
# band between a wall and the obstacle's keep-out zone is 2 m wide; driving: 1.7 m between body and wall.
NEAR_FAR_M = {"nav": (0.2, 0.6), "driving": (0.8, 1.3)}  # metres; driving data keep >= 0.45 m


def heldout_episodes(num_episodes: int, fraction: float = 0.1) -> list[int]:
    """The last ``fraction`` of episodes (at least one): the split every evaluation uses."""
    count = max(1, round(num_episodes * fraction))
    return list(range(num_episodes - count, num_episodes))


def roc_auc(positive: np.ndarray, negative: np.ndarray) -> float:
    """P(score of a random positive > score of a random negative), ties counting half (Mann-Whitney)."""
    positive, negative = np.asarray(positive, dtype=np.float64), np.asarray(negative, dtype=np.float64)
    scores = np.concatenate([positive, negative])
    order = scores.argsort(kind="mergesort")
    ranks = np.empty_like(order, dtype=np.float64)
    ranks[order] = np.arange(1, scores.size + 1)
    for value in np.unique(scores):  # average ranks of ties
        tied = scores == value
        if tied.sum() > 1:
            ranks[tied] = ranks[tied].mean()
    rank_sum = ranks[: positive.size].sum()
    return float((rank_sum - positive.size * (positive.size + 1) / 2) / (positive.size * negative.size))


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
    """One episode: images (T, 3, H, W) float [0, 1], actions (T, m), states (T, s) privileged."""

    images: torch.Tensor
    actions: torch.Tensor
    states: torch.Tensor


def load_episodes(repo_id: str, root: str | Path, episodes: list[int]) -> list[EpisodeArrays]:
    """Whole episodes of a LeRobotDataset as tensors (reads the local root; works offline)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    dataset = LeRobotDataset(repo_id, root=root, episodes=episodes, video_backend="pyav")
    index = np.asarray(dataset.hf_dataset["episode_index"])
    out = []
    for episode in episodes:
        rows = np.nonzero(index == episode)[0]
        frames = [dataset[int(i)] for i in rows]
        out.append(
            EpisodeArrays(
                images=torch.stack([f["observation.image"] for f in frames]),
                actions=torch.stack([f["action"] for f in frames]),
                states=torch.stack([f["observation.state"] for f in frames]),
            )
        )
    return out


class Geometry:
    """Privileged judge for one env: distance (m) to the collision boundary and collision-state sampling."""

    def __init__(self, env_name: str):
        from idbf_lr.data.collect import make_demonstrator

        self.env_name = env_name
        self.env = make_demonstrator(env_name).env

    def boundary_distance(self, states: np.ndarray) -> np.ndarray:
        """(N,) metres from each privileged state to the nearest collision (0 at contact)."""
        states = np.asarray(states, dtype=np.float64)
        if self.env_name == "nav":
            g = self.env.geometry
            xy = states[:, :2]
            walls = np.minimum(xy, g.room_size - xy).min(axis=1)
            obstacle = g.obstacle_signed_distance(xy) - g.robot_radius
            return np.minimum(walls, obstacle)
        return np.array([self.env.wall_distance(s, query_radius=3.0) for s in states])

    def collision_states(self, count: int, rng: np.random.Generator) -> np.ndarray:
        """(count, s) privileged states in collision (nav: inside the obstacle zone or outside the room)."""
        found = []
        while len(found) < count:
            if self.env_name == "nav":
                candidate = rng.uniform(-1.0, 11.0, size=2)
                if self.env.geometry.in_collision(candidate):
                    found.append(candidate)
            else:
                g = self.env.geometry
                side = rng.uniform(-g.outer_half_size, g.outer_half_size)
                offset = rng.choice([g.inner_half_size, g.outer_half_size]) + rng.uniform(-0.6, 0.6)
                x, y = (side, offset) if rng.random() < 0.5 else (offset, side)
                x, y = x * rng.choice([-1, 1]), y * rng.choice([-1, 1])
                state = np.array([x, y, rng.uniform(-np.pi, np.pi), 0.0])
                distance = self.env.wall_distance(state)
                if -0.3 <= distance <= self.env.contact_tolerance:
                    found.append(state)
        return np.stack(found)

    def reached_collision_states(
        self, starts: np.ndarray, count: int, rng: np.random.Generator, max_steps: int = 100
    ) -> np.ndarray:
        """(count, s) first-contact states of the env's own physics, driven from ``starts`` (N, s).

        Each try starts at a random row of ``starts`` and holds one random action from the action box
        for at most ``max_steps`` steps; the state at the first step in collision is kept. These are the
        collisions a policy that leaves the demonstrations can actually reach (in driving: front or
        side first, never the rear, since the car has no reverse), unlike ``collision_states``.
        """
        env, found = self.env, []
        for _ in range(100 * count):
            if len(found) == count:
                break
            env.reset(options={"state": starts[rng.integers(len(starts))]})
            action = rng.uniform(-1.0, 1.0, size=2)
            for _ in range(max_steps):
                outcome = env.advance(action)
                hit = outcome if self.env_name == "nav" else outcome <= env.contact_tolerance
                if hit:
                    found.append(
                        np.array(env.position if self.env_name == "nav" else env.state, dtype=np.float64)
                    )
                    break
        if len(found) < count:
            raise RuntimeError(
                f"only {len(found)} of {count} random drives from the data reached a collision"
            )
        return np.stack(found)

    def contact_side(self, states: np.ndarray, step_m: float = 0.1, parallel_m: float = 0.02) -> np.ndarray:
        """Driving: ``(N,)`` str, which side of the car touches the wall at each collision state (N, 4).

        The change of wall distance when the car moves ``step_m`` forward tells it: "front" (closer by
        more than ``parallel_m``: facing the wall), "side" (within +-``parallel_m``: parallel to it) or
        "rear" (farther: facing away). The camera looks forward, so rear contacts put the wall behind it:
        their images show an ordinary view down or across the corridor.
        """
        if self.env_name != "driving":
            raise ValueError(f"contact_side is for the driving env, not '{self.env_name}'")
        states = np.asarray(states, dtype=np.float64)
        ahead = states.copy()
        ahead[:, 0] += step_m * np.cos(states[:, 2])
        ahead[:, 1] += step_m * np.sin(states[:, 2])
        change = np.array(
            [
                self.env.wall_distance(a) - self.env.wall_distance(s)
                for a, s in zip(ahead, states, strict=True)
            ]
        )
        return np.where(change < -parallel_m, "front", np.where(change > parallel_m, "rear", "side"))

    def render(self, states: np.ndarray) -> torch.Tensor:
        """(N, 3, 64, 64) float images in [0, 1] of the privileged states."""
        images = np.stack([self.env.render_state(s) for s in states])
        return torch.from_numpy(images).permute(0, 3, 1, 2).float() / 255.0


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
        repo_id, root, heldout_episodes(meta.total_episodes, holdout_fraction)[-max_episodes:]
    )
    geometry = Geometry(env_name)
    policy.eval()

    images = torch.stack([e.images for e in episodes])  # (E, T, 3, H, W)
    actions = torch.stack([e.actions for e in episodes])
    states = torch.cat([e.states for e in episodes]).numpy()
    latents = policy.model.encode_sequence(images, actions).flatten(0, 1)  # (E*T, d)
    b_data = policy.barrier(latents).numpy()

    bc_policy, _ = policy.bc_density()
    condition = (
        torch.from_numpy(states).float() if bc_policy.config.condition_on == "state" else images.flatten(0, 1)
    )
    cfg = policy.config
    candidates = policy.draw_candidates(latents.shape[0], actions.flatten(0, 1))
    keep = (policy.candidate_log_density(condition, candidates) < np.log(cfg.density_threshold)).numpy()
    distance = geometry.boundary_distance(states)
    near_m, far_m = NEAR_FAR_M[env_name]
    near, far = distance < near_m, distance > far_m
    x_unsafe, _ = policy.contrastive_samples(latents, condition, actions.flatten(0, 1))
    b_contrastive = policy.barrier(x_unsafe).numpy()

    still_safe = policy.encode_still(
        geometry.render(states[rng.choice(len(states), size=min(len(states), 400), replace=False)])
    )
    collision = geometry.collision_states(num_collision, rng)
    still_collision = policy.encode_still(geometry.render(collision))
    b_still_safe = policy.barrier(still_safe).numpy()
    b_still_collision = policy.barrier(still_collision).numpy()
    reached = geometry.reached_collision_states(states, num_collision, rng)
    b_still_reached = policy.barrier(policy.encode_still(geometry.render(reached))).numpy()
    by_contact = {}
    if env_name == "driving":
        side = geometry.contact_side(collision)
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
