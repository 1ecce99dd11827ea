"""The learning rate at each optimisation step: linear warm-up, then cosine decay (or constant).

A function of the step alone, so a resumed run follows the same schedule bit for bit without a scheduler
state in the checkpoint.
"""

from __future__ import annotations

import math

from rl_prior.config import SCHEDULES


def learning_rate(
    step: int, lr: float, steps: int, schedule: str = "cosine", warmup_steps: int = 0, min_lr_ratio: float = 0.05
) -> float:
    """The rate of optimisation step ``step`` (0-based) of ``steps``.

    ``cosine``: ``lr (step + 1) / warmup_steps`` during the warm-up, then
    ``lr (m + (1 - m) (1 + cos(pi p)) / 2)`` with ``p`` the fraction of the remaining steps done and
    ``m = min_lr_ratio``: from ``lr`` down to ``m lr`` at the last step. ``constant``: ``lr``.
    """
    if schedule not in SCHEDULES:
        raise ValueError(f"optim.schedule must be one of {SCHEDULES}, got {schedule!r}")
    if schedule == "constant":
        return lr
    if step < warmup_steps:
        return lr * (step + 1) / warmup_steps
    decay_steps = max(steps - warmup_steps - 1, 1)
    p = min((step - warmup_steps) / decay_steps, 1.0)
    return lr * (min_lr_ratio + (1.0 - min_lr_ratio) * 0.5 * (1.0 + math.cos(math.pi * p)))
