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
``NONFINITE`` after action 0). With the observer of B's rate (``disturbance_gain``), every imagined step keeps the
tightening it has learned on the real steps (``IDBFQPFilter.observed_tightening``).

The chunk trusts the world model's open-loop prediction for ``T - 1`` steps; ``select_action`` re-encodes every
real observation (docs/filtering.md, "Whole action chunks").
"""

from __future__ import annotations

import operator
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import nn

from idbf_lr.filters.outcome import FilterDiagnostics, FilterStatus, TrustedRows, falls_back

# The first step's statuses that leave no latent of the observation to imagine from.
_UNUSABLE_INPUT = (int(FilterStatus.NONFINITE), int(FilterStatus.OOD_OBSERVATION))
_version = operator.attrgetter("_version")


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


class PredictGraph(nn.Module):
    """``(x (N, d), u (N, m)) -> x' (N, d)``: the world model's ``predict`` over one step."""

    def __init__(self, model: nn.Module) -> None:
        super().__init__()
        self.model = model

    def forward(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        return self.model.predict(x, u[:, None, :])[:, -1]


class WorldModelStep:
    """``imagine_step`` of one world model, as a frozen TorchScript graph per input shape where that gives the
    same numbers: an ``nn.Module`` in eval mode whose integrator takes fixed steps (``config.ode_method``: rk4 &
    co; an adaptive one's step count depends on the input, so it stays eager). At one env the eager step is
    mostly Python dispatch (0.5 ms of the shipped models' rk4 against 0.1-0.2 ms traced). As ``TracedFilterStep``,
    the graph holds a copy of the weights and is retraced when any of them changed in place or moved.

    Args:
        model: the barrier model with the world model's ``predict``.
        trace: ``False``: always eager.
    """

    def __init__(self, model: Any, trace: bool = True) -> None:
        self.model = model
        self.traced = bool(trace) and fixed_step_module(model)
        self._graphs: dict[tuple, torch.jit.ScriptModule] = {}
        if self.traced:
            self._tensors = [*model.parameters(), *model.buffers()]
            self._versions = self._weight_versions()

    def _weight_versions(self) -> list[int]:
        return [*map(_version, self._tensors), *(t.data_ptr() for t in self._tensors)]

    def __call__(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """``x (N, d)``, the applied ``u (N, m)`` (env units) -> ``x' (N, d)``; NaN where ``x`` or ``u`` is not
        finite."""
        if not self.traced or self.model.training:
            return imagine_step(self.model, x, u)
        u = u.to(device=x.device, dtype=x.dtype)
        versions = self._weight_versions()
        if versions != self._versions:  # weights changed in place: the frozen copies are stale
            self._graphs.clear()
            self._versions = versions
        key = (x.shape, u.shape, x.dtype, x.device)
        graph = self._graphs.get(key)
        if graph is None:
            graph = self._graphs[key] = _freeze(PredictGraph(self.model), (x, u))
        finite = torch.isfinite(x).all(dim=1) & torch.isfinite(u).all(dim=1)
        if not bool(finite.all()):  # the rows that are not finite stay NaN, as imagine_step's
            clean = (torch.where(finite[:, None], x, 0.0), torch.where(finite[:, None], u, 0.0))
            return torch.where(finite[:, None], graph.forward(*clean), float("nan"))
        return graph.forward(x, u)


def fixed_step_module(model: object) -> bool:
    """Whether ``WorldModelStep`` may trace ``model``'s ``predict``: an ``nn.Module`` whose ``config.ode_method``
    is a fixed-step integrator."""
    method = getattr(getattr(model, "config", None), "ode_method", None)
    if not (isinstance(model, nn.Module) and has_world_model_step(model) and isinstance(method, str)):
        return False
    # filters import policies lazily (the config module only: which integrators take fixed steps)
    from idbf_lr.policies.latent_world_model.configuration_latent_world_model import FIXED_STEP_METHODS

    return method in FIXED_STEP_METHODS


def _freeze(module: nn.Module, inputs: tuple[torch.Tensor, ...]) -> torch.jit.ScriptModule:
    """``torch.jit.trace`` + ``torch.jit.freeze`` of ``module`` at ``inputs`` (its deprecation warning
    silenced, as ``TracedFilterStep`` does)."""
    with torch.inference_mode(False), torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore", category=torch.jit.TracerWarning)
        warnings.simplefilter("ignore", category=DeprecationWarning)
        inputs = tuple(t.clone() for t in inputs)  # not inference tensors
        return torch.jit.freeze(torch.jit.trace(module.eval(), inputs, check_trace=False))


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
    action_filter: Any,
    batch: dict[str, torch.Tensor],
    u_ref: torch.Tensor,
    world_step: Callable[[torch.Tensor, torch.Tensor], torch.Tensor] | None = None,
) -> tuple[torch.Tensor, ChunkDiagnostics]:
    """Filter a whole chunk (module docstring): ``u_ref (B, T, m)`` env units, ``batch`` the current observation
    (``batch[image_key] (B, 3, H, W)`` in ``[0, 1]``) -> ``u (B, T, m)`` (``u_ref``'s dtype) and diagnostics.

    ``world_step``: ``x (B, d), u (B, m) -> x' (B, d)``, the world model's step (a ``WorldModelStep`` kept
    between calls, so its graphs are traced once); ``None``: ``imagine_step`` of the filter's model, eager.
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
    if world_step is None and steps > 1:
        model = action_filter.model
        world_step = lambda x, u: imagine_step(model, x, u)  # noqa: E731
    # The "ascent" fallback follows its last trusted gradient along the imagined chunk too (a copy: nothing
    # imagined is committed).
    observed_rows = getattr(action_filter, "trusted_rows", None)
    trusted_rows = None
    if observed_rows is not None:
        trusted_rows = TrustedRows()
        trusted_rows.rows = None if observed_rows.rows is None else observed_rows.rows.copy()
    # A disturbance the observer of B's rate has seen on the real steps is assumed to persist along the chunk.
    observed = getattr(action_filter, "observed_tightening", None)
    tightening = observed(n) if callable(observed) else None
    for t in range(1, steps):
        x = world_step(x, u[-1])
        u_t, barrier_t, status_t = action_filter.filter_latents(
            x, u_ref[:, t], u[-1], trusted_rows, tightening
        )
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
