"""The ground-truth high-level action of a future trajectory: straight / left / right / stationary.

Thresholds (on the logged future, actor frame, over the horizon that is logged):

- ``STATIONARY`` if the last logged waypoint is less than ``STATIONARY_DISPLACEMENT_M`` = 2 m from the
  current position;
- else ``LEFT`` if the heading at the last logged waypoint turned by more than ``TURN_HEADING_RAD`` = 30
  degrees to the left (counter-clockwise), ``RIGHT`` if by more than 30 degrees to the right;
- else ``STRAIGHT`` (lane changes and gentle curves included).

``UNKNOWN`` when less than ``MIN_LABEL_HORIZON_S`` = 2 s of future is logged (too little to tell a turn).
"""

from __future__ import annotations

import numpy as np

from rl_prior.actions import Action
from rl_prior.geometry import wrap_angle

STATIONARY_DISPLACEMENT_M = 2.0
TURN_HEADING_RAD = np.pi / 6
MIN_LABEL_HORIZON_S = 2.0


def action_labels(future: np.ndarray, future_heading: np.ndarray, valid: np.ndarray, waypoint_dt: float) -> np.ndarray:
    """Labels ``[B]`` int64 of actor-frame futures.

    Args:
        future: ``[B, T, 2]`` waypoints in the actor frame (waypoint 0 is the current position).
        future_heading: ``[B, T]`` headings relative to the current heading (radians).
        valid: ``[B, T]`` bool.
        waypoint_dt: seconds between waypoints.
    """
    b, t = valid.shape
    steps = np.arange(t)
    last = np.where(valid, steps, -1).max(axis=1)  # [B] index of the last logged waypoint
    rows = np.arange(b)
    end = future[rows, np.maximum(last, 0)]
    turn = wrap_angle(future_heading[rows, np.maximum(last, 0)])
    labels = np.full(b, Action.STRAIGHT, dtype=np.int64)
    labels[turn > TURN_HEADING_RAD] = Action.LEFT
    labels[turn < -TURN_HEADING_RAD] = Action.RIGHT
    labels[np.linalg.norm(end, axis=-1) < STATIONARY_DISPLACEMENT_M] = Action.STATIONARY
    labels[last * waypoint_dt < MIN_LABEL_HORIZON_S - 1e-9] = Action.UNKNOWN
    return labels
