"""How many off-data samples a barrier's training sampler makes at held-out frames.

Where this sits: the trust report's view of the trainer. The barrier learns what lies off the data only from
the x_unsafe its contrastive sampler makes (``idbf_lr.policies.idbf.sampler``): candidate actions its BC
density finds unlikely (and, with ``density_quantile``, the least likely ones that land off the data),
propagated through the world model. Where the BC density is as flat as the action marginal (a camera-only
density of random exploration), the threshold keeps nothing, the barrier trains on the safe hinge alone, and
every static figure may still look fine. This replays the checkpoint's own sampler, with its own BC density,
at the held-out frames and counts what it keeps.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

FRAMES_PER_BATCH = 256  # held-out frames scored together, as one training batch of 32 x 8 frames
MAX_FRAMES = 1024  # held-out frames replayed in all


def sampler_unavailable(policy) -> str | None:
    """Why the checkpoint's training sampler cannot be replayed (its BC density is not where its config
    says), or ``None`` when it can."""
    path = policy.config.bc_density_path
    if not path:
        return "the checkpoint names no bc_density_path (a shipped or stripped checkpoint)"
    if not Path(path).exists():
        return f"its BC density is not at {path}"
    return None


@torch.no_grad()
def training_negatives(
    policy, episodes: list, latents: list, settle: int = 0, seed: int = 0
) -> dict[str, Any]:
    """The sampler's yield at held-out frames: shares of all candidate actions (in [0, 1]).

    Args:
        policy: an ``IDBFPolicy`` whose ``config.bc_density_path`` exists (``sampler_unavailable``).
        episodes: held-out ``EpisodeArrays`` (images (T, C, H, W), states (T, s) or ``None``).
        latents: the filter's latents at their frames, one (T, d) tensor per episode. The even episodes'
            fill the support bank (the recent safe latents of training); frames of the odd ones are scored.
        settle: frames at the start of each episode left out (the filter's settle steps).
        seed: of the frames' order and the candidates.

    Returns ``negatives`` (x_unsafe made per candidate), ``kept_by_threshold`` and ``kept_by_rank`` (the
    rank's that landed off the data), the number of candidates, and ``frames``.
    """
    sampler = policy.sampler
    settled = [x[min(settle, len(x) - 1) :] for x in latents]
    frames = [
        (e, t)
        for e in range(1, len(latents), 2)
        for t in range(len(latents[e]) - len(settled[e]), len(latents[e]))
    ]
    generator = torch.Generator().manual_seed(seed)
    order = torch.randperm(len(frames), generator=generator)[:MAX_FRAMES].tolist()
    chosen = [frames[i] for i in order]
    bank_before = sampler.support_bank.latents
    sampler.support_bank.latents = None  # this replay's bank: the even episodes' latents, as in training
    sampler.support_bank.add(torch.cat(settled[0::2]).float())
    negatives = kept = ranked = candidates = 0
    try:
        with torch.random.fork_rng():
            torch.manual_seed(seed)
            for start in range(0, len(chosen), FRAMES_PER_BATCH):
                part = chosen[start : start + FRAMES_PER_BATCH]
                x_safe = torch.stack([latents[e][t] for e, t in part]).float()
                image = torch.stack([episodes[e].images[t] for e, t in part])
                state = None
                if episodes[0].states is not None:
                    state = torch.stack([episodes[e].states[t] for e, t in part])
                samples = sampler.sample(x_safe, sampler.condition(state, image))
                n = len(part) * sampler.config.num_candidates
                candidates += n
                negatives += int(samples.x_unsafe.shape[0])
                kept += float(samples.kept_fraction) * n
                ranked += float(samples.rank_fraction) * n
    finally:
        sampler.support_bank.latents = bank_before
    share = 1.0 / max(candidates, 1)
    return {
        "negatives": negatives * share,
        "kept_by_threshold": kept * share,
        "kept_by_rank": ranked * share,
        "candidates": candidates,
        "frames": len(chosen),
    }


def training_negatives_line(figures: dict[str, Any]) -> str:
    """The replay's figures, or why it did not run, in one line."""
    if "error" in figures:
        return f"  training sampler not replayed: {figures['error']}"
    return (
        f"  training sampler at {figures['frames']} held-out frames: {100 * figures['negatives']:.1f} % of "
        f"{figures['candidates']} candidate actions become off-data samples (density threshold "
        f"{100 * figures['kept_by_threshold']:.1f} %, rank {100 * figures['kept_by_rank']:.1f} %)"
    )
