"""The gate before tuning a barrier: does the world model foresee how B changes along real drives?

Data flow: idbf checkpoint + held-out dataset (+ the simulator's physics and renderer) -> numbers. A QP
filter enforces ``dB/dt = dB/dx (f + g u) >= -gamma(B)``; it can only work if that Lie derivative tracks
how B really changes. From random held-out data states, one random action from the action box is held
for up to ``horizon`` steps in the env's own physics, rendering every step, until the first contact.
The real frames are encoded recursively (x_true_k, as the filter sees them) and, from x_true_0, the
world model predicts x_pred_k under the same actions. Reported, over the drives that end at a wall:

- how often and how early B first falls below 0 before contact, along the real encodings and along the
  prediction;
- the correlation and regression slope (per drive, median over drives) of the filter's dB/dt at x_true_k
  against the finite difference (B(x_true_{k+1}) - B(x_true_k)) / dt: the sign and size of the constraint;
- the same for the change of B k = 1, 5, 10 steps ahead, predicted by the world model from each x_true_k;
- linear probes: R^2 of the privileged quantities the world model must carry (nav: x, y; driving: speed
  and steering angle) fitted by least squares on the latents of half the drives, scored on the others
  (and, as a diagnostic outside the gate, the same with quadratic features of the latent);
- the barrier-free form of the Lie test: the correlation (per drive, over steps and latent dimensions,
  median over drives) of the world model's velocity f(x) + g(x) u at x_true_k against the finite
  difference (x_true_{k+1} - x_true_k) / dt. If it holds, every smooth B's Lie derivative follows;
  ``latent_ahead`` (a diagnostic outside the gate) pools the same comparison over n = 1, 5, 10 steps:
  predicted against observed latent displacement, which tells frame-to-frame encoder jitter (low at 1,
  high at 10) from dynamics that are wrong at every scale.

The checked policy is an iDBF (all of the above) or a bare latent world model (probes and latent
velocity only: the gate for a world model before any barrier is trained on it). ``warmup`` real frames
of the data episode before the start state are encoded first, as the filter's tracker would have seen
them (0: the drive's first frame is encoded from zeros).

All the correlations and k-step changes are over the approach: every step of a drive but its last one,
into the wall. A contact is a collision, not dynamics: the driving env cuts the move at the contact point
and stops the car (its speed drops to 0 within one step), which no control-affine model foresees, and
that one step can outweigh the rest of the drive (with the speed a latent coordinate in m/s, it takes the
latent-velocity correlation far down; docs/journal/2026-research-log.md). The ``..._through_contact`` entries keep it
(the earlier definition).

``latent_drift``: whole held-out episodes encoded from zeros, as a filter's tracker does over an
episode, and the shift of the latents' mean from the first sixth of the frames to the last half, in the
early frames' std (``latent_drift``). An encoder trained on short sequences can wander beyond them, and then a barrier
fitted to training latents falls along the data themselves, a slow drift every correlation above mistakes
for foresight (docs/journal/2026-research-log.md, the dynamics-prior encoder).

The gate (``gate.GATE``): Lie-derivative correlation (world model: latent-velocity correlation) >= 0.9,
every probe R^2 >= 0.9, and the latent drift <= 1.0 (episodes of 12 frames or more).

The package: ``sampler`` (held-out starts, the drives into walls, their latents), ``metrics`` (every
figure above, from the drives), ``gate`` (the thresholds); ``prediction_check`` runs the three.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from idbf_lr.eval.prediction_check.gate import gate
from idbf_lr.eval.prediction_check.metrics import episode_drift, prediction_figures
from idbf_lr.eval.prediction_check.sampler import held_out_episodes, sample_drives


@torch.no_grad()
def prediction_check(
    policy,
    repo_id: str,
    root: str | Path,
    env_name: str,
    *,
    drives: int = 60,
    horizon: int = 40,
    seed: int = 0,
    holdout_fraction: float = 1.0,
    max_episodes: int = 40,
    warmup: int = 0,
    env_options: dict | None = None,
    memory_frames: int = 0,
) -> dict:
    """The gate's numbers for an ``IDBFPolicy`` or a ``LatentWorldModelPolicy`` on the held-out episodes
    at ``root`` (see the module doc).

    Starts are states of the last ``max_episodes`` held-out episodes (``split_episodes``; 1.0: a
    separately collected test set), at least ``warmup`` frames into their episode. ``env_options``: the
    simulator's keyword arguments (``eval-model`` passes the ones recorded with the dataset).
    ``memory_frames``: encode every sequence as a filter with that latent memory does
    (``LatentTracker`` with ``memory_frames``); 0: the unbounded recursion. Returns a JSON-able dict; ``gate["passed"]``
    says whether it holds.
    """
    if warmup < 0:
        raise ValueError(f"warmup must be >= 0 frames, got {warmup}")
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    policy.eval()
    dt = float(policy.config.dt)
    episodes = held_out_episodes(repo_id, root, holdout_fraction, max_episodes, warmup)
    sample = sample_drives(
        policy.model,
        episodes,
        env_name,
        rng,
        drives=drives,
        horizon=horizon,
        warmup=warmup,
        env_options=env_options,
        memory_frames=memory_frames,
    )
    report: dict = {
        "env": env_name,
        "checked": "idbf" if hasattr(policy, "barrier") else "world_model",
        "drives": len(sample.drives),
        "tries": sample.tries,
        "horizon_steps": horizon,
        "warmup_frames": warmup,
        "memory_frames": memory_frames,
        "env_options": dict(env_options or {}),
        "dt": dt,
        "seed": seed,
    }
    report.update(prediction_figures(policy, sample.drives, dt, sample.probe_names))
    report["latent_drift"] = episode_drift(policy.model, episodes, memory_frames)
    report["gate"] = gate(report)
    return report


__all__ = ["prediction_check"]
