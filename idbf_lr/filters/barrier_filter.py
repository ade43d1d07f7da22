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
from idbf_lr.certificate.lie import evaluate_lie_derivatives, qp_constraint
from idbf_lr.certificate.protocol import LatentBarrierModel
from idbf_lr.filters.diagnostics import FilterDiagnostics, normalised_intervention
from idbf_lr.filters.latent import LatentTracker
from idbf_lr.filters.qp import BarrierQP, QPConfig
from idbf_lr.filters.traced_step import TracedFilterStep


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
    ) -> None:
        self.model = model
        self.traced_step = TracedFilterStep(model) if trace and TracedFilterStep.supports(model) else None
        if class_k is None:
            class_k = ClassK(alpha=float(model.alpha), b0=float(model.filter_margin))
        self.class_k = class_k
        self.qp = BarrierQP(action_low, action_high, qp_config)
        if self.qp.action_dim != model.action_dim:
            raise ValueError(f"action box has {self.qp.action_dim} dims, the model {model.action_dim}")
        self.image_key = image_key
        self.latent = LatentTracker(model)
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
        image = batch[self.image_key]
        if image.ndim == 3:
            image = image.unsqueeze(0)
        # A NaN or inf pixel makes the image's sum non-finite (summed in float32 so fp16 cannot overflow).
        finite_obs = torch.isfinite(image.sum(dim=(1, 2, 3), dtype=torch.float32))
        if not bool(finite_obs.all()):  # keep the encoder's input sane; these envs get the fallback
            image = torch.nan_to_num(image, nan=0.0, posinf=1.0, neginf=0.0)

        # Everything after the networks runs in float64 NumPy: at one env, a dozen torch ops on (1,)
        # tensors cost more than the QP.
        values = None  # (B, d + 2 + m): [x | B | dB/dx f | dB/dx g]
        if self.traced_step is not None:
            image, x_prev, u_prev = self.latent.inputs(image)
            try:
                packed = self.traced_step.packed(image, x_prev, u_prev)
            except RuntimeError as error:  # a model TorchScript cannot trace: stay eager from now on
                logging.warning("IDBFQPFilter: tracing failed (%s); running the eager model", error)
                self.traced_step = None
            else:
                x = packed[:, : x_prev.shape[1]]
                values = _to_numpy(packed)
        if values is None:
            x = self.latent.encode(image)
            barrier, lie_f, lie_g = evaluate_lie_derivatives(self.model, x)
            values = _to_numpy(torch.cat([x, barrier[:, None], lie_f[:, None], lie_g], dim=1))
        d = x.shape[1]
        barrier = values[:, d]
        a, b = qp_constraint(barrier, values[:, d + 1], values[:, d + 2 :], self.class_k)
        invalid = ~(finite_obs.cpu().numpy() & np.isfinite(values[:, :d]).all(axis=1))

        u_ref_np = _to_numpy(u_ref)
        res = self.qp.solve(u_ref_np, a, b, invalid=invalid)
        u = torch.from_numpy(res.u).to(dtype=u_ref.dtype, device=u_ref.device)
        self.latent.commit(x, u, valid=None if not invalid.any() else torch.from_numpy(~invalid))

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
