"""Finiteness tests, and where the library runs them: at the boundaries always, inside a training step only
when asked.

A training step's inputs are checked where they enter (the sample, at ``env.reset``) and its outputs where
they leave (the losses and the gradient norm, in one host sync at the end of the step,
``rl_prior.training.loop``). In between, the checks on what the step computed from those inputs (the mixture
parameters, the sampled actions, the waypoint rewards, the estimator's and the MTP loss's inputs, the
stratification of Rao-Blackwell samples) cannot fail unless the outputs' check fails too; each is a host sync
on a GPU. Inside ``inner_checks_skipped()`` (the loop's step) they are skipped, unless ``RL_PRIOR_DEBUG_CHECKS=1``
is set in the environment (read at every check, so a process can turn them on and off). Outside it (a user
calling the environment, a loss or the mixture directly) every check runs, as always.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
from contextvars import ContextVar

import torch
from torch import Tensor

DEBUG_CHECKS = "RL_PRIOR_DEBUG_CHECKS"
"""Environment variable: ``1`` runs the inner checks inside the training step as well (a debugging aid)."""

_skipping: ContextVar[bool] = ContextVar("rl_prior_inner_checks_skipped", default=False)
"""Inside ``inner_checks_skipped()`` (per thread and task, not process-wide)."""


def all_finite(x: Tensor) -> bool:
    """``isfinite(x).all()`` at the cost of a sum: NaN and inf propagate through it, and an overflowing
    (but finite) sum falls back to the exact test."""
    return bool(torch.isfinite(x.sum())) or bool(torch.isfinite(x).all())


def debug_checks() -> bool:
    """True when ``RL_PRIOR_DEBUG_CHECKS`` is set to anything but ``""`` or ``0``."""
    return os.environ.get(DEBUG_CHECKS, "") not in ("", "0")


def inner_checks() -> bool:
    """Whether a check on a step's intermediate values runs here: always, except inside
    ``inner_checks_skipped()`` without ``RL_PRIOR_DEBUG_CHECKS=1``."""
    return not _skipping.get() or debug_checks()


@contextmanager
def inner_checks_skipped() -> Iterator[None]:
    """The training step's scope: its inputs were checked at the boundary and its outputs are checked after it,
    so the checks between (``inner_checks``) are skipped unless ``RL_PRIOR_DEBUG_CHECKS=1``."""
    token = _skipping.set(True)
    try:
        yield
    finally:
        _skipping.reset(token)
