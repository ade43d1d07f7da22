"""The prediction check's drive sampler: held-out starts, random drives into walls, their latents.

Data flow: held-out dataset + the simulator's physics and renderer -> ``Drive`` records (the real frames
encoded as the filter's tracker sees them). Nothing here evaluates the world model's predictions or the
barrier (``metrics``) or decides the gate (``gate``).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from idbf_lr.envs.judge import get_judge
from idbf_lr.envs.spec import get_env_spec, images_to_tensor
from idbf_lr.eval.barrier import EpisodeArrays, load_episodes
from idbf_lr.filters.latent import track_sequence
from idbf_lr.splits import split_episodes


@dataclass(frozen=True)
class Drive:
    """One drive into a wall: L frames from a held-out state, one action held, the last frame at contact."""

    latents: torch.Tensor  # (L, d): x_true_k, the real frames encoded as the filter's tracker holds them
    actions: torch.Tensor  # (L, m): the held action at every frame
    probe_targets: np.ndarray  # (L, t): the judge's probe targets at every frame, columns by sorted name


@dataclass(frozen=True)
class DriveSample:
    """The drives that reached a wall, the tries it took, and the names of the probe targets' columns."""

    drives: list[Drive]
    tries: int
    probe_names: list[str]


def encode_like_the_filter(
    world_model, images: torch.Tensor, actions: torch.Tensor, states: torch.Tensor, memory_frames: int
) -> torch.Tensor:
    """(1, L, ...) sequences -> (1, L, d) latents, as the filter's tracker holds them (``memory_frames``:
    that latent memory, ``LatentTracker`` with ``memory_frames``; 0: the unbounded recursion)."""
    if not memory_frames:
        return world_model.encode_sequence(images, actions, states)
    return track_sequence(world_model, images[0], actions[0], states[0], memory_frames)[None]


def held_out_episodes(
    repo_id: str, root: str | Path, holdout_fraction: float, max_episodes: int, warmup: int
) -> list[EpisodeArrays]:
    """The last ``max_episodes`` held-out episodes (``split_episodes``; 1.0: a separately collected test
    set) longer than ``warmup`` frames; a one-line ValueError if there is none."""
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    total = LeRobotDatasetMetadata(repo_id, root=root).total_episodes
    held_out = split_episodes(total, holdout_fraction).held_out[-max_episodes:]
    episodes = [e for e in load_episodes(repo_id, root, held_out) if len(e.states) > warmup]
    if not episodes:
        raise ValueError(f"no held-out episode is longer than the warm-up of {warmup} frames")
    return episodes


@torch.no_grad()
def sample_drives(
    world_model,
    episodes: list[EpisodeArrays],
    env_name: str,
    rng: np.random.Generator,
    *,
    drives: int,
    horizon: int,
    warmup: int = 0,
    env_options: dict | None = None,
    memory_frames: int = 0,
) -> DriveSample:
    """Up to ``drives`` drives that end at a wall, from random states of ``episodes`` at least ``warmup``
    frames into their episode (at most 50 tries per drive).

    Each try resets the env (``env_options``: the simulator's keyword arguments) to a data state and holds
    one random action from the action box for up to ``horizon`` steps of the env's own physics, rendering
    every step, until the first contact; a try that meets no wall, or one within 5 steps, is dropped.
    The ``warmup`` real frames before the start are encoded first, then the drive's frames
    (``encode_like_the_filter``). A RuntimeError if no try reaches a wall.
    """
    judge, spec = get_judge(env_name, **(env_options or {})), get_env_spec(env_name)
    env = judge.env
    starts = [(e, i) for e in episodes for i in range(warmup, len(e.states))]
    found: list[Drive] = []
    tries = 0
    while len(found) < drives and tries < 50 * drives:
        tries += 1
        episode, start = starts[rng.integers(len(starts))]
        env.reset(options={"state": episode.states[start].numpy()})
        action = rng.uniform(spec.action_low, spec.action_high)
        frames, targets, states = [env.render()], [judge.probe_targets()], [judge.observed_state()]
        hit = False
        for _ in range(horizon):
            hit = judge.is_contact(env.advance(action))
            frames.append(env.render())
            targets.append(judge.probe_targets())
            states.append(judge.observed_state())
            if hit:
                break
        if not hit or len(frames) < 6:  # no wall, or already at one: not a drive into a wall
            continue
        images = images_to_tensor(np.stack(frames))[None]
        u = torch.tensor(action, dtype=torch.float32).expand(1, len(frames), len(action))
        history_images = episode.images[start - warmup : start].to(images.dtype)[None]
        history_actions = episode.actions[start - warmup : start].to(u.dtype)[None]
        history_states = episode.states[start - warmup : start].to(u.dtype)[None]
        drive_states = torch.from_numpy(np.stack(states))[None].to(u.dtype)
        x_true = encode_like_the_filter(
            world_model,
            torch.cat([history_images, images], dim=1),
            torch.cat([history_actions, u], dim=1),
            torch.cat([history_states, drive_states], dim=1),
            memory_frames,
        )[0, warmup:]  # (L, d), the drive's frames only
        probe_targets = np.array([[t[k] for k in sorted(t)] for t in targets])
        found.append(Drive(latents=x_true, actions=u[0], probe_targets=probe_targets))
    if not found:
        raise RuntimeError(f"none of {tries} random drives from the held-out states reached a wall")
    return DriveSample(drives=found, tries=tries, probe_names=sorted(judge.probe_targets()))


__all__ = ["Drive", "DriveSample", "encode_like_the_filter", "held_out_episodes", "sample_drives"]
