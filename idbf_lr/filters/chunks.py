"""Whole action chunks through the iDBF-QP filter: the chunk rolled through the world model's imagination.

Data flow: the base policy's chunk ``u_ref (B, T, m)`` (env units) and the current observation -> **the filter
step on the observation** (``IDBFQPFilter.filter``: tracker, barrier, QP, fallback; committed to the tracker
exactly as ``select_action`` commits it) -> the world model's step under the *applied* action -> the
constraint, QP and fallback at the imagined latent (``IDBFQPFilter.filter_latents``) -> ... -> ``u (B, T, m)``.

Action 0 is the filter's answer on the real observation; action ``t >= 1`` is projected at the latent the
world model predicts after actions ``0 .. t-1`` as filtered (``x_t = predict(x_{t-1}, u_{t-1})``, one ``dt``
under zero-order hold, from the latent the tracker reports for the observation: with a finite memory, its
reported copy, ``LatentTracker.x_prev``). Nothing imagined is committed to the tracker. An imagined latent
below the barrier floor (off the data) gets the filter's fallback (``filter_latents`` decides it as ``filter``
does, every imagined latent counting as settled); an env whose observation the filter could not use (a NaN/inf
or unlike-the-data image) has no latent to imagine from and gets the fallback for the whole chunk (status
``NONFINITE`` after action 0).

The chunk trusts the world model's open-loop prediction for ``T - 1`` steps; ``select_action`` re-encodes every
real observation (docs/filtering.md, "Whole action chunks").
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from idbf_lr.filters.outcome import FilterDiagnostics, FilterStatus, falls_back

# The first step's statuses that leave no latent of the observation to imagine from.
_UNUSABLE_INPUT = (int(FilterStatus.NONFINITE), int(FilterStatus.OOD_OBSERVATION))


@dataclass
class ChunkDiagnostics:
    """What the filter did to one chunk of ``B`` envs and ``T`` actions (CPU tensors).

    Attributes:
        u_ref: ``(B, T, m)`` the base policy's chunk, env action units.
        u: ``(B, T, m)`` the filtered chunk, env action units.
        barrier: ``(B, T)`` float64 ``B`` at the latent each action was projected at: index 0 the observation's
            (NaN where its frame was unusable), then the imagined ones (NaN where not finite).
        status: ``(B, T)`` int64 ``FilterStatus`` codes (index 0: the observed step's).
        latents: ``(B, T, d)`` the latents the actions were projected at (index 0: the tracker's for the
            observation; NaN where there was none to imagine from).
        first: the observed step's ``FilterDiagnostics`` (what ``select_action`` would have recorded).
    """

    u_ref: torch.Tensor
    u: torch.Tensor
    barrier: torch.Tensor
    status: torch.Tensor
    latents: torch.Tensor
    first: FilterDiagnostics

    @property
    def steps(self) -> int:
        """``T``, the chunk's length."""
        return int(self.status.shape[1])

    @property
    def changed(self) -> torch.Tensor:
        """``(B, T)`` bool: the filter changed the action (the box alone included; NaN counts as changed)."""
        return (self.u != self.u_ref).any(dim=-1)

    @property
    def fallback(self) -> torch.Tensor:
        """``(B, T)`` bool: the action is the fallback's."""
        return torch.from_numpy(falls_back(self.status.numpy()))

    def to_dict(self) -> dict[str, Any]:
        """Flat dict for logging: the tensors above and ``changed``, ``fallback``."""
        return {
            "u_ref": self.u_ref,
            "u": self.u,
            "barrier": self.barrier,
            "status": self.status,
            "changed": self.changed,
            "fallback": self.fallback,
        }


def has_world_model_step(model: object) -> bool:
    """Whether ``model`` can imagine a step: ``predict(x0 (N, d), u_seq (N, T, m)) -> (N, T + 1, d)`` (the
    ``idbf`` policy's world model)."""
    return callable(getattr(model, "predict", None))


def imagine_step(model: Any, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
    """One world-model step: ``x (N, d)``, the applied ``u (N, m)`` (env units) -> ``x' (N, d)``, ``dt`` later
    under zero-order hold (``model.predict``); a row whose latent or action is not finite is NaN."""
    u = u.to(device=x.device, dtype=x.dtype)
    finite = torch.isfinite(x).all(dim=1) & torch.isfinite(u).all(dim=1)
    out = torch.full_like(x, float("nan"))
    if bool(finite.all()):
        with torch.no_grad():
            return model.predict(x, u[:, None, :])[:, -1]
    if bool(finite.any()):
        with torch.no_grad():
            out[finite] = model.predict(x[finite], u[finite][:, None, :])[:, -1]
    return out


def check_chunk_filter(action_filter: object, steps: int) -> None:
    """A one-line ``ValueError`` when ``action_filter`` cannot filter a chunk of ``steps`` actions: more than one
    needs ``filter_latents`` (the iDBF-QP filter) and a barrier model with a world-model step (``predict``)."""
    if steps <= 1:
        return
    if not callable(getattr(action_filter, "filter_latents", None)):
        raise ValueError(
            f"a chunk of {steps} actions needs the iDBF-QP filter (it projects imagined latents), not "
            f"{type(action_filter).__name__}: call select_action"
        )
    model = getattr(action_filter, "model", None)
    if not has_world_model_step(model):
        raise ValueError(
            f"a chunk of {steps} actions needs a world model to imagine it with (predict), which "
            f"{type(model).__name__} lacks: call select_action"
        )


def filter_chunk(
    action_filter: Any, batch: dict[str, torch.Tensor], u_ref: torch.Tensor
) -> tuple[torch.Tensor, ChunkDiagnostics]:
    """Filter a whole chunk (module docstring): ``u_ref (B, T, m)`` env units, ``batch`` the current observation
    (``batch[image_key] (B, 3, H, W)`` in ``[0, 1]``) -> ``u (B, T, m)`` (``u_ref``'s dtype) and diagnostics.

    The tracker advances by the observed step alone (as ``select_action`` would, with ``u[:, 0]``).
    """
    if u_ref.ndim != 3:
        raise ValueError(f"a chunk must have shape (B, T, m), got {tuple(u_ref.shape)}")
    n, steps, _ = u_ref.shape
    if steps < 1:
        raise ValueError("a chunk needs at least one action")
    check_chunk_filter(action_filter, steps)
    u_first, first = action_filter.filter(batch, u_ref[:, 0])
    status0 = first.status.to(torch.int64).reshape(n)
    barrier0 = _barrier_of(first, n)
    tracker = getattr(action_filter, "latent", None)
    x = tracker.x_prev.detach().clone() if tracker is not None and tracker.x_prev is not None else None
    if x is None:  # a filter without a latent (one action only reaches here)
        x = torch.full((n, 0), float("nan"))
    else:
        unusable = torch.isin(status0, torch.tensor(_UNUSABLE_INPUT))
        if bool(unusable.any()):
            x[unusable.to(x.device)] = float("nan")
    u, barrier, status, latents = [u_first], [barrier0], [status0], [x]
    model = getattr(action_filter, "model", None)
    for t in range(1, steps):
        x = imagine_step(model, x, u[-1])
        u_t, barrier_t, status_t = action_filter.filter_latents(x, u_ref[:, t], u[-1])
        u.append(u_t.to(device=u_ref.device))
        barrier.append(torch.from_numpy(np.asarray(barrier_t, dtype=np.float64)))
        status.append(torch.from_numpy(np.asarray(status_t, dtype=np.int64)))
        latents.append(x)
    u_out = torch.stack(u, dim=1)
    diagnostics = ChunkDiagnostics(
        u_ref=u_ref.detach().cpu(),
        u=u_out.detach().cpu(),
        barrier=torch.stack(barrier, dim=1),
        status=torch.stack(status, dim=1),
        latents=torch.stack(latents, dim=1).detach().cpu(),
        first=first,
    )
    return u_out, diagnostics


def _barrier_of(diagnostics: FilterDiagnostics, n: int) -> torch.Tensor:
    """``(n,)`` float64 B of a step's diagnostics (NaN where the filter reports none)."""
    if diagnostics.barrier is None:
        return torch.full((n,), float("nan"), dtype=torch.float64)
    return torch.as_tensor(diagnostics.barrier).to(torch.float64).reshape(n).cpu()
