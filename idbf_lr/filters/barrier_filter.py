"""The iDBF-QP filter: latent state -> barrier constraint (dB/dx f, dB/dx g) -> PIQP projection of u_ref.

Data flow: env -> dataset -> trainer -> checkpoint -> **filter** -> env. It evaluates a trained model
through the ``LatentBarrierModel`` protocol and never trains, saves or loads anything.

Each step, for ``B`` envs:

1. ``x_k = E(I_k, x_{k-1}, u_{k-1})`` (``LatentTracker``);
2. ``B(x_k)``, ``dB/dx`` (closed form where the model offers it, else autograd), ``f(x_k)``, ``g(x_k)``;
3. the constraint ``dB/dx (f + g u) + gamma(B) >= 0``, i.e. ``a^T u >= b`` (``certificate.lie``);
4. ``u = argmin ||u - u_ref||^2`` subject to it and the action box (``BarrierQP``);
5. commit ``(x_k, u)`` as the next step's ``(x_{k-1}, u_{k-1})``.

An autograd gradient is taken inside ``torch.inference_mode(False)`` and ``torch.enable_grad()``, so the
filter works under LeRobot's ``with torch.inference_mode(): policy.select_action(...)``.
"""

from __future__ import annotations

import logging
import time

import numpy as np
import torch

from idbf_lr.certificate.class_k import ClassK
from idbf_lr.certificate.k_step import k_step_constraint
from idbf_lr.certificate.lie import evaluate_lie_derivatives, qp_constraint
from idbf_lr.certificate.protocol import LatentBarrierModel
from idbf_lr.filters.diagnostics import FilterDiagnostics, FilterStatus, normalised_intervention
from idbf_lr.filters.fallback import OutOfDistributionConfig, fallback_action
from idbf_lr.filters.latent import FiniteMemoryTracker, LatentTracker
from idbf_lr.filters.qp import BarrierQP, QPConfig, QPResult
from idbf_lr.filters.traced_step import TracedFilterStep, TracingError

_RELAXED = int(FilterStatus.RELAXED)
_OOD_OBSERVATION = int(FilterStatus.OOD_OBSERVATION)
_BELOW_FLOOR = int(FilterStatus.BELOW_FLOOR)
_INFEASIBLE = int(FilterStatus.INFEASIBLE)


CONSTRAINTS = ("lie", "k_step")


def _to_numpy(t: torch.Tensor) -> np.ndarray:
    return t.detach().to("cpu", torch.float64).numpy()


class IDBFQPFilter:
    """The paper's iDBF-QP filter for a batch of envs (an ``ActionFilter``).

    Args:
        model: trained barrier model (``LatentBarrierModel``); put it in eval mode.
        action_low, action_high: ``(m,)`` action box, env action units.
        qp_config: QP settings and NaN fallback.
        class_k: the ``gamma`` of the constraint; default
            ``ClassK(alpha=model.alpha, b0=model.filter_margin)``, the margin shipped with the model.
        image_key: observation key of the ``(B, 3, H, W)`` image in ``[0, 1]``.
        trace: run encode, B, dB/dx, f and g as one frozen TorchScript graph (``TracedFilterStep``)
            when the model supports it (the ``idbf`` policy does); same numbers, about 0.2 ms less per
            step at batch 1. ``False`` keeps eager PyTorch (autograd models always use it).
        ood: when to apply ``qp_config.fallback`` instead of the QP's action (default: a constant or
            out-of-range image, B below 0, an infeasible constraint); ``OutOfDistributionConfig.off()``
            is the filter as the paper states it.
        constraint: ``"lie"``, the paper's ``dB/dx (f + g u) >= -gamma(B)``, or ``"k_step"``, the
            discrete condition on the world model's ``horizon_steps``-step prediction, linearised at u_ref
            (``idbf_lr.certificate.k_step``; eager, needs the model's ``predict`` and ``dt``).
        horizon_steps: k of the ``"k_step"`` constraint.
        memory_frames: how many frames the latent remembers (``FiniteMemoryTracker``); 0: unbounded, the
            paper's recursion (``LatentTracker``); ``None``: the model's ``filter_memory_frames`` (0 when it
            has none).

    Out of distribution the filter applies the fallback action (``qp_config.fallback``; default zero:
    stop) and flags the env with ``OOD_OBSERVATION``, ``BELOW_FLOOR`` or ``INFEASIBLE``: far from the data
    B and dB/dx mean nothing, and following them at full speed is worse than doing nothing. A latent
    encoded from an image unlike the data (or a non-finite one) is not kept for the next step; with
    ``settle_steps`` > 0 that env's latent restarts from zeros and settles again once the images are back
    (the robot braked meanwhile, so the latent it held no longer matches it).
    """

    def __init__(
        self,
        model: LatentBarrierModel,
        action_low: np.ndarray | list[float],
        action_high: np.ndarray | list[float],
        qp_config: QPConfig | None = None,
        class_k: ClassK | None = None,
        image_key: str = "observation.image",
        trace: bool = True,
        ood: OutOfDistributionConfig | None = None,
        constraint: str = "lie",
        horizon_steps: int = 10,
        memory_frames: int | None = None,
    ) -> None:
        if constraint not in CONSTRAINTS:
            raise ValueError(f"constraint must be one of {CONSTRAINTS}, got {constraint!r}")
        if constraint == "k_step" and not (
            callable(getattr(model, "predict", None)) and hasattr(model, "dt")
        ):
            raise ValueError(
                "the k_step constraint needs a model with predict(x0, u_seq) and dt (a world model)"
            )
        if horizon_steps < 1:
            raise ValueError(f"horizon_steps must be >= 1, got {horizon_steps}")
        self.model = model
        self.constraint, self.horizon_steps = constraint, horizon_steps
        self.ood = ood if ood is not None else OutOfDistributionConfig()
        self.settle_steps = int(
            self.ood.settle_steps
            if self.ood.settle_steps is not None
            else getattr(model, "filter_settle_steps", 0)
        )
        if memory_frames is None:
            memory_frames = int(getattr(model, "filter_memory_frames", 0))
        if memory_frames < 0:
            raise ValueError(f"memory_frames must be >= 0 (0: unbounded), got {memory_frames}")
        self.memory_frames = memory_frames
        traceable = trace and constraint == "lie" and not memory_frames and TracedFilterStep.supports(model)
        self.traced_step = TracedFilterStep(model) if traceable else None
        if class_k is None:
            class_k = ClassK(alpha=float(model.alpha), b0=float(model.filter_margin))
        self.class_k = class_k
        self.qp = BarrierQP(action_low, action_high, qp_config)
        if self.qp.action_dim != model.action_dim:
            raise ValueError(f"action box has {self.qp.action_dim} dims, the model {model.action_dim}")
        self.image_key = image_key
        self.latent = FiniteMemoryTracker(model, memory_frames) if memory_frames else LatentTracker(model)
        self.networks = (model,) if isinstance(model, torch.nn.Module) else ()

    def reset(self, env_ids: torch.Tensor | list[int] | None = None) -> None:
        """Start new episodes: all envs, or the listed ones."""
        self.latent.reset(env_ids)

    def filter(
        self, batch: dict[str, torch.Tensor], u_ref: torch.Tensor
    ) -> tuple[torch.Tensor, FilterDiagnostics]:
        """Filter ``u_ref (B, m)`` given ``batch[image_key] (B, 3, H, W)``; returns ``u (B, m)`` and diagnostics.

        ``u`` has ``u_ref``'s dtype and device. Never raises on NaN/inf values (see ``QPConfig.fallback``).
        """
        start = time.perf_counter()
        image = self._checked_image(batch)
        # A NaN or inf pixel makes the image's sum non-finite (summed in float32 so fp16 cannot overflow).
        finite_obs = torch.isfinite(image.sum(dim=(1, 2, 3), dtype=torch.float32))
        if not bool(finite_obs.all()):  # keep the encoder's input sane; these envs get the fallback
            image = torch.nan_to_num(image, nan=0.0, posinf=1.0, neginf=0.0)
        unlike_data = self._unlike_data(image) & finite_obs.cpu().numpy()

        # Everything after the networks runs in float64 NumPy: at one env, a dozen torch ops on (1,)
        # tensors cost more than the QP.
        values = None  # (B, d + 2 + m): [x | B | dB/dx f | dB/dx g]
        if self.traced_step is not None:
            image, x_prev, u_prev = self.latent.inputs(image)
            try:
                packed = self.traced_step.packed(image, x_prev, u_prev)
            except TracingError as error:  # a model TorchScript cannot trace: stay eager from now on
                logging.warning("IDBFQPFilter: tracing failed (%s); running the eager model", error)
                self.traced_step = None
            else:
                x = packed[:, : x_prev.shape[1]]
                values = _to_numpy(packed)
        if values is None:
            x = self.latent.encode(image, self.latent.observed_state(batch))
            barrier, lie_f, lie_g = evaluate_lie_derivatives(self.model, x)
            values = _to_numpy(torch.cat([x, barrier[:, None], lie_f[:, None], lie_g], dim=1))
        d = x.shape[1]
        barrier = values[:, d]
        if self.constraint == "lie":
            a, b = qp_constraint(barrier, values[:, d + 1], values[:, d + 2 :], self.class_k)
        else:
            u_model = torch.nan_to_num(u_ref.detach().to(x.device, x.dtype))
            a_k, b_k, _ = k_step_constraint(
                self.model, x, u_model, self.horizon_steps, float(self.model.dt), self.class_k
            )
            a, b = _to_numpy(a_k), _to_numpy(b_k)
        invalid = ~(finite_obs.cpu().numpy() & np.isfinite(values[:, :d]).all(axis=1))

        u_ref_np = _to_numpy(u_ref)
        res = self.qp.solve(u_ref_np, a, b, invalid=invalid)
        self._fall_back_out_of_distribution(res, barrier, a, b, u_ref_np, unlike_data, invalid)
        u = torch.from_numpy(res.u).to(dtype=u_ref.dtype, device=u_ref.device)
        keep = ~(invalid | unlike_data)
        self.latent.commit(x, u, valid=None if keep.all() else torch.from_numpy(keep))
        if self.settle_steps and not keep.all():
            # The robot moved under the fallback while the camera was unusable, so the latent it had no
            # longer matches it: start that env's latent afresh and let it settle, as after a reset.
            lost = np.flatnonzero(~keep)
            self.latent.reset(torch.from_numpy(lost))

        diagnostics = FilterDiagnostics(
            u_ref=torch.from_numpy(u_ref_np),
            u=torch.from_numpy(res.u),
            intervention=torch.from_numpy(
                normalised_intervention(res.u, u_ref_np, self.qp.low, self.qp.high)
            ),
            status=torch.from_numpy(res.status),
            step_time_s=time.perf_counter() - start,
            solve_time_s=res.solve_time_s,
            barrier=torch.from_numpy(np.where(invalid, np.nan, barrier)),
            residual_before=torch.from_numpy(res.residual_before),
            residual_after=torch.from_numpy(res.residual_after),
            slack=torch.from_numpy(res.slack),
        )
        return u, diagnostics

    def _checked_image(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        """``batch[image_key]`` as ``(B, C, H, W)``; a one-line ValueError for a missing key or a wrong shape."""
        if self.image_key not in batch:
            raise ValueError(f"observation has no '{self.image_key}' (keys: {sorted(batch)})")
        image = torch.as_tensor(batch[self.image_key])
        if image.ndim == 3:
            image = image.unsqueeze(0)
        expected = tuple(getattr(self.model, "image_shape", ()) or ())
        if image.ndim != 4 or (expected and tuple(image.shape[1:]) != expected):
            want = f"(B, {', '.join(map(str, expected))})" if expected else "(B, C, H, W)"
            hint = (
                " (channels last? permute to (B, C, H, W))"
                if image.ndim == 4 and image.shape[-1] in (1, 3, 4)
                else ""
            )
            raise ValueError(f"'{self.image_key}' must have shape {want}, got {tuple(image.shape)}{hint}")
        return image

    def _unlike_data(self, image: torch.Tensor) -> np.ndarray:
        """``(B,)`` bool: constant images (dead camera) or pixels outside the data's range."""
        ood, flags = self.ood, np.zeros(image.shape[0], dtype=bool)
        if ood.image_range is None and ood.min_image_contrast is None:
            return flags
        # NumPy on the CPU image: ~10 us, where torch reductions cost ~70 us at batch 1.
        flat = image.detach().reshape(image.shape[0], -1).to("cpu", torch.float32).numpy()
        low, high = flat.min(axis=1), flat.max(axis=1)
        if ood.image_range is not None:
            flags |= (low < ood.image_range[0] - 1e-3) | (high > ood.image_range[1] + 1e-3)
        if ood.min_image_contrast is not None:
            flags |= high - low < ood.min_image_contrast
        return flags

    def _fall_back_out_of_distribution(
        self,
        res: QPResult,
        barrier: np.ndarray,
        a: np.ndarray,
        b: np.ndarray,
        u_ref: np.ndarray,
        unlike_data: np.ndarray,
        invalid: np.ndarray,
    ) -> None:
        """Overwrite ``res`` in place where the filter should not trust the QP (see the class docstring)."""
        ood = self.ood
        usable = ~invalid
        status = res.status
        reasons = [(unlike_data & usable, _OOD_OBSERVATION)]
        # A recursive latent needs a few frames from x = 0 before B means anything (settle_steps).
        settled = usable & (self.latent.steps.numpy() >= self.settle_steps)
        if ood.barrier_floor is not None:
            reasons.append((settled & (barrier < ood.barrier_floor), _BELOW_FLOOR))
        if ood.on_infeasible == "fallback":
            reasons.append((settled & (status == _RELAXED), _INFEASIBLE))
        fallback = np.zeros_like(usable)
        for mask, code in reasons:
            new = mask & ~fallback
            status[new] = code
            fallback |= new
        if not fallback.any():
            return
        previous = self.latent.u_prev
        u_prev = (
            None if previous is None or previous.shape[0] != len(fallback) else _to_numpy(previous)[fallback]
        )
        res.u[fallback] = fallback_action(
            u_ref[fallback], self.qp.low, self.qp.high, self.qp.config.fallback, u_prev
        )
        res.residual_after[fallback] = (a[fallback] * res.u[fallback]).sum(axis=1) - b[fallback]
        res.slack[fallback] = np.maximum(0.0, -res.residual_after[fallback])
