"""Forecasting metrics of the paper (section V-A) on S samples per actor, streamed over batches.

The paper evaluates 50 samples of the smooth sampler (``TrajectoryMixture.sample_smooth``) per actor and
defines final lane error and meanADE in words only. The exact reading used here, for one actor with logged
future ``y^gt_t``, validity ``v_t`` (t = 0..T-1, so t = T-1 is the 5 s waypoint) and samples ``y^s_t``,
``s = 1..S`` (actor frame, metres):

- ``ADE_s = sum_t v_t ||y^s_t - y^gt_t|| / sum_t v_t``: average displacement over the *valid* waypoints.
- meanADE ``= (1/S) sum_s ADE_s`` (precision: every unrealistic sample raises it).
- minADE ``= min_s ADE_s`` (recall: only the best sample counts).
- point-forecast ADE (``point_ade``) ``= sum_t v_t ||mu^{k*}_t - y^gt_t|| / sum_t v_t`` with
  ``k* = argmax_k logits_k``: the ADE of one trajectory, the mean of the most likely mode
  (``TrajectoryMixture.deterministic_sample``); a forecaster without a mixture passes its own point forecast
  (``ForecastMetrics.update(..., point=...)``, e.g. a constant-velocity baseline). Defined whenever any ``v_t``
  and a point forecast is given.
- minFDE ``= min_s ||y^s_{T-1} - y^gt_{T-1}||``; defined only when ``v_{T-1}`` (the 5 s waypoint is logged).
- final lane error (FLE) ``= (1/S) sum_s [y^s_{T-1} not in reach(x)]``: the share of sampled 5 s waypoints
  outside the actor's reachable lanes; defined only when ``v_{T-1}`` and ``y^gt_{T-1} in reach(x)`` (an actor
  that really leaves its lanes is not an error of the model). A sample outside the raster extent is outside.
- NLL per waypoint ``= -sum_t v_t log p_t(y^gt_t | x) / sum_t v_t`` with the per-time-step marginal mixture
  ``p_t`` (``TrajectoryMixture.waypoint_log_prob``), nats per waypoint; defined whenever any ``v_t``.
- NLL per trajectory ``= -log p(y^gt | x)`` (``TrajectoryMixture.log_prob``, the model's joint density over
  all T waypoints), nats; defined only when every ``v_t`` (a partial future has no joint density to score).
- route: a trajectory is *positive* when at least one of its waypoints lies in the SDV route (the paper's
  definition, section "SDV Route"); only the time steps with ``v_t`` are looked at, for the samples as for
  the ground truth, so a sample is never judged where the truth is unknown. With ``g`` the ground truth's
  label and ``q_s`` the samples', per actor ``TP = (1/S) sum_s q_s g``, ``FP = (1/S) sum_s q_s (1 - g)``,
  ``FN = (1/S) sum_s (1 - q_s) g``: each sample is one prediction judged against the ground truth.

Aggregation: a cell is a ground-truth action (``rl_prior.actions.Action``: straight, left, right) or
``all`` (those three together; stationary and unknown actors are omitted, as in the paper, and counted).
Every actor weighs one: a cell's value is the mean of the per-actor values over the actors where they are
defined (so FLE is the share of all sampled 5 s waypoints when S is fixed); route precision
``= sum TP / sum (TP + FP)`` and recall ``= sum TP / sum (TP + FN)`` over the cell's actors. An actor with no
valid waypoint is skipped and counted. ``ForecastMetrics`` keeps only sums and counts, so its result over
many batches equals its result on the concatenated batch.
"""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torch import Tensor

from rl_prior import keys
from rl_prior.actions import MOVING_ACTIONS, Action
from rl_prior.distributions import TrajectoryMixture
from rl_prior.grid import RasterGrid, lookup_mask
from rl_prior.keys import key_name

NUM_EVAL_SAMPLES = 50
"""Samples per actor for every evaluation (paper section V-A)."""

METRICS = (
    "fle",
    "mean_ade",
    "min_ade",
    "point_ade",
    "min_fde",
    "nll_waypoint",
    "nll_trajectory",
    "route_precision",
    "route_recall",
)
"""Metric names, as in the keys of ``ForecastMetrics.compute``."""

CELLS = (*(a.label for a in MOVING_ACTIONS), "all")
"""The breakdown cells of every metric: straight, left, right and all (the three together)."""


def evaluation_samples(
    dist: TrajectoryMixture, num_samples: int = NUM_EVAL_SAMPLES, generator: torch.Generator | None = None
) -> Tensor:
    """The samples every metric is computed on: ``num_samples`` smooth samples per actor, ``[S, B, T, 2]``."""
    return dist.sample_smooth((num_samples,), generator=generator)


def _describe_actors(batch: TensorDictBase, bad: Tensor) -> str:
    """``"batch positions [3, 7] (scenario_index [...], track_index [...])"`` for error messages."""
    idx = bad.nonzero().flatten()
    shown = idx[:10].tolist()
    text = f"batch positions {shown}{' ...' if idx.numel() > 10 else ''}"
    ids = []
    for key in (keys.SCENARIO_INDEX, keys.TRACK_INDEX, keys.TIME_INDEX):
        if key in batch.keys(include_nested=True):
            ids.append(f"{key[-1]} {batch.get(key)[idx[:10]].tolist()}")
    return text + (f" ({', '.join(ids)})" if ids else "")


def _require(batch: TensorDictBase, key: NestedKey, shape: tuple[int, ...], dtype: torch.dtype | None) -> Tensor:
    if key not in batch.keys(include_nested=True):
        raise KeyError(f"forecast metrics: the batch has no {key_name(key)}")
    value = batch.get(key)
    if tuple(value.shape) != shape:
        raise ValueError(f"forecast metrics: {key_name(key)} must be {list(shape)}, got {list(value.shape)}")
    if dtype is not None and value.dtype != dtype:
        raise TypeError(f"forecast metrics: {key_name(key)} must be {dtype}, got {value.dtype}")
    return value


def per_actor_metrics(
    samples: Tensor,
    dist: TrajectoryMixture | None,
    batch: TensorDictBase,
    grid: RasterGrid,
    route: bool = True,
    point: Tensor | None = None,
) -> TensorDict:
    """Every metric of one actor (module docstring), for a batch of actors.

    Args:
        samples: ``[S, B, T, 2]`` actor-frame samples, finite.
        dist: the predicted ``TrajectoryMixture`` (batch ``[B]``) for the NLLs, or None to skip them.
        batch: per-actor samples ``[B]`` with ``keys.FUTURE``, ``FUTURE_VALID``, ``ACTION_LABEL``,
            ``REACHABLE_MASK`` and, if ``route``, ``ROUTE_MASK``.
        grid: the raster grid of the masks.
        route: compute the route precision/recall terms (needs ``keys.ROUTE_MASK``).
        point: ``[B, T, 2]`` the point forecast for ``point_ade``; default: the mean of ``dist``'s most likely
            mode (none when ``dist`` is None too).

    Returns:
        TensorDict ``[B]`` (float64 values, bool ``*_defined`` masks): ``action``, ``has_future``,
        ``mean_ade``, ``min_ade``, ``point_ade`` (with a point forecast), ``min_fde`` / ``final_defined``,
        ``fle`` / ``fle_defined``, ``nll_waypoint``, ``nll_trajectory`` / ``all_valid``, ``route_tp``,
        ``route_fp``, ``route_fn``, ``route_predicted`` (any positive sample), ``route_positive`` (ground
        truth positive). A value is 0 where it is undefined; read it only through its mask.

    Raises:
        ValueError / TypeError / KeyError naming the offending key, shape or actors.
    """
    if samples.dim() != 4 or samples.shape[-1] != 2 or samples.shape[0] < 1:
        raise ValueError(f"forecast metrics: samples must be [S >= 1, B, T, 2], got {list(samples.shape)}")
    if not samples.is_floating_point():
        raise TypeError(f"forecast metrics: samples must be floating point, got {samples.dtype}")
    S, B, T, _ = samples.shape
    if batch.batch_size != torch.Size([B]):
        raise ValueError(f"forecast metrics: batch size {list(batch.batch_size)} does not match samples' B={B}")
    finite = torch.isfinite(samples).all(-1).all(-1).all(0)
    if not finite.all():
        raise ValueError(f"forecast metrics: non-finite (NaN/inf) samples for {_describe_actors(batch, ~finite)}")

    future = _require(batch, keys.FUTURE, (B, T, 2), None)
    valid = _require(batch, keys.FUTURE_VALID, (B, T), torch.bool)
    action = _require(batch, keys.ACTION_LABEL, (B,), None)
    if action.is_floating_point() or action.dtype == torch.bool:
        name = key_name(keys.ACTION_LABEL)
        raise TypeError(f"forecast metrics: {name} must be an integer tensor, got {action.dtype}")
    known = torch.isin(action, torch.tensor([int(a) for a in Action], device=action.device))
    if not known.all():
        raise ValueError(
            f"forecast metrics: {key_name(keys.ACTION_LABEL)} values {action[~known].unique().tolist()} are not "
            f"rl_prior.actions.Action codes {[int(a) for a in Action]} ({_describe_actors(batch, ~known)})"
        )
    bad_truth = (valid & ~torch.isfinite(future).all(-1)).any(-1)
    if bad_truth.any():
        raise ValueError(f"forecast metrics: non-finite valid ground truth for {_describe_actors(batch, bad_truth)}")
    # invalid waypoints may hold anything (NaN fill): replace them so nothing non-finite enters a sum
    future = torch.where(valid[..., None], future, 0.0)
    reach = _require(batch, keys.REACHABLE_MASK, (B, *grid.shape), torch.bool)
    route_mask = _require(batch, keys.ROUTE_MASK, (B, *grid.shape), torch.bool) if route else None
    if dist is not None and (dist.batch_shape != torch.Size([B]) or dist.num_waypoints != T):
        raise ValueError(
            f"forecast metrics: distribution has batch {list(dist.batch_shape)} and T={dist.num_waypoints}, "
            f"samples have B={B}, T={T}"
        )

    if point is None and dist is not None:
        point = dist.deterministic_sample.detach()
    if point is not None:
        if tuple(point.shape) != (B, T, 2):
            raise ValueError(f"forecast metrics: point must be [B={B}, T={T}, 2], got {list(point.shape)}")
        bad_point = ~torch.isfinite(point).all(-1).all(-1)
        if bad_point.any():
            raise ValueError(f"forecast metrics: non-finite point forecast for {_describe_actors(batch, bad_point)}")

    f64 = torch.float64
    n_valid = valid.sum(-1)
    has_future = n_valid > 0
    weight = valid.to(f64) / n_valid.clamp_min(1).to(f64)[:, None]  # [B, T]: 1/n on the valid waypoints

    displacement = torch.linalg.vector_norm(samples - future, dim=-1).to(f64)  # [S, B, T]
    ade = (displacement * weight).sum(-1)  # [S, B]
    final_defined = valid[:, -1]
    final_displacement = displacement[..., -1]  # [S, B]

    gt_final_inside, _ = lookup_mask(reach, future[:, -1:], grid)  # [B, 1]
    sample_final_inside, _ = lookup_mask(reach, samples[..., -1:, :], grid)  # [S, B, 1]
    fle_defined = final_defined & gt_final_inside[:, 0]

    out = TensorDict(
        {
            "action": action.long(),
            "has_future": has_future,
            "mean_ade": ade.mean(0),
            "min_ade": ade.amin(0),
            "final_defined": final_defined,
            "min_fde": final_displacement.amin(0) * final_defined,
            "fle_defined": fle_defined,
            "fle": (~sample_final_inside[..., 0]).to(f64).mean(0) * fle_defined,
            "all_valid": valid.all(-1),
        },
        batch_size=[B],
        device=samples.device,
    )

    if point is not None:
        point_displacement = torch.linalg.vector_norm(point.to(future.dtype) - future, dim=-1).to(f64)  # [B, T]
        out["point_ade"] = (point_displacement * weight).sum(-1)

    if dist is not None:
        with torch.no_grad():
            truth = future.to(dist.loc.dtype)
            waypoint_lp = dist.waypoint_log_prob(truth).to(f64)  # [B, T]
            trajectory_lp = dist.log_prob(truth).to(f64)  # [B]
        nll_waypoint = -(waypoint_lp * weight).sum(-1)
        nll_trajectory = torch.where(out["all_valid"], -trajectory_lp, 0.0)
        bad = ~torch.isfinite(nll_waypoint) | ~torch.isfinite(nll_trajectory)
        if bad.any():
            raise ValueError(f"forecast metrics: non-finite NLL of the ground truth for {_describe_actors(batch, bad)}")
        out["nll_waypoint"], out["nll_trajectory"] = nll_waypoint, nll_trajectory

    if route_mask is not None:
        gt_in_route, _ = lookup_mask(route_mask, future, grid)
        sample_in_route, _ = lookup_mask(route_mask, samples, grid)
        positive = (gt_in_route & valid).any(-1)  # [B]
        predicted = (sample_in_route & valid).any(-1)  # [S, B]
        share = predicted.to(f64).mean(0)
        out["route_positive"] = positive
        out["route_predicted"] = predicted.any(0)
        out["route_tp"] = share * positive
        out["route_fp"] = share * ~positive
        out["route_fn"] = (1.0 - share) * positive
    return out


# The sums kept per action slot: name -> (per-actor value, or None to count actors; mask of the actors added).
# Every actor added has a valid waypoint ("has_future" is and-ed in), except for the skipped count.
_SUMS: dict[str, tuple[str | None, str]] = {
    "actors": (None, "has_future"),
    "skipped_no_future": (None, "no_future"),
    "mean_ade": ("mean_ade", "has_future"),
    "min_ade": ("min_ade", "has_future"),
    "point_actors": (None, "has_future"),
    "point_ade": ("point_ade", "has_future"),
    "final_defined": (None, "final_defined"),
    "min_fde": ("min_fde", "final_defined"),
    "fle_defined": (None, "fle_defined"),
    "fle": ("fle", "fle_defined"),
    "nll_actors": (None, "has_future"),
    "nll_waypoint": ("nll_waypoint", "has_future"),
    "nll_trajectory_actors": (None, "all_valid"),
    "nll_trajectory": ("nll_trajectory", "all_valid"),
    "route_tp": ("route_tp", "has_future"),
    "route_fp": ("route_fp", "has_future"),
    "route_fn": ("route_fn", "has_future"),
    "route_predicted": (None, "route_predicted"),
    "route_positive": (None, "route_positive"),
}
_NEEDS_DIST = ("nll_actors", "nll_waypoint", "nll_trajectory_actors", "nll_trajectory")
_NEEDS_POINT = ("point_actors", "point_ade")
_NEEDS_ROUTE = ("route_tp", "route_fp", "route_fn", "route_predicted", "route_positive")
_SLOTS = tuple(Action)  # one accumulator column per action code, in code order (UNKNOWN = -1 first)

# metric -> (numerator sums, denominator sums, count of the actors that define it)
_RATIOS: dict[str, tuple[tuple[str, ...], tuple[str, ...], str]] = {
    "fle": (("fle",), ("fle_defined",), "fle_defined"),
    "mean_ade": (("mean_ade",), ("actors",), "actors"),
    "min_ade": (("min_ade",), ("actors",), "actors"),
    "point_ade": (("point_ade",), ("point_actors",), "point_actors"),
    "min_fde": (("min_fde",), ("final_defined",), "final_defined"),
    "nll_waypoint": (("nll_waypoint",), ("nll_actors",), "nll_actors"),
    "nll_trajectory": (("nll_trajectory",), ("nll_trajectory_actors",), "nll_trajectory_actors"),
    "route_precision": (("route_tp",), ("route_tp", "route_fp"), "route_predicted"),
    "route_recall": (("route_tp",), ("route_tp", "route_fn"), "route_positive"),
}


class ForecastMetrics:
    """Streaming forecasting metrics: ``update`` per batch, ``compute`` at the end (definitions: module doc).

    State is one float64 tensor ``totals [quantities, action codes]`` of sums and counts, so the result over
    many batches equals the result on their concatenation (up to float64 summation order), and data-parallel
    evaluation can ``torch.distributed.all_reduce(metrics.totals)`` before ``compute``.

    Args:
        grid: the raster grid of the prior masks.
        route: also compute route precision/recall (every batch must then carry ``keys.ROUTE_MASK``).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from rl_prior import keys
        >>> from rl_prior.distributions import TrajectoryMixture
        >>> from rl_prior.grid import RasterGrid
        >>> grid = RasterGrid(x_min=-5.0, x_max=5.0, y_min=-5.0, y_max=5.0, resolution=1.0)
        >>> scale = 0.1 * torch.eye(2).expand(2, 1, 3, 2, 2)  # B=2 actors, K=1 mode, T=3 waypoints
        >>> dist = TrajectoryMixture(torch.zeros(2, 1), torch.zeros(2, 1, 3, 2), scale)
        >>> batch = TensorDict({
        ...     keys.FUTURE: torch.zeros(2, 3, 2), keys.FUTURE_VALID: torch.ones(2, 3, dtype=torch.bool),
        ...     keys.ACTION_LABEL: torch.tensor([0, 3]), keys.REACHABLE_MASK: torch.ones(2, 10, 10, dtype=torch.bool),
        ... }, batch_size=[2])
        >>> metrics = ForecastMetrics(grid, route=False)
        >>> metrics.update(evaluation_samples(dist), dist, batch)
        >>> result = metrics.compute()
        >>> result["fle/straight"], result["count/fle/left"], "fle/left" in result, result["count/actors/stationary"]
        (0.0, 0, False, 1)
    """

    QUANTITIES = tuple(_SUMS)

    def __init__(self, grid: RasterGrid, route: bool = True) -> None:
        self.grid = grid
        self.route = route
        self.totals = torch.zeros(len(_SUMS), len(_SLOTS), dtype=torch.float64)
        self.num_batches = 0
        self.num_batches_without_dist = 0

    def reset(self) -> None:
        """Forget every batch seen."""
        self.totals.zero_()
        self.num_batches = self.num_batches_without_dist = 0

    def update(
        self, samples: Tensor, dist: TrajectoryMixture | None, batch: TensorDictBase, point: Tensor | None = None
    ) -> None:
        """Add one batch: ``samples [S, B, T, 2]`` (``evaluation_samples(dist)``), the predicted mixture (None:
        no NLL from this batch, counted in ``count/batches_without_dist``) and the per-actor samples ``[B]``;
        ``point [B, T, 2]``: the point forecast (default: the mean of ``dist``'s most likely mode).

        Everything is checked before anything is added, so a batch that raises leaves the totals unchanged.
        """
        actor = per_actor_metrics(samples, dist, batch, self.grid, self.route, point).to("cpu")
        actor["no_future"] = ~actor["has_future"]
        slot = actor["action"] - int(_SLOTS[0])  # the Action codes are consecutive
        for row, (name, (value_key, mask_key)) in enumerate(_SUMS.items()):
            if (name in _NEEDS_DIST and dist is None) or (name in _NEEDS_ROUTE and not self.route):
                continue
            if name in _NEEDS_POINT and "point_ade" not in actor.keys():
                continue
            mask = actor[mask_key] if name == "skipped_no_future" else actor[mask_key] & actor["has_future"]
            value = mask.to(torch.float64) if value_key is None else actor[value_key] * mask
            self.totals[row].index_add_(0, slot, value)
        self.num_batches += 1
        self.num_batches_without_dist += int(dist is None)

    def _sum(self, names: tuple[str, ...], cell: str) -> float:
        """Sum of the quantities ``names`` over the action codes of ``cell`` (an action label or ``all``)."""
        actions = MOVING_ACTIONS if cell == "all" else (Action[cell.upper()],)
        rows = [self.QUANTITIES.index(n) for n in names]
        cols = [_SLOTS.index(a) for a in actions]
        return float(self.totals[rows][:, cols].sum())

    def compute(self) -> dict[str, float | int]:
        """The metrics per cell (``CELLS``) and the counts behind them.

        Keys: ``"<metric>/<cell>"`` for each metric of ``METRICS`` whose cell is non-empty (FLE and route
        precision/recall as fractions in [0, 1], distances in metres, NLL in nats), and always
        ``"count/<metric>/<cell>"``: the actors that define the value (route precision: actors with at least
        one positive sample; route recall: actors whose ground truth is positive). An empty cell has count 0
        and no value, never a NaN. Also ``count/actors/<action>`` (actors with a valid waypoint) and
        ``count/skipped_no_future/<action>`` for every action code, stationary and unknown included, and
        ``count/batches``, ``count/batches_without_dist``.
        """
        result: dict[str, float | int] = {}
        for metric, (numerator, denominator, count_name) in _RATIOS.items():
            for cell in CELLS:
                count = round(self._sum((count_name,), cell))
                result[f"count/{metric}/{cell}"] = count
                if count:
                    result[f"{metric}/{cell}"] = self._sum(numerator, cell) / self._sum(denominator, cell)
        for action in _SLOTS:
            result[f"count/actors/{action.label}"] = round(self._sum(("actors",), action.label))
            result[f"count/skipped_no_future/{action.label}"] = round(self._sum(("skipped_no_future",), action.label))
        result["count/batches"] = self.num_batches
        result["count/batches_without_dist"] = self.num_batches_without_dist
        return result
