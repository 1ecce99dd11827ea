"""Scenario + prediction time -> one sample per eligible vehicle, a TensorDict in the actor frame: the builder.

A sample (keys in ``rl_prior.keys``) holds the actor's history and its neighbours' (``HISTORY_FEATURES``), the
map input raster and the prior masks on a ``RasterGrid``, the logged future at ``waypoint_dt`` steps with
validity, the action label (``rl_prior.data.actions``), the world pose and the indices of scenario, track and
time, and the lane-following path ahead (``rl_prior.maps.lane_path``; all zeros and ``LANE_PATH_VALID``
False, counted in ``SampleCounts.no_lane_path``, when the actor has no associated lane). Eligible: a vehicle
(``VEHICLE_TYPES``) valid at the prediction time with at least ``min_history_steps`` logged history steps,
moving or not; for training also at least one logged waypoint after the prediction time.

What a sample is (``SampleConfig``, ``ActorState``, ``PriorMasks``, ``SampleCounts``) lives in
``rl_prior.data.schema``; the map priors and the input raster are injected (``PriorFactory``, ``RasterFn``,
``rl_prior.data.producers``: the defaults call ``rl_prior.maps.priors.ScenarioPriors`` and
``rl_prior.maps.raster.input_raster``). This module re-exports them, so ``from rl_prior.data.samples import
SampleConfig`` keeps working.
"""

from __future__ import annotations

import numpy as np
import torch
from tensordict import TensorDict

from rl_prior import keys
from rl_prior.data.actions import action_labels
from rl_prior.data.producers import PriorFactory, RasterFn, map_input_raster, map_prior_factory
from rl_prior.data.scenario import VEHICLE_TYPES, ActorType, Scenario
from rl_prior.data.schema import (
    HISTORY_FEATURES,
    RASTER_DTYPES,
    RASTER_INT8_SCALE,
    ActorState,
    PriorMasks,
    RasterDtype,
    SampleConfig,
    SampleCounts,
    dequantize_raster,
)
from rl_prior.geometry import world_to_actor, wrap_angle
from rl_prior.maps.lane_path import LanePathConfig

__all__ = [
    "HISTORY_FEATURES",
    "RASTER_DTYPES",
    "RASTER_INT8_SCALE",
    "ActorState",
    "PriorFactory",
    "PriorMasks",
    "RasterDtype",
    "RasterFn",
    "SampleConfig",
    "SampleCounts",
    "build_samples",
    "dequantize_raster",
    "eligible_actors",
    "map_input_raster",
    "map_prior_factory",
    "prediction_times",
]


def _steps(seconds: float, dt: float, what: str) -> int:
    n = seconds / dt
    if abs(n - round(n)) > 1e-6 or round(n) < 1:
        raise ValueError(f"SampleConfig: {what} {seconds} s is not a positive multiple of the scenario dt {dt} s")
    return round(n)


def prediction_times(scenario: Scenario, config: SampleConfig, mode: str = "train") -> list[int]:
    """Prediction steps of a scenario: in ``"inference"`` mode the last observed step; in ``"train"`` mode
    every ``prediction_stride_s`` with the full history and horizon inside the track length, aligned on the
    last observed step (AV2: step 49), and none for a scenario without a future."""
    if mode == "inference":
        return [scenario.observed_steps - 1]
    if mode != "train":
        raise ValueError(f"prediction_times: mode must be 'train' or 'inference', got {mode!r}")
    if not scenario.has_future:
        return []
    h = _steps(config.history_dt, scenario.dt, "history_dt") * (config.history_steps - 1)
    horizon = _steps(config.waypoint_dt, scenario.dt, "waypoint_dt") * (config.num_waypoints - 1)
    stride = _steps(config.prediction_stride_s, scenario.dt, "prediction_stride_s")
    first, last = h, scenario.num_steps - 1 - horizon
    if last < first:
        return []
    anchor = min(scenario.observed_steps - 1, last)
    return list(range(anchor - ((anchor - first) // stride) * stride, last + 1, stride))


def eligible_actors(scenario: Scenario, t0: int, config: SampleConfig, mode: str = "train") -> np.ndarray:
    """``[A]`` bool, the sampling rule whatever the actor type: valid at step ``t0`` with at least
    ``min_history_steps`` of the ``history_steps`` history steps logged, and in ``"train"`` mode at least one
    logged waypoint after ``t0`` (``build_samples`` keeps the ``VEHICLE_TYPES`` among them)."""
    s = scenario
    hist_steps = t0 - _steps(config.history_dt, s.dt, "history_dt") * np.arange(config.history_steps - 1, -1, -1)
    hist_valid = s.valid[:, np.clip(hist_steps, 0, None)] & (hist_steps >= 0)
    eligible = s.valid[:, t0] & (hist_valid.sum(1) >= config.min_history_steps)
    if mode == "train":
        fut_steps = t0 + _steps(config.waypoint_dt, s.dt, "waypoint_dt") * np.arange(1, config.num_waypoints)
        eligible &= (s.valid[:, np.clip(fut_steps, None, s.num_steps - 1)] & (fut_steps < s.num_steps)).any(1)
    return eligible


def _features(s: Scenario, rows: np.ndarray, steps: np.ndarray, pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``HISTORY_FEATURES`` of tracks ``rows [...]`` at ``steps [H]`` in the frames ``pose [..., 3]``.

    Returns ``(features [..., H, F] float32, valid [..., H] bool)``; indices out of range are invalid."""
    inside = (steps >= 0) & (steps < s.num_steps)
    st = np.clip(steps, 0, s.num_steps - 1)
    valid = s.valid[rows[..., None], st] & inside
    p = pose[..., None, :]
    xy = world_to_actor(s.positions[rows[..., None], st], p)
    dh = wrap_angle(s.headings[rows[..., None], st] - p[..., 2])
    c, sn = np.cos(p[..., 2]), np.sin(p[..., 2])
    v = s.velocities[rows[..., None], st]
    vx, vy = c * v[..., 0] + sn * v[..., 1], -sn * v[..., 0] + c * v[..., 1]
    box = np.broadcast_to(s.box_sizes[rows][..., None, :], (*valid.shape, 2))
    feats = np.concatenate([xy, np.cos(dh)[..., None], np.sin(dh)[..., None], vx[..., None], vy[..., None], box], -1)
    feats[~valid] = 0.0
    return feats.astype(np.float32), valid


def build_samples(
    scenario: Scenario,
    config: SampleConfig = SampleConfig(),
    *,
    scenario_index: int = 0,
    mode: str = "train",
    prior_factory: PriorFactory = map_prior_factory,
    raster_fn: RasterFn = map_input_raster,
) -> tuple[TensorDict | None, SampleCounts]:
    """All samples of a scenario (every prediction time, every eligible vehicle), batch ``[B]``; None if none.

    ``mode="train"`` skips (and counts) a scenario with no logged future; ``"inference"`` samples the last
    observed step whatever the future holds.
    """
    s = scenario
    counts = SampleCounts(scenarios=1)
    times = prediction_times(s, config, mode)
    if mode == "train" and not s.has_future:
        counts.skipped_no_future = 1
        return None, counts
    hist_stride = _steps(config.history_dt, s.dt, "history_dt")
    wp_stride = _steps(config.waypoint_dt, s.dt, "waypoint_dt")
    is_vehicle = np.isin(s.actor_types, [int(t) for t in VEHICLE_TYPES])
    can_neighbour = s.actor_types != ActorType.STATIC
    grid = config.grid
    per_time: list[dict[str, np.ndarray]] = []
    for t0 in times:
        hist_steps = t0 - hist_stride * np.arange(config.history_steps - 1, -1, -1)
        fut_steps = t0 + wp_stride * np.arange(config.num_waypoints)
        fut_st = np.clip(fut_steps, None, s.num_steps - 1)
        fut_valid_all = s.valid[:, fut_st] & (fut_steps < s.num_steps)
        rows = np.flatnonzero(is_vehicle & eligible_actors(s, t0, config, mode))
        if len(rows) == 0:
            continue
        pose = np.concatenate([s.positions[rows, t0], s.headings[rows, t0, None]], -1)  # [B, 3]
        history, history_valid = _features(s, rows, hist_steps, pose)
        neighbours, nb_valid, nb_type = _neighbours(s, rows, t0, hist_steps, pose, can_neighbour, config)
        future = world_to_actor(s.positions[rows[:, None], fut_st], pose[:, None])  # [B, T, 2]
        future_heading = wrap_angle(s.headings[rows[:, None], fut_st] - pose[:, None, 2])
        future_valid = fut_valid_all[rows]
        future[~future_valid] = 0.0
        sdv = s.sdv_index
        per_time.append(
            {
                "rows": rows,
                "t0": np.full(len(rows), t0),
                "pose": pose,
                "history": history,
                "history_valid": history_valid,
                "neighbours": neighbours,
                "nb_valid": nb_valid,
                "nb_type": nb_type,
                "future": future.astype(np.float32),
                "future_valid": future_valid,
                "labels": action_labels(future, future_heading, future_valid, config.waypoint_dt),
                "sdv_future": np.where(fut_valid_all[sdv, :, None], s.positions[sdv, fut_st], np.nan),
            }
        )
    if not per_time:
        counts.scenarios_without_samples = 1
        return None, counts
    cat = {k: np.concatenate([p[k] for p in per_time]) for k in per_time[0] if k != "sdv_future"}
    b = len(cat["rows"])

    # map priors and raster, written into the batch: one producer per (scenario, t0), one call per actor
    reach = np.zeros((b, *grid.shape), dtype=bool)
    route = np.zeros_like(reach)
    lane_path: np.ndarray | None = None  # [b, N, 2], allocated at the first actor with a path
    lane_path_valid = np.zeros(b, dtype=bool)
    field_keys = (keys.CENTERLINE_DISTANCE, keys.REACHABLE_DISTANCE) if config.distance_fields else ()
    fields = {k: torch.empty((b, *grid.shape), dtype=torch.float16) for k in field_keys}
    raster: torch.Tensor | None = None
    i = 0
    for part in per_time:
        t0 = int(part["t0"][0])
        signal_states = s.signal_states_at(t0)
        sdv_state = _actor_state(s, s.sdv_index, t0)
        extra = {"distance_fields": True} if config.distance_fields else {}  # factories without fields still fit
        masks_of = prior_factory(s.lane_graph, signal_states, sdv_state, part["sdv_future"], grid, **extra)
        for r in part["rows"]:
            actor = _actor_state(s, r, t0)
            m = masks_of(actor)
            reach[i], route[i] = m.reachable, m.route
            if m.lane_path is not None:
                if lane_path is None:
                    lane_path = np.zeros((b, *m.lane_path.shape), dtype=np.float32)
                lane_path[i], lane_path_valid[i] = m.lane_path, True
            if fields:
                fields[keys.CENTERLINE_DISTANCE][i].copy_(torch.from_numpy(m.centerline_distance))
                fields[keys.REACHABLE_DISTANCE][i].copy_(torch.from_numpy(m.reachable_distance))
            channels = raster_fn(s.lane_graph, signal_states, actor, grid)
            if raster is None:
                raster = torch.empty((b, *channels.shape), dtype=getattr(torch, config.raster_dtype))
            values = torch.from_numpy(channels)
            if raster.dtype == torch.int8:
                values = torch.round(values * RASTER_INT8_SCALE)
            raster[i].copy_(values)  # torch converts to float16 faster than numpy
            i += 1

    out = TensorDict(
        {
            keys.HISTORY: torch.from_numpy(cat["history"]),
            keys.HISTORY_VALID: torch.from_numpy(cat["history_valid"]),
            keys.NEIGHBOURS: torch.from_numpy(cat["neighbours"]),
            keys.NEIGHBOURS_VALID: torch.from_numpy(cat["nb_valid"]),
            keys.NEIGHBOURS_TYPE: torch.from_numpy(cat["nb_type"]),
            keys.RASTER: raster,
            keys.REACHABLE_MASK: torch.from_numpy(reach),
            keys.ROUTE_MASK: torch.from_numpy(route),
            keys.FUTURE: torch.from_numpy(cat["future"]),
            keys.FUTURE_VALID: torch.from_numpy(cat["future_valid"]),
            keys.ACTION_LABEL: torch.from_numpy(cat["labels"]),
            keys.WORLD_POSE: torch.from_numpy(cat["pose"]),
            keys.SCENARIO_INDEX: torch.full((b,), scenario_index, dtype=torch.int64),
            keys.TRACK_INDEX: torch.from_numpy(cat["rows"].astype(np.int64)),
            keys.TIME_INDEX: torch.from_numpy(cat["t0"].astype(np.int64)),
        },
        batch_size=[b],
    )
    out.update(fields)
    if lane_path is None:  # no actor has a lane (or the factory computes no paths): the same keys, all invalid
        lane_path = np.zeros((b, LanePathConfig.num_points, 2), dtype=np.float32)
    out.set(keys.LANE_PATH, torch.from_numpy(lane_path))
    out.set(keys.LANE_PATH_VALID, torch.from_numpy(lane_path_valid))
    counts.samples = b
    counts.no_lane_path = int((~lane_path_valid).sum())
    return out, counts


def _neighbours(
    s: Scenario,
    rows: np.ndarray,
    t0: int,
    hist_steps: np.ndarray,
    pose: np.ndarray,
    can_neighbour: np.ndarray,
    config: SampleConfig,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The ``max_neighbours`` nearest other actors present at ``t0`` (within the radius), nearest first, in
    each sampled actor's frame: ``(features [B, N, H, F], valid [B, N, H], type [B, N] (-1 = padding))``."""
    present = np.flatnonzero(s.valid[:, t0] & can_neighbour)
    dist = np.linalg.norm(s.positions[present, t0][None] - pose[:, None, :2], axis=-1)  # [B, P]
    dist[present[None, :] == rows[:, None]] = np.inf
    dist[dist > config.neighbour_radius_m] = np.inf
    n = config.max_neighbours
    if dist.shape[1] < n:
        dist = np.pad(dist, ((0, 0), (0, n - dist.shape[1])), constant_values=np.inf)
        present = np.pad(present, (0, n - len(present)))
    order = np.argsort(dist, axis=1, kind="stable")[:, :n]
    nb_rows = present[order]
    ok = np.isfinite(np.take_along_axis(dist, order, 1))  # [B, N]
    feats, valid = _features(s, nb_rows, hist_steps, np.broadcast_to(pose[:, None], (*order.shape, 3)))
    valid &= ok[..., None]
    feats[~valid] = 0.0
    return feats, valid, np.where(ok, s.actor_types[nb_rows], -1).astype(np.int64)


def _yaw_rate(s: Scenario, row: int, t: int, window_s: float = 1.0) -> float:
    """Heading change per second from the earliest valid step within ``window_s`` before ``t`` (0 if none)."""
    first = max(0, t - int(round(window_s / s.dt)))
    past = np.flatnonzero(s.valid[row, first:t])
    if len(past) == 0:
        return 0.0
    k = first + int(past[0])
    return float(wrap_angle(s.headings[row, t] - s.headings[row, k])) / ((t - k) * s.dt)


def _actor_state(s: Scenario, row: int, t: int) -> ActorState:
    return ActorState(
        position=s.positions[row, t].copy(),
        heading=float(s.headings[row, t]),
        length=float(s.box_sizes[row, 0]),
        width=float(s.box_sizes[row, 1]),
        speed=float(np.linalg.norm(s.velocities[row, t])),
        yaw_rate=_yaw_rate(s, row, t),
    )
