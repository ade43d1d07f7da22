"""Tensor <-> NumPy / Python-float conversions of a filter step, each the cheapest way we measured.

Right after the networks every torch or NumPy call costs several times what it costs in a loop of its own
(docs/BENCHMARKS.md), so the filter converts once, through NumPy where that is cheaper.
"""

from __future__ import annotations

import numpy as np
import torch


def as_float64_numpy(t: torch.Tensor) -> np.ndarray:
    """``t`` as a new float64 NumPy array: one NumPy conversion for a CPU tensor of a dtype NumPy knows."""
    if t.device.type == "cpu" and t.dtype in _NUMPY_FLOATS:
        return t.detach().numpy().astype(np.float64)
    return t.detach().to("cpu", torch.float64).numpy()


_NUMPY_FLOATS = (torch.float32, torch.float64, torch.float16)


def tensor_of_floats(rows: list, dtype: torch.dtype, device: torch.device) -> torch.Tensor:
    """``torch.tensor(rows, dtype=dtype, device=device)``; on the CPU, for a dtype NumPy knows, through a NumPy
    array (half the time of ``torch.tensor`` right after the networks)."""
    if device.type == "cpu" and dtype in _NUMPY_FLOATS:
        return torch.from_numpy(np.array(rows, dtype=_NUMPY_DTYPES[dtype]))
    return torch.tensor(rows, dtype=dtype, device=device)


_NUMPY_DTYPES = {torch.float32: np.float32, torch.float64: np.float64, torch.float16: np.float16}


def ordered_dot(x: list[float], y: list[float]) -> float:
    """``sum_i x_i y_i`` in order from 0.0, as NumPy sums fewer than 8 terms (``(a * u).sum(axis=1)``): the
    one-env path's float sums equal the batched NumPy path's."""
    total = 0.0
    for xi, yi in zip(x, y, strict=True):
        total += xi * yi
    return total
