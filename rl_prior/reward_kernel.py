"""The hot loop of ``rl_prior.rewards.PriorReward``: a mask gather and a select per waypoint and prior."""

from __future__ import annotations

import torch
from torch import Tensor

from rl_prior.grid import RasterGrid, flat_pixel_index


def prior_reward_kernel(
    points: Tensor,
    reach: Tensor,
    route: Tensor | None,
    a: Tensor,
    b_reach: Tensor,
    b_route: Tensor,
    grid: RasterGrid,
) -> tuple[Tensor, Tensor, Tensor]:
    """``A + in_reach * B_reach + in_route * B_route`` on actor-major waypoints ``[B, L, T, 2]`` (coefficients
    ``[B, 1, T]``). A waypoint outside the raster extent is outside both masks (its reward is ``A``). With
    ``route=None`` (Eq. 2 off) the route term is skipped: one gather per waypoint.

    Returns ``(reward [B, L, T], number of waypoints in the extent, finite)``: ``finite`` is True when every
    waypoint is finite; False may also mean that their sum overflowed, and the caller then tests exactly.

    Actor-major order keeps one actor's masks (2 x X*Y bytes) in cache while its S*T waypoints are looked up;
    sample-major order would touch every actor's masks for every sample (tens of MB per pass). The finiteness
    flag and the count are reductions inside the loop (fused when compiled); a NaN waypoint is out of the
    extent here (its gather index is redirected to 0), and the caller raises on the flag.
    """
    flat, in_extent = flat_pixel_index(points, grid, check=False, batch_first=True)
    flat = flat.masked_fill(~in_extent, 0)
    reward = torch.where(reach.reshape(-1)[flat] & in_extent, a + b_reach, a)  # a select, not a multiply-add
    if route is not None:
        reward = torch.where(route.reshape(-1)[flat] & in_extent, reward + b_route, reward)
    return reward, in_extent.sum(), torch.isfinite(points.sum())  # NaN and inf propagate through the sum
