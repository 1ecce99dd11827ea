"""How a loss reduces its per-actor terms: ``"mean"``, or ``"sum"`` for callers that normalise over a
global batch (the data-parallel trainer divides by the global actor count).

Each ``loss_<name>`` term comes with its denominator ``denominator_<name>`` (``denominator_key``), a count
of this process's batch: the trainer sums terms and denominators over processes and divides, whatever the
loss, so it names no loss key. A term that is already a mean has denominator 1 (the trainer then averages
it over processes).
"""

from __future__ import annotations

from typing import Literal

import torch
from torch import Tensor

Reduction = Literal["mean", "sum"]

LOSS_PREFIX = "loss_"
"""TorchRL's convention: a loss module's terms to optimise are its ``loss_*`` entries."""


def reduce_actors(per_actor: Tensor, reduction: str) -> Tensor:
    """``per_actor [...]`` reduced to a scalar by ``reduction``."""
    if reduction == "mean":
        return per_actor.mean()
    if reduction == "sum":
        return per_actor.sum()
    raise ValueError(f"reduction must be 'mean' or 'sum', got {reduction!r}")


def denominator_key(term: str) -> str:
    """The key of the denominator of the term ``loss_<name>``: ``denominator_<name>``."""
    if not term.startswith(LOSS_PREFIX):
        raise ValueError(f"a loss term's key starts with {LOSS_PREFIX!r}, got {term!r}")
    return "denominator_" + term[len(LOSS_PREFIX) :]


def denominator(count: Tensor | float, reduction: str, like: Tensor) -> Tensor:
    """The denominator of a term reduced by ``reduction`` over ``count`` actors: ``count`` for ``"sum"``,
    1 for ``"mean"`` (already divided); a detached scalar in ``like``'s dtype and device."""
    if reduction not in ("mean", "sum"):
        raise ValueError(f"reduction must be 'mean' or 'sum', got {reduction!r}")
    value = count if reduction == "sum" else 1.0
    return torch.as_tensor(value, dtype=like.dtype, device=like.device).detach().clone()
