"""The speed change of fast vehicles given what is ahead of them: where simulated and real drivers part.

``traffic_stats``' signed speed change per speed band says *that* SUMO's fast vehicles brake where real ones
keep their speed; this says *when*. Per moving actor-sample (``traffic_stats``' actor-samples: logged over
the full horizon ``H``, not stationary) of ``VEHICLE_TYPES`` whose present speed ``s(t0)`` is at least
``min_speed_mps``, the signed change ``s(t0 + H) - s(t0)`` beside its context at ``t0``:

- ``straight``: the labeller's action is ``STRAIGHT`` (``rl_prior.data.actions``; a fast vehicle that stops
  counts by the heading of its last waypoint).
- ``junction_m``: ``traffic_stats.junction_distance`` (censored at ``junction_range_m``); NaN when unknown
  or the actor has no lane.
- ``red_ahead``: a lane within ``range_m`` ahead along successors (the actor's own included) is red at
  ``t0`` (``rl_prior.maps.rules.red_lanes``); False in a scenario without signal states (AV2).
- ``leader``: ``NO_LEADER`` within ``range_m`` (``traffic_stats.leader``, any lane user), a leader that goes
  ``LEADER_STRAIGHT`` or ``LEADER_TURNS`` (its heading at its last logged step within ``H`` turned by more
  than the labeller's ``TURN_HEADING_RAD``), or ``OFF_MAP`` (the actor has no lane).

Examples:
    >>> from rl_prior.data import ScenarioSource, load_all
    >>> scenes, _ = load_all(ScenarioSource(kind="av2_forecasting"))
    >>> c = speed_change_contexts(scenes)
    >>> bool((c.speed >= 9.0).all())
    True
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from rl_prior.actions import MOVING_ACTIONS, Action
from rl_prior.data.actions import TURN_HEADING_RAD
from rl_prior.data.scenario import VEHICLE_TYPES, Scenario
from rl_prior.data.traffic_stats import (
    TrafficStatsConfig,
    actor_samples,
    junction_distance,
    lanes_ahead,
    leader,
    road_users_at,
)
from rl_prior.geometry import wrap_angle
from rl_prior.maps.rules import red_lanes

OFF_MAP, NO_LEADER, LEADER_STRAIGHT, LEADER_TURNS = -1, 0, 1, 2
"""Values of ``SpeedChangeContexts.leader``."""


@dataclass(frozen=True)
class SpeedChangeContexts:
    """One entry per fast moving vehicle actor-sample (module docstring), arrays ``[N]``, in the order of the
    scenarios, then the prediction times, then the tracks."""

    scenario_id: np.ndarray  # str
    track: np.ndarray  # the track's row in its scenario
    step: np.ndarray  # t0
    speed: np.ndarray  # s(t0), m/s
    change: np.ndarray  # s(t0 + H) - s(t0), m/s
    straight: np.ndarray  # bool
    junction_m: np.ndarray  # float, NaN: unknown or off the map
    red_ahead: np.ndarray  # bool
    leader: np.ndarray  # int8: OFF_MAP, NO_LEADER, LEADER_STRAIGHT, LEADER_TURNS


def speed_change_contexts(
    scenarios: Iterable[Scenario],
    config: TrafficStatsConfig = TrafficStatsConfig(),
    min_speed_mps: float = 9.0,
    range_m: float = 60.0,
) -> SpeedChangeContexts:
    """The fast vehicles' speed changes and their contexts (module docstring) over ``scenarios``; ``range_m``
    (60 m: 5 s at 12 m/s) bounds the red-light and leader search."""
    if not (min_speed_mps >= 0 and range_m > 0):
        raise ValueError(
            f"speed_change_contexts: need min_speed_mps >= 0 and range_m > 0, got {min_speed_mps}, {range_m}"
        )
    rows: list[tuple[int, int, float, float, bool, float, bool, int]] = []
    ids: list[str] = []
    for s in scenarios:
        found = _scenario_contexts(s, config, min_speed_mps, range_m)
        rows += found
        ids += [s.scenario_id] * len(found)
    a = np.array(rows, dtype=np.float64).reshape(-1, 8)
    return SpeedChangeContexts(
        scenario_id=np.array(ids, dtype=str),
        track=a[:, 0].astype(np.int64),
        step=a[:, 1].astype(np.int64),
        speed=a[:, 2],
        change=a[:, 3],
        straight=a[:, 4].astype(bool),
        junction_m=a[:, 5],
        red_ahead=a[:, 6].astype(bool),
        leader=a[:, 7].astype(np.int8),
    )


def _scenario_contexts(
    s: Scenario, config: TrafficStatsConfig, min_speed_mps: float, range_m: float
) -> list[tuple[int, int, float, float, bool, float, bool, int]]:
    horizon = round(config.horizon_s / s.dt)
    speed = np.linalg.norm(s.velocities, axis=-1)  # [A, T]
    vehicle = np.isin(s.actor_types, [int(t) for t in VEHICLE_TYPES])
    out = []
    for t0, rows, actions in actor_samples(s, config, vehicle):
        fast = (speed[rows, t0] >= min_speed_mps) & np.isin(actions, [int(a) for a in MOVING_ACTIONS])
        if not fast.any():
            continue
        road_users = road_users_at(s, t0, config)
        red = red_lanes(s.lane_graph, s.signal_states_at(t0)) if s.signal_states else set()
        for row, action in zip(rows[fast].tolist(), actions[fast].tolist(), strict=True):
            v, change, straight = (
                float(speed[row, t0]),
                float(speed[row, t0 + horizon] - speed[row, t0]),
                action == Action.STRAIGHT,
            )
            on = road_users.get(row)
            if on is None:
                out.append((row, t0, v, change, straight, np.nan, False, OFF_MAP))
                continue
            junction = junction_distance(s.lane_graph, on.lane, on.arc, config.junction_range_m)
            red_ahead = any(lane in red for lane in lanes_ahead(s.lane_graph, on.lane, on.arc, range_m))
            found = leader(s, row, t0, on, road_users, range_m)
            kind = NO_LEADER if found is None else _leader_kind(s, found[1], t0, horizon)
            out.append((row, t0, v, change, straight, np.nan if junction is None else junction, red_ahead, kind))
    return out


def _leader_kind(s: Scenario, row: int, t0: int, horizon: int) -> int:
    """``LEADER_TURNS`` when track ``row``'s heading at its last logged step in ``[t0, t0 + H]`` turned by
    more than ``TURN_HEADING_RAD`` from ``t0``, else ``LEADER_STRAIGHT``."""
    logged = np.flatnonzero(s.valid[row, t0 : t0 + horizon + 1])
    turned = abs(float(wrap_angle(s.headings[row, t0 + logged[-1]] - s.headings[row, t0])))
    return LEADER_TURNS if turned > TURN_HEADING_RAD else LEADER_STRAIGHT


JUNCTION_BINS_M: tuple[float, ...] = (0.0, 20.0, 40.0, 80.0, float("inf"))
"""Edges of the junction-distance contexts of ``context_masks``, m."""


def context_masks(c: SpeedChangeContexts) -> dict[str, np.ndarray]:
    """Named selections ``[N]`` (bool) of ``c``, each a context in which to compare sources' speed changes:
    all, straight, straight by junction distance (``JUNCTION_BINS_M``; unknown apart), straight with and
    without a red light ahead, and straight without one by leader (none, straight, turning)."""
    st = c.straight
    masks = {"all": np.ones_like(st), "straight": st}
    for lo, hi in zip(JUNCTION_BINS_M[:-1], JUNCTION_BINS_M[1:], strict=True):
        name = f"{lo:.0f}+ m" if hi == float("inf") else f"{lo:.0f}-{hi:.0f} m"
        masks[f"straight, junction {name}"] = st & (c.junction_m >= lo) & (c.junction_m < hi)
    masks["straight, junction unknown"] = st & np.isnan(c.junction_m)
    masks["straight, red ahead"] = st & c.red_ahead
    green = st & ~c.red_ahead
    masks["straight, no red ahead"] = green
    masks["straight, no red, no leader"] = green & (c.leader == NO_LEADER)
    masks["straight, no red, leader straight"] = green & (c.leader == LEADER_STRAIGHT)
    masks["straight, no red, leader turns"] = green & (c.leader == LEADER_TURNS)
    return masks
