"""The extended class-K function gamma of the barrier condition, one value shared by training and filter.

The iDBF trainer uses ``gamma(B) = alpha B`` in its ascent term ``dB/dx (f + g u) + gamma(B) >=
eps_ascent``; the checkpoint carries ``alpha`` and the filter builds its ``ClassK`` from it for the QP
constraint ``dB/dx (f + g u) + gamma(B) >= 0``, so the two cannot drift apart (a pitfall of public
re-implementations: 0.5 B in training, B at run time).

The margin has one name, ``b0``: ``gamma(B) = alpha (B - b0)`` keeps ``B >= b0``. ``ClassK.b0`` and
``SafetyFilteredConfig.b0`` hold it; a checkpoint recommends one as its config's ``filter_margin`` (the
field name saved checkpoints carry). Imports nothing from the project.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TypeVar

import numpy as np
import torch

ArrayT = TypeVar("ArrayT", torch.Tensor, np.ndarray, float)


@dataclass(frozen=True)
class ClassK:
    """Linear extended class-K function with an optional margin: ``gamma(B) = alpha * (B - b0)``.

    Attributes:
        alpha: slope, 1/s (the barrier condition reads ``dB/dt >= -alpha (B - b0)``); > 0.
        b0: margin in units of B. The constraint then keeps ``B >= b0`` rather than ``B >= 0``
            (``b0 = 0`` is the paper; DESIGN.md's prototype needed ``b0 ~ 0.05``). Training keeps 0.
    """

    alpha: float = 1.0
    b0: float = 0.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.alpha) and self.alpha > 0.0):
            raise ValueError(f"ClassK.alpha must be a finite positive number, got {self.alpha!r}")
        if not math.isfinite(self.b0):
            raise ValueError(f"ClassK.b0 must be finite, got {self.b0!r}")

    def __call__(self, barrier: ArrayT) -> ArrayT:
        """``gamma(B)`` elementwise, same type and shape as ``barrier``."""
        return self.alpha * (barrier - self.b0)
