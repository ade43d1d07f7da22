"""The one held-out split of a dataset's episodes, shared by training and every evaluation.

``idbf-lr train --hold-out`` trains on ``train``; ``eval-model`` and ``eval-barrier`` score ``held_out``.
Both sides call ``split_episodes``, so no evaluation can score an episode a model was trained on.
"""

from __future__ import annotations

from typing import NamedTuple


class EpisodeSplit(NamedTuple):
    """Episode indices: ``train`` the first ones, ``held_out`` the last ones (disjoint, both sorted)."""

    train: list[int]
    held_out: list[int]


def split_episodes(num_episodes: int, holdout_fraction: float = 0.1) -> EpisodeSplit:
    """Hold out the last ``round(holdout_fraction * num_episodes)`` episodes, at least one.

    ``holdout_fraction=1.0`` holds out every episode (a separately collected test set); below 1 at least
    one episode stays for training. Python's ``round`` (half to even) is the rule, so 25 episodes at 0.1
    hold out 2 and 45 hold out 4.
    """
    if num_episodes < 1:
        raise ValueError(f"Need at least 1 episode to split, got {num_episodes}.")
    if not 0.0 < holdout_fraction <= 1.0:
        raise ValueError(f"`holdout_fraction` must be in (0, 1], got {holdout_fraction}.")
    if holdout_fraction == 1.0:
        return EpisodeSplit([], list(range(num_episodes)))
    if num_episodes < 2:
        raise ValueError(f"Need at least 2 episodes to hold some out, got {num_episodes}.")
    held = min(num_episodes - 1, max(1, round(holdout_fraction * num_episodes)))
    return EpisodeSplit(list(range(num_episodes - held)), list(range(num_episodes - held, num_episodes)))
