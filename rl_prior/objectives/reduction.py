"""How a loss reduces its per-actor terms: ``"mean"``, or ``"sum"`` for callers that normalise over a
global batch (the data-parallel trainer divides by the global actor count)."""

from __future__ import annotations

from typing import Literal

from torch import Tensor

Reduction = Literal["mean", "sum"]


def reduce_actors(per_actor: Tensor, reduction: str) -> Tensor:
    """``per_actor [...]`` reduced to a scalar by ``reduction``."""
    if reduction == "mean":
        return per_actor.mean()
    if reduction == "sum":
        return per_actor.sum()
    raise ValueError(f"reduction must be 'mean' or 'sum', got {reduction!r}")
