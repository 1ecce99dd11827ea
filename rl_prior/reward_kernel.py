"""The hot loop of ``rl_prior.rewards.PriorReward``: two mask gathers and a multiply-add per waypoint."""

from __future__ import annotations

import torch
from torch import Tensor

from rl_prior.grid import RasterGrid, flat_pixel_index


def prior_reward_kernel(
    points: Tensor,
    reach: Tensor,
    route: Tensor,
    a: Tensor,
    b_reach: Tensor,
    b_route: Tensor,
    grid: RasterGrid,
) -> tuple[Tensor, Tensor, Tensor]:
    """``A + in_reach * B_reach + in_route * B_route`` on actor-major waypoints ``[B, L, T, 2]`` (coefficients
    ``[B, 1, T]``). A waypoint outside the raster extent is outside both masks (its reward is ``A``).

    Returns ``(reward [B, L, T], number of waypoints in the extent, all waypoints finite)``.

    Actor-major order keeps one actor's masks (2 x X*Y bytes) in cache while its S*T waypoints are looked up;
    sample-major order would touch every actor's masks for every sample (tens of MB per pass). The finiteness
    flag and the count are reductions inside the loop (fused when compiled); a NaN waypoint is out of the
    extent here (its gather index is redirected to 0), and the caller raises on the flag.
    """
    flat, in_extent = flat_pixel_index(points, grid, check=False, batch_first=True)
    flat = flat.masked_fill(~in_extent, 0)
    in_reach = (reach.reshape(-1)[flat] & in_extent).to(a.dtype)
    in_route = (route.reshape(-1)[flat] & in_extent).to(a.dtype)
    reward = a + in_reach * b_reach + in_route * b_route
    return reward, in_extent.sum(), torch.isfinite(points).all()
