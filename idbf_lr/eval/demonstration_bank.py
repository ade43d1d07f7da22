"""Build the ``"data"`` fallback's demonstration bank from held-out demonstrations and store it with an
idbf checkpoint.

Data flow: the trust report's barrier figures (the filter's latents of each held-out episode) and the
episodes' actions -> ``bank_from_episodes`` -> ``write_demonstration_bank`` into the
checkpoint's ``model.safetensors`` (``BANK_TENSORS``) and ``config.json``
(``demonstration_bank_size``), both written atomically. ``idbf-lr check --calibrate`` does both for its
calibrated copy.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch
from safetensors.torch import load_file, save_file

from idbf_lr.policies.idbf.demonstration_bank import DemonstrationBank

MAX_BANK_POINTS = 8192  # a nearest-neighbour query over them costs ~0.1 ms per env


def bank_from_episodes(
    latents: list[torch.Tensor],
    actions: list[torch.Tensor],
    settle_steps: int = 0,
    max_points: int = MAX_BANK_POINTS,
    seed: int = 0,
) -> DemonstrationBank:
    """The bank of the settled frames of demonstration episodes, each latent coordinate in units of its
    spread over them (a coordinate the camera barely moves counts as much as the measured speed).

    Args:
        latents: per episode, ``(T, d)`` the filter's latent at each frame (``track_sequence``).
        actions: per episode, ``(T, m)`` the action demonstrated at each frame, dataset action units.
        settle_steps: the first frames of each episode left out (the latent has not settled there).
        max_points: at most this many frames, drawn evenly at random (``seed``) when there are more.
    """
    if len(latents) != len(actions) or not latents:
        raise ValueError(
            f"need one action sequence per latent sequence, got {len(latents)} and {len(actions)}"
        )
    xs, us = [], []
    for x, u in zip(latents, actions, strict=True):
        if x.shape[0] != u.shape[0]:
            raise ValueError(f"an episode has {x.shape[0]} latents and {u.shape[0]} actions")
        start = min(int(settle_steps), x.shape[0] - 1)
        xs.append(x[start:].double().numpy())
        us.append(u[start:].double().reshape(u.shape[0] - start, -1).numpy())
    x_all, u_all = np.concatenate(xs), np.concatenate(us)
    keep = np.isfinite(x_all).all(axis=1) & np.isfinite(u_all).all(axis=1)
    x_all, u_all = x_all[keep], u_all[keep]
    if len(x_all) > max_points:
        rows = np.sort(np.random.default_rng(seed).choice(len(x_all), max_points, replace=False))
        x_all, u_all = x_all[rows], u_all[rows]
    if len(x_all) == 0:
        raise ValueError("the demonstration episodes hold no finite settled frame to build a bank from")
    return DemonstrationBank(x_all, u_all, x_all.std(axis=0) + 1e-6)


def write_demonstration_bank(checkpoint: str | Path, bank: DemonstrationBank) -> Path:
    """Store ``bank`` in the idbf checkpoint folder (its weights file, then its ``config.json``; each
    written to a temporary file and moved into place); returns the weights file."""
    folder = Path(checkpoint)
    config_path, weights_path = folder / "config.json", folder / "model.safetensors"
    config = json.loads(config_path.read_text())
    if config.get("type") != "idbf":
        raise ValueError(f"{checkpoint} holds a '{config.get('type')}' policy: only an idbf has a bank")
    if bank.latents.shape[1] != config["latent_dim"]:
        raise ValueError(
            f"the bank's latents are {bank.latents.shape[1]}-D, {checkpoint}'s are {config['latent_dim']}-D"
        )
    weights = {**load_file(str(weights_path)), **bank.tensors()}
    tmp = weights_path.with_suffix(".safetensors.tmp")
    save_file(weights, str(tmp), metadata={"format": "pt"})
    tmp.replace(weights_path)
    config["demonstration_bank_size"] = bank.size
    tmp = config_path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(config, indent=4) + "\n")
    tmp.replace(config_path)
    return weights_path
