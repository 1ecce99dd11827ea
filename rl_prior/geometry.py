"""Frames. World frame: the dataset's city frame. Actor frame: origin at the actor's current position, +x along
its heading, +y to its left, metres. A pose is ``(x, y, heading)`` of the actor frame in the world frame."""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

Array = np.ndarray | Tensor


def _rot(heading: Array) -> tuple[Array, Array]:
    lib = torch if isinstance(heading, Tensor) else np
    return lib.cos(heading), lib.sin(heading)


def world_to_actor(points: Array, pose: Array) -> Array:
    """World points ``[..., 2]`` -> actor frame of ``pose [..., 3]`` (broadcast over leading dims)."""
    c, s = _rot(pose[..., 2])
    dx = points[..., 0] - pose[..., 0]
    dy = points[..., 1] - pose[..., 1]
    lib = torch if isinstance(points, Tensor) else np
    return lib.stack([c * dx + s * dy, -s * dx + c * dy], -1)


def actor_to_world(points: Array, pose: Array) -> Array:
    """Actor-frame points ``[..., 2]`` -> world frame; the inverse of ``world_to_actor``."""
    c, s = _rot(pose[..., 2])
    x, y = points[..., 0], points[..., 1]
    lib = torch if isinstance(points, Tensor) else np
    return lib.stack([c * x - s * y + pose[..., 0], s * x + c * y + pose[..., 1]], -1)


def wrap_angle(angle: Array) -> Array:
    """Angle to ``[-pi, pi)``."""
    return (angle + np.pi) % (2 * np.pi) - np.pi
