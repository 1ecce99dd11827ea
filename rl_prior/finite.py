"""One cheap finiteness test for the checks that run on every step's tensors."""

from __future__ import annotations

import torch
from torch import Tensor


def all_finite(x: Tensor) -> bool:
    """``isfinite(x).all()`` at the cost of a sum: NaN and inf propagate through it, and an overflowing
    (but finite) sum falls back to the exact test."""
    return bool(torch.isfinite(x.sum())) or bool(torch.isfinite(x).all())
