"""The ground-truth high-level action of an actor's future, as stored under ``keys.ACTION_LABEL``.

The integer codes are defined here once; the thresholds that assign them (how far is "stationary", how much
heading change is a "turn", how much logged future is needed to tell) belong to the labeller in the data
pipeline, which documents them. The paper (section V-A) breaks every forecasting metric down by straight /
left / right and omits stationary and near-stationary actors; ``UNKNOWN`` marks futures too short to label.

This module imports nothing from ``rl_prior`` so the data pipeline can depend on it freely.
"""

from __future__ import annotations

from enum import IntEnum


class Action(IntEnum):
    """Ground-truth high-level action of an actor's logged future (``keys.ACTION_LABEL``, int64)."""

    UNKNOWN = -1  # too little logged future to label
    STRAIGHT = 0
    LEFT = 1
    RIGHT = 2
    STATIONARY = 3

    @property
    def label(self) -> str:
        """Lower-case name, as used in metric keys and table headers (``"straight"``)."""
        return self.name.lower()


MOVING_ACTIONS: tuple[Action, ...] = (Action.STRAIGHT, Action.LEFT, Action.RIGHT)
"""The actions the paper's forecasting metrics are broken down by (stationary omitted)."""
