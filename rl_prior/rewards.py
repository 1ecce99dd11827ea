"""The prior rewards of the paper (section III), as pure functions over tensors of any leading shape.

``r(y, x) = sum_t r_reach(y_t, x) + r_route(y_t, x)``. Waypoints are actor-frame ``[..., B, T, 2]``; the
prior masks and the ground truth come from the per-actor sample (see ``rl_prior.keys``). A ground-truth
waypoint that is not valid (not logged) is treated as "not in reach": Eq. 1 then gives 0, so no reward and no
penalty is applied where nothing is known.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import torch
from tensordict import TensorDictBase
from torch import Tensor

from rl_prior import keys
from rl_prior.grid import RasterGrid, lookup_mask

WaypointReward = Callable[[Tensor, TensorDictBase], Tensor]
"""The reward slot: ``(waypoints [..., B, T, 2] actor frame, sample [B]) -> waypoint rewards [..., B, T]``."""


def reachable_lanes_reward(waypoint_inside: Tensor, ground_truth_inside: Tensor, r_d: float = 1.0) -> Tensor:
    """Paper Eq. 1, per waypoint.

    ``r_reach(y_t, x) = +r_d`` if ``y_t in reach(x)`` and ``y_t^gt in reach(x)``;
    ``-r_d`` if ``y_t not in reach(x)`` and ``y_t^gt in reach(x)``; ``0`` otherwise.

    Args:
        waypoint_inside: ``[..., B, T]`` bool, predicted waypoint inside the reachable lanes.
        ground_truth_inside: ``[B, T]`` (or broadcastable) bool, ground-truth waypoint inside them.
    """
    sign = waypoint_inside.to(torch.get_default_dtype()) * 2.0 - 1.0
    return sign * ground_truth_inside.to(sign.dtype) * r_d


@dataclass
class ReachableLanesReward:
    """Eq. 1 evaluated by indexing waypoints into each actor's reachable-lanes mask.

    Callable as ``reward(waypoints [..., B, T, 2], sample [B]) -> waypoint_rewards [..., B, T]``: the reward
    slot of ``envs.PriorForecastEnv``. Waypoints outside the raster extent are "not inside" (a penalty only
    when the ground truth is inside, which cannot happen for the same out-of-extent pixel).
    """

    grid: RasterGrid = field(default_factory=RasterGrid)
    r_d: float = 1.0

    def __call__(self, waypoints: Tensor, sample: TensorDictBase) -> Tensor:
        mask = sample.get(keys.REACHABLE_MASK)
        gt_inside, _ = lookup_mask(mask, sample.get(keys.FUTURE), self.grid)
        gt_inside = gt_inside & sample.get(keys.FUTURE_VALID)
        inside, _ = lookup_mask(mask, waypoints, self.grid)
        return reachable_lanes_reward(inside, gt_inside, self.r_d).to(waypoints.dtype)
