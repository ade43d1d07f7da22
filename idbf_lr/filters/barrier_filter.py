"""The iDBF-QP filter: one step, top to bottom, and the network half of it as one traced graph.

Data flow: env -> dataset -> trainer -> checkpoint -> **filter** -> env. It evaluates a trained model
through the ``LatentBarrierModel`` protocol and never trains, saves or loads anything.

One step (``IDBFQPFilter.filter``) for ``B`` envs:

1. check the image; flag NaN/inf pixels and images unlike the data (``outcome.pixels_unlike_data``), for a
   batch from bounds on every image's pixel range (``pixel_bounds``: two whole-batch reductions and every 8th
   row), and only where they flag something from each image's own range (``pixel_range``);
2. the networks: ``x_k = E(I_k, x_{k-1}, u_{k-1})`` (``LatentTracker``), ``B(x_k)``, ``dB/dx f``, ``dB/dx g``
   (``certificate.lie``; one frozen TorchScript graph where the model allows it, ``TracedFilterStep``);
3. the constraint ``dB/dx (f + g u) + gamma(B) >= 0`` as ``a^T u >= b`` (``certificate.lie.qp_constraint``);
4. ``u = argmin ||u - u_ref||^2`` subject to it and the action box (``BarrierQP``: in closed form where
   the half-space projection lies in the box, else PIQP), except where step 5's answer is already known;
5. the fallback, decided once (``outcome.decide_fallback``): NaN/inf, image unlike the data, B below the
   floor, infeasible; those envs get ``outcome.fallback_action``;
6. commit ``(x_k, u)`` as the next step's ``(x_{k-1}, u_{k-1})`` (an unusable frame is not kept).

The checkpoint's run-time settings (alpha, margin b0, latent memory, settle steps, barrier floor, box) are
resolved once, in ``resolve_settings``; ``None`` anywhere above it means "the checkpoint's".

An autograd gradient is taken inside ``torch.inference_mode(False)`` and ``torch.enable_grad()``, so the
filter works under LeRobot's ``with torch.inference_mode(): policy.select_action(...)``.

``TracedFilterStep`` runs encode, B, dB/dx f and dB/dx g as one frozen graph: at control-loop batch sizes
most of an eager step is Python dispatch over some sixty small tensor ops. It traces once per input shape
(``torch.jit.trace`` + ``torch.jit.freeze``, 0.1-0.7 s, no compiler needed) and needs a model whose ``dB/dx``
needs no autograd (the ``idbf`` policy's ``barrier_with_gradient``). The graph takes every copy of a
finite-memory tracker's recursion (one CNN pass for all of them, the reported copy picked inside the
graph), the observed state for an encoder with proprioception, and computes the pixel bounds of step 1,
so one conversion to NumPy follows it. The frozen graph holds a copy of the weights; it is retraced when
any parameter or buffer changed in place or moved; replacing parameter objects
(``load_state_dict(assign=True)``) needs ``refresh()``. ``torch.jit.trace`` is deprecated in torch 2.10
(kept working; its warning is silenced here); ``scripts/experiments/filter_step_profile.py`` times the
alternatives and the pieces of a step (docs/BENCHMARKS.md).

After the networks a step is NumPy on ``(B,)`` arrays; an all-finite step without an image unlike the data
skips the fallback masks and, where no env is below the barrier floor or infeasible, ``decide_fallback``. A
single env whose step is finite and like the data is answered in Python floats with the same numbers
(``_filter_one_env``, ``BarrierQP.solve_one``, ``OneEnvDiagnostics``; a fallback on B through the same
``decide_fallback``): at one env, each NumPy or torch call right after the networks costs 5-20 us, and a
dozen of them cost more than the QP.
"""

from __future__ import annotations

import logging
import math
import operator
import time
import warnings
from dataclasses import dataclass
from typing import TYPE_CHECKING, NamedTuple

import numpy as np
import torch
from torch import nn

from idbf_lr.certificate.lie import ClassK, evaluate_lie_derivatives, lie_derivatives, qp_constraint
from idbf_lr.certificate.protocol import LatentBarrierModel
from idbf_lr.filters.conversions import as_float64_numpy, ordered_dot, tensor_of_floats
from idbf_lr.filters.latent import LatentTracker
from idbf_lr.filters.outcome import (
    BatchDiagnostics,
    FallbackConfig,
    FilterDiagnostics,
    FilterStatus,
    OneEnvDiagnostics,
    OutOfDistributionConfig,
    TrustedRows,
    decide_fallback,
    fallback_action,
    falls_back,
    image_check_bounds,
    pixels_unlike_data,
)
from idbf_lr.filters.qp import BarrierQP, QPConfig
from idbf_lr.filters.rate_observer import BarrierRateObserver

if TYPE_CHECKING:
    from idbf_lr.filters.configuration_safety_filtered import SafetyFilteredConfig
    from idbf_lr.policies.idbf.demonstration_bank import DemonstrationBank


@dataclass(frozen=True)
class FilterSettings:
    """An iDBF filter's run-time settings, resolved from its checkpoint and any overrides.

    Attributes:
        class_k: ``gamma(B) = alpha (B - b0)`` of the constraint.
        memory_frames: frames the latent remembers (0: unbounded, the paper's recursion).
        settle_steps: steps after a reset without a fallback on B.
        barrier_floor: B below it is off the data (the fallback); ``-inf``: never.
        action_low, action_high: ``(m,)`` the action box, env units.
    """

    class_k: ClassK
    memory_frames: int
    settle_steps: int
    barrier_floor: float
    action_low: tuple[float, ...]
    action_high: tuple[float, ...]


def resolve_settings(
    model: LatentBarrierModel,
    *,
    alpha: float | None = None,
    b0: float | None = None,
    memory_frames: int | None = None,
    settle_steps: int | None = None,
    barrier_floor: float | None = None,
    action_low: list[float] | np.ndarray | None = None,
    action_high: list[float] | np.ndarray | None = None,
) -> FilterSettings:
    """The one place where ``None`` becomes the checkpoint's value (``LatentBarrierModel``'s run-time
    settings): ``alpha``, ``b0`` (``filter_margin``), ``memory_frames``, ``settle_steps``, the barrier floor
    and the box.

    Raises a one-line ``ValueError`` when the box does not match the model's action dimension.
    """
    if (action_low is None) != (action_high is None):
        raise ValueError("give both action_low and action_high, or neither (the checkpoint's box)")
    if action_low is None:
        action_low, action_high = model.action_box
    low = tuple(float(v) for v in np.asarray(action_low, dtype=np.float64).reshape(-1))
    high = tuple(float(v) for v in np.asarray(action_high, dtype=np.float64).reshape(-1))
    check_action_dim(len(low), model.action_dim, "the action box", "the barrier model")
    return FilterSettings(
        class_k=ClassK(
            alpha=float(model.alpha if alpha is None else alpha),
            b0=float(model.filter_margin if b0 is None else b0),
        ),
        memory_frames=int(model.filter_memory_frames if memory_frames is None else memory_frames),
        settle_steps=int(model.filter_settle_steps if settle_steps is None else settle_steps),
        barrier_floor=float(model.filter_barrier_floor if barrier_floor is None else barrier_floor),
        action_low=low,
        action_high=high,
    )


def check_action_dim(dim: int, expected: int, what: str, against: str) -> None:
    """The one action-dimension check: ``ValueError("<what> has <dim>-dim actions, <against> <expected>")``."""
    if int(dim) != int(expected):
        raise ValueError(f"{what} has {int(dim)}-dim actions, {against} {int(expected)}")


def demonstration_bank_of(model: LatentBarrierModel) -> DemonstrationBank:
    """The barrier checkpoint's ``DemonstrationBank`` for the ``"data"`` fallback; a one-line ValueError
    when it has none or it does not fit the model."""
    bank = model.demonstration_bank() if hasattr(model, "demonstration_bank") else None
    if bank is None:
        raise ValueError(
            "FallbackConfig(mode='data') needs a barrier checkpoint with a demonstration bank: "
            "`idbf-lr check --policy.path CHECKPOINT --root DATA --calibrate --output-dir NEW` writes one"
        )
    if bank.latents.shape[1] != int(model.latent_dim) or bank.action_dim != int(model.action_dim):
        raise ValueError(
            f"the demonstration bank's latents and actions are {bank.latents.shape[1]}-D and "
            f"{bank.action_dim}-D, the barrier's {model.latent_dim}-D and {model.action_dim}-D"
        )
    return bank


def bank_queries(x: np.ndarray, unusable: np.ndarray | None, rows: np.ndarray) -> np.ndarray:
    """``(N, d)`` the latents ``x`` of a batch's ``rows`` (bool ``(B,)``) that the ``"data"`` fallback looks
    up: NaN (its zero action) where the observation was ``unusable`` (``(B,)`` or ``None``: a lost frame, an
    image unlike the data; its latent means nothing)."""
    if unusable is None:
        return x
    return np.where(unusable[rows][:, None], np.nan, x)


def make_idbf_filter(model: LatentBarrierModel, config: SafetyFilteredConfig) -> IDBFQPFilter:
    """The one builder of the iDBF-QP filter from a ``SafetyFilteredConfig`` (``SafetyFilteredPolicy``,
    the processor step, ``wrap`` and evaluation all call it); ``None`` fields: the checkpoint's."""
    return IDBFQPFilter(
        model,
        config.action_low,
        config.action_high,
        alpha=config.alpha,
        b0=config.b0,
        memory_frames=config.memory_frames,
        qp_config=config.qp,
        ood=config.ood,
        fallback=config.fallback,
        image_key=config.image_key,
        trace=config.trace,
        disturbance_gain=config.disturbance_gain,
    )


class GraphRun(NamedTuple):
    """One call of ``TracedFilterStep.packed_histories``: ``latents (K, B, d)``, the reported ``x (B, d)``,
    ``packed (B, d + 5 + m)`` and its ``inputs`` (image, histories, oldest copy, state), for a rerun on a
    cleaned image."""

    latents: torch.Tensor
    x: torch.Tensor
    packed: torch.Tensor
    inputs: tuple


class IDBFQPFilter:
    """The paper's iDBF-QP filter for a batch of envs (an ``ActionFilter``); see the module docstring.

    Args:
        model: trained barrier model (``LatentBarrierModel``); put it in eval mode.
        action_low, action_high: ``(m,)`` action box, env action units; ``None``: the checkpoint's
            (``model.action_box``).
        alpha, b0: ``gamma(B) = alpha (B - b0)``; ``None``: the checkpoint's ``alpha`` and
            ``filter_margin``.
        memory_frames: frames the latent remembers (``LatentTracker``); 0: unbounded, the paper's
            recursion; ``None``: the checkpoint's ``filter_memory_frames``.
        qp_config: solver settings.
        ood: when to apply the fallback action instead of the QP's (default: a constant or out-of-range
            image, B below 0, an infeasible constraint; settle steps: the checkpoint's);
            ``OutOfDistributionConfig.off()`` is the filter as the paper states it.
        fallback: which action a fallback applies (default zero: stop).
        image_key: observation key of the ``(B, 3, H, W)`` image in ``[0, 1]``.
        trace: run encode, B, dB/dx f and dB/dx g as one frozen TorchScript graph (``TracedFilterStep``)
            when the model supports it; same numbers, faster at small batches. ``False``: eager PyTorch.
        disturbance_gain: 0, the paper's constraint; in (0, 1], ``BarrierRateObserver``'s gain: the
            constraint asks as much more of the model as B has risen slower than predicted, per env.
    """

    def __init__(
        self,
        model: LatentBarrierModel,
        action_low: np.ndarray | list[float] | None = None,
        action_high: np.ndarray | list[float] | None = None,
        *,
        alpha: float | None = None,
        b0: float | None = None,
        memory_frames: int | None = None,
        qp_config: QPConfig | None = None,
        ood: OutOfDistributionConfig | None = None,
        fallback: FallbackConfig | None = None,
        image_key: str = "observation.image",
        trace: bool = True,
        disturbance_gain: float = 0.0,
    ) -> None:
        self.model = model
        self.ood = ood if ood is not None else OutOfDistributionConfig()
        self.fallback = fallback if fallback is not None else FallbackConfig()
        self.settings = resolve_settings(
            model,
            alpha=alpha,
            b0=b0,
            memory_frames=memory_frames,
            settle_steps=self.ood.settle_steps,
            barrier_floor=self.ood.barrier_floor,
            action_low=action_low,
            action_high=action_high,
        )
        self.qp = BarrierQP(self.settings.action_low, self.settings.action_high, qp_config)
        self.image_key = image_key
        self.latent = LatentTracker(model, self.settings.memory_frames)
        self.traced_step = TracedFilterStep(model) if trace and TracedFilterStep.supports(model) else None
        self.networks = (model,) if isinstance(model, torch.nn.Module) else ()
        self._image_shape = tuple(getattr(model, "image_shape", ()) or ())
        self._latent_dim = int(model.latent_dim)
        # float32 bounds: the pixel range is float32, so comparing in float64 gives float32's answers
        self._image_bounds = tuple(float(np.float32(bound)) for bound in image_check_bounds(self.ood))
        self._relax = self.ood.on_infeasible != "fallback"
        self._falls_back_on_b = self.settings.barrier_floor > -math.inf or not self._relax
        self._half_range = (0.5 * (self.qp.high - self.qp.low)).tolist()
        # The "ascent" fallback follows dB/dx g at each env's last trusted step.
        self.trusted_rows = TrustedRows() if self.fallback.mode == "ascent" else None
        # The "data" fallback applies the demonstrations' action at the nearest data latent.
        self.bank = demonstration_bank_of(model) if self.fallback.mode == "data" else None
        self.rate_observer = None
        if disturbance_gain:
            dt = getattr(model, "dt", None)
            if dt is None:
                raise ValueError("disturbance_gain needs a barrier model with a dt (seconds between steps)")
            self.rate_observer = BarrierRateObserver(disturbance_gain, float(dt))
        # A single env in Python floats: the same numbers as NumPy for fewer than 8 action dims.
        self.one_env_path = self.qp.action_dim < 8

    @property
    def class_k(self) -> ClassK:
        return self.settings.class_k

    @property
    def memory_frames(self) -> int:
        return self.settings.memory_frames

    @property
    def settle_steps(self) -> int:
        return self.settings.settle_steps

    def reset(self, env_ids: torch.Tensor | list[int] | None = None) -> None:
        """Start new episodes: all envs, or the listed ones."""
        self.latent.reset(env_ids)
        ids = None if env_ids is None else torch.as_tensor(env_ids).tolist()
        if self.trusted_rows is not None:
            self.trusted_rows.reset(ids)
        if self.rate_observer is not None:
            self.rate_observer.reset(ids)

    def filter(
        self, batch: dict[str, torch.Tensor], u_ref: torch.Tensor
    ) -> tuple[torch.Tensor, FilterDiagnostics]:
        """Filter ``u_ref (B, m)`` given ``batch[image_key] (B, 3, H, W)``; returns ``u (B, m)`` and diagnostics.

        ``u`` has ``u_ref``'s dtype and device. Never raises on NaN/inf values (they get the fallback).
        """
        start = time.perf_counter()
        # 1.-2. The image and the networks: ``values = [x | B | dB/dx f | dB/dx g | pixel min, max, max - min]``
        # (B, d + 5 + m) as float64 NumPy: the pixel range is NaN/inf exactly where a pixel is (those envs'
        # encoder saw a cleaned image and they get the fallback) and says whether an image is unlike the data
        # (``outcome.pixels_unlike_data``; bounds on it where they clear every image). A dozen torch ops on (1,)
        # tensors cost more than the QP, so everything after the networks is NumPy, an all-finite step skips the
        # masks, and a single env whose step is finite and like the data is answered in Python floats
        # (``_filter_one_env``).
        image = self.checked_image(batch)
        if u_ref.shape != (image.shape[0], self.qp.action_dim):
            raise ValueError(
                f"u_ref must have shape (B, m) = ({image.shape[0]}, {self.qp.action_dim}) for this batch, "
                f"got {tuple(u_ref.shape)}"
            )
        state = self.latent.observed_state(batch)
        run = self._run_graph(image, state)
        if run is not None and self.one_env_path and run.packed.shape[0] == 1:
            answer = self._filter_one_env(run, u_ref, start)
            if answer is not None:
                return answer
        x, latents, values, cleared = self._evaluate_networks(image, state, run)
        d, m = self._latent_dim, self.qp.action_dim
        barrier, lie_f, lie_g = values[:, d], values[:, d + 1], values[:, d + 2 : d + 2 + m]
        u_ref_np = as_float64_numpy(u_ref)
        if cleared:  # finite pixels, every image like the data; a finite sum: every value finite
            all_finite = math.isfinite(values.sum() + u_ref_np.sum())
            unlike_data = np.zeros(values.shape[0], dtype=bool)
        else:
            all_finite = bool(np.isfinite(values).all() and np.isfinite(u_ref_np).all())
            unlike_data = pixels_unlike_data(values[:, -3], values[:, -2], values[:, -1], self._image_bounds)
        if not all_finite:
            finite_image = np.isfinite(values[:, -3:]).all(axis=1)
            unlike_data &= finite_image
            finite = np.isfinite(values).all(axis=1) & np.isfinite(u_ref_np).all(axis=1)
            lost_frame = ~(finite_image & np.isfinite(values[:, :d]).all(axis=1))
            nonfinite = ~finite

        # 3.-4. The constraint and the projection, on neutral finite values where the step is not finite; an
        # env whose fallback is decided before the projection (B below the floor, an unusable input) is not
        # projected, nor is an infeasible one that will fall back.
        a, b = qp_constraint(barrier, lie_f, lie_g, self.class_k)
        if self.rate_observer is not None:
            b = b + self.rate_observer.tightening(barrier)
        r = u_ref_np
        if not all_finite:
            a, b, r = (
                np.where(finite[:, None], a, 0.0),
                np.where(finite, b, 0.0),
                np.where(finite[:, None], r, 0.0),
            )
        any_unlike = not cleared and bool(unlike_data.any())
        unusable = None  # (B,) the envs whose input gets the fallback, None: none
        if not all_finite:
            unusable = nonfinite | unlike_data
        elif any_unlike:
            unusable = unlike_data
        settled, unused, relax = self._answers_needed(barrier, unusable)
        projection = self.qp.solve(r, a, b, checked=True, unused=unused, relax=relax)

        # 5. The fallback, decided once (skipped where no reason to fall back can apply).
        u, status = projection.u, projection.status
        if unused is not None or (relax is not None and bool((status == _RELAXED).any())):
            if all_finite:
                nonfinite = lost_frame = np.zeros(u.shape[0], dtype=bool)
            if settled is None:
                settled = self.latent.steps.numpy() >= self.settle_steps
            status = decide_fallback(
                status, nonfinite, unlike_data, barrier, settled, self.ood, self.settings.barrier_floor
            )
            fallen = falls_back(status)
            if fallen.any():
                u_prev = self.latent.u_prev
                u[fallen] = fallback_action(
                    u_ref_np[fallen],
                    self.qp.low,
                    self.qp.high,
                    self.fallback,
                    None if u_prev is None else as_float64_numpy(u_prev)[fallen],
                    None if self.trusted_rows is None else self.trusted_rows.get(fallen, len(fallen)),
                    None if self.bank is None else bank_queries(values[fallen, :d], unusable, fallen),
                    self.bank,
                )
        if self.rate_observer is not None:
            self.rate_observer.record(barrier, lie_f, lie_g, u)
        if self.trusted_rows is not None:  # trusted: settled, finite and no fallback
            trusted = ~falls_back(status) & (finite if not all_finite else True)
            if self.settle_steps:
                trusted &= self.latent.steps.numpy() >= self.settle_steps
            self.trusted_rows.update(a, trusted)

        # 6. Commit the step; a frame the filter could not use is not kept, and with settle steps that
        # env's latent restarts (the robot moved under the fallback, so its latent no longer matches).
        u_out = torch.from_numpy(u).to(dtype=u_ref.dtype, device=u_ref.device, copy=True)  # not diagnostics.u
        if all_finite and not any_unlike:
            self.latent.commit(x, u_out, latents=latents)
        else:
            unusable = lost_frame | unlike_data
            any_unusable = bool(unusable.any())
            valid = torch.from_numpy(~unusable) if any_unusable else None
            self.latent.commit(x, u_out, valid=valid, latents=latents)
            if self.settle_steps and any_unusable:
                self.latent.reset(torch.from_numpy(np.flatnonzero(unusable)))
            barrier = np.where(lost_frame, np.nan, barrier)
        diagnostics = BatchDiagnostics(  # residuals and slack at the applied u, NaN where not finite
            u_ref=u_ref_np,
            u=u,
            status=status,
            solver=projection.solver,
            barrier=barrier,
            constraint=(a, b, r),
            nonfinite=None if all_finite else nonfinite,
            box=(self.qp.low, self.qp.high),
            step_time_s=time.perf_counter() - start,
            solve_time_s=projection.solve_time_s,
        )
        return u_out, diagnostics

    def filter_latents(
        self,
        x: torch.Tensor,
        u_ref: torch.Tensor,
        u_prev: torch.Tensor | None = None,
        trusted_rows: TrustedRows | None = None,
        tightening: np.ndarray | None = None,
    ) -> tuple[torch.Tensor, np.ndarray, np.ndarray]:
        """Steps 3-5 of ``filter`` at given latents instead of camera frames: the constraint, the QP and the
        fallback on B, for a world model's imagined states (``idbf_lr.eval.imagined_loop``). Every latent
        counts as settled; nothing is committed to the tracker.

        Args:
            x: ``(N, d)`` latents.
            u_ref: ``(N, m)`` reference actions, env action units.
            u_prev: ``(N, m)`` the previous applied actions (a constant fallback's held dimensions).
            trusted_rows: the ``"ascent"`` fallback's memory of these ``N`` trajectories (read, then updated
                with the latents it trusts); ``None``: it follows ``dB/dx g`` at the current latent.
            tightening: ``(N,)`` 1/s added to the constraint's offset (``BarrierRateObserver.current``: the
                disturbance observed on the real steps); ``None``: none.

        Returns:
            ``u (N, m)`` (``u_ref``'s dtype), ``B(x) (N,)`` float64 and the ``(N,)`` int64 status codes.
        """
        barrier_t, lie_f_t, lie_g_t = evaluate_lie_derivatives(self.model, x)
        barrier, lie_f, lie_g = (as_float64_numpy(t) for t in (barrier_t, lie_f_t, lie_g_t))
        u_ref_np = as_float64_numpy(u_ref)
        finite = np.isfinite(barrier) & np.isfinite(lie_f) & np.isfinite(lie_g).all(axis=1)
        finite &= np.isfinite(u_ref_np).all(axis=1)
        a, b = qp_constraint(barrier, lie_f, lie_g, self.class_k)
        if tightening is not None:
            b = b + np.asarray(tightening, dtype=np.float64)
        a, b = np.where(finite[:, None], a, 0.0), np.where(finite, b, 0.0)
        no = np.zeros(len(a), dtype=bool)
        # Every latent is settled: no answer where B is below the floor, nor a relaxed one (as ``filter``).
        unused = ~finite | (barrier < self.settings.barrier_floor)
        r = np.where(finite[:, None], u_ref_np, 0.0)
        projection = self.qp.solve(r, a, b, checked=True, unused=unused, relax=None if self._relax else False)
        u, status = projection.u, projection.status
        status = decide_fallback(status, ~finite, no, barrier, ~no, self.ood, self.settings.barrier_floor)
        fallen = falls_back(status)
        if fallen.any():
            previous = None if u_prev is None else as_float64_numpy(u_prev)[fallen]
            rows = a[fallen] if trusted_rows is None else trusted_rows.get(fallen, len(fallen))
            u[fallen] = fallback_action(
                u_ref_np[fallen],
                self.qp.low,
                self.qp.high,
                self.fallback,
                previous,
                rows,
                as_float64_numpy(x)[fallen],
                self.bank,
            )
        if trusted_rows is not None:
            trusted_rows.update(a, ~fallen & finite)
        return torch.from_numpy(u).to(u_ref.dtype), barrier, status

    def observed_tightening(self, n: int) -> np.ndarray | None:
        """``(n,)`` the rate observer's tightening as it stands (``BarrierRateObserver.current``), for steps
        imagined from the current one; ``None`` without an observer."""
        return None if self.rate_observer is None else self.rate_observer.current(n)

    def _answers_needed(
        self, barrier: np.ndarray, unusable: np.ndarray | None
    ) -> tuple[np.ndarray | None, np.ndarray | None, np.ndarray | None]:
        """``(settled, unused, relax)`` of a batch for ``BarrierQP.solve`` and ``decide_fallback``: ``settled``
        ``(B,)`` the envs past their settle steps (``None``: all, or no fallback on B applies), ``unused`` the
        envs whose fallback is decided before the projection (``unusable`` input, B below the floor and
        settled; ``None``: none), ``relax`` the envs whose relaxed answer applies if infeasible (``None``: all,
        ``False``: none)."""
        if not self._falls_back_on_b:
            return None, unusable, None
        below = barrier < self.settings.barrier_floor
        if not self.settle_steps:  # every env is settled
            settled, relax = None, None if self._relax else False
        else:
            settled = self.latent.steps.numpy() >= self.settle_steps
            relax = None if self._relax else ~settled
            below &= settled
        if below.any():
            return settled, (below if unusable is None else below | unusable), relax
        return settled, unusable, relax

    def _filter_one_env(
        self, run: GraphRun, u_ref: torch.Tensor, start: float
    ) -> tuple[torch.Tensor, FilterDiagnostics] | None:
        """``filter`` for one env in Python floats, for a step that needs no mask: all finite, the image like
        the data; ``None`` for any other step (``filter`` then takes the NumPy path). A fallback on B (below
        the floor, infeasible) is decided by the same ``decide_fallback`` and ``fallback_action`` on
        one-element arrays. The numbers equal the NumPy path's: the same float64 operations in the same
        order (tests/filters/test_one_env_path.py)."""
        d, m = self._latent_dim, self.qp.action_dim
        if u_ref.dtype not in _EXACT_REFERENCE_DTYPES:  # float16 & co: the NumPy path's two roundings
            return None
        row, r = run.packed.tolist()[0], u_ref.tolist()[0]  # the networks' float32 values, exactly
        if not math.isfinite(sum(row) + sum(r)) or pixels_unlike_data(*row[-3:], self._image_bounds):
            return None
        barrier = row[d]
        a, b = qp_constraint(barrier, row[d + 1], row[d + 2 : d + 2 + m], self.class_k)
        if self.rate_observer is not None:  # the NumPy path's float64 sum, on one-element arrays
            b = b + float(self.rate_observer.tightening(np.array([barrier]))[0])
        below = barrier < self.settings.barrier_floor
        # as ``_answers_needed``: no answer where the fallback on B is decided (or follows infeasibility)
        settled = (below or not self._relax) and (
            not self.settle_steps or int(self.latent.steps.numpy()[0]) >= self.settle_steps
        )
        tic = time.perf_counter()
        projection = self.qp.solve_one(r, a, b, unused=below and settled, relax=self._relax or not settled)
        solve_time_s = time.perf_counter() - tic
        u, status, residual_after = projection.u, projection.status, projection.residual_after
        if below or (status == _RELAXED and not self._relax):
            status, u, residual_after = self._one_env_fallback(
                status, barrier, r, a, b, u, residual_after, row[:d]
            )
        if self.rate_observer is not None:
            self.rate_observer.record(
                np.array([barrier]), np.array([row[d + 1]]), np.array([row[d + 2 : d + 2 + m]]), np.array([u])
            )
        if self.trusted_rows is not None:  # trusted: settled and no fallback
            trusted = not falls_back(np.array([status]))[0]
            if self.settle_steps:
                trusted = trusted and int(self.latent.steps.numpy()[0]) >= self.settle_steps
            self.trusted_rows.update(np.array([a]), np.array([trusted]))
        u_out = tensor_of_floats([u], u_ref.dtype, u_ref.device)
        self.latent.commit_floats(run.latents, run.x, [u])
        scaled = [(ui - ri) / half for ui, ri, half in zip(u, r, self._half_range, strict=True)]
        intervention = ordered_dot(scaled, scaled)  # normalised_intervention, in floats
        diagnostics = OneEnvDiagnostics(
            u_ref=r,
            u=u,
            intervention=intervention,
            status=status,
            step_time_s=time.perf_counter() - start,
            solve_time_s=solve_time_s,
            barrier=barrier,
            residual_before=projection.residual_before,
            residual_after=residual_after,
            slack=max(0.0, -residual_after),  # at the applied action
            solver=projection.solver,
        )
        return u_out, diagnostics

    def _one_env_fallback(
        self,
        status: int,
        barrier: float,
        r: list[float],
        a: list[float],
        b: float,
        u: list[float],
        residual_after: float,
        x: list[float],
    ) -> tuple[int, list[float], float]:
        """The NumPy path's fallback decision for one finite env at latent ``x`` (``decide_fallback``,
        ``fallback_action`` on one-element arrays): ``(status, u, residual_after)``, the QP's where no
        fallback applies."""
        no = np.zeros(1, dtype=bool)
        settled = self.latent.steps.numpy() >= self.settle_steps
        decided = decide_fallback(
            np.array([status]), no, no, np.array([barrier]), settled, self.ood, self.settings.barrier_floor
        )
        if not falls_back(decided)[0]:
            return int(decided[0]), u, residual_after
        u_prev = self.latent.u_prev
        u = fallback_action(
            np.array([r]),
            self.qp.low,
            self.qp.high,
            self.fallback,
            None if u_prev is None else as_float64_numpy(u_prev),
            None if self.trusted_rows is None else self.trusted_rows.get(np.array([0]), 1),
            np.array([x]),
            self.bank,
        )[0].tolist()
        return int(decided[0]), u, ordered_dot(a, u) - b

    def _run_graph(self, image: torch.Tensor, state: torch.Tensor | None) -> GraphRun | None:
        """One call of the traced graph on ``image`` and the tracker's histories; ``None`` without a traced
        step (or once tracing has failed: the filter then stays eager)."""
        if self.traced_step is None:
            return None
        image, x_prevs, u_prevs, oldest = self.latent.histories(image)
        if state is not None:
            state = state.to(device=image.device, dtype=image.dtype)
        inputs = (image, x_prevs, u_prevs, oldest, state)
        try:
            latents, x, packed = self.traced_step.packed_histories(*inputs)
        except TracingError as error:  # a model TorchScript cannot trace: stay eager from now on
            logging.warning("IDBFQPFilter: tracing failed (%s); running the eager model", error)
            self.traced_step = None
            return None
        return GraphRun(latents, x, packed, inputs)

    def _evaluate_networks(
        self, image: torch.Tensor, state: torch.Tensor | None, run: GraphRun | None
    ) -> tuple[torch.Tensor, torch.Tensor | None, np.ndarray, bool]:
        """``x_k (B, d)``, every copy's latents ``(K, B, d)`` for the tracker to keep (``None``: it has
        them), ``[x | B | dB/dx f | dB/dx g | pixel min, max, max - min] (B, d + 5 + m)`` as float64 NumPy
        and whether ``pixel_bounds`` cleared every image (all finite and like the data; the last three columns
        are then the bounds, else each image's own range): from the traced graph's ``run`` where there is
        one, else eager PyTorch."""
        if run is None:
            return self._evaluate_eagerly(image, state)
        latents, x, packed = run.latents, run.x, run.packed
        values = packed.numpy()  # the graph's own float64 output, nothing else holds it
        if not self._bounds_flag(values[0, -3:].tolist()):
            return x, latents, values, True
        if values.shape[0] > 1:  # which image: its own range
            values[:, -3:] = as_float64_numpy(pixel_range(image))
        if not np.isfinite(values[:, -3:]).all():  # NaN/inf pixels: encode the cleaned image
            image, *rest = run.inputs
            clean = torch.nan_to_num(image, nan=0.0, posinf=1.0, neginf=0.0)
            latents, x, packed = self.traced_step.packed_histories(clean, *rest)
            values = np.concatenate([as_float64_numpy(packed)[:, :-3], values[:, -3:]], axis=1)
        return x, latents, values, False

    def _evaluate_eagerly(
        self, image: torch.Tensor, state: torch.Tensor | None
    ) -> tuple[torch.Tensor, None, np.ndarray, bool]:
        """``_evaluate_networks`` without a traced graph."""
        pixels = pixel_bounds(image)
        cleared = not self._bounds_flag(pixels[0].tolist())
        if not cleared:
            pixels = pixel_range(image)
            if not torch.isfinite(pixels).all():  # keep the encoder's input sane
                image = torch.nan_to_num(image, nan=0.0, posinf=1.0, neginf=0.0)
        x = self.latent.encode(image, state)
        barrier, lie_f, lie_g = evaluate_lie_derivatives(self.model, x)
        packed = torch.cat([x, barrier[:, None], lie_f[:, None], lie_g, pixels.to(x.dtype)], dim=1)
        return x, None, as_float64_numpy(packed), cleared

    def _bounds_flag(self, bounds: list[float]) -> bool:
        """Whether ``pixel_bounds``' ``[low, high, spread]`` (any row) leave an image possibly unlike the data or
        not finite: where they do not, every image is like the data and finite."""
        low, high, spread = bounds
        return not math.isfinite(low + high + spread) or bool(
            pixels_unlike_data(low, high, spread, self._image_bounds)
        )

    def checked_image(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        """``batch[image_key]`` as ``(B, C, H, W)``; a one-line ValueError for a missing key or a wrong shape."""
        if self.image_key not in batch:
            raise ValueError(f"observation has no '{self.image_key}' (keys: {sorted(batch)})")
        image = torch.as_tensor(batch[self.image_key])
        if image.ndim == 3:
            image = image.unsqueeze(0)
        expected = self._image_shape
        if image.ndim != 4 or (expected and tuple(image.shape[1:]) != expected):
            want = f"(B, {', '.join(map(str, expected))})" if expected else "(B, C, H, W)"
            hint = (
                " (channels last? permute to (B, C, H, W))"
                if image.ndim == 4 and image.shape[-1] in (1, 3, 4)
                else ""
            )
            raise ValueError(f"'{self.image_key}' must have shape {want}, got {tuple(image.shape)}{hint}")
        return image


class TracingError(RuntimeError):
    """``torch.jit.trace`` could not trace the model (not raised for bad inputs to a traced graph)."""


def pixel_range(image: torch.Tensor) -> torch.Tensor:
    """``(B, 3)`` float32 ``[min, max, max - min]`` of each ``image (B, C, H, W)``'s pixels: finite exactly when
    every pixel is (``amin``/``amax`` propagate NaN and show an infinity); with ``outcome.pixels_unlike_data``
    they say whether an image is unlike the data, as ``images_unlike_data`` does in float32."""
    flat = image.reshape(image.shape[0], -1)
    low, high = flat.amin(dim=1).float(), flat.amax(dim=1).float()
    return torch.stack([low, high, high - low], dim=1)


def pixel_bounds(image: torch.Tensor) -> torch.Tensor:
    """``(B, 3)`` float32 ``[low, high, spread]``, the same in every row: bounds on every image's pixel range at
    a fraction of ``pixel_range``'s cost. ``low``/``high``: the whole batch's smallest/largest pixel (NaN/inf
    where any pixel is); ``spread``: the smallest max - min of every 8th row of an image (at most any image's
    max - min). With ``outcome.pixels_unlike_data`` the bounds clear every image they find like the data (each
    image's range lies inside them); where they flag one, only ``pixel_range`` says which. One env:
    ``pixel_range`` itself."""
    if image.shape[0] == 1:
        return pixel_range(image)
    low, high = image.amin().float(), image.amax().float()  # two whole-batch reductions: one pass each, cheap
    rows = image[:, :, ::8]
    spread = (rows.amax(dim=(1, 2, 3)) - rows.amin(dim=(1, 2, 3))).amin().float()
    return torch.stack([low, high, spread]).expand(image.shape[0], 3)


def encode_copies(
    model: nn.Module,
    image: torch.Tensor,
    x_prevs: torch.Tensor,
    u_prevs: torch.Tensor,
    state: torch.Tensor | None = None,
) -> torch.Tensor:
    """``latents (K, B, d)``, ``latents[k] = E(I, x_prevs[k], u_prevs[k])`` for ``image (B, C, H, W)``,
    ``x_prevs (K, B, d)``, ``u_prevs (K, B, m)`` and, for an encoder with proprioception, the raw ``state
    (B, s)``: one ``encode`` for ``K = 1``, else one CNN pass through ``encode_histories`` when the model
    has it."""
    extra = {} if state is None else {"state": state}
    if x_prevs.shape[0] == 1:
        return model.encode(image, x_prevs[0], u_prevs[0], **extra).unsqueeze(0)
    if callable(getattr(model, "encode_histories", None)):
        return model.encode_histories(image, x_prevs, u_prevs, **extra)
    return torch.stack(
        [model.encode(image, xp, up, **extra) for xp, up in zip(x_prevs, u_prevs, strict=True)]
    )


class StepGraph(nn.Module):
    """One filter step's networks: ``(image (B, C, H, W), x_prevs (K, B, d), u_prevs (K, B, m), oldest (B,)
    int64[, state (B, s)]) -> (latents (K, B, d), x (B, d), packed (B, d + 5 + m) float64)``.

    ``latents = encode_copies(...)`` for the ``K`` copies of a ``LatentTracker`` (one CNN pass
    through ``encode_histories`` when the model has it; ``K = 1``: one ``encode``), ``x[b] =
    latents[oldest[b], b]`` the reported copy (returned on its own too, for the tracker to keep), and
    ``packed = [x | B(x) | dB/dx f | dB/dx g | pixel min, max, max - min]`` with ``pixel_bounds(image)`` of the
    image as given (one env: its exact range; a batch: bounds on each image's), in float64 (the networks'
    values exactly), so NumPy reads everything without a copy. ``state``: the raw observed state, for an
    encoder with proprioception.
    """

    def __init__(self, model: nn.Module) -> None:
        super().__init__()
        self.model = model

    def forward(
        self,
        image: torch.Tensor,
        x_prevs: torch.Tensor,
        u_prevs: torch.Tensor,
        oldest: torch.Tensor,
        state: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        # Before the CNN, while the image may still be in the cache (after it, the reductions read memory).
        pixels = pixel_bounds(image)
        latents = encode_copies(self.model, image, x_prevs, u_prevs, state)
        if latents.shape[0] == 1:
            x = latents[0]
        else:
            index = oldest.reshape(1, -1, 1).expand(1, latents.shape[1], latents.shape[2])
            x = latents.gather(0, index).squeeze(0)
        barrier, grad = self.model.barrier_with_gradient(x)
        f, g = self.model.dynamics(x)
        lie_f, lie_g = lie_derivatives(grad, f, g)
        packed = torch.cat([x, barrier.reshape(-1, 1), lie_f.unsqueeze(1), lie_g, pixels.to(x.dtype)], dim=1)
        return latents, x, packed.double()  # float64: NumPy reads it without a copy


class TracedFilterStep:
    """A filter step's networks (``StepGraph``) as one frozen TorchScript graph per input shape.

    ``packed_histories(image, x_prevs, u_prevs, oldest, state)`` runs ``StepGraph``; ``packed(image,
    x_prev, u_prev, state)`` is its one-copy form and returns the packed
    ``(B, d + 5 + m)`` float64 tensor; calling the object returns ``(x (B, d), B (B,), dB/dx f (B,), dB/dx g
    (B, m))``, float64 views of ``packed``'s output.

    One graph per (shapes, dtype, device) of the inputs; the model must be in eval mode.
    """

    def __init__(self, model: nn.Module) -> None:
        if not self.supports(model):
            raise TypeError(
                f"{type(model).__name__} cannot be traced: it needs to be an nn.Module with encode, "
                "barrier_with_gradient and dynamics"
            )
        self.model = model
        self._graphs: dict[tuple, torch.jit.ScriptModule] = {}
        self.refresh()

    @staticmethod
    def supports(model: object) -> bool:
        """True for an ``nn.Module`` with ``encode``, ``barrier_with_gradient`` and ``dynamics`` (an encoder
        that reads the state gets it as a graph input; several latent copies run inside the graph)."""
        return isinstance(model, nn.Module) and all(
            callable(getattr(model, n, None)) for n in ("encode", "barrier_with_gradient", "dynamics")
        )

    def _weight_versions(self) -> list[int]:
        # In-place updates bump _version; `param.data = ...` and `module.to(...)` move data_ptr.
        return [*map(_version, self._tensors), *map(operator.call, self._data_ptrs)]

    def weights_changed(self) -> bool:
        """True when a weight changed in place since the graphs were frozen (the next call rebuilds them)."""
        return self._weight_versions() != self._versions

    def refresh(self) -> None:
        """Forget every graph and re-list the weights: call after replacing parameter *objects*
        (``load_state_dict(..., assign=True)``, swapping a submodule), which no version check sees."""
        self._graphs.clear()
        self._tensors = [*self.model.parameters(), *self.model.buffers()]  # a module walk costs 0.2 ms
        self._data_ptrs = [t.data_ptr for t in self._tensors]  # bound: 30 % faster than a methodcaller
        self._versions = self._weight_versions()

    def __call__(
        self,
        image: torch.Tensor,
        x_prev: torch.Tensor,
        u_prev: torch.Tensor,
        state: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """``x (B, d)``, ``B (B,)``, ``dB/dx f (B,)``, ``dB/dx g (B, m)`` (views of ``packed``'s output)."""
        d, m = x_prev.shape[1], u_prev.shape[1]
        x, barrier, lie_f, lie_g, _ = torch.split(
            self.packed(image, x_prev, u_prev, state), [d, 1, 1, m, 3], dim=1
        )
        return x, barrier.squeeze(1), lie_f.squeeze(1), lie_g

    def packed(
        self,
        image: torch.Tensor,
        x_prev: torch.Tensor,
        u_prev: torch.Tensor,
        state: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """``[x | B | dB/dx f | dB/dx g | pixel min, max, max - min]`` as one ``(B, d + 5 + m)`` tensor, from one
        recursion: ``x_prev (B, d)``, ``u_prev (B, m)``."""
        oldest = torch.zeros(image.shape[0], dtype=torch.long, device=image.device)
        return self.packed_histories(image, x_prev[None], u_prev[None], oldest, state)[2]

    def packed_histories(
        self,
        image: torch.Tensor,
        x_prevs: torch.Tensor,
        u_prevs: torch.Tensor,
        oldest: torch.Tensor,
        state: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``StepGraph``'s ``(latents (K, B, d), x (B, d), packed (B, d + 5 + m))`` from ``K`` copies of the
        recursion; ``latents`` and ``x`` are the graph's own outputs, for the tracker to keep."""
        versions = self._weight_versions()
        if versions != self._versions:  # weights changed in place: the frozen copies are stale
            self._graphs.clear()
            self._versions = versions
        state_shape = None if state is None else state.shape
        key = (image.shape, x_prevs.shape, state_shape, image.dtype, image.device)
        inputs = (
            (image, x_prevs, u_prevs, oldest) if state is None else (image, x_prevs, u_prevs, oldest, state)
        )
        graph = self._graphs.get(key)
        if graph is None:
            graph = self._graphs[key] = self._new_graph(inputs)
        # The outputs become the tracker's state, updated in place later: never inference tensors. The
        # frozen graph's weights are constants, so it records no autograd graph unless an input asks for it.
        if (
            torch.is_inference_mode_enabled()
            or image.requires_grad
            or (state is not None and state.requires_grad)
        ):
            with torch.inference_mode(False), torch.no_grad():
                return graph.forward(*inputs)
        return graph.forward(*inputs)  # not graph(...): nn.Module's call machinery costs microseconds

    def _new_graph(self, inputs: tuple[torch.Tensor, ...]) -> torch.jit.ScriptModule:
        """The frozen graph for these inputs' shapes, run once to check its output shapes (fixed by them)."""
        image, x_prevs, u_prevs = inputs[:3]
        with torch.inference_mode(False), torch.no_grad():
            try:
                graph = self._trace(inputs)
            except (RuntimeError, TypeError) as error:
                raise TracingError(str(error).splitlines()[0] if str(error) else repr(error)) from error
            latents, x, packed = graph(*inputs)
        width = x_prevs.shape[2] + 5 + u_prevs.shape[2]
        if (
            packed.shape != (image.shape[0], width)
            or latents.shape != x_prevs.shape
            or x.shape != x_prevs.shape[1:]
        ):
            raise ValueError(
                f"traced step returned shapes {tuple(latents.shape)}, {tuple(x.shape)}, {tuple(packed.shape)}, "
                f"expected {tuple(x_prevs.shape)}, {tuple(x_prevs.shape[1:])}, ({image.shape[0]}, {width})"
            )
        return graph

    def _trace(self, inputs: tuple[torch.Tensor, ...]) -> torch.jit.ScriptModule:
        if self.model.training:
            raise RuntimeError("TracedFilterStep needs the model in eval mode (call model.eval())")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", category=torch.jit.TracerWarning)
            warnings.simplefilter("ignore", category=DeprecationWarning)
            traced = torch.jit.trace(StepGraph(self.model).eval(), inputs, check_trace=False)
            return torch.jit.freeze(traced)


_RELAXED = int(FilterStatus.RELAXED)
# Reference dtypes whose action the one-env path rounds exactly as the NumPy path does.
_EXACT_REFERENCE_DTYPES = (torch.float32, torch.float64)
_version = operator.attrgetter("_version")
