"""Kinematics of a sampled trajectory: the exact definitions shared by the planner's comfort costs and the
open-loop metrics.

A trajectory is ``xy [..., T, 2]`` at a fixed ``dt`` (the forecasts' 0.5 s), metres. Derivatives are plain
forward differences, so each is exact for the polynomial of its order:

- velocity ``v_{t+1/2} = (x_{t+1} - x_t) / dt`` (``T - 1`` values, at the mid-points);
- acceleration ``a_t = (v_{t+1/2} - v_{t-1/2}) / dt`` at ``t = 1 .. T-2``;
- jerk ``j_{t+1/2} = (a_{t+1} - a_t) / dt`` (``T - 3`` values); ``jerk`` is its magnitude ``||j||`` (m/s^3);
- lateral acceleration at ``t = 1 .. T-2``: the component of ``a_t`` normal to the mean velocity
  ``vbar_t = (v_{t-1/2} + v_{t+1/2}) / 2``, signed left-positive, ``(vbar_t x a_t) / ||vbar_t||``; 0 where
  ``||vbar_t|| < STANDSTILL_SPEED`` (no direction of travel). On a circle of radius ``R`` driven at speed
  ``v`` it is ``v^2 / R`` times ``(sin(phi/2) / (phi/2))^2``, ``phi = v dt / R`` (the chord's shortfall).
"""

from __future__ import annotations

import torch
from torch import Tensor

STANDSTILL_SPEED = 0.1
"""m/s: below it a trajectory has no direction of travel, so no lateral acceleration."""


def velocity(xy: Tensor, dt: float) -> Tensor:
    """``[..., T-1, 2]`` forward-difference velocity at the mid-points (module docstring)."""
    return torch.diff(xy, dim=-2) / dt


def acceleration(xy: Tensor, dt: float) -> Tensor:
    """``[..., T-2, 2]`` acceleration at ``t = 1 .. T-2``."""
    return torch.diff(xy, n=2, dim=-2) / dt**2


def jerk(xy: Tensor, dt: float) -> Tensor:
    """``[..., T-3]`` jerk magnitude ``||j_{t+1/2}||``, m/s^3."""
    return torch.linalg.vector_norm(torch.diff(xy, n=3, dim=-2), dim=-1) / dt**3


def lateral_acceleration(xy: Tensor, dt: float) -> Tensor:
    """``[..., T-2]`` signed lateral acceleration (left positive), m/s^2 (module docstring)."""
    v = velocity(xy, dt)
    vbar = 0.5 * (v[..., 1:, :] + v[..., :-1, :])
    a = acceleration(xy, dt)
    speed = torch.linalg.vector_norm(vbar, dim=-1)
    cross = vbar[..., 0] * a[..., 1] - vbar[..., 1] * a[..., 0]
    moving = speed >= STANDSTILL_SPEED
    return torch.where(moving, cross / speed.clamp_min(STANDSTILL_SPEED), 0.0)


def headings_along(xy: Tensor, initial: Tensor, min_step: float = 0.2) -> Tensor:
    """Heading ``[..., T]`` of a trajectory ``[..., T, 2]``: the direction of each step's displacement, held
    from the last step that moved at least ``min_step`` metres (``initial [...]`` before any moved, and at
    ``t = 0``). The heading at ``t`` is that of the move into ``t``."""
    step = torch.diff(xy, dim=-2)  # [..., T-1, 2]
    moved = torch.linalg.vector_norm(step, dim=-1) >= min_step
    angle = torch.atan2(step[..., 1], step[..., 0])
    angle = torch.cat([initial[..., None].to(angle.dtype).expand(*angle.shape[:-1], 1), angle], -1)
    moved = torch.cat([torch.ones_like(moved[..., :1]), moved], -1)
    idx = torch.arange(moved.shape[-1], device=xy.device).expand_as(moved)
    last = torch.where(moved, idx, 0).cummax(-1).values
    return angle.gather(-1, last)
