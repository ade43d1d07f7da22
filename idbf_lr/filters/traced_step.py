"""The network half of a filter step as a frozen TorchScript graph: encode, B, dB/dx f and dB/dx g.

Data flow: the **filter** stage of env -> dataset -> trainer -> checkpoint -> filter -> env. At the
batch sizes of a control loop the networks cost little arithmetic; most of an eager step is Python
dispatch over some sixty small tensor ops. ``TracedFilterStep`` traces that part once per input shape
(``torch.jit.trace`` + ``torch.jit.freeze``, ~0.1 s, no compiler needed) and then runs it in the
TorchScript interpreter. It needs a model whose ``dB/dx`` needs no autograd: the ``idbf`` policy's
``barrier_with_gradient``. The frozen graph holds a copy of the weights; it is retraced when any
parameter or buffer changed in place (an optimiser step, ``load_state_dict``) or moved (``.data = ``,
``.to(device)``). Replacing parameter objects (``load_state_dict(assign=True)``) needs ``refresh()``.

``torch.jit.trace`` is deprecated in torch 2.10 (kept working; its warning is silenced here). The
alternatives, timed by ``scripts/experiments/filter_step_profile.py`` (docs/BENCHMARKS.md):
``torch.export``'s module is slower than eager, ``torch.compile`` a little faster than TorchScript after
a ~20 s warm-up that needs a C++ compiler.
"""

from __future__ import annotations

import warnings

import torch
from torch import nn

from idbf_lr.certificate.lie import lie_derivatives


class TracingError(RuntimeError):
    """``torch.jit.trace`` could not trace the model (not raised for bad inputs to a traced graph)."""


class StepGraph(nn.Module):
    """``(image (B, 3, H, W), x_prev (B, d), u_prev (B, m)) -> [x | B(x) | dB/dx f | dB/dx g] (B, d + 2 + m)``.

    One packed output, so the filter moves it to NumPy in one conversion.
    """

    def __init__(self, model: nn.Module) -> None:
        super().__init__()
        self.model = model

    def forward(self, image: torch.Tensor, x_prev: torch.Tensor, u_prev: torch.Tensor) -> torch.Tensor:
        x = self.model.encode(image, x_prev, u_prev)
        barrier, grad = self.model.barrier_with_gradient(x)
        f, g = self.model.dynamics(x)
        lie_f, lie_g = lie_derivatives(grad, f, g)
        return torch.cat([x, barrier.reshape(-1, 1), lie_f.unsqueeze(1), lie_g], dim=1)


class TracedFilterStep:
    """Callable ``(image, x_prev, u_prev) -> (x (B, d), B (B,), dB/dx f (B,), dB/dx g (B, m))``; ``packed``
    returns the same as one ``(B, d + 2 + m)`` tensor.

    One frozen graph per (shape, dtype, device) of the inputs; the model must be in eval mode.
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
        """True for an ``nn.Module`` with ``encode``, ``barrier_with_gradient`` and ``dynamics`` whose encoder
        reads only the current frame (``uses_previous_image`` and ``uses_proprio`` false: the graph has no
        I_{k-1} or state input)."""
        return (
            isinstance(model, nn.Module)
            and not getattr(model, "uses_previous_image", False)
            and not getattr(model, "uses_proprio", False)
            and all(
                callable(getattr(model, n, None)) for n in ("encode", "barrier_with_gradient", "dynamics")
            )
        )

    def _weight_versions(self) -> tuple[tuple[int, int], ...]:
        # In-place updates bump _version; `param.data = ...` and `module.to(...)` move data_ptr.
        return tuple((t.data_ptr(), t._version) for t in self._tensors)

    def refresh(self) -> None:
        """Forget every graph and re-list the weights: call after replacing parameter *objects*
        (``load_state_dict(..., assign=True)``, swapping a submodule), which no version check sees."""
        self._graphs.clear()
        self._tensors = [*self.model.parameters(), *self.model.buffers()]  # a module walk costs 0.2 ms
        self._versions = self._weight_versions()

    def __call__(
        self, image: torch.Tensor, x_prev: torch.Tensor, u_prev: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """``x (B, d)``, ``B (B,)``, ``dB/dx f (B,)``, ``dB/dx g (B, m)`` (views of ``packed``'s output)."""
        d = x_prev.shape[1]
        x, barrier, lie_f, lie_g = torch.split(
            self.packed(image, x_prev, u_prev), [d, 1, 1, u_prev.shape[1]], dim=1
        )
        return x, barrier.squeeze(1), lie_f.squeeze(1), lie_g

    def packed(self, image: torch.Tensor, x_prev: torch.Tensor, u_prev: torch.Tensor) -> torch.Tensor:
        """``[x | B | dB/dx f | dB/dx g]`` as one ``(B, d + 2 + m)`` tensor."""
        versions = self._weight_versions()
        if versions != self._versions:  # weights changed in place: the frozen copies are stale
            self._graphs.clear()
            self._versions = versions
        key = (tuple(image.shape), tuple(x_prev.shape), image.dtype, image.device)
        graph = self._graphs.get(key)
        with torch.inference_mode(False), torch.no_grad():
            if graph is None:
                try:
                    graph = self._trace(image, x_prev, u_prev)
                except (RuntimeError, TypeError) as error:
                    raise TracingError(str(error).splitlines()[0] if str(error) else repr(error)) from error
                self._graphs[key] = graph
            packed = graph(image, x_prev, u_prev)
        width = x_prev.shape[1] + 2 + u_prev.shape[1]
        if packed.shape != (image.shape[0], width):
            raise ValueError(
                f"traced step returned shape {tuple(packed.shape)}, expected ({image.shape[0]}, {width})"
            )
        return packed

    def _trace(
        self, image: torch.Tensor, x_prev: torch.Tensor, u_prev: torch.Tensor
    ) -> torch.jit.ScriptModule:
        if self.model.training:
            raise RuntimeError("TracedFilterStep needs the model in eval mode (call model.eval())")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", category=torch.jit.TracerWarning)
            warnings.simplefilter("ignore", category=DeprecationWarning)
            traced = torch.jit.trace(StepGraph(self.model).eval(), (image, x_prev, u_prev), check_trace=False)
            return torch.jit.freeze(traced)
