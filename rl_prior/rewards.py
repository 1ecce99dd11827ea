"""The prior rewards of the paper (section III), as pure functions over tensors of any leading shape.

``r(y, x) = sum_t r_reach(y_t, x) + r_route(y_t, x)``. Waypoints are actor-frame ``[..., B, T, 2]``; the
prior masks and the ground truth come from the per-actor sample (see ``rl_prior.keys``).

What is unknown earns nothing: a ground-truth waypoint that is not valid (not logged) or lies outside the
raster extent is treated as "not in reach" for Eq. 1 (which then gives 0) and as "unknown" for Eq. 2 (0, not
a true negative). A predicted waypoint outside the raster extent is, by default (``out_of_extent="ignore"``),
given no reward and no penalty; ``"outside"`` treats it as outside both masks instead. The callables count
such waypoints (``counts``).

The relaxed priors of the paper's ablations (distance to the nearest reachable centerline; distance to the
reachable lanes when outside them) are distance fields sampled bilinearly, differentiable in the waypoints.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal

import torch
import torch.nn.functional as F
from tensordict import TensorDictBase
from torch import Tensor

from rl_prior import keys
from rl_prior.grid import RasterGrid, check_finite, flat_pixel_index, lookup_mask

OutOfExtent = Literal["ignore", "outside"]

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


def sdv_route_reward(
    waypoint_in_route: Tensor,
    ground_truth_in_route: Tensor,
    r_tp: float = 1.0,
    r_fp: float = -1.0,
    r_tn: float = 0.1,
    r_fn: float = -1.0,
) -> Tensor:
    """Paper Eq. 2, per waypoint.

    ``r_route(y_t, x) = r_tp`` if ``y_t in route`` and ``y_t^gt in route``; ``r_fp`` if ``y_t in route`` and
    ``y_t^gt not in route``; ``r_tn`` if neither; ``r_fn`` if ``y_t not in route`` and ``y_t^gt in route``.
    The paper lists the magnitudes ``r_tp = r_fp = r_fn = 1``, ``r_tn = 0.1``; false positives and false
    negatives are penalties, hence the signed defaults.

    Args:
        waypoint_in_route: ``[..., B, T]`` bool.
        ground_truth_in_route: ``[B, T]`` (or broadcastable) bool.
    """
    dtype = torch.get_default_dtype()
    w, g = waypoint_in_route, ground_truth_in_route
    hit = torch.where(g, torch.tensor(r_tp, dtype=dtype), torch.tensor(r_fp, dtype=dtype))
    miss = torch.where(g, torch.tensor(r_fn, dtype=dtype), torch.tensor(r_tn, dtype=dtype))
    return torch.where(w, hit, miss)


@dataclass(frozen=True)
class PriorRewardConfig:
    """Weights of ``r = reach_weight * r_reach + route_weight * r_route`` (paper appendix defaults)."""

    r_d: float = 1.0  # Eq. 1
    r_tp: float = 1.0  # Eq. 2, true positive (reward)
    r_fp: float = -1.0  # Eq. 2, false positive (penalty)
    r_tn: float = 0.1  # Eq. 2, true negative (reward)
    r_fn: float = -1.0  # Eq. 2, false negative (penalty)
    reach_weight: float = 1.0  # 0 disables Eq. 1
    route_weight: float = 1.0  # 0 disables Eq. 2 (the "REINFORCE reachable" row of the paper's tables)
    out_of_extent: OutOfExtent = "ignore"  # predicted waypoints outside the raster: "ignore" or "outside"

    def __post_init__(self) -> None:
        if self.out_of_extent not in ("ignore", "outside"):
            raise ValueError(
                f"PriorRewardConfig.out_of_extent must be 'ignore' or 'outside', got {self.out_of_extent!r}"
            )


@dataclass
class RewardCounts:
    """Running counts of what the reward saw (reset with ``reset()``)."""

    waypoints: int = 0
    out_of_extent: int = 0

    def reset(self) -> None:
        self.waypoints = self.out_of_extent = 0


def _ground_truth_lookup(sample: TensorDictBase, mask: Tensor, grid: RasterGrid) -> tuple[Tensor, Tensor]:
    """``(gt_inside, gt_known)``, both ``[B, T]``: known = logged and inside the raster extent."""
    future = sample.get(keys.FUTURE)
    valid = sample.get(keys.FUTURE_VALID)
    inside, in_extent = lookup_mask(mask, torch.where(valid[..., None], future, torch.zeros_like(future)), grid)
    known = valid & in_extent
    return inside & known, known


def prior_reward_kernel(
    points: Tensor,
    reach: Tensor,
    route: Tensor,
    a: Tensor,
    b_reach: Tensor,
    b_route: Tensor,
    out: Tensor,
    grid: RasterGrid,
) -> tuple[Tensor, Tensor, Tensor]:
    """The hot loop of ``PriorReward`` on actor-major waypoints ``[B, L, T, 2]`` (coefficients ``[B, 1, T]``):
    per waypoint, two mask gathers and ``A + in_reach * B_reach + in_route * B_route`` (``out`` outside the
    extent). Returns ``(reward [B, L, T], number of waypoints in the extent, all waypoints finite)``.

    Actor-major order keeps one actor's masks (2 x X*Y bytes) in cache while its S*T waypoints are looked up;
    sample-major order would touch every actor's masks for every sample (tens of MB per pass). The finiteness
    flag and the count are reductions inside the loop (fused when compiled); a NaN waypoint is out of the
    extent here (its gather index is redirected to 0), and the caller raises on the flag.
    """
    flat, in_extent = flat_pixel_index(points, grid, check=False, batch_first=True)
    flat = torch.where(in_extent, flat, 0)
    in_reach = reach.reshape(-1)[flat].to(a.dtype)
    in_route = route.reshape(-1)[flat].to(a.dtype)
    reward = torch.where(in_extent, a + in_reach * b_reach + in_route * b_route, out)
    return reward, in_extent.sum(), torch.isfinite(points).all()


@dataclass
class PriorReward:
    """The paper's reward ``r_reach + r_route`` per waypoint, by indexing waypoints into each actor's
    reachable-lanes and SDV-route masks.

    Callable as ``reward(waypoints [..., B, T, 2], sample [B]) -> waypoint_rewards [..., B, T]``: the reward
    slot of ``envs.PriorForecastEnv``. Reads ``keys.REACHABLE_MASK``, ``keys.ROUTE_MASK``, ``keys.FUTURE``,
    ``keys.FUTURE_VALID``.

    Both equations are affine in the two waypoint lookups, so the per-(actor, t) coefficients are computed
    once from the ground truth ([B, T], cheap) and each waypoint costs two gathers and a multiply-add:
    ``r = A + in_reach * B_reach + in_route * B_route`` (see ``coefficients``). ``compile=True`` fuses that
    loop with ``torch.compile`` (about 2x faster on CPU; the first call compiles for some seconds). The
    result is a (non-contiguous) view of an actor-major buffer.
    """

    grid: RasterGrid = field(default_factory=RasterGrid)
    config: PriorRewardConfig = field(default_factory=PriorRewardConfig)
    compile: bool = False
    counts: RewardCounts = field(default_factory=RewardCounts)

    def __post_init__(self) -> None:
        self._kernel = torch.compile(prior_reward_kernel) if self.compile else prior_reward_kernel

    def coefficients(self, sample: TensorDictBase, dtype: torch.dtype) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """``(A, B_reach, B_route, out_of_extent_value)``, each ``[B, T]``, from the ground truth.

        Evaluated with the named equations at "waypoint outside" (``A``) and "waypoint inside" (``A + B``), so
        Eq. 1 and Eq. 2 live in ``reachable_lanes_reward`` and ``sdv_route_reward`` only.
        """
        c = self.config
        reach, route = sample.get(keys.REACHABLE_MASK), sample.get(keys.ROUTE_MASK)
        g_reach, _ = _ground_truth_lookup(sample, reach, self.grid)
        g_route, known = _ground_truth_lookup(sample, route, self.grid)
        no, yes = torch.zeros_like(g_reach), torch.ones_like(g_reach)
        reach_out, reach_in = (reachable_lanes_reward(w, g_reach, c.r_d).to(dtype) for w in (no, yes))
        route_out, route_in = (
            sdv_route_reward(w, g_route, c.r_tp, c.r_fp, c.r_tn, c.r_fn).to(dtype) * known.to(dtype) for w in (no, yes)
        )
        a = c.reach_weight * reach_out + c.route_weight * route_out
        b_reach = c.reach_weight * (reach_in - reach_out)
        b_route = c.route_weight * (route_in - route_out)
        out = a if c.out_of_extent == "outside" else torch.zeros_like(a)
        return a, b_reach, b_route, out

    def __call__(self, waypoints: Tensor, sample: TensorDictBase) -> Tensor:
        reach, route = sample.get(keys.REACHABLE_MASK), sample.get(keys.ROUTE_MASK)
        if reach.shape != route.shape:
            raise ValueError(
                f"PriorReward: reachable mask {tuple(reach.shape)} and route mask {tuple(route.shape)} differ"
            )
        if reach.dim() != 3 or tuple(reach.shape[-2:]) != self.grid.shape:
            raise ValueError(
                f"PriorReward: masks must be [B, {self.grid.shape[0]}, {self.grid.shape[1]}], got {tuple(reach.shape)}"
            )
        dtype = waypoints.dtype if waypoints.is_floating_point() else torch.get_default_dtype()
        a, b_reach, b_route, out = self.coefficients(sample, dtype)
        if waypoints.dim() < 3 or waypoints.shape[-3:] != (*a.shape, 2):
            raise ValueError(
                f"PriorReward: waypoints must be [..., B, T, 2] with [B, T] = {tuple(a.shape)}, "
                f"got {tuple(waypoints.shape)}"
            )
        actor_major = waypoints.to(dtype).movedim(-3, 0).contiguous()  # [B, ..., T, 2]
        lead = actor_major.shape[1:-2]
        actor_major = actor_major.reshape(a.shape[0], -1, a.shape[1], 2)  # [B, L, T, 2]
        a, b_reach, b_route, out = (c[:, None] for c in (a, b_reach, b_route, out))
        reward, n_in, finite = self._kernel(actor_major, reach, route, a, b_reach, b_route, out, self.grid)
        if not bool(finite):
            check_finite(waypoints, "PriorReward: waypoints")
        self.counts.waypoints += reward.numel()
        self.counts.out_of_extent += reward.numel() - int(n_in)
        reward = reward.reshape(a.shape[0], *lead, a.shape[-1]).movedim(0, -2)  # [..., B, T], a view
        return reward


@dataclass
class ReachableLanesReward:
    """Eq. 1 alone, by indexing waypoints into each actor's reachable-lanes mask.

    Callable as ``reward(waypoints [..., B, T, 2], sample [B]) -> waypoint_rewards [..., B, T]``: the reward
    slot of ``envs.PriorForecastEnv``. A waypoint outside the raster extent is "not inside"; Eq. 1 then gives
    ``-r_d`` only where the ground truth is inside, which the raster cannot show at that waypoint's pixel.
    """

    grid: RasterGrid = field(default_factory=RasterGrid)
    r_d: float = 1.0

    def __call__(self, waypoints: Tensor, sample: TensorDictBase) -> Tensor:
        mask = sample.get(keys.REACHABLE_MASK)
        gt_inside, _ = _ground_truth_lookup(sample, mask, self.grid)  # unlogged steps may hold NaN
        inside, _ = lookup_mask(mask, waypoints, self.grid)
        return reachable_lanes_reward(inside, gt_inside, self.r_d).to(waypoints.dtype)


def sample_field(field_: Tensor, points: Tensor, grid: RasterGrid) -> Tensor:
    """Bilinear sample of per-actor fields ``[B, X, Y]`` at actor-frame ``points [..., B, T, 2]`` ->
    ``[..., B, T]``, differentiable in ``points`` (``grid_sample``; outside the extent the border value).

    Pixel ``(i, j)`` holds the value at its centre, matching ``grid_sample(align_corners=False)`` with the
    normalised coordinate -1 at the grid's lower edge and +1 at its upper edge.
    """
    b, nx, ny = field_.shape
    if tuple(field_.shape[-2:]) != grid.shape or points.shape[-1] != 2 or points.shape[-3] != b:
        raise ValueError(
            f"sample_field: field must be [B, {grid.shape[0]}, {grid.shape[1]}] and points [..., B, T, 2], "
            f"got {tuple(field_.shape)} and {tuple(points.shape)}"
        )
    lead, t = points.shape[:-3], points.shape[-2]
    n_lead = lead.numel()
    p = points.reshape(n_lead, b, t, 2).permute(1, 0, 2, 3).reshape(b, n_lead * t, 1, 2)
    gx = 2.0 * (p[..., 1] - grid.y_min) / (grid.y_max - grid.y_min) - 1.0  # width axis: y (columns)
    gy = 2.0 * (p[..., 0] - grid.x_min) / (grid.x_max - grid.x_min) - 1.0  # height axis: x (rows)
    g = torch.stack([gx, gy], -1)  # in the points' dtype: fields may be stored as float16
    values = F.grid_sample(field_[:, None].to(g.dtype), g, mode="bilinear", padding_mode="border", align_corners=False)
    return values.reshape(b, n_lead, t).permute(1, 0, 2).reshape(*lead, b, t)


@dataclass
class RelaxedPriorLoss:
    """A differentiable relaxation of the reachable-lanes prior, per waypoint (paper, "Differentiable
    relaxations"): the distance field ``field_key`` sampled at the waypoints, a loss to minimise.

    ``keys.CENTERLINE_DISTANCE``: distance to the nearest centerline of any reachable lane.
    ``keys.REACHABLE_DISTANCE``: distance to the reachable lanes when outside them, zero inside.
    As Eq. 1, it applies only where the ground-truth waypoint is inside the reachable lanes (``gated``).
    """

    field_key: tuple[str, str] = keys.REACHABLE_DISTANCE
    grid: RasterGrid = field(default_factory=RasterGrid)
    gated: bool = True

    def __call__(self, waypoints: Tensor, sample: TensorDictBase) -> Tensor:
        distance = sample_field(sample.get(self.field_key), waypoints, self.grid)
        if not self.gated:
            return distance
        gt_inside, _ = _ground_truth_lookup(sample, sample.get(keys.REACHABLE_MASK), self.grid)
        return distance * gt_inside.to(distance.dtype)
