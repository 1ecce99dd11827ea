"""Traffic statistics of any scenario source, side by side: the distributions a forecaster learns from.

Which actors. An *actor-sample* is a track at a prediction time ``t0`` of ``prediction_times(scenario,
config.samples, "train")`` (every ``prediction_stride_s``, aligned on the last observed step, as the samples
are), eligible by the samples' rule (``eligible_actors``: valid at ``t0`` with enough logged history), of a
type in ``TRACKED_TYPES``, and logged at *every* scenario step from ``t0`` to ``t0 + horizon`` (the full
horizon = ``(num_waypoints - 1) * waypoint_dt``, 5 s: the futures a forecaster is judged on). It is *moving*
unless the labeller calls its future stationary (``rl_prior.data.actions``: the 5 s waypoint less than 2 m
from ``t0``), the actors the paper's metrics keep. Every feature but ``stopped_at_red`` is over the moving
actor-samples.

Features, from the logged tracks at the scenario's ``dt`` (10 Hz for every source so far); ``s(t) = |v(t)|``
is the logged speed (world-frame velocity norm), ``t0`` the prediction time, ``H`` the horizon:

- ``speed`` (m/s): ``s(t0)``, one value per actor-sample.
- ``speed_change_<tau>s`` (m/s), per ``tau`` of ``speed_change_s`` (1, 3, 5 s): ``|s(t0 + tau) - s(t0)|``.
- ``speed_change_signed_<lo>-<hi>mps`` (m/s, signed), per band of ``speed_bands_mps`` (0-3, 3-9, 9+ m/s by
  default; the last ``speed_change_signed_<lo>+mps``): ``s(t0 + H) - s(t0)`` of the actor-samples whose
  ``s(t0)`` is in the band. The speed change *given* the speed, which is what a forecaster learns: whether
  a fast vehicle keeps its speed over the horizon (on short blocks it brakes for the next junction), whether
  a slow one is pulling away from a stop or slowing into one.
- ``accel_lon`` (m/s^2): the rate of change of speed (the along-track acceleration), ``ds/dt`` by a
  Savitzky-Golay filter (quadratic, ``smoothing_s`` = 1 s span: 11 steps at 10 Hz; polynomial fits at the
  window's ends) over ``s`` on ``[t0, t0 + H]``; every step's value (51 per actor-sample at 10 Hz), pooled.
- ``jerk`` (m/s^3): ``d^2 s / dt^2`` by the same filter with a cubic; pooled likewise.
- ``yaw_rate`` (rad/s, counter-clockwise positive): ``d heading / dt`` of the unwrapped logged heading by the
  quadratic filter; pooled likewise.
- ``lateral_offset`` (m, left of the lane's direction of travel positive): at ``t0``, the signed distance of
  the box centre from the centerline of the associated lane (``rl_prior.maps.association``; of several, the
  nearest; a cyclist's lanes include bike lanes), for types in ``LANE_TYPES``; actors without a lane
  (off-map) have none and are counted.
- ``time_headway`` (s): at ``t0``, ``gap / s(t0)`` to the leader, for ``LANE_TYPES`` with a lane and
  ``s(t0) >= headway_min_speed_mps``. The leader is the nearest other ``LANE_TYPES`` actor valid at ``t0``
  whose associated lanes include the actor's lane ahead of it or a lane reached along successors, with its
  centre at most ``headway_range_m`` ahead along the lanes; ``gap`` = that distance minus the two half
  lengths, clipped at 0. No leader within range: no value (the count says how many have one).
- ``junction_distance`` (m): at ``t0``, for moving ``LANE_TYPES`` with a lane, the distance along the lanes
  from the actor to the start of the nearest intersection lane ahead (``LaneSegment.is_intersection``; 0 on
  one), searched along successors up to ``junction_range_m`` and censored there (a value of the range: no
  junction that near). Where every way ahead ends on the map's edge before a junction or the range, the
  distance is unknown: no value, counted as ``junction_unknown``. How often a fast vehicle has room to keep
  its speed: on short blocks it brakes for the next junction within the 5 s horizon, on an arterial it need
  not, and a forecaster learns which from its training traffic.
- ``stopped_at_red`` (share, 0/1): over *all* actor-samples of ``LANE_TYPES`` with a lane (stationary ones
  included: waiting out a red light is the stationary case), 1 when ``s(t0) < stopped_speed_mps``, the
  actor's lane is not itself governed by a red light and a lane within ``red_light_range_m`` ahead along
  successors is (``rl_prior.maps.rules.red_lanes`` at ``t0``). Only scenarios with signal states count; a
  source with none (AV2) has no value at all: n.a., not 0.
- ``turn_left`` / ``turn_right`` (share, 0/1): the labeller's action (``rl_prior.data.actions``: heading
  turned by more than 30 degrees at 5 s) is left / right.

Groups: each ``ActorType`` in ``TRACKED_TYPES`` by its lower-case name, and ``"predicted"``: the
``VEHICLE_TYPES`` together, the actors the forecaster is trained and judged on.

Distances (``distances``): the Wasserstein-1 distance of each feature's two empirical distributions
(``scipy.stats.wasserstein_distance``, in the feature's unit; for a 0/1 share it is the difference of the
shares), and the normalised W1 = W1 / the reference distribution's interquartile range (its standard
deviation where the IQR is 0, as for most shares; undefined where that is 0 too), so features of different
units can be summed into one calibration objective (``mean_normalised_w1``).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field, replace

import numpy as np
from scipy.signal import savgol_filter
from scipy.stats import wasserstein_distance

from rl_prior.actions import MOVING_ACTIONS, Action
from rl_prior.data.actions import action_labels
from rl_prior.data.samples import SampleConfig, eligible_actors, prediction_times
from rl_prior.data.scenario import VEHICLE_TYPES, ActorType, Scenario
from rl_prior.geometry import world_to_actor, wrap_angle
from rl_prior.maps.association import AssociationConfig, associate_lanes
from rl_prior.maps.lane_graph import LaneGraph, LaneType
from rl_prior.maps.rules import red_lanes

TRACKED_TYPES: tuple[ActorType, ...] = (
    ActorType.VEHICLE,
    ActorType.BUS,
    ActorType.MOTORCYCLIST,
    ActorType.CYCLIST,
    ActorType.PEDESTRIAN,
)
"""Types whose statistics are gathered (static objects and unknown tracks are not traffic)."""

LANE_TYPES: frozenset[ActorType] = VEHICLE_TYPES | {ActorType.CYCLIST}
"""Types that drive in lanes: the lane features (offset, headway, red light) are theirs, and they lead."""

PREDICTED = "predicted"
"""The group of ``VEHICLE_TYPES`` together."""

GROUPS: tuple[str, ...] = (PREDICTED, *(t.name.lower() for t in TRACKED_TYPES))

SHARE_FEATURES: tuple[str, ...] = ("stopped_at_red", "turn_left", "turn_right")
"""Features whose values are 0/1: their mean is a share."""


@dataclass(frozen=True)
class TrafficStatsConfig:
    """How the features are computed (module docstring); ``samples`` picks the prediction times and horizon."""

    samples: SampleConfig = field(default_factory=SampleConfig)
    speed_change_s: tuple[float, ...] = (1.0, 3.0, 5.0)  # s, horizons of the speed change
    smoothing_s: float = 1.0  # s, span of the Savitzky-Golay window (11 steps at 10 Hz)
    headway_range_m: float = 60.0  # farthest leader, centre to centre along the lanes
    headway_min_speed_mps: float = 1.0  # slower followers have no time headway (gap / speed diverges)
    stopped_speed_mps: float = 0.5  # below it an actor is stopped
    red_light_range_m: float = 50.0  # a red-governed lane this far ahead (about 7 queued cars) stops the actor
    # band edges of the signed speed change given the speed, m/s (9: about the real logs' 70th percentile)
    speed_bands_mps: tuple[float, ...] = (3.0, 9.0)
    junction_range_m: float = 250.0  # farthest junction searched (5 s at 50 m/s); farther ones count as this
    association: AssociationConfig = field(default_factory=AssociationConfig)  # cyclists': with bike lanes

    def association_of(self, actor_type: int) -> AssociationConfig:
        """The lane association of an actor type: the project's, bike lanes added for cyclists."""
        if actor_type != ActorType.CYCLIST or LaneType.BIKE in self.association.lane_types:
            return self.association
        return replace(self.association, lane_types=(*self.association.lane_types, LaneType.BIKE))

    def __post_init__(self) -> None:
        horizon = (self.samples.num_waypoints - 1) * self.samples.waypoint_dt
        for tau in self.speed_change_s:
            if not 0 < tau <= horizon + 1e-9:
                raise ValueError(f"TrafficStatsConfig.speed_change_s: {tau} s is not in (0, {horizon}] s")
        edges = self.speed_bands_mps
        if any(not e > 0 for e in edges) or any(b <= a for a, b in zip(edges, edges[1:], strict=False)):
            raise ValueError(f"TrafficStatsConfig.speed_bands_mps must be positive and increasing, got {edges}")
        for name in ("smoothing_s", "headway_range_m", "red_light_range_m", "junction_range_m"):
            if not getattr(self, name) > 0:
                raise ValueError(f"TrafficStatsConfig.{name} must be positive, got {getattr(self, name)}")

    @property
    def horizon_s(self) -> float:
        """The future every actor-sample has logged in full, seconds."""
        return (self.samples.num_waypoints - 1) * self.samples.waypoint_dt

    def speed_bands(self) -> tuple[tuple[float, float], ...]:
        """``(low, high)`` m/s of each band of ``speed_bands_mps`` (the first from 0, the last to infinity)."""
        edges = (0.0, *self.speed_bands_mps, math.inf)
        return tuple(zip(edges[:-1], edges[1:], strict=True))

    def banded_speed_changes(self) -> tuple[str, ...]:
        """The names of the signed speed changes per speed band (module docstring)."""
        return tuple(
            f"speed_change_signed_{lo:g}+mps" if math.isinf(hi) else f"speed_change_signed_{lo:g}-{hi:g}mps"
            for lo, hi in self.speed_bands()
        )

    def feature_names(self) -> tuple[str, ...]:
        changes = tuple(f"speed_change_{tau:g}s" for tau in self.speed_change_s)
        lane = ("lateral_offset", "time_headway", "junction_distance")
        return (
            "speed",
            *changes,
            *self.banded_speed_changes(),
            "accel_lon",
            "jerk",
            "yaw_rate",
            *lane,
            *SHARE_FEATURES,
        )


FEATURE_UNITS: dict[str, str] = {
    "speed": "m/s",
    "speed_change": "m/s",
    "accel_lon": "m/s^2",
    "jerk": "m/s^3",
    "yaw_rate": "rad/s",
    "lateral_offset": "m",
    "time_headway": "s",
    "junction_distance": "m",
    "stopped_at_red": "share",
    "turn_left": "share",
    "turn_right": "share",
}


def feature_unit(name: str) -> str:
    """The unit of a feature (``speed_change_<tau>s`` are m/s)."""
    return FEATURE_UNITS["speed_change" if name.startswith("speed_change_") else name]


@dataclass
class TrafficFeatures:
    """Feature values per group (``GROUPS``) and what was counted.

    Attributes:
        values: group -> feature -> ``[N]`` float64 values (module docstring). A feature the source cannot
            give (``stopped_at_red`` without signal states) is absent, not empty.
        counts: group -> ``actor_samples`` (eligible, full horizon), ``moving``, ``off_map`` (moving
            ``LANE_TYPES`` actor-samples without a lane), ``with_leader`` (moving ones with a time headway),
            ``junction_unknown`` (moving ones whose way ahead ends on the map's edge first); and ``"all"`` ->
            ``scenarios``, ``scenarios_with_signals``.
    """

    values: dict[str, dict[str, np.ndarray]]
    counts: dict[str, dict[str, int]]


def _steps(seconds: float, dt: float, what: str) -> int:
    n = seconds / dt
    if abs(n - round(n)) > 1e-6 or round(n) < 1:
        raise ValueError(f"traffic statistics: {what} {seconds} s is not a positive multiple of the scenario dt {dt} s")
    return round(n)


def savgol_derivative(signal: np.ndarray, dt: float, window: int, polyorder: int, deriv: int) -> np.ndarray:
    """``deriv``-th time derivative of ``signal [..., T]`` (unit per second^deriv) by a Savitzky-Golay filter
    along the last axis: ``window`` steps (odd), polynomial of degree ``polyorder``, fits at the ends (exact
    for any polynomial of degree <= ``polyorder``)."""
    if window % 2 == 0 or window > signal.shape[-1] or polyorder >= window:
        raise ValueError(f"savgol_derivative: window {window} must be odd, > {polyorder}, <= {signal.shape[-1]}")
    return savgol_filter(signal, window, polyorder, deriv=deriv, delta=dt, axis=-1, mode="interp")


def signed_lane_offset(graph: LaneGraph, lane: int, point: np.ndarray) -> tuple[float, float]:
    """``(arc position, signed offset)`` of ``point`` (world frame) on ``lane``'s centerline: metres along it
    from its start, and metres from it, to the left of the direction of travel positive."""
    index = graph.index
    arc, distance, heading = index.project(lane, point)
    i = index.position[lane]
    line = index.centerlines[i]
    closest = np.array([np.interp(arc, index.arc[i], line[:, 0]), np.interp(arc, index.arc[i], line[:, 1])])
    d = point - closest
    side = math.cos(heading) * d[1] - math.sin(heading) * d[0]  # cross(direction, d): > 0 on the left
    return arc, distance if side >= 0 else -distance


def lanes_ahead(graph: LaneGraph, lane: int, arc: float, range_m: float) -> dict[int, float]:
    """Lanes within ``range_m`` ahead of arc position ``arc`` on ``lane``, along successors: lane id ->
    distance along the lanes from the point to the lane's start (negative for ``lane`` itself)."""
    ahead = {lane: -arc}
    todo = [lane]
    while todo:
        current = todo.pop()
        end = ahead[current] + graph.index.length_of[current]
        if end >= range_m:
            continue
        for nxt in graph.segments[current].successors:
            if nxt not in ahead or end < ahead[nxt]:  # a shorter way in (maps may have loops)
                ahead[nxt] = end
                todo.append(nxt)
    return ahead


def junction_distance(graph: LaneGraph, lane: int, arc: float, range_m: float) -> float | None:
    """Metres along the lanes from arc position ``arc`` on ``lane`` to the start of the nearest intersection
    lane ahead (0 on one), ``range_m`` when none is nearer, None when every way ahead ends (the map's edge)
    before a junction and before ``range_m`` (module docstring, ``junction_distance``)."""
    if graph.segments[lane].is_intersection:
        return 0.0
    ahead = lanes_ahead(graph, lane, arc, range_m)
    found = [d for ln, d in ahead.items() if ln != lane and graph.segments[ln].is_intersection]
    if found:
        return min(min(found), range_m)
    reach = max(d + graph.index.length_of[ln] for ln, d in ahead.items())  # the farthest point searched
    return range_m if reach >= range_m else None


@dataclass(frozen=True)
class LanePosition:
    """Where an actor is on the map at a step: its associated lanes, the nearest of them (to its centre), its
    arc position (m) and signed offset (m, left positive) on that lane."""

    lanes: tuple[int, ...]
    lane: int
    arc: float
    offset: float


def lane_position(s: Scenario, row: int, t: int, config: AssociationConfig | None = None) -> LanePosition | None:
    """Track ``row``'s ``LanePosition`` at step ``t`` by the project's lane association of its box; None
    when it has no lane (off-map); ``config`` defaults to the project's ``AssociationConfig()``."""
    length, width = s.box_sizes[row]
    config = config or AssociationConfig()
    assoc = associate_lanes(s.lane_graph, s.positions[row, t], float(s.headings[row, t]), length, width, config)
    if not assoc.lanes:
        return None
    point = s.positions[row, t]
    on = {lane: signed_lane_offset(s.lane_graph, lane, point) for lane in assoc.lanes}
    best = min(assoc.lanes, key=lambda lane: abs(on[lane][1]))
    return LanePosition(assoc.lanes, best, *on[best])


def leader(
    s: Scenario, row: int, t: int, follower: LanePosition, road_users: dict[int, LanePosition], range_m: float
) -> tuple[float, int] | None:
    """Track ``row``'s leader at step ``t`` (module docstring, ``time_headway``): ``(centre distance along the
    lanes, its row)``, or None without one within ``range_m``."""
    ahead = lanes_ahead(s.lane_graph, follower.lane, follower.arc, range_m)
    best: tuple[float, int] | None = None
    for other, on in road_users.items():
        if other == row:
            continue
        for lane in on.lanes:
            if lane not in ahead:
                continue
            arc = on.arc if lane == on.lane else signed_lane_offset(s.lane_graph, lane, s.positions[other, t])[0]
            along = ahead[lane] + arc
            if 0 < along <= range_m and (best is None or along < best[0]):
                best = (along, other)
    return best


def leader_gap(
    s: Scenario, row: int, t: int, follower: LanePosition, road_users: dict[int, LanePosition], range_m: float
) -> float | None:
    """Bumper-to-bumper gap (m, clipped at 0) from track ``row`` to its ``leader`` at step ``t``, or None
    without one within ``range_m``."""
    found = leader(s, row, t, follower, road_users, range_m)
    if found is None:
        return None
    along, other = found
    return max(0.0, along - 0.5 * (s.box_sizes[row, 0] + s.box_sizes[other, 0]))


class _Accumulator:
    """Values with the actor type of each, per feature, over scenarios; counts per type."""

    def __init__(self, names: tuple[str, ...]) -> None:
        self.names = names
        self.values: dict[str, list[np.ndarray]] = {n: [] for n in names}
        self.types: dict[str, list[np.ndarray]] = {n: [] for n in names}
        self.counts: dict[str, np.ndarray] = {
            k: np.zeros(len(ActorType), dtype=np.int64)
            for k in ("actor_samples", "moving", "off_map", "with_leader", "junction_unknown")
        }
        self.scenarios = 0
        self.scenarios_with_signals = 0

    def add(self, name: str, values: np.ndarray, types: np.ndarray) -> None:
        values = np.asarray(values, dtype=np.float64)
        self.values[name].append(values.ravel())
        self.types[name].append(np.broadcast_to(np.asarray(types, dtype=np.int64), values.shape).ravel())

    def count(self, name: str, types: np.ndarray) -> None:
        self.counts[name] += np.bincount(np.asarray(types, dtype=np.int64), minlength=len(ActorType))

    def result(self, with_red: bool) -> TrafficFeatures:
        values: dict[str, dict[str, np.ndarray]] = {}
        counts: dict[str, dict[str, int]] = {}
        for group in GROUPS:
            types = [int(t) for t in VEHICLE_TYPES] if group == PREDICTED else [int(ActorType[group.upper()])]
            values[group] = {}
            for name in self.names:
                if name == "stopped_at_red" and not with_red:
                    continue  # n.a.: no scenario had signal states
                v = np.concatenate(self.values[name]) if self.values[name] else np.zeros(0)
                ty = np.concatenate(self.types[name]) if self.types[name] else np.zeros(0, dtype=np.int64)
                values[group][name] = v[np.isin(ty, types)]
            counts[group] = {k: int(c[types].sum()) for k, c in self.counts.items()}
        counts["all"] = {"scenarios": self.scenarios, "scenarios_with_signals": self.scenarios_with_signals}
        return TrafficFeatures(values, counts)


def traffic_features(
    scenarios: Iterable[Scenario], config: TrafficStatsConfig = TrafficStatsConfig()
) -> TrafficFeatures:
    """The features (module docstring) of every actor-sample of ``scenarios`` (any source), per group.

    Examples:
        >>> from rl_prior.data import ScenarioSource, load_all
        >>> scenes, _ = load_all(ScenarioSource(kind="av2_forecasting"))
        >>> f = traffic_features(scenes)
        >>> f.counts["predicted"]["moving"] == len(f.values["predicted"]["speed"])
        True
    """
    acc = _Accumulator(config.feature_names())
    for s in scenarios:
        acc.scenarios += 1
        acc.scenarios_with_signals += bool(s.signal_states)
        _scenario_features(s, config, acc)
    return acc.result(with_red=acc.scenarios_with_signals > 0)


def actor_samples(
    s: Scenario, config: TrafficStatsConfig, wanted: np.ndarray
) -> Iterator[tuple[int, np.ndarray, np.ndarray]]:
    """``(t0, rows, actions)`` per prediction time with any: the actor-samples (module docstring) among the
    tracks ``wanted [A]`` (bool) and the labeller's action of each (``Action`` values ``[len(rows)]``)."""
    sc = config.samples
    horizon = _steps(config.horizon_s, s.dt, "horizon")
    wp = _steps(sc.waypoint_dt, s.dt, "waypoint_dt")
    for t0 in prediction_times(s, sc, "train"):
        full = s.valid[:, t0 : t0 + horizon + 1].all(1) if t0 + horizon < s.num_steps else np.zeros(s.num_tracks, bool)
        rows = np.flatnonzero(wanted & full & eligible_actors(s, t0, sc, "train"))
        if len(rows) == 0:
            continue
        pose = np.concatenate([s.positions[rows, t0], s.headings[rows, t0, None]], -1)
        fut = t0 + wp * np.arange(sc.num_waypoints)
        future = world_to_actor(s.positions[rows[:, None], fut], pose[:, None])
        turn = wrap_angle(s.headings[rows[:, None], fut] - pose[:, None, 2])
        yield t0, rows, action_labels(future, turn, np.ones(future.shape[:2], bool), sc.waypoint_dt)


def road_users_at(s: Scenario, t: int, config: TrafficStatsConfig) -> dict[int, LanePosition]:
    """Every ``LANE_TYPES`` track valid at step ``t`` that has a lane -> its ``LanePosition`` (each can lead;
    associated once per step)."""
    on_lanes = np.isin(s.actor_types, [int(ty) for ty in LANE_TYPES])
    users = {}
    for r in np.flatnonzero(on_lanes & s.valid[:, t]).tolist():
        on = lane_position(s, r, t, config.association_of(int(s.actor_types[r])))
        if on is not None:
            users[r] = on
    return users


def _scenario_features(s: Scenario, config: TrafficStatsConfig, acc: _Accumulator) -> None:
    horizon = _steps(config.horizon_s, s.dt, "horizon")
    taus = [_steps(tau, s.dt, "speed change horizon") for tau in config.speed_change_s]
    window = 2 * (_steps(config.smoothing_s, s.dt, "smoothing_s") // 2) + 1
    tracked = np.isin(s.actor_types, [int(t) for t in TRACKED_TYPES])
    on_lanes = np.isin(s.actor_types, [int(t) for t in LANE_TYPES])
    speed = np.linalg.norm(s.velocities, axis=-1)  # [A, T]
    steps = np.arange(horizon + 1)
    for t0, rows, labels in actor_samples(s, config, tracked):
        types = s.actor_types[rows].astype(np.int64)
        acc.count("actor_samples", types)
        moving = np.isin(labels, [int(a) for a in MOVING_ACTIONS])
        m_rows, m_types = rows[moving], types[moving]
        acc.count("moving", m_types)
        acc.add("turn_left", labels[moving] == Action.LEFT, m_types)
        acc.add("turn_right", labels[moving] == Action.RIGHT, m_types)

        window_speed = speed[m_rows[:, None], t0 + steps]  # [M, H + 1]
        acc.add("speed", window_speed[:, 0], m_types)
        for tau, name in zip(taus, config.feature_names()[1 : 1 + len(taus)], strict=True):
            acc.add(name, np.abs(window_speed[:, tau] - window_speed[:, 0]), m_types)
        for (lo, hi), name in zip(config.speed_bands(), config.banded_speed_changes(), strict=True):
            band = (window_speed[:, 0] >= lo) & (window_speed[:, 0] < hi)
            acc.add(name, window_speed[band, -1] - window_speed[band, 0], m_types[band])
        if len(m_rows):
            per_step = m_types[:, None]
            acc.add("accel_lon", savgol_derivative(window_speed, s.dt, window, 2, 1), per_step)
            acc.add("jerk", savgol_derivative(window_speed, s.dt, window, 3, 2), per_step)
            heading = np.unwrap(s.headings[m_rows[:, None], t0 + steps], axis=-1)
            acc.add("yaw_rate", savgol_derivative(heading, s.dt, window, 2, 1), per_step)

        _lane_features(s, t0, rows, types, moving, speed, config, acc, on_lanes)


def _lane_features(
    s: Scenario,
    t0: int,
    rows: np.ndarray,
    types: np.ndarray,
    moving: np.ndarray,
    speed: np.ndarray,
    config: TrafficStatsConfig,
    acc: _Accumulator,
    on_lanes: np.ndarray,
) -> None:
    """Lateral offset, time headway, junction distance and stopped-at-red of the ``LANE_TYPES`` among ``rows``
    at ``t0``."""
    lane_rows = on_lanes[rows]
    signals = bool(s.signal_states)
    wanted = lane_rows & (moving | signals)
    if not wanted.any():
        return
    road_users = road_users_at(s, t0, config)
    red = red_lanes(s.lane_graph, s.signal_states_at(t0)) if signals else set()
    for row, ty, mv in zip(rows[wanted].tolist(), types[wanted].tolist(), moving[wanted].tolist(), strict=True):
        on = road_users.get(row)
        if on is None:
            if mv:
                acc.count("off_map", [ty])
            continue
        v = float(speed[row, t0])
        if signals:
            ahead = lanes_ahead(s.lane_graph, on.lane, on.arc, config.red_light_range_m)
            at_red = v < config.stopped_speed_mps and on.lane not in red and any(ln in red for ln in ahead)
            acc.add("stopped_at_red", [float(at_red)], [ty])
        if not mv:
            continue
        acc.add("lateral_offset", [on.offset], [ty])
        junction = junction_distance(s.lane_graph, on.lane, on.arc, config.junction_range_m)
        if junction is None:
            acc.count("junction_unknown", [ty])
        else:
            acc.add("junction_distance", [junction], [ty])
        if v >= config.headway_min_speed_mps:
            gap = leader_gap(s, row, t0, on, road_users, config.headway_range_m)
            if gap is not None:
                acc.add("time_headway", [gap / v], [ty])
                acc.count("with_leader", [ty])


@dataclass(frozen=True)
class Summary:
    """Count, mean and 10th / 50th / 90th percentiles (linear interpolation) of one feature; NaN when empty."""

    count: int
    mean: float
    p10: float
    p50: float
    p90: float


def summarize(values: np.ndarray) -> Summary:
    """The ``Summary`` of ``values [N]``."""
    values = np.asarray(values, dtype=np.float64)
    if values.size == 0:
        return Summary(0, math.nan, math.nan, math.nan, math.nan)
    p10, p50, p90 = np.percentile(values, [10, 50, 90])
    return Summary(int(values.size), float(values.mean()), float(p10), float(p50), float(p90))


@dataclass(frozen=True)
class Distance:
    """W1 between two samples of one feature (its unit), the reference's scale and W1 / scale (NaN if 0)."""

    w1: float
    scale: float
    normalised: float


def reference_scale(values: np.ndarray) -> float:
    """The interquartile range of ``values`` (linear interpolation), or their standard deviation where it
    is 0 (a share below 25 % or above 75 %, a constant); 0 when both are."""
    q25, q75 = np.percentile(values, [25, 75])
    iqr = float(q75 - q25)
    return iqr if iqr > 0 else float(np.std(values))


def distances(reference: Mapping[str, np.ndarray], other: Mapping[str, np.ndarray]) -> dict[str, Distance]:
    """Per feature present and non-empty in both: W1 of ``other`` to ``reference``, normalised by the
    reference's ``reference_scale`` (pass the real source as ``reference``)."""
    out = {}
    for name, ref in reference.items():
        if name not in other or len(ref) == 0 or len(other[name]) == 0:
            continue
        w1 = float(wasserstein_distance(ref, other[name]))
        scale = reference_scale(ref)
        out[name] = Distance(w1, scale, w1 / scale if scale > 0 else math.nan)
    return out


def mean_normalised_w1(dist: Mapping[str, Distance], features: Iterable[str] | None = None) -> float:
    """Mean of the defined normalised W1 over ``features`` (default: all in ``dist``), equal weights: one
    number to minimise when calibrating a simulator against a reference; NaN when none is defined."""
    names = dist.keys() if features is None else [f for f in features if f in dist]
    values = [dist[f].normalised for f in names if math.isfinite(dist[f].normalised)]
    return float(np.mean(values)) if values else math.nan
