"""The prior reward of the paper (section III), ``r(y, x) = sum_t r_reach(y_t, x) + r_route(y_t, x)``.

Waypoints are actor-frame ``[..., B, T, 2]``; the prior masks and the ground truth come from the per-actor
sample (see ``rl_prior.keys``). Eq. 1 lives in ``reachable_lanes_reward`` and Eq. 2 in ``sdv_route_reward``,
and ``PriorReward`` is the one implementation every consumer calls (the training step through
``envs.PriorForecastEnv``, the gymnasium env, the benchmarks); the metrics read the same masks with the
same convention (``rl_prior.grid.lookup_mask``).

The raster's edges, one convention: a predicted waypoint outside the raster extent is outside both masks
(so where the ground truth is inside the reachable lanes it earns ``-r_d``, as the final lane error counts
it). What is unknown earns nothing: a ground-truth waypoint that is not valid (not logged) or lies outside
the extent is "not in reach" for Eq. 1 (which then gives 0) and "unknown" for Eq. 2 (0, not a true
negative). ``PriorReward.counts`` counts the predicted waypoints outside the extent.

The relaxed (differentiable) priors of the ablations live in ``rl_prior.objectives.relaxed``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import torch
from tensordict import TensorDictBase
from torch import Tensor

from rl_prior import keys
from rl_prior.finite import inner_checks
from rl_prior.grid import RasterGrid, check_finite, lookup_mask
from rl_prior.keys import key_name
from rl_prior.reward_kernel import prior_reward_kernel

WaypointReward = Callable[[Tensor, TensorDictBase], Tensor]
"""The reward slot: ``(waypoints [..., B, T, 2] actor frame, sample [B]) -> waypoint rewards [..., B, T]``."""


@dataclass(frozen=True)
class PriorRewardConfig:
    """Weights of ``r = reach_weight * r_reach + route_weight * r_route`` (paper appendix defaults).

    The signs live here and only here: rewards are positive, penalties negative. The paper lists the
    magnitudes ``r_d = r_tp = r_fp = r_fn = 1``, ``r_tn = 0.1``, with false positives and false negatives
    as penalties; a sign the other way round is refused.
    """

    r_d: float = 1.0  # Eq. 1: +r_d inside, -r_d outside, where the ground truth is inside
    r_tp: float = 1.0  # Eq. 2, true positive (a reward, >= 0)
    r_fp: float = -1.0  # Eq. 2, false positive (a penalty, <= 0)
    r_tn: float = 0.1  # Eq. 2, true negative (a reward, >= 0)
    r_fn: float = -1.0  # Eq. 2, false negative (a penalty, <= 0)
    reach_weight: float = 1.0  # 0 disables Eq. 1
    route_weight: float = 1.0  # 0 disables Eq. 2 (the "REINFORCE reachable" row of the paper's tables)

    def __post_init__(self) -> None:
        for name in ("r_d", "r_tp", "r_tn", "reach_weight", "route_weight"):
            if getattr(self, name) < 0:
                raise ValueError(f"PriorRewardConfig.{name} is a reward (>= 0), got {getattr(self, name)}")
        for name in ("r_fp", "r_fn"):
            if getattr(self, name) > 0:
                raise ValueError(
                    f"PriorRewardConfig.{name} is a penalty: give it negative (paper: -1), got {getattr(self, name)}"
                )


def reachable_lanes_reward(
    waypoint_inside: Tensor, ground_truth_inside: Tensor, r_d: float = PriorRewardConfig.r_d
) -> Tensor:
    """Paper Eq. 1, per waypoint.

    ``r_reach(y_t, x) = +r_d`` if ``y_t in reach(x)`` and ``y_t^gt in reach(x)``;
    ``-r_d`` if ``y_t not in reach(x)`` and ``y_t^gt in reach(x)``; ``0`` otherwise.

    Args:
        waypoint_inside: ``[..., B, T]`` bool, predicted waypoint inside the reachable lanes (False outside
            the raster extent).
        ground_truth_inside: ``[B, T]`` (or broadcastable) bool, ground-truth waypoint inside them.
    """
    sign = waypoint_inside.to(torch.get_default_dtype()) * 2.0 - 1.0
    return sign * ground_truth_inside.to(sign.dtype) * r_d


def sdv_route_reward(
    waypoint_in_route: Tensor,
    ground_truth_in_route: Tensor,
    r_tp: float = PriorRewardConfig.r_tp,
    r_fp: float = PriorRewardConfig.r_fp,
    r_tn: float = PriorRewardConfig.r_tn,
    r_fn: float = PriorRewardConfig.r_fn,
) -> Tensor:
    """Paper Eq. 2, per waypoint.

    ``r_route(y_t, x) = r_tp`` if ``y_t in route`` and ``y_t^gt in route``; ``r_fp`` if ``y_t in route`` and
    ``y_t^gt not in route``; ``r_tn`` if neither; ``r_fn`` if ``y_t not in route`` and ``y_t^gt in route``.
    Values are signed (see ``PriorRewardConfig``).

    Args:
        waypoint_in_route: ``[..., B, T]`` bool.
        ground_truth_in_route: ``[B, T]`` (or broadcastable) bool.
    """
    dtype = torch.get_default_dtype()
    w, g = waypoint_in_route, ground_truth_in_route
    hit = torch.where(g, torch.tensor(r_tp, dtype=dtype), torch.tensor(r_fp, dtype=dtype))
    miss = torch.where(g, torch.tensor(r_fn, dtype=dtype), torch.tensor(r_tn, dtype=dtype))
    return torch.where(w, hit, miss)


REACHABLE_LANES_ONLY = PriorRewardConfig(route_weight=0.0)
"""Eq. 1 alone (no SDV route needed in the sample): the environments' default."""


class RewardCounts:
    """Running counts of what the reward saw (reset with ``reset()``). The in-extent count stays a tensor on the
    reward's device until ``out_of_extent`` is read: adding to it does not sync the host (the reward's hot path)."""

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        self.waypoints = 0
        self._in_extent: Tensor | int = 0

    def add(self, waypoints: int, in_extent: Tensor | int) -> None:
        """Count ``waypoints`` more, ``in_extent`` of them inside the raster extent."""
        self.waypoints += waypoints
        self._in_extent = self._in_extent + in_extent

    @property
    def out_of_extent(self) -> int:
        return self.waypoints - int(self._in_extent)

    def __repr__(self) -> str:
        return f"RewardCounts(waypoints={self.waypoints}, out_of_extent={self.out_of_extent})"


def ground_truth_inside(sample: TensorDictBase, mask: Tensor, grid: RasterGrid) -> tuple[Tensor, Tensor]:
    """``(inside, known)``, both ``[B, T]``: the ground truth inside ``mask``, and known = logged and inside
    the raster extent (unlogged steps may hold NaN; they are never looked up)."""
    future = sample.get(keys.FUTURE)
    valid = sample.get(keys.FUTURE_VALID)
    inside, in_extent = lookup_mask(mask, torch.where(valid[..., None], future, torch.zeros_like(future)), grid)
    known = valid & in_extent
    return inside & known, known


@dataclass
class PriorReward:
    """The paper's reward ``reach_weight * r_reach + route_weight * r_route`` per waypoint, by indexing
    waypoints into each actor's reachable-lanes and SDV-route masks.

    Callable as ``reward(waypoints [..., B, T, 2], sample [B]) -> waypoint_rewards [..., B, T]``: the reward
    slot of ``envs.PriorForecastEnv``. Reads ``keys.REACHABLE_MASK``, ``keys.FUTURE``, ``keys.FUTURE_VALID``
    and, when ``route_weight > 0``, ``keys.ROUTE_MASK``.

    Both equations are affine in the two waypoint lookups, so the per-(actor, t) coefficients are computed
    once from the ground truth ([B, T], cheap) and each waypoint costs a gather and a select per mask (one
    mask with Eq. 2 off): ``r = A + in_reach * B_reach + in_route * B_route`` (see ``coefficients``).
    ``compile=True`` fuses that loop with ``torch.compile`` (about 2x faster on CPU; the first call compiles
    for some seconds). The result is a (non-contiguous) view of an actor-major buffer.

    Examples:
        One actor on a lane 4 m wide along +x (Eq. 1 only); the last waypoint leaves the raster extent:

        >>> from tensordict import TensorDict
        >>> grid = RasterGrid(x_min=0, x_max=10, y_min=-5, y_max=5, resolution=1.0)
        >>> sample = TensorDict({keys.REACHABLE_MASK: (grid.pixel_centers()[..., 1].abs() < 2)[None],
        ...     keys.FUTURE: torch.tensor([[[1.0, 0.0], [5.0, 0.0], [9.0, 0.0]]]),
        ...     keys.FUTURE_VALID: torch.ones(1, 3, dtype=torch.bool)}, batch_size=[1])
        >>> reward = PriorReward(grid, REACHABLE_LANES_ONLY)
        >>> reward(torch.tensor([[[1.0, 0.0], [5.0, 3.0], [12.0, 0.0]]]), sample)
        tensor([[ 1., -1., -1.]])
    """

    grid: RasterGrid = field(default_factory=RasterGrid)
    config: PriorRewardConfig = field(default_factory=PriorRewardConfig)
    compile: bool = False
    counts: RewardCounts = field(default_factory=RewardCounts)

    def __post_init__(self) -> None:
        self._kernel = torch.compile(prior_reward_kernel) if self.compile else prior_reward_kernel

    def coefficients(self, sample: TensorDictBase, dtype: torch.dtype) -> tuple[Tensor, Tensor, Tensor]:
        """``(A, B_reach, B_route)``, each ``[B, T]``, from the ground truth.

        Evaluated with the named equations at "waypoint outside" (``A``) and "waypoint inside" (``A + B``), so
        Eq. 1 and Eq. 2 live in ``reachable_lanes_reward`` and ``sdv_route_reward`` only.
        """
        c = self.config
        g_reach, known = ground_truth_inside(sample, sample.get(keys.REACHABLE_MASK), self.grid)
        no, yes = torch.zeros_like(g_reach), torch.ones_like(g_reach)
        reach_out, reach_in = (reachable_lanes_reward(w, g_reach, c.r_d).to(dtype) for w in (no, yes))
        a = c.reach_weight * reach_out
        b_reach = c.reach_weight * (reach_in - reach_out)
        if c.route_weight == 0:
            return a, b_reach, torch.zeros_like(a)
        g_route, _ = ground_truth_inside(sample, sample.get(keys.ROUTE_MASK), self.grid)
        route_out, route_in = (
            sdv_route_reward(w, g_route, c.r_tp, c.r_fp, c.r_tn, c.r_fn).to(dtype) * known.to(dtype) for w in (no, yes)
        )
        return a + c.route_weight * route_out, b_reach, c.route_weight * (route_in - route_out)

    def _masks(self, sample: TensorDictBase) -> tuple[Tensor, Tensor | None]:
        """The reachable-lanes mask and the route mask (None when Eq. 2 is off: the kernel skips its lookup)."""
        needed = [keys.REACHABLE_MASK] + ([keys.ROUTE_MASK] if self.config.route_weight != 0 else [])
        missing = [key_name(k) for k in needed if sample.get(k, None) is None]
        if missing:
            raise KeyError(f"PriorReward: the sample has no {missing} (Eq. 2 needs the route mask: route_weight > 0)")
        reach = sample.get(keys.REACHABLE_MASK)
        route = sample.get(keys.ROUTE_MASK) if self.config.route_weight != 0 else None
        if route is not None and reach.shape != route.shape:
            raise ValueError(
                f"PriorReward: reachable mask {tuple(reach.shape)} and route mask {tuple(route.shape)} differ"
            )
        if reach.dim() != 3 or tuple(reach.shape[-2:]) != self.grid.shape:
            raise ValueError(
                f"PriorReward: masks must be [B, {self.grid.shape[0]}, {self.grid.shape[1]}], got {tuple(reach.shape)}"
            )
        return reach, route

    def __call__(self, waypoints: Tensor, sample: TensorDictBase) -> Tensor:
        reach, route = self._masks(sample)
        dtype = waypoints.dtype if waypoints.is_floating_point() else torch.get_default_dtype()
        a, b_reach, b_route = self.coefficients(sample, dtype)
        if waypoints.dim() < 3 or waypoints.shape[-3:] != (*a.shape, 2):
            raise ValueError(
                f"PriorReward: waypoints must be [..., B, T, 2] with [B, T] = {tuple(a.shape)}, "
                f"got {tuple(waypoints.shape)}"
            )
        actor_major = waypoints.to(dtype).movedim(-3, 0).contiguous()  # [B, ..., T, 2]
        lead = actor_major.shape[1:-2]
        actor_major = actor_major.reshape(a.shape[0], -1, a.shape[1], 2)  # [B, L, T, 2]
        a, b_reach, b_route = (c[:, None] for c in (a, b_reach, b_route))
        reward, n_in, finite = self._kernel(actor_major, reach, route, a, b_reach, b_route, self.grid)
        if inner_checks() and not bool(finite):  # in a training step: the loop checks the losses instead
            check_finite(waypoints, "PriorReward: waypoints")
        self.counts.add(reward.numel(), n_in)
        return reward.reshape(a.shape[0], *lead, a.shape[-1]).movedim(0, -2)  # [..., B, T], a view
