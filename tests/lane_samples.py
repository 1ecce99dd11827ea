"""Hand-built per-actor samples for the environment tests: lane rectangles on a coarse actor-frame grid.

The grid is 1 m/pixel over x in [-10, 40), y in [-10, 10), so a point's pixel is read off its coordinates
and every expected reward below can be worked out by hand.
"""

from __future__ import annotations

import torch
from tensordict import TensorDict
from torch import Tensor

from rl_prior import keys
from rl_prior.grid import RasterGrid

GRID = RasterGrid(x_min=-10.0, x_max=40.0, y_min=-10.0, y_max=10.0, resolution=1.0)
H = 4  # history steps
F = 3  # history features (x, y, heading)


def lane_mask(rects: list[tuple[float, float, float, float]], grid: RasterGrid = GRID) -> Tensor:
    """``[X, Y]`` bool mask of the pixels whose centre lies in any rectangle ``(x0, x1, y0, y1)`` (metres)."""
    centres = grid.pixel_centers()
    mask = torch.zeros(grid.shape, dtype=torch.bool)
    for x0, x1, y0, y1 in rects:
        x, y = centres[..., 0], centres[..., 1]
        mask |= (x >= x0) & (x < x1) & (y >= y0) & (y < y1)
    return mask


def make_sample(
    masks: Tensor, future: Tensor, future_valid: Tensor | None = None, grid: RasterGrid = GRID
) -> TensorDict:
    """A per-actor sample ``[B]`` from masks ``[B, X, Y]`` and ground truth ``future [B, T, 2]``.

    The context is a constant-velocity history consistent with the ground truth's first step, and a one-
    channel raster showing the same lanes (what a policy would read).
    """
    B, T, _ = future.shape
    if future_valid is None:
        future_valid = torch.ones(B, T, dtype=torch.bool)
    velocity = future[:, 1] - future[:, 0] if T > 1 else torch.zeros(B, 2)
    steps = torch.arange(-H + 1, 1, dtype=torch.float32)  # oldest first, ending at the present (0)
    history_xy = future[:, :1] + steps.view(1, H, 1) * velocity.view(B, 1, 2)
    history = torch.cat([history_xy, torch.zeros(B, H, 1)], -1)
    return TensorDict(
        {
            keys.HISTORY: history,
            keys.HISTORY_VALID: torch.ones(B, H, dtype=torch.bool),
            keys.RASTER: masks.unsqueeze(1).float(),
            keys.REACHABLE_MASK: masks,
            keys.FUTURE: future,
            keys.FUTURE_VALID: future_valid,
            keys.TRACK_INDEX: torch.arange(B),
        },
        batch_size=[B],
    )


def straight_future(T: int, speed_per_step: float = 2.5, y: float = 0.0) -> Tensor:
    """``[T, 2]``: a straight drive along +x from ``(0, y)``, ``speed_per_step`` metres per waypoint."""
    return torch.stack([torch.arange(T, dtype=torch.float32) * speed_per_step, torch.full((T,), y)], -1)


def two_lane_samples(T: int = 6) -> TensorDict:
    """Two actors (grid ``GRID``), worked out by hand in ``tests/test_envs.py``.

    - actor 0: one lane ``y in [-2, 2)`` along x in [-10, 40); drives straight down its centre.
    - actor 1: the same lane plus a left-turn lane ``x in [10, 14), y in [2, 10)``; its ground truth leaves
      the extent after t=3 (waypoints x >= 40 are outside every lane) and its last waypoint is not logged.
    """
    straight = lane_mask([(-10, 40, -2, 2)])
    turn = lane_mask([(-10, 40, -2, 2), (10, 14, 2, 10)])
    future = torch.stack([straight_future(T), straight_future(T, speed_per_step=12.0)])
    valid = torch.ones(2, T, dtype=torch.bool)
    valid[1, -1] = False
    return make_sample(torch.stack([straight, turn]), future, valid)
