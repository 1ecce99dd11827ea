"""Non-learned forecasters beside every trained row: constant velocity, and constant velocity along the lane.

Each forecaster reads only the policy's input (``keys.CONTEXT``: history and lane path, actor frame) and
returns one trajectory per actor, ``[B, T, 2]`` in the actor frame, at the waypoint times
``t_k = k * waypoint_dt``, ``k = 0 .. T-1`` (the first waypoint at the prediction time, as the ground truth):

- ``constant_velocity``: ``y_k = v t_k`` with ``v`` the history's last velocity ``(vx, vy)``.
- ``lane_constant_velocity`` (map-aware): the actor travels at its current speed ``|v|`` along its lane path
  (``keys.LANE_PATH``: the centerline ahead along its associated lane and most likely successors,
  ``rl_prior.maps.lane_path``): ``y_k = c(|v| t_k) + (1 - t_k / t_{T-1}) (0 - c(0))``, where ``c(s)`` is the
  path point at arc length ``s`` (continued straight past the path's end) and the second term blends the
  actor's offset from the centerline out over the horizon, so ``y_0`` is the actor's position. An actor
  without an associated lane (``keys.LANE_PATH_VALID`` False) falls back to ``constant_velocity``; count
  those with ``lane_path_fallback``.

A baseline is scored by the same ``ForecastMetrics`` as a trained policy, as a forecast of S identical
samples (its meanADE = minADE = its ADE; S = 1 gives the same values as any S) with the trajectory as the
point forecast and no NLL (``evaluate_baselines``).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping

import torch
from tensordict import TensorDictBase
from torch import Tensor

from rl_prior import keys
from rl_prior.constants import WAYPOINT_DT
from rl_prior.grid import RasterGrid
from rl_prior.metrics import ForecastMetrics

_VX = 4  # index of vx in rl_prior.data.HISTORY_FEATURES ("x", "y", "cos", "sin", "vx", "vy", ...)

Forecaster = Callable[..., Tensor]


def _times(batch: TensorDictBase, num_waypoints: int | None, waypoint_dt: float) -> Tensor:
    history = batch.get(keys.HISTORY)
    if num_waypoints is None:
        if keys.FUTURE not in batch.keys(include_nested=True):
            raise KeyError("baselines: pass num_waypoints (the batch has no ground_truth.future to take T from)")
        num_waypoints = batch.get(keys.FUTURE).shape[-2]
    return torch.arange(num_waypoints, dtype=history.dtype, device=history.device) * waypoint_dt


def last_velocity(history: Tensor) -> Tensor:
    """``[B, 2]``: the velocity ``(vx, vy)`` of ``history [B, H, F]`` at the present (its last step)."""
    if history.shape[-1] <= _VX + 1:
        raise ValueError(f"history has {history.shape[-1]} features; vx, vy are features 4, 5")
    return history[:, -1, _VX : _VX + 2].float()


def constant_velocity_path(velocity: Tensor, times: Tensor) -> Tensor:
    """``y_k = v t_k``: ``[B, T, 2]`` from ``velocity [B, 2]`` and waypoint times ``times [T]``."""
    return times[None, :, None] * velocity[:, None, :]


def constant_velocity(
    batch: TensorDictBase, num_waypoints: int | None = None, waypoint_dt: float = WAYPOINT_DT
) -> Tensor:
    """``[B, T, 2]``: the history's last velocity held over the horizon (module docstring); T defaults to the
    ground truth's."""
    t = _times(batch, num_waypoints, waypoint_dt).float()
    return constant_velocity_path(last_velocity(batch.get(keys.HISTORY)), t)


def points_along(path: Tensor, s: Tensor) -> Tensor:
    """Points at arc lengths ``s [B, T]`` along polylines ``path [B, N, 2]``, continued straight past the end
    (along the last segment). Zero-length segments are skipped (their points share an arc length)."""
    seg = torch.linalg.vector_norm(path.diff(dim=1), dim=-1)  # [B, N-1]
    arc = torch.cat([seg.new_zeros(seg.shape[0], 1), seg.cumsum(1)], 1)  # [B, N]
    n = path.shape[1]
    i = torch.searchsorted(arc.contiguous(), s.contiguous(), right=True).clamp(1, n - 1) - 1  # segment index
    a, b = path.gather(1, i[..., None].expand(-1, -1, 2)), path.gather(1, (i + 1)[..., None].expand(-1, -1, 2))
    s0, length = arc.gather(1, i), seg.gather(1, i)
    frac = torch.where(length > 1e-9, (s - s0) / length.clamp_min(1e-9), torch.zeros_like(s))
    inside = a + frac.clamp(0, 1)[..., None] * (b - a)
    last = seg[:, -1:].clamp_min(1e-9)[..., None]
    direction = (path[:, -1:] - path[:, -2:-1]) / last
    beyond = path[:, -1:] + (s - arc[:, -1:]).clamp_min(0)[..., None] * direction
    return torch.where((s > arc[:, -1:])[..., None], beyond, inside)


def lane_constant_velocity_path(path: Tensor, valid: Tensor, velocity: Tensor, times: Tensor) -> Tensor:
    """``[B, T, 2]``: the current speed ``|v|`` held along ``path [B, N, 2]`` (module docstring's formula),
    ``y_k = v t_k`` where ``valid [B]`` is False. Shared by the baseline and the predictor's lane anchor."""
    speed = torch.linalg.vector_norm(velocity, dim=-1)  # [B]
    along = points_along(path, speed[:, None] * times[None, :])  # [B, T, 2]
    blend = (1.0 - times / times[-1].clamp_min(1e-9)).clamp_min(0.0)  # 1 at t=0 -> 0 at the horizon
    lane = along - blend[None, :, None] * path[:, :1]
    return torch.where(valid[:, None, None], lane, constant_velocity_path(velocity, times))


def lane_constant_velocity(
    batch: TensorDictBase, num_waypoints: int | None = None, waypoint_dt: float = WAYPOINT_DT
) -> Tensor:
    """``[B, T, 2]``: the current speed held along the lane path, constant velocity where there is none
    (module docstring)."""
    t = _times(batch, num_waypoints, waypoint_dt).float()
    for key in (keys.LANE_PATH, keys.LANE_PATH_VALID):
        if key not in batch.keys(include_nested=True):
            raise KeyError(f"baselines: the batch has no {'.'.join(key)} (a sample cache from before it? rebuild)")
    path, valid = batch.get(keys.LANE_PATH).float(), batch.get(keys.LANE_PATH_VALID)
    return lane_constant_velocity_path(path, valid, last_velocity(batch.get(keys.HISTORY)), t)


def lane_path_fallback(batch: TensorDictBase) -> Tensor:
    """``[B]`` bool: the actors for which ``lane_constant_velocity`` is constant velocity (no lane)."""
    return ~batch.get(keys.LANE_PATH_VALID)


BASELINES: dict[str, Forecaster] = {
    "constant_velocity": constant_velocity,
    "lane_constant_velocity": lane_constant_velocity,
}
"""Row name -> forecaster ``(batch, num_waypoints=None, waypoint_dt=WAYPOINT_DT) -> [B, T, 2]``."""


@torch.no_grad()
def evaluate_baselines(
    samples: TensorDictBase,
    index: Tensor,
    grid: RasterGrid,
    names: tuple[str, ...] | None = None,
    batch_size: int = 256,
    forecasters: Mapping[str, Forecaster] = BASELINES,
) -> dict[str, dict]:
    """``ForecastMetrics.compute()`` of each baseline on ``samples[index]`` (the held-out split), by name:
    ``names`` of ``forecasters`` (default: all of them; any deterministic forecaster ``batch -> [B, T, 2]``).

    Each result also has ``count/lane_path_fallback`` for ``lane_constant_velocity``: the actors (all
    actions) that had no lane and were forecast by constant velocity.
    """
    names = tuple(forecasters) if names is None else names
    unknown = [n for n in names if n not in forecasters]
    if unknown:
        raise ValueError(f"evaluate_baselines: unknown baselines {unknown}; known: {list(forecasters)}")
    metrics = {name: ForecastMetrics(grid) for name in names}
    fallback = 0
    for chunk in index.split(batch_size):
        batch = samples[chunk]
        for name in names:
            trajectory = forecasters[name](batch)
            metrics[name].update(trajectory[None], None, batch, point=trajectory)
        if "lane_constant_velocity" in names:
            fallback += int(lane_path_fallback(batch).sum())
    results = {name: m.compute() for name, m in metrics.items()}
    if "lane_constant_velocity" in results:
        results["lane_constant_velocity"]["count/lane_path_fallback"] = fallback
    return results


def fallback_note(results: dict[str, dict]) -> str:
    """One line for under a table with the baseline rows: how many actors the lane baseline had no lane for."""
    n = results.get("lane_constant_velocity", {}).get("count/lane_path_fallback")
    return "" if n is None else f"lane_constant_velocity: {n} actors without a lane path, forecast by constant velocity"
